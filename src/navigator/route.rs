//! The route search a frame falls back on when the critic rejected every candidate: A* over the
//! frame's BEV grid, cells within a clearance of an obstacle blocked, each step's cost raised
//! where the costmap is high and where the navigation predictor's posterior is low — so the
//! route goes where P says the way is, on a map the robot's body fits through.
//!
//! Why: a frame with no admissible candidate used to spin in place, and two patterns made the
//! closed loop's failures (all of them "stuck", BENCHMARKS "Route search"): the spin and the
//! next frame's accepted candidates turned the robot back and forth between two headings, and a
//! spin away from a blocked straight way turned for longer than the stuck rule waits. The
//! search runs on the host on grids both backends already hand back (the occupancy with the
//! memories' marks, the costmap, the posterior), so its plan is the same on either. It takes the
//! EDT of that occupancy itself (`edt_cpu`, exact on both backends): one 64×64 transform on a
//! fallback frame, where reading the GPU's back would cost every frame 16 KiB.

use std::collections::BinaryHeap;

use glam::Vec2;

use crate::error::{Error, Result};
use crate::geometry::edt::edt_cpu;
use crate::geometry::occupancy::OCCUPIED;
use crate::geometry::{Grid, GridSpec};

/// The route search's settings (part of [`super::RecoveryConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RouteConfig {
    /// Cells closer than this to an obstacle are blocked (m); 0 = no route search (spin).
    pub clearance: f32,
    /// Weight of the costmap `C` in a step's cost `length · (1 + w_c·C + w_p·q)`.
    pub cost_weight: f32,
    /// Weight of the posterior term `q = −ln(max(P / max P, 10⁻⁴)) / ln 10⁴ ∈ [0, 1]`.
    pub posterior_weight: f32,
}

impl Default for RouteConfig {
    /// On: the simulated robot's radius (0.25 m) plus 10 cm, the A* baseline's costmap weight 4
    /// and as much on the posterior. The clearance is measured between cell *centres* (0.1 m
    /// cells), so a path cell 0.30 m from an occupied cell's centre can pass 0.23 m from the
    /// obstacle's edge — inside the radius; at 0.35 m it cannot. Measured on `val` (BENCHMARKS
    /// "Route search", "Route clearance"): the search itself took the 60 tuning episodes from 85.0
    /// to 93.3 % SR; 0.35 m instead of 0.30 on the 0.30 m tracker: 200 Home episodes 76.5 vs
    /// 74.0 % (7 vs 13 contacts, none on a route), val-120 90.8 vs 91.7 % (0.031 vs 0.038
    /// contacts / 10 m) — success level, contacts fewer; posterior weights 0, 4 and 8 all inside
    /// one interval.
    fn default() -> Self {
        Self {
            clearance: 0.35,
            cost_weight: 4.0,
            posterior_weight: 4.0,
        }
    }
}

impl RouteConfig {
    /// No route search: a frame without an admissible candidate spins (the paper's planner).
    pub const OFF: RouteConfig = RouteConfig {
        clearance: 0.0,
        cost_weight: 4.0,
        posterior_weight: 4.0,
    };

    /// The search is on.
    pub fn enabled(&self) -> bool {
        self.clearance > 0.0
    }

    /// Checks the ranges: every value finite, ≥ 0, the clearance ≤ 2 m, the weights ≤ 1000.
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f32, hi: f32| v.is_finite() && (0.0..=hi).contains(&v);
        if !ok(self.clearance, 2.0)
            || !ok(self.cost_weight, 1000.0)
            || !ok(self.posterior_weight, 1000.0)
        {
            return Err(Error::config(
                "navigator.recovery.route",
                format!(
                    "clearance {} m must be in [0, 2], weights {} / {} in [0, 1000]",
                    self.clearance, self.cost_weight, self.posterior_weight
                ),
            ));
        }
        Ok(())
    }
}

/// A route from the robot to `target` (robot frame) on one frame's grids: `occupancy` (the
/// critic's map, memories marked), `cost` (the costmap) and `posterior` (P over the grid; `None`
/// = no posterior term), all on the occupancy's grid spec (an error otherwise). Returns `samples`
/// points at equal arc length from the robot (excluded) to the target's cell, or `None` when no
/// route exists (or `samples` is 0).
///
/// ```
/// use glam::Vec2;
/// use tinynav::geometry::occupancy::{FREE, OCCUPIED};
/// use tinynav::geometry::{Grid, GridSpec};
/// use tinynav::navigator::route::{RouteConfig, route_cpu};
///
/// // A 1 m box straight ahead between the robot and a target 4 m away.
/// let spec = GridSpec::default();
/// let mut occ = Grid::filled(spec, FREE);
/// for (i, s) in occ.iter_mut().enumerate() {
///     let p = spec.cell_centre(i as u32 / spec.cols, i as u32 % spec.cols);
///     if (1.5..2.5).contains(&p.x) && p.y.abs() < 0.5 {
///         *s = OCCUPIED;
///     }
/// }
/// let cost = Grid::filled(spec, 0.0f32);
/// let way = route_cpu(&RouteConfig::default(), &occ, &cost, None, Vec2::new(4.0, 0.0), 32)?
///     .expect("a way round the box");
/// assert_eq!(way.len(), 32);
/// // Beside the box the way runs in cells whose centres are at least the clearance (0.35 m)
/// // from the box's cell centres (|y| ≤ 0.45): never inside |y| < 0.80.
/// assert!(way.iter().filter(|p| (1.5..2.5).contains(&p.x)).all(|p| p.y.abs() > 0.79));
/// # Ok::<(), tinynav::Error>(())
/// ```
pub fn route_cpu(
    cfg: &RouteConfig,
    occupancy: &Grid<u32>,
    cost: &Grid<f32>,
    posterior: Option<&Grid<f32>>,
    target: Vec2,
    samples: usize,
) -> Result<Option<Vec<Vec2>>> {
    occupancy.check_same("route search costmap", cost)?;
    if let Some(p) = posterior {
        occupancy.check_same("route search posterior", p)?;
    }
    let grid = occupancy.spec();
    let n = grid.cells();
    let posterior: &[f32] = posterior.map_or(&[], |p| p.cells());
    if samples == 0 || !target.is_finite() {
        return Ok(None);
    }
    let (rows, cols) = (grid.rows as usize, grid.cols as usize);
    let dist = edt_cpu(grid, occupancy)?.dist;
    let mut blocked: Vec<bool> = dist
        .iter()
        .zip(occupancy)
        .map(|(d, s)| *s == OCCUPIED || *d < cfg.clearance)
        .collect();
    let p_max = posterior.iter().copied().fold(0.0f32, f32::max);
    let floor = 1e-4f32;
    let factor: Vec<f32> = (0..n)
        .map(|i| {
            let c = if cost[i].is_finite() { cost[i] } else { 1.0 };
            // The ratio is ≤ 1 and `max` maps a NaN one to the floor: q ∈ [0, 1] whatever P holds.
            let q = if p_max > 0.0 {
                (posterior[i] / p_max).max(floor).ln() / floor.ln()
            } else {
                0.0
            };
            1.0 + cfg.cost_weight * c.max(0.0) + cfg.posterior_weight * q
        })
        .collect();
    let start = (rows - 1) * cols + cols / 2;
    if occupancy[start] == OCCUPIED {
        return Ok(None);
    }
    blocked[start] = false;
    let (tr, tc) = target_cell(grid, target);
    let Some(goal) = nearest_free(&blocked, cols, tr * cols + tc) else {
        return Ok(None);
    };
    let Some(cells) = astar(rows, cols, &blocked, &factor, start, goal) else {
        return Ok(None);
    };
    let centre = |i: usize| grid.cell_centre((i / cols) as u32, (i % cols) as u32);
    let mut pts = vec![Vec2::ZERO];
    pts.extend(pull_string(&cells, cols, &blocked).into_iter().map(centre));
    Ok(resample(&pts, samples))
}

/// The cells of an A* path with every corner dropped that a straight, unblocked segment can
/// skip (string pulling): the path a tracker would drive anyway, without the grid's zig-zag.
fn pull_string(cells: &[usize], cols: usize, blocked: &[bool]) -> Vec<usize> {
    let clear = |a: usize, b: usize| {
        let (ar, ac) = ((a / cols) as f32, (a % cols) as f32);
        let (br, bc) = ((b / cols) as f32, (b % cols) as f32);
        let steps = ((br - ar).abs().max((bc - ac).abs()) * 2.0).ceil().max(1.0) as usize;
        (0..=steps).all(|k| {
            let t = k as f32 / steps as f32;
            let (r, c) = (ar + (br - ar) * t, ac + (bc - ac) * t);
            !blocked[r.round() as usize * cols + c.round() as usize]
        })
    };
    let mut out = Vec::new();
    let mut i = 0;
    while i + 1 < cells.len() {
        let mut j = cells.len() - 1;
        while j > i + 1 && !clear(cells[i], cells[j]) {
            j -= 1;
        }
        out.push(cells[j]);
        i = j;
    }
    out
}

/// `samples` points at equal arc length along the polyline `pts` (its first point excluded, its
/// last the last sample); `None` for a polyline of no length.
fn resample(pts: &[Vec2], samples: usize) -> Option<Vec<Vec2>> {
    let total: f32 = pts.windows(2).map(|w| (w[1] - w[0]).length()).sum();
    if total.is_nan() || total <= 1e-6 {
        return None;
    }
    let mut out = Vec::with_capacity(samples);
    let (mut seg, mut at) = (0usize, 0.0f32);
    for k in 1..=samples {
        let s = total * k as f32 / samples as f32;
        while seg + 2 < pts.len() && at + (pts[seg + 1] - pts[seg]).length() < s {
            at += (pts[seg + 1] - pts[seg]).length();
            seg += 1;
        }
        let len = (pts[seg + 1] - pts[seg]).length();
        let t = if len > 0.0 {
            ((s - at) / len).clamp(0.0, 1.0)
        } else {
            1.0
        };
        out.push(pts[seg].lerp(pts[seg + 1], t));
    }
    Some(out)
}

/// The free cell nearest to `target` (itself when free; `None` when every cell is blocked).
pub fn nearest_free(blocked: &[bool], cols: usize, target: usize) -> Option<usize> {
    if !blocked[target] {
        return Some(target);
    }
    let (tr, tc) = ((target / cols) as i64, (target % cols) as i64);
    blocked
        .iter()
        .enumerate()
        .filter(|(_, b)| !**b)
        .min_by_key(|(i, _)| {
            let (dr, dc) = ((*i / cols) as i64 - tr, (*i % cols) as i64 - tc);
            (dr * dr + dc * dc, *i)
        })
        .map(|(i, _)| i)
}

/// The BEV cell to aim for: the goal's cell, or where the bearing to the goal leaves the window.
pub fn target_cell(grid: &GridSpec, goal: Vec2) -> (usize, usize) {
    let (rows, cols) = (grid.rows as usize, grid.cols as usize);
    let eps = 1e-3;
    let (lo, hi) = (
        Vec2::new(grid.x_min + eps, grid.y_min + eps),
        Vec2::new(grid.x_max() - eps, grid.y_max() - eps),
    );
    let mut p = goal;
    if p.x < lo.x || p.y < lo.y || p.x > hi.x || p.y > hi.y {
        let mut k = 1.0f32;
        for a in 0..2 {
            if p[a] > hi[a] {
                k = k.min(hi[a] / p[a]);
            }
            if p[a] < lo[a] {
                k = k.min(lo[a] / p[a]);
            }
        }
        p = (goal * k.max(0.0)).clamp(lo, hi);
    }
    let r = (((grid.x_max() - p.x) / grid.resolution) as usize).min(rows - 1);
    let c = (((grid.y_max() - p.y) / grid.resolution) as usize).min(cols - 1);
    (r, c)
}

/// A* over a `rows × cols` grid with per-cell `blocked` and step-cost factor `factor` (≥ 1);
/// returns the cells from `start` to `goal`, or `None`.
pub fn astar(
    rows: usize,
    cols: usize,
    blocked: &[bool],
    factor: &[f32],
    start: usize,
    goal: usize,
) -> Option<Vec<usize>> {
    #[derive(PartialEq)]
    struct N(f32, usize);
    impl Eq for N {}
    impl Ord for N {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
        }
    }
    impl PartialOrd for N {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    let n = rows * cols;
    let h = |i: usize| {
        let (dr, dc) = (
            (i / cols) as f32 - (goal / cols) as f32,
            (i % cols) as f32 - (goal % cols) as f32,
        );
        (dr * dr + dc * dc).sqrt()
    };
    let mut g = vec![f32::INFINITY; n];
    let mut prev = vec![usize::MAX; n];
    g[start] = 0.0;
    let mut open = BinaryHeap::new();
    open.push(N(h(start), start));
    while let Some(N(_, a)) = open.pop() {
        if a == goal {
            let mut out = vec![goal];
            let mut c = goal;
            while c != start {
                c = prev[c];
                out.push(c);
            }
            out.reverse();
            return Some(out);
        }
        let (r, c) = ((a / cols) as i32, (a % cols) as i32);
        for (dr, dc) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (nr, nc) = (r + dr, c + dc);
            if nr < 0 || nc < 0 || nr >= rows as i32 || nc >= cols as i32 {
                continue;
            }
            let b = nr as usize * cols + nc as usize;
            if blocked[b] {
                continue;
            }
            let len = if dr != 0 && dc != 0 {
                std::f32::consts::SQRT_2
            } else {
                1.0
            };
            let ng = g[a] + len * 0.5 * (factor[a] + factor[b]);
            if ng < g[b] {
                g[b] = ng;
                prev[b] = a;
                open.push(N(ng + h(b), b));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::occupancy::FREE;

    const ON: RouteConfig = RouteConfig {
        clearance: 0.25,
        cost_weight: 0.0,
        posterior_weight: 4.0,
    };

    /// A free 64 × 64 grid at 0.1 m with the cells whose centre lies in each box occupied.
    fn grid_with(boxes: &[(f32, f32, f32, f32)]) -> (GridSpec, Grid<u32>) {
        let g = GridSpec::default();
        let occ = (0..g.rows * g.cols)
            .map(|i| {
                let p = g.cell_centre(i / g.cols, i % g.cols);
                let inside = boxes
                    .iter()
                    .any(|&(x0, x1, y0, y1)| p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1);
                if inside { OCCUPIED } else { FREE }
            })
            .collect();
        (g, Grid::new("occupancy", g, occ).unwrap())
    }

    /// P with its mass in the cells whose centre lies in the box (1e-6 elsewhere).
    fn posterior_in(g: &GridSpec, (x0, x1, y0, y1): (f32, f32, f32, f32)) -> Grid<f32> {
        let p = (0..g.rows * g.cols)
            .map(|i| {
                let p = g.cell_centre(i / g.cols, i % g.cols);
                if p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1 {
                    1e-2
                } else {
                    1e-6
                }
            })
            .collect();
        Grid::new("P", *g, p).unwrap()
    }

    fn clearance_of(g: &GridSpec, occ: &[u32], pts: &[Vec2]) -> f32 {
        let dist = edt_cpu(g, occ).unwrap().dist;
        pts.iter()
            .map(|p| {
                let r = ((g.x_max() - p.x) / g.resolution) as usize;
                let c = ((g.y_max() - p.y) / g.resolution) as usize;
                dist[r.min(63) * 64 + c.min(63)]
            })
            .fold(f32::INFINITY, f32::min)
    }

    #[test]
    fn finds_the_gap_in_a_wall_with_the_clearance_and_ends_at_the_target() {
        // A wall across the window at x ∈ [2, 2.2] with a 1 m gap at y ∈ [1, 2].
        let (g, occ) = grid_with(&[(2.0, 2.2, -3.2, 1.0), (2.0, 2.2, 2.0, 3.2)]);
        let cost = Grid::filled(g, 0.0f32);
        let target = Vec2::new(4.0, 0.0);
        let pts = route_cpu(&ON, &occ, &cost, None, target, 32)
            .unwrap()
            .expect("a way through the gap");
        assert_eq!(pts.len(), 32);
        let at_wall: Vec<_> = pts.iter().filter(|p| (2.0..=2.2).contains(&p.x)).collect();
        assert!(!at_wall.is_empty() && at_wall.iter().all(|p| p.y > 1.0 && p.y < 2.0));
        // Samples lie on segments between free cell centres: at most half a cell's diagonal
        // closer than the clearance.
        let c = clearance_of(&g, &occ, &pts);
        assert!(c >= ON.clearance - 0.071, "clearance {c}");
        assert!((*pts.last().unwrap() - target).length() < 0.08);
        let steps: Vec<f32> = pts.windows(2).map(|w| (w[1] - w[0]).length()).collect();
        let (lo, hi) = steps
            .iter()
            .fold((f32::MAX, 0.0f32), |(a, b), &s| (a.min(s), b.max(s)));
        // Equal arc length: a chord across a corner is a little shorter than the others.
        assert!(hi - lo < 0.1 * hi, "equal arc length: {lo}..{hi}");
    }

    #[test]
    fn the_posterior_picks_the_side_round_an_obstacle() {
        // A box across the straight way, room on both sides; P's mass left or right of it.
        let (g, occ) = grid_with(&[(2.0, 3.0, -0.6, 0.6)]);
        let cost = Grid::filled(g, 0.0f32);
        let target = Vec2::new(4.5, 0.0);
        for side in [1.0f32, -1.0] {
            let band = if side > 0.0 {
                (0.0, 6.4, 0.9, 1.5)
            } else {
                (0.0, 6.4, -1.5, -0.9)
            };
            let mut p = posterior_in(&g, band);
            // The way to the band and on to the target is likely too.
            for (i, v) in posterior_in(&g, (0.0, 1.2, -0.3, 0.3)).iter().enumerate() {
                p[i] = p[i].max(*v);
            }
            for (i, v) in posterior_in(&g, (3.6, 4.6, -0.3, 0.3)).iter().enumerate() {
                p[i] = p[i].max(*v);
            }
            let pts = route_cpu(&ON, &occ, &cost, Some(&p), target, 32)
                .unwrap()
                .unwrap();
            let mid = pts
                .iter()
                .filter(|q| (2.0..=3.0).contains(&q.x))
                .map(|q| q.y);
            let mid: Vec<f32> = mid.collect();
            assert!(!mid.is_empty());
            assert!(
                mid.iter().all(|y| y * side > 0.6 + ON.clearance - 0.071),
                "side {side}: beside the box at {mid:?}"
            );
        }
    }

    #[test]
    fn no_way_no_route_and_bad_grids_are_errors() {
        let (g, occ) = grid_with(&[(2.0, 2.2, -3.2, 3.2)]);
        let cost = Grid::filled(g, 0.0f32);
        let r = route_cpu(&ON, &occ, &cost, None, Vec2::new(4.0, 0.0), 32).unwrap();
        assert_eq!(r, None);
        // Inside the wall's clearance the robot cannot start; a target in reach still routes.
        let r = route_cpu(&ON, &occ, &cost, None, Vec2::new(1.0, 0.5), 8).unwrap();
        assert_eq!(r.map(|p| p.len()), Some(8));
        assert!(
            route_cpu(&ON, &occ, &cost, None, Vec2::new(1.0, 0.5), 0)
                .unwrap()
                .is_none()
        );
        // Grids of another spec than the occupancy's, and a grid of the wrong size, are errors.
        let other = GridSpec { rows: 63, ..g };
        let cost_other = Grid::filled(other, 0.0f32);
        assert!(route_cpu(&ON, &occ, &cost_other, None, Vec2::X, 8).is_err());
        assert!(route_cpu(&ON, &occ, &cost, Some(&cost_other), Vec2::X, 8).is_err());
        assert!(Grid::new("cost", g, vec![0.0f32; 7]).is_err());
        for bad in [
            RouteConfig {
                clearance: f32::NAN,
                ..ON
            },
            RouteConfig {
                clearance: 3.0,
                ..ON
            },
            RouteConfig {
                posterior_weight: -1.0,
                ..ON
            },
            RouteConfig {
                cost_weight: f32::INFINITY,
                ..ON
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
        assert!(ON.validate().is_ok() && !RouteConfig::OFF.enabled());
        assert!(RouteConfig::default().enabled());
    }
}
