//! What the robot does on a frame without a trajectory: nav2's recovery behaviours (back up,
//! spin, stop) chosen from what the navigator knows — the critic rejected every candidate, the
//! depth was too sparse, or a bumper reported a contact.
//!
//! Rotating in place after a contact rarely frees a robot: with the obstacle inside its
//! footprint-inflated clearance every candidate stays rejected, so it spins on the spot until a
//! watchdog calls it stuck (the held-out-world failures of issue #21 ended so). Backing straight
//! away from a contact that lay ahead opens the clearance first; the spin follows.

use glam::Vec2;

use super::ContactReport;
use super::route::RouteConfig;
use crate::error::{Error, Result};

/// What to do this cycle instead of following a trajectory.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Recovery {
    /// A trajectory was chosen: follow it.
    #[default]
    None,
    /// Rotate in place to this side (+1 left / counter-clockwise, −1 right).
    Spin(f32),
    /// Drive straight backwards at this speed (m/s, positive) until the next frame: the last
    /// contact lay ahead.
    BackUp(f32),
    /// Stand still: too little valid depth to plan on.
    Stop,
    /// Follow [`super::Plan::trajectory`]: every candidate was rejected, and the route search
    /// ([`super::route`]) found a way on the footprint-inflated map instead of a spin.
    Route,
}

/// When to back up (see [`Recovery::BackUp`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecoveryConfig {
    /// Fallback frames that back up after a contact ahead, at most (0 = never back up: spin only).
    pub back_up_frames: u32,
    /// Reverse speed (m/s) of a back-up frame.
    pub back_up_speed: f32,
    /// A contact older than this many frames no longer triggers a back-up.
    pub contact_window: u32,
    /// The route search that replaces a spin when it finds a way ([`super::route`]).
    pub route: RouteConfig,
}

impl Default for RecoveryConfig {
    /// Two frames at 0.15 m/s (0.15 m at 2 Hz, nav2's default back-up distance), for a contact
    /// in the last 4 frames.
    fn default() -> Self {
        Self {
            back_up_frames: 2,
            back_up_speed: 0.15,
            contact_window: 4,
            route: RouteConfig::default(),
        }
    }
}

/// The most back-up frames a config may ask for.
pub const MAX_BACK_UP_FRAMES: u32 = 100;

impl RecoveryConfig {
    /// Checks the ranges: the speed finite, positive and at most 10 m/s when backing up is on,
    /// the frame counts at most [`MAX_BACK_UP_FRAMES`].
    pub fn validate(&self) -> Result<()> {
        if self.back_up_frames > MAX_BACK_UP_FRAMES || self.contact_window > MAX_BACK_UP_FRAMES {
            return Err(Error::config(
                "navigator.recovery",
                format!(
                    "back_up_frames and contact_window must be at most {MAX_BACK_UP_FRAMES}, got {} and {}",
                    self.back_up_frames, self.contact_window
                ),
            ));
        }
        let v = self.back_up_speed;
        if self.back_up_frames > 0 && !(v.is_finite() && v > 0.0 && v <= 10.0) {
            return Err(Error::config(
                "navigator.recovery.back_up_speed",
                format!("must be in (0, 10] m/s when backing up is on, got {v}"),
            ));
        }
        self.route.validate()
    }
}

/// The recovery's memory across frames: the last contact and how far the robot has backed away
/// from it. Updated only on frames that succeed (like the collision memory).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RecoveryState {
    /// Frames since the last reported contact (`None`: none yet).
    since_contact: Option<u32>,
    /// That contact lay ahead of the robot (or its direction was unknown while driving forward).
    ahead: bool,
    /// Back-up frames spent on that contact.
    backed: u32,
    /// The spin side while fallbacks last (kept so the robot does not face the same obstacle
    /// again by turning back).
    side: Option<f32>,
}

impl RecoveryState {
    /// This frame's recovery and the state after it. `contact`: what the robot reported with the
    /// frame, `v`: its last forward speed; `planned`: a trajectory was chosen; `blind`: too little
    /// valid depth; `spin_side`: the side a first spin takes (called only then).
    pub fn next(
        &self,
        cfg: &RecoveryConfig,
        contact: ContactReport,
        v: f32,
        planned: bool,
        blind: bool,
        spin_side: impl FnOnce() -> f32,
    ) -> (Recovery, RecoveryState) {
        let mut s = *self;
        let ahead = match contact {
            ContactReport::None => None,
            ContactReport::Ahead => Some(v >= 0.0),
            ContactReport::Towards(d) => Some(d.x > 0.0 || d == Vec2::ZERO),
        };
        match ahead {
            Some(a) => {
                s.since_contact = Some(0);
                s.ahead = a;
                s.backed = 0;
            }
            None => s.since_contact = s.since_contact.map(|k| k.saturating_add(1)),
        }
        if blind {
            return (Recovery::Stop, s);
        }
        if planned {
            s.side = None;
            return (Recovery::None, s);
        }
        let recent = s.since_contact.is_some_and(|k| k <= cfg.contact_window);
        if recent && s.ahead && s.backed < cfg.back_up_frames {
            s.backed += 1;
            return (Recovery::BackUp(cfg.back_up_speed), s);
        }
        let side = s.side.unwrap_or_else(spin_side);
        s.side = Some(side);
        (Recovery::Spin(side), s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(cfg: &RecoveryConfig, frames: &[(ContactReport, bool)]) -> Vec<Recovery> {
        let mut s = RecoveryState::default();
        frames
            .iter()
            .map(|&(c, planned)| {
                let (r, n) = s.next(cfg, c, 0.3, planned, false, || -1.0);
                s = n;
                r
            })
            .collect()
    }

    #[test]
    fn backs_up_after_a_contact_ahead_then_spins_on_one_side() {
        let cfg = RecoveryConfig::default();
        let hit = ContactReport::Towards(Vec2::new(1.0, 0.2));
        let r = run(
            &cfg,
            &[
                (hit, false),
                (ContactReport::None, false),
                (ContactReport::None, false),
                (ContactReport::None, false),
            ],
        );
        let b = Recovery::BackUp(cfg.back_up_speed);
        assert_eq!(r, vec![b, b, Recovery::Spin(-1.0), Recovery::Spin(-1.0)]);
    }

    #[test]
    fn no_back_up_for_a_contact_behind_an_old_one_or_when_off() {
        let cfg = RecoveryConfig::default();
        let behind = ContactReport::Towards(Vec2::new(-1.0, 0.0));
        assert_eq!(run(&cfg, &[(behind, false)]), vec![Recovery::Spin(-1.0)]);
        let mut frames = vec![(ContactReport::Ahead, true)];
        frames.extend(std::iter::repeat_n((ContactReport::None, true), 5));
        frames.push((ContactReport::None, false));
        assert_eq!(run(&cfg, &frames).last(), Some(&Recovery::Spin(-1.0)));
        let off = RecoveryConfig {
            back_up_frames: 0,
            ..cfg
        };
        assert_eq!(
            run(&off, &[(ContactReport::Ahead, false)]),
            vec![Recovery::Spin(-1.0)]
        );
    }

    #[test]
    fn a_new_contact_rearms_a_plan_clears_the_side_a_blind_frame_stops() {
        let cfg = RecoveryConfig {
            back_up_frames: 1,
            ..Default::default()
        };
        let b = Recovery::BackUp(cfg.back_up_speed);
        let r = run(
            &cfg,
            &[
                (ContactReport::Ahead, false),
                (ContactReport::Ahead, false),
                (ContactReport::None, true),
            ],
        );
        assert_eq!(r, vec![b, b, Recovery::None]);
        let s = RecoveryState::default();
        let (r, s) = s.next(&cfg, ContactReport::None, 0.0, false, false, || 1.0);
        assert_eq!(r, Recovery::Spin(1.0));
        let (r, s) = s.next(&cfg, ContactReport::None, 0.0, false, true, || 1.0);
        assert_eq!(r, Recovery::Stop);
        // A blind frame keeps the side; a planned one clears it.
        let (r, s) = s.next(&cfg, ContactReport::None, 0.0, false, false, || -1.0);
        assert_eq!(r, Recovery::Spin(1.0));
        let (_, s) = s.next(&cfg, ContactReport::None, 0.0, true, false, || -1.0);
        let (r, _) = s.next(&cfg, ContactReport::None, 0.0, false, false, || -1.0);
        assert_eq!(r, Recovery::Spin(-1.0));
    }

    #[test]
    fn validate_names_the_bad_field() {
        let bad = RecoveryConfig {
            back_up_speed: f32::NAN,
            ..Default::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("back_up_speed")
        );
        let many = RecoveryConfig {
            back_up_frames: MAX_BACK_UP_FRAMES + 1,
            ..Default::default()
        };
        assert!(many.validate().is_err());
        let off = RecoveryConfig {
            back_up_frames: 0,
            back_up_speed: f32::NAN,
            ..Default::default()
        };
        assert!(off.validate().is_ok());
        assert!(RecoveryConfig::default().validate().is_ok());
    }
}
