//! Obstacle memory: occupied cells the depth saw in the last frames, kept in the odometry frame
//! and marked again in later frames where the current frame knows nothing.
//!
//! The camera sees 68° ahead. An obstacle the robot turns past leaves the view while it is still
//! beside the robot, and the single-frame occupancy forgets it: the critic then accepts, and the
//! tracker follows, plans that sweep through it (the closed loop's contacts: 81–95 % against an
//! obstacle beside the robot, see BENCHMARKS "where the contacts are"). The memory keeps each
//! cell the depth saw occupied for `frames` later frames. A remembered cell is marked only where
//! the current frame's cell is unknown — what the depth sees now (free or occupied) wins — so a
//! stale or wrong memory can never hide what is in view. Cells marked from memory (or from the
//! collision memory) are not remembered again: only the depth refreshes the memory.
//!
//! The bookkeeping runs on the host for both backends (a few hundred points a frame); the device
//! gets the remembered cells as a per-cell mask (`nav.memory`), which `mark_contacts` in
//! `navigator.wgsl` applies and overwrites with the frame's own occupied cells for the host to
//! read back — [`mark_remembered_cpu`] is its CPU twin.

use std::collections::BTreeMap;

use glam::Vec2;

use super::Pose2;
use crate::geometry::GridSpec;
use crate::geometry::occupancy::{OCCUPIED, UNKNOWN};

/// The most points the memory keeps; past it the oldest are dropped (a bound on host memory and
/// per-frame work whatever `frames` is).
pub const MAX_OBSTACLE_POINTS: usize = 1 << 16;

/// Occupied cells seen in recent frames, in the odometry frame, one point per half-cell of the
/// odometry frame (the latest sighting).
#[derive(Clone, Debug, Default)]
pub struct ObstacleMemory {
    /// Key (odometry frame, half the grid resolution) → (point, frame it was last seen in).
    points: BTreeMap<(i32, i32), (Vec2, u64)>,
}

impl ObstacleMemory {
    /// An empty memory.
    pub fn new() -> Self {
        Self::default()
    }

    /// Points remembered (odometry frame).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True if nothing is remembered.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// The remembered points (odometry frame), in key order.
    pub fn points(&self) -> Vec<Vec2> {
        self.points.values().map(|(q, _)| *q).collect()
    }

    /// The per-cell mask of frame `frame` at `pose`: 1 where a point seen in one of the
    /// `frames` frames before it falls, else 0 (`mask` is resized to the grid).
    pub fn mask(&self, grid: &GridSpec, pose: Pose2, frame: u64, frames: u32, mask: &mut Vec<u32>) {
        mask.clear();
        mask.resize(grid.cells(), 0);
        for (q, seen) in self.points.values() {
            if !(alive(*seen, frame, frames)) {
                continue;
            }
            let p = pose.to_robot(*q);
            if let Some((r, c)) = grid.cell_of(p.x, p.y) {
                mask[(r * grid.cols + c) as usize] = 1;
            }
        }
    }

    /// Commits frame `frame` (at `pose`): forgets points too old for the next frame and
    /// remembers every cell where `seen_occupied` (per cell, the frame's own occupancy before any
    /// memory) is non-zero.
    pub fn commit(
        &mut self,
        grid: &GridSpec,
        pose: Pose2,
        frame: u64,
        frames: u32,
        seen_occupied: &[u32],
    ) {
        self.points
            .retain(|_, (_, seen)| alive(*seen, frame + 1, frames));
        if frames == 0 {
            return;
        }
        // Keys on a half-cell lattice: two cell centres of one frame are a cell apart, more than
        // the lattice's diagonal, so every cell of a frame comes back; a cell seen again from a
        // nearby pose lands on the same or a neighbouring key (a few points per cell at most).
        let res = 0.5 * grid.resolution;
        for (i, s) in seen_occupied.iter().enumerate() {
            if *s == 0 {
                continue;
            }
            let q = pose.to_odom(grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols));
            let key = ((q.x / res).floor() as i32, (q.y / res).floor() as i32);
            self.points.insert(key, (q, frame));
        }
        if self.points.len() > MAX_OBSTACLE_POINTS {
            // Oldest first, ties in key order: deterministic whatever the insertion order.
            let mut by_age: Vec<((i32, i32), u64)> =
                self.points.iter().map(|(k, (_, s))| (*k, *s)).collect();
            by_age.sort_by_key(|(k, s)| (*s, *k));
            let excess = self.points.len() - MAX_OBSTACLE_POINTS;
            for (k, _) in &by_age[..excess] {
                self.points.remove(k);
            }
        }
    }
}

/// A point seen in frame `seen` is remembered in frames `seen + 1 ..= seen + frames`.
fn alive(seen: u64, frame: u64, frames: u32) -> bool {
    frame > seen && frame - seen <= frames as u64
}

/// CPU twin of the memory half of `mark_contacts` (`navigator.wgsl`): returns the frame's own
/// occupied cells (1/0 per cell) and marks `OCCUPIED` every unknown cell the mask holds.
pub fn mark_remembered_cpu(occupancy: &mut [u32], mask: &[u32]) -> Vec<u32> {
    let seen = occupancy.iter().map(|&s| (s == OCCUPIED) as u32).collect();
    for (s, m) in occupancy.iter_mut().zip(mask) {
        if *m != 0 && *s == UNKNOWN {
            *s = OCCUPIED;
        }
    }
    seen
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::occupancy::FREE;

    fn grid() -> GridSpec {
        GridSpec::default()
    }

    fn cell(g: &GridSpec, p: Vec2) -> usize {
        let (r, c) = g.cell_of(p.x, p.y).unwrap();
        (r * g.cols + c) as usize
    }

    #[test]
    fn a_cell_seen_ahead_is_marked_beside_after_a_turn() {
        let g = grid();
        let mut m = ObstacleMemory::new();
        let ahead = Vec2::new(1.05, -0.05);
        let mut seen = vec![0u32; g.cells()];
        seen[cell(&g, ahead)] = 1;
        m.commit(&g, Pose2::default(), 0, 10, &seen);
        assert_eq!(m.len(), 1);
        // The robot turned 90° right: the point is now 1 m to its left.
        let pose = Pose2 {
            yaw: -std::f32::consts::FRAC_PI_2,
            ..Default::default()
        };
        let mut mask = Vec::new();
        m.mask(&g, pose, 1, 10, &mut mask);
        let want = pose.to_robot(g.cell_centre(
            cell(&g, ahead) as u32 / g.cols,
            cell(&g, ahead) as u32 % g.cols,
        ));
        assert!((want - Vec2::new(0.05, 1.05)).length() < 1e-5, "{want}");
        assert_eq!(mask.iter().sum::<u32>(), 1);
        assert_eq!(mask[cell(&g, want)], 1);
    }

    #[test]
    fn points_live_exactly_frames_frames_and_refresh_on_sight() {
        let g = grid();
        let mut m = ObstacleMemory::new();
        let mut seen = vec![0u32; g.cells()];
        seen[100] = 1;
        let pose = Pose2::default();
        m.commit(&g, pose, 0, 3, &seen);
        let mut mask = Vec::new();
        for (frame, want) in [(0, 0), (1, 1), (2, 1), (3, 1), (4, 0)] {
            m.mask(&g, pose, frame, 3, &mut mask);
            assert_eq!(mask[100], want, "frame {frame}");
        }
        // Seen again in frame 2: alive to frame 5; committing frame 5 empty forgets it.
        m.commit(&g, pose, 2, 3, &seen);
        m.mask(&g, pose, 5, 3, &mut mask);
        assert_eq!(mask[100], 1);
        m.commit(&g, pose, 5, 3, &vec![0; g.cells()]);
        assert!(m.is_empty());
        // frames = 0 remembers nothing.
        m.commit(&g, pose, 6, 0, &seen);
        assert!(m.is_empty());
    }

    #[test]
    fn what_the_frame_sees_wins_over_memory() {
        let mut occ = vec![UNKNOWN, FREE, OCCUPIED, UNKNOWN];
        let mask = vec![1, 1, 1, 0];
        let seen = mark_remembered_cpu(&mut occ, &mask);
        assert_eq!(occ, vec![OCCUPIED, FREE, OCCUPIED, UNKNOWN]);
        assert_eq!(seen, vec![0, 0, 1, 0]);
    }

    #[test]
    fn the_memory_is_bounded() {
        let g = grid();
        let mut m = ObstacleMemory::new();
        let all = vec![1u32; g.cells()];
        // Each frame moves the robot a whole window sideways: every cell is new.
        let frames = 40u32;
        for f in 0..frames as u64 {
            let pose = Pose2 {
                x: 0.0,
                y: f as f32 * 10.0,
                yaw: 0.0,
            };
            m.commit(&g, pose, f, frames, &all);
        }
        assert_eq!(m.len(), MAX_OBSTACLE_POINTS);
        // The newest frame's cells are all kept.
        let mut mask = Vec::new();
        let last = Pose2 {
            x: 0.0,
            y: (frames - 1) as f32 * 10.0,
            yaw: 0.0,
        };
        m.mask(&g, last, frames as u64, frames, &mut mask);
        assert_eq!(mask.iter().sum::<u32>() as usize, g.cells());
    }
}
