//! Ground truth: the true map as a grid, inflated by the robot radius, and an exact grid planner
//! (Dijkstra on the 8-connected grid) with an optional clearance cost. Gives geodesic distances
//! (pure length, then shortened by line-of-sight string pulling) and reference paths (with the
//! clearance cost, so they keep away from walls).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use glam::Vec2;

use crate::geometry::edt::{edt_sq_cpu, sq_to_metres};
use crate::geometry::occupancy::OCCUPIED;
use crate::sim::scene::Scene;

/// The true map of a scene on a grid.
#[derive(Clone, Debug)]
pub struct TrueMap {
    /// Cell size (m).
    pub res: f32,
    /// World position of cell (0, 0)'s lower corner.
    pub origin: Vec2,
    /// Columns (along x).
    pub w: usize,
    /// Rows (along y).
    pub h: usize,
    /// Clearance of each cell centre: distance to the nearest occupied cell centre minus half a
    /// cell (m); ≤ 0 inside obstacles.
    pub clearance: Vec<f32>,
}

impl TrueMap {
    /// Rasterises `scene` at `res` (cells whose centre lies in a footprint are occupied).
    pub fn new(scene: &Scene, res: f32) -> Self {
        let origin = scene.min - Vec2::splat(0.5);
        let ext = scene.max - scene.min + Vec2::splat(1.0);
        let (w, h) = ((ext.x / res).ceil() as usize, (ext.y / res).ceil() as usize);
        let mut state = vec![0u32; w * h];
        for o in &scene.obstacles {
            let c = o.centre();
            let r = o.bound_radius() + res;
            let (x0, x1) = (
                (((c.x - r - origin.x) / res).floor().max(0.0)) as usize,
                (((c.x + r - origin.x) / res).ceil() as usize).min(w),
            );
            let (y0, y1) = (
                (((c.y - r - origin.y) / res).floor().max(0.0)) as usize,
                (((c.y + r - origin.y) / res).ceil() as usize).min(h),
            );
            for y in y0..y1 {
                for x in x0..x1 {
                    let p = origin + Vec2::new(x as f32 + 0.5, y as f32 + 0.5) * res;
                    if o.distance(p) <= 0.0 {
                        state[y * w + x] = OCCUPIED;
                    }
                }
            }
        }
        // Outside the walled area counts as occupied.
        for y in 0..h {
            for x in 0..w {
                let p = origin + Vec2::new(x as f32 + 0.5, y as f32 + 0.5) * res;
                if p.x < scene.min.x - 0.1
                    || p.y < scene.min.y - 0.1
                    || p.x > scene.max.x + 0.1
                    || p.y > scene.max.y + 0.1
                {
                    state[y * w + x] = OCCUPIED;
                }
            }
        }
        let sq = edt_sq_cpu(&state, h, w).expect("grid sizes are consistent");
        let clearance = sq
            .iter()
            .zip(&state)
            .map(|(&s, &st)| {
                if st == OCCUPIED {
                    -res
                } else {
                    sq_to_metres(s, res) - 0.5 * res
                }
            })
            .collect();
        Self {
            res,
            origin,
            w,
            h,
            clearance,
        }
    }

    /// Cell index of a world point, if inside the grid.
    pub fn cell(&self, p: Vec2) -> Option<usize> {
        let q = (p - self.origin) / self.res;
        if q.x < 0.0 || q.y < 0.0 {
            return None;
        }
        let (x, y) = (q.x as usize, q.y as usize);
        (x < self.w && y < self.h).then_some(y * self.w + x)
    }

    /// World position of a cell centre.
    pub fn centre(&self, i: usize) -> Vec2 {
        self.origin + Vec2::new((i % self.w) as f32 + 0.5, (i / self.w) as f32 + 0.5) * self.res
    }
}

/// Costs of the grid planner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanCost {
    /// Cells with clearance below this are blocked (robot radius + margin, m).
    pub inflate: f32,
    /// Weight of the clearance cost (0 = pure length).
    pub clearance_weight: f32,
    /// Decay length of the clearance cost (m).
    pub clearance_decay: f32,
}

impl PlanCost {
    /// Pure path length on the inflated map (geodesic distances).
    pub fn length(inflate: f32) -> Self {
        Self {
            inflate,
            clearance_weight: 0.0,
            clearance_decay: 1.0,
        }
    }

    /// Length plus a clearance cost (reference paths).
    pub fn reference(inflate: f32) -> Self {
        Self {
            inflate,
            clearance_weight: 2.0,
            clearance_decay: 0.35,
        }
    }

    fn cell_factor(&self, clearance: f32) -> f32 {
        1.0 + self.clearance_weight
            * (-(clearance - self.inflate).max(0.0) / self.clearance_decay).exp()
    }
}

#[derive(Clone, Copy, PartialEq)]
struct Node(f32, usize);
impl Eq for Node {}
impl Ord for Node {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
    }
}
impl PartialOrd for Node {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// 8-neighbour offsets and their lengths in cells.
const NB: [(i32, i32, f32); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f32::consts::SQRT_2),
    (1, -1, std::f32::consts::SQRT_2),
    (-1, 1, std::f32::consts::SQRT_2),
    (-1, -1, std::f32::consts::SQRT_2),
];

/// Edge cost between neighbouring cells `a` → `b` (length in m × mean cost factor), or `None`
/// when either is blocked or a diagonal cuts a blocked corner.
fn edge(
    map: &TrueMap,
    cost: &PlanCost,
    a: usize,
    dx: i32,
    dy: i32,
    len: f32,
) -> Option<(usize, f32)> {
    let (x, y) = ((a % map.w) as i32 + dx, (a / map.w) as i32 + dy);
    if x < 0 || y < 0 || x >= map.w as i32 || y >= map.h as i32 {
        return None;
    }
    let b = y as usize * map.w + x as usize;
    let free = |i: usize| map.clearance[i] >= cost.inflate;
    if !free(b) {
        return None;
    }
    if dx != 0 && dy != 0 {
        let (c1, c2) = (
            (a / map.w) * map.w + x as usize,
            y as usize * map.w + a % map.w,
        );
        if !free(c1) || !free(c2) {
            return None;
        }
    }
    let f = 0.5 * (cost.cell_factor(map.clearance[a]) + cost.cell_factor(map.clearance[b]));
    Some((b, len * map.res * f))
}

/// Dijkstra from `src` over the free cells: (cost-to-come per cell, +∞ where unreachable;
/// predecessor per cell, `usize::MAX` for none).
pub fn dijkstra(map: &TrueMap, cost: &PlanCost, src: usize) -> (Vec<f32>, Vec<usize>) {
    let n = map.w * map.h;
    let mut dist = vec![f32::INFINITY; n];
    let mut prev = vec![usize::MAX; n];
    if src >= n || map.clearance[src] < cost.inflate {
        return (dist, prev);
    }
    dist[src] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push(Node(0.0, src));
    while let Some(Node(d, a)) = heap.pop() {
        if d > dist[a] {
            continue;
        }
        for &(dx, dy, len) in &NB {
            if let Some((b, c)) = edge(map, cost, a, dx, dy, len) {
                let nd = d + c;
                if nd < dist[b] {
                    dist[b] = nd;
                    prev[b] = a;
                    heap.push(Node(nd, b));
                }
            }
        }
    }
    (dist, prev)
}

/// Bellman–Ford on the same graph: the brute-force check of [`dijkstra`] (small maps only).
pub fn bellman_ford(map: &TrueMap, cost: &PlanCost, src: usize) -> Vec<f32> {
    let n = map.w * map.h;
    let mut dist = vec![f32::INFINITY; n];
    if map.clearance[src] < cost.inflate {
        return dist;
    }
    dist[src] = 0.0;
    for _ in 0..n {
        let mut changed = false;
        for a in 0..n {
            if !dist[a].is_finite() {
                continue;
            }
            for &(dx, dy, len) in &NB {
                if let Some((b, c)) = edge(map, cost, a, dx, dy, len)
                    && dist[a] + c < dist[b] - 1e-7
                {
                    dist[b] = dist[a] + c;
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    dist
}

/// True if the straight segment `a`–`b` keeps at least `inflate` clearance (sampled at a
/// quarter cell).
pub fn line_free(map: &TrueMap, a: Vec2, b: Vec2, inflate: f32) -> bool {
    let n = (((b - a).length() / (0.25 * map.res)).ceil() as usize).max(1);
    (0..=n).all(|k| {
        let p = a + (b - a) * (k as f32 / n as f32);
        map.cell(p).is_some_and(|i| map.clearance[i] >= inflate)
    })
}

/// Line-of-sight shortening of a polyline (greedy string pulling).
pub fn shorten(map: &TrueMap, path: &[Vec2], inflate: f32) -> Vec<Vec2> {
    if path.len() <= 2 {
        return path.to_vec();
    }
    let mut out = vec![path[0]];
    let mut i = 0;
    while i + 1 < path.len() {
        let mut j = path.len() - 1;
        while j > i + 1 && !line_free(map, path[i], path[j], inflate) {
            j -= 1;
        }
        out.push(path[j]);
        i = j;
    }
    out
}

/// Length of a polyline.
pub fn path_length(path: &[Vec2]) -> f32 {
    path.windows(2).map(|w| (w[1] - w[0]).length()).sum()
}

/// A planned route from a start to a goal.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    /// Reference path (world frame, start → goal), resampled every ~0.1 m.
    pub path: Vec<Vec2>,
    /// Geodesic distance start → goal (m): shortest collision-free length on the inflated map.
    pub geodesic: f32,
}

/// Plans the reference route and the geodesic distance from `start` to `goal`; `None` if the
/// goal is unreachable.
pub fn route(map: &TrueMap, start: Vec2, goal: Vec2, inflate: f32) -> Option<Route> {
    let (s, g) = (map.cell(start)?, map.cell(goal)?);
    // Geodesic: pure length, from the goal, then line-of-sight shortened.
    let len = PlanCost::length(inflate);
    let (_, prev_len) = dijkstra(map, &len, g);
    let geo_cells = trace(map, &prev_len, s, g)?;
    let mut geo_path = vec![start];
    geo_path.extend(
        geo_cells
            .iter()
            .skip(1)
            .take(geo_cells.len().saturating_sub(2)),
    );
    geo_path.push(goal);
    let geodesic = path_length(&shorten(map, &geo_path, inflate));
    // Reference: with the clearance cost.
    let (_, prev) = dijkstra(map, &PlanCost::reference(inflate), g);
    let cells = trace(map, &prev, s, g)?;
    let mut path = vec![start];
    path.extend(cells.iter().skip(1).take(cells.len().saturating_sub(2)));
    path.push(goal);
    Some(Route {
        path: resample(&path, 0.1),
        geodesic,
    })
}

/// Cell centres from `s` to `g` following predecessors towards the Dijkstra source `g`.
fn trace(map: &TrueMap, prev: &[usize], s: usize, g: usize) -> Option<Vec<Vec2>> {
    if s != g && prev[s] == usize::MAX {
        return None;
    }
    let mut out = vec![map.centre(s)];
    let mut c = s;
    while c != g {
        c = prev[c];
        if c == usize::MAX {
            return None;
        }
        out.push(map.centre(c));
    }
    Some(out)
}

/// Resamples a polyline every `step` m (keeps both ends).
pub fn resample(path: &[Vec2], step: f32) -> Vec<Vec2> {
    if path.len() < 2 {
        return path.to_vec();
    }
    let mut out = vec![path[0]];
    let mut carry = 0.0;
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let l = (b - a).length();
        let mut s = step - carry;
        while s < l {
            out.push(a + (b - a) * (s / l));
            s += step;
        }
        carry = l - (s - step);
    }
    if out.last() != path.last() {
        out.push(*path.last().unwrap());
    }
    out
}
