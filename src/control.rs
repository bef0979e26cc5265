//! From a [`Plan`] to wheel commands, outside the simulator: the robot's speed limits, one
//! [`Command`] per plan, and the pure-pursuit tracker the closed-loop benchmark drives with.
//!
//! A plan is in the robot frame of the frame it was planned on; the robot keeps moving while the
//! next frame is planned, so [`Controller`] stores the trajectory in the odometry frame and tracks
//! it from wherever odometry says the robot is now. The simulator (feature `sim`) runs this same
//! code, so what the benchmark measures is what an app linking the crate gets.
//!
//! ```
//! use glam::Vec2;
//! use tinynav::control::{Command, Controller, Limits};
//! use tinynav::Pose2;
//!
//! let mut ctl = Controller::new(Limits::default());
//! // What `Command::from(&plan)` gives for a plan that chose a trajectory (robot frame).
//! let path: Vec<Vec2> = (1..=10).map(|i| Vec2::new(0.1 * i as f32, 0.0)).collect();
//! ctl.set(Command::Follow(path), Pose2::default());
//! let (v, w) = ctl.step(Pose2::default());
//! assert!(v > 0.0 && w.abs() < 1e-6);
//! ```

use glam::Vec2;
use serde::{Deserialize, Serialize};

use crate::navigator::{Plan, Pose2, Recovery};

/// The robot's speed limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Forward speed limit (m/s).
    pub v_max: f32,
    /// Reverse speed limit (m/s, ≥ 0; 0 = the robot cannot reverse).
    pub v_reverse: f32,
    /// Turn-rate limit (rad/s).
    pub w_max: f32,
}

impl Default for Limits {
    /// The NavDP wheeled robot the benchmark simulates: 0.5 m/s, 0.2 m/s reverse, 0.5 rad/s.
    fn default() -> Self {
        Self {
            v_max: 0.5,
            v_reverse: 0.2,
            w_max: 0.5,
        }
    }
}

impl Limits {
    /// `(v, ω)` clamped to the limits; a non-finite component becomes 0.
    pub fn clamp(&self, v: f32, w: f32) -> (f32, f32) {
        let v = if v.is_finite() {
            v.clamp(-self.v_reverse.max(0.0), self.v_max)
        } else {
            0.0
        };
        let w = if w.is_finite() {
            w.clamp(-self.w_max, self.w_max)
        } else {
            0.0
        };
        (v, w)
    }
}

/// Why a [`Command::Stop`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    /// Too little valid depth to plan on ([`crate::NavigatorConfig::min_valid_depth`]).
    Blind,
    /// Nothing to follow yet (no plan, or the goal is reached).
    Idle,
}

/// What the robot should do until the next plan.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// Track this trajectory (robot frame of the planned frame, from the robot on).
    Follow(Vec<Vec2>),
    /// Rotate in place at this rate (rad/s, + = left / counter-clockwise), the limit's sign.
    Turn(f32),
    /// Drive straight backwards at this speed (m/s, positive).
    BackUp(f32),
    /// Stand still.
    Stop(StopReason),
}

impl Command {
    /// The command of a plan, with the turn rate at `limits.w_max`.
    pub fn of(plan: &Plan, limits: &Limits) -> Command {
        match plan.recovery {
            Recovery::None if !plan.trajectory.is_empty() => {
                Command::Follow(plan.trajectory.clone())
            }
            Recovery::None => Command::Stop(StopReason::Idle),
            Recovery::Route => Command::Follow(plan.trajectory.clone()),
            Recovery::Spin(side) => Command::Turn(limits.w_max * side.signum()),
            Recovery::BackUp(speed) => Command::BackUp(speed.min(limits.v_reverse)),
            Recovery::Stop => Command::Stop(StopReason::Blind),
        }
    }
}

/// Pure-pursuit tracking of an odometry-frame polyline.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PurePursuit {
    /// Look-ahead distance (m). 0.30 by default: pure pursuit cuts a curve's inside by more the
    /// further it looks, and plans pass walls with a few centimetres over the robot's radius (on
    /// 200 val Home episodes 0.30 m drove 0.092 contacts / 10 m against 0.250 at 0.45 m, at the
    /// same success; BENCHMARKS.md, "The tracker" and "Contacts, counted").
    pub lookahead: f32,
    /// Heading error (rad) above which the robot turns in place.
    pub turn_in_place: f32,
    /// Deceleration gain near the path's end (v ≤ gain · remaining distance).
    pub stop_gain: f32,
}

impl Default for PurePursuit {
    fn default() -> Self {
        Self {
            lookahead: 0.30,
            turn_in_place: 0.9,
            stop_gain: 0.8,
        }
    }
}

impl PurePursuit {
    /// Command `(v, ω)` within `limits` that tracks `path` (odometry frame, from near the robot
    /// onwards) from `pose`.
    pub fn command(&self, limits: &Limits, pose: Pose2, path: &[Vec2]) -> (f32, f32) {
        if path.is_empty() {
            return (0.0, 0.0);
        }
        let here = Vec2::new(pose.x, pose.y);
        // Closest point on the polyline, then walk `lookahead` along it.
        let (target, remaining) = if path.len() == 1 {
            (path[0], (path[0] - here).length())
        } else {
            let c = closest_on_path(path, here);
            (
                self.walk(path, c.segment, c.point),
                remaining_length(path, c.segment, c.point),
            )
        };
        let local = pose.to_robot(target);
        let dist = local.length();
        if dist < 1e-3 {
            return (0.0, 0.0);
        }
        let alpha = local.y.atan2(local.x);
        if alpha.abs() > self.turn_in_place {
            return (0.0, limits.w_max * alpha.signum());
        }
        let kappa = 2.0 * alpha.sin() / dist;
        let mut v = limits.v_max * (1.0 - 0.5 * alpha.abs() / self.turn_in_place);
        v = v.min(self.stop_gain * remaining);
        let mut w = v * kappa;
        if w.abs() > limits.w_max {
            w = limits.w_max * w.signum();
            v = (w / kappa).abs().min(v);
        }
        (v, w)
    }

    /// The point `lookahead` along `path` from `start` on segment `seg` (the path's end if
    /// shorter).
    fn walk(&self, path: &[Vec2], seg: usize, start: Vec2) -> Vec2 {
        let mut left = self.lookahead;
        let (mut p, mut k) = (start, seg);
        loop {
            let next = path[k + 1];
            let l = (next - p).length();
            if l >= left {
                return p + (next - p) * (left / l.max(1e-9));
            }
            left -= l;
            p = next;
            k += 1;
            if k + 1 >= path.len() {
                return *path.last().unwrap_or(&p);
            }
        }
    }
}

/// The point of a polyline nearest to a point (see [`closest_on_path`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathPoint {
    /// The segment it lies on (`path[segment]..path[segment + 1]`; 0 for a one-point path).
    pub segment: usize,
    /// The nearest point itself.
    pub point: Vec2,
    /// Its distance from the query point.
    pub distance: f32,
}

/// The point of `path` (a polyline, at least one point) nearest to `p`: what pure pursuit walks
/// its look-ahead from, and the tracking error the benchmark records at a contact.
pub fn closest_on_path(path: &[Vec2], p: Vec2) -> PathPoint {
    let mut best = PathPoint {
        segment: 0,
        point: path.first().copied().unwrap_or(p),
        distance: path.first().map_or(0.0, |&q| (q - p).length()),
    };
    for k in 0..path.len().saturating_sub(1) {
        let (a, b) = (path[k], path[k + 1]);
        let ab = b - a;
        let s = ((p - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
        let q = a + ab * s;
        let d = (q - p).length();
        if k == 0 || d < best.distance {
            best = PathPoint {
                segment: k,
                point: q,
                distance: d,
            };
        }
    }
    best
}

/// Path length from `start` (on segment `seg`) to the end.
fn remaining_length(path: &[Vec2], seg: usize, start: Vec2) -> f32 {
    let mut q = start;
    let mut total = 0.0;
    for &n in &path[seg + 1..] {
        total += (n - q).length();
        q = n;
    }
    total
}

/// Holds the last [`Command`] (a trajectory moved into the odometry frame of its plan) and turns
/// it into `(v, ω)` at every control step.
#[derive(Clone, Debug, PartialEq)]
pub struct Controller {
    /// The speed limits every output respects.
    pub limits: Limits,
    /// The trajectory tracker.
    pub tracker: PurePursuit,
    mode: Mode,
}

#[derive(Clone, Debug, PartialEq)]
enum Mode {
    Follow(Vec<Vec2>),
    Turn(f32),
    BackUp(f32),
    Stop,
}

impl Controller {
    /// Stopped, with the default tracker.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            tracker: PurePursuit::default(),
            mode: Mode::Stop,
        }
    }

    /// Takes the command of a plan made at odometry pose `at` (the pose of the planned frame).
    pub fn set(&mut self, command: Command, at: Pose2) {
        self.mode = match command {
            Command::Follow(t) => Mode::Follow(
                std::iter::once(Vec2::new(at.x, at.y))
                    .chain(t.iter().map(|p| at.to_odom(*p)))
                    .collect(),
            ),
            Command::Turn(rate) => Mode::Turn(rate),
            Command::BackUp(speed) => Mode::BackUp(speed),
            Command::Stop(_) => Mode::Stop,
        };
    }

    /// [`Controller::set`] with [`Command::of`] the plan.
    pub fn set_plan(&mut self, plan: &Plan, at: Pose2) {
        self.set(Command::of(plan, &self.limits), at);
    }

    /// The trajectory being tracked, odometry frame (empty unless following).
    pub fn path(&self) -> &[Vec2] {
        match &self.mode {
            Mode::Follow(p) => p,
            _ => &[],
        }
    }

    /// `(v, ω)` for the robot at odometry pose `pose`, within the limits.
    pub fn step(&self, pose: Pose2) -> (f32, f32) {
        let (v, w) = match &self.mode {
            Mode::Follow(path) => self.tracker.command(&self.limits, pose, path),
            Mode::Turn(rate) => (0.0, *rate),
            Mode::BackUp(speed) => (-speed.max(0.0), 0.0),
            Mode::Stop => (0.0, 0.0),
        };
        self.limits.clamp(v, w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_clamp_and_zero_non_finite() {
        let l = Limits::default();
        assert_eq!(l.clamp(9.0, -9.0), (0.5, -0.5));
        assert_eq!(l.clamp(-9.0, f32::NAN), (-0.2, 0.0));
        let fwd = Limits {
            v_reverse: 0.0,
            ..l
        };
        assert_eq!(fwd.clamp(-0.1, 0.1), (0.0, 0.1));
    }

    #[test]
    fn controller_tracks_in_the_odometry_frame_of_the_plan() {
        let mut c = Controller::new(Limits::default());
        assert_eq!(c.step(Pose2::default()), (0.0, 0.0));
        // Planned at (1, 2) facing +y: a straight path ahead in the robot frame runs along +y.
        let at = Pose2 {
            x: 1.0,
            y: 2.0,
            yaw: std::f32::consts::FRAC_PI_2,
        };
        let t: Vec<Vec2> = (1..=20).map(|i| Vec2::new(0.1 * i as f32, 0.0)).collect();
        c.set(Command::Follow(t), at);
        let end = *c.path().last().unwrap();
        assert!((end - Vec2::new(1.0, 4.0)).length() < 1e-5, "{end}");
        let (v, w) = c.step(at);
        assert!(v > 0.4 && w.abs() < 1e-5, "{v} {w}");
        // The robot turned away meanwhile: the tracker turns back (left).
        let (_, w) = c.step(Pose2 { yaw: 0.0, ..at });
        assert!(w > 0.0);
        c.set(Command::BackUp(9.0), at);
        assert_eq!(c.step(at), (-0.2, 0.0));
        c.set(Command::Turn(-1.0), at);
        assert_eq!(c.step(at), (0.0, -0.5));
        c.set(Command::Stop(StopReason::Blind), at);
        assert_eq!(c.step(at), (0.0, 0.0));
        assert!(c.path().is_empty());
    }
}
