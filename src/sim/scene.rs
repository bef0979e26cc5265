//! Procedural 2.5D indoor scenes: obstacles are vertical prisms (oriented boxes and cylinders)
//! standing on the floor, each with a height and a material. Four families like the benchmark's;
//! a scene is a pure function of (family, seed).

use glam::Vec2;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::sim::Rng;

/// Scene family (the benchmark's four).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
pub enum Family {
    /// Multi-room apartments with doors and furniture.
    Home,
    /// Halls, corridors and pillars.
    Commercial,
    /// Open area with sparse clutter.
    ClutteredEasy,
    /// Open area with dense clutter and many low obstacles.
    ClutteredHard,
}

impl Family {
    /// All four, in table order.
    pub const ALL: [Family; 4] = [
        Family::ClutteredEasy,
        Family::ClutteredHard,
        Family::Home,
        Family::Commercial,
    ];

    /// Short name (CLI and tables).
    pub fn name(self) -> &'static str {
        match self {
            Family::Home => "home",
            Family::Commercial => "commercial",
            Family::ClutteredEasy => "cluttered-easy",
            Family::ClutteredHard => "cluttered-hard",
        }
    }

    /// Parses [`Family::name`].
    pub fn parse(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                Error::config(
                    "family",
                    format!("{s:?}: one of home, commercial, cluttered-easy, cluttered-hard"),
                )
            })
    }

    fn index(self) -> u64 {
        match self {
            Family::Home => 0,
            Family::Commercial => 1,
            Family::ClutteredEasy => 2,
            Family::ClutteredHard => 3,
        }
    }

    /// Start–goal straight-line distance range (m) of this family's episodes.
    pub fn goal_range(self) -> (f32, f32) {
        match self {
            Family::Home | Family::Commercial => (4.0, 10.0),
            Family::ClutteredEasy | Family::ClutteredHard => (10.0, 30.0),
        }
    }

    /// Seed of the `i`-th training scene. Training seeds are below 10⁶, evaluation seeds at or
    /// above, so the two sets never overlap.
    pub fn train_seed(self, i: u32) -> u64 {
        self.index() * 100_000 + i as u64 % 100_000
    }

    /// Seed of the `i`-th evaluation scene.
    pub fn eval_seed(self, i: u32) -> u64 {
        1_000_000 + self.index() * 100_000 + i as u64 % 100_000
    }
}

/// Footprint of an obstacle (world frame, metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// Box centred at `c` with half extents `half` along its own axes, rotated by `yaw`.
    Box {
        /// Centre.
        c: Vec2,
        /// Half extents.
        half: Vec2,
        /// Rotation (rad).
        yaw: f32,
    },
    /// Cylinder of radius `r` centred at `c`.
    Cylinder {
        /// Centre.
        c: Vec2,
        /// Radius.
        r: f32,
    },
}

/// What an obstacle is (for colours and statistics).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Kind {
    /// Outer or interior wall.
    Wall,
    /// Furniture (sofa, bed, shelf, table, counter).
    Furniture,
    /// Below camera height (boxes, low tables, planters).
    Low,
    /// Pillar.
    Pillar,
    /// Generic clutter.
    Clutter,
}

/// One obstacle: a prism from the floor to `height`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Footprint.
    pub shape: Shape,
    /// Height (m).
    pub height: f32,
    /// Base colour (linear 0–1).
    pub color: [f32; 3],
    /// Kind.
    pub kind: Kind,
}

impl Obstacle {
    /// Signed distance from `p` to the footprint (negative inside).
    pub fn distance(&self, p: Vec2) -> f32 {
        match self.shape {
            Shape::Cylinder { c, r } => (p - c).length() - r,
            Shape::Box { c, half, yaw } => {
                let q = rotate(p - c, -yaw);
                let d = q.abs() - half;
                d.max(Vec2::ZERO).length() + d.x.max(d.y).min(0.0)
            }
        }
    }

    /// Outward unit normal of the footprint's boundary nearest to `p`.
    pub fn normal(&self, p: Vec2) -> Vec2 {
        match self.shape {
            Shape::Cylinder { c, .. } => (p - c).try_normalize().unwrap_or(Vec2::X),
            Shape::Box { c, half, yaw } => {
                let q = rotate(p - c, -yaw);
                let d = q.abs() - half;
                let n = if d.x > 0.0 && d.y > 0.0 {
                    Vec2::new(d.x * q.x.signum(), d.y * q.y.signum()).normalize()
                } else if d.x > d.y {
                    Vec2::new(q.x.signum(), 0.0)
                } else {
                    Vec2::new(0.0, q.y.signum())
                };
                rotate(n, yaw)
            }
        }
    }

    /// Radius of a circle around [`Obstacle::centre`] holding the footprint.
    pub fn bound_radius(&self) -> f32 {
        match self.shape {
            Shape::Cylinder { r, .. } => r,
            Shape::Box { half, .. } => half.length(),
        }
    }

    /// Centre of the footprint.
    pub fn centre(&self) -> Vec2 {
        match self.shape {
            Shape::Cylinder { c, .. } | Shape::Box { c, .. } => c,
        }
    }

    /// Entry and exit parameters of the 2D ray `o + t·d` through the footprint (t may be
    /// negative), or `None` if it misses. `d` need not be normalised.
    pub fn ray_interval(&self, o: Vec2, d: Vec2) -> Option<(f32, f32)> {
        match self.shape {
            Shape::Cylinder { c, r } => {
                let m = o - c;
                let a = d.dot(d);
                if a < 1e-12 {
                    return (m.length() <= r).then_some((f32::NEG_INFINITY, f32::INFINITY));
                }
                let b = m.dot(d);
                let cc = m.dot(m) - r * r;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                Some(((-b - s) / a, (-b + s) / a))
            }
            Shape::Box { c, half, yaw } => {
                let lo = rotate(o - c, -yaw);
                let ld = rotate(d, -yaw);
                let mut t0 = f32::NEG_INFINITY;
                let mut t1 = f32::INFINITY;
                for k in 0..2 {
                    let (oo, dd, h) = (lo[k], ld[k], half[k]);
                    if dd.abs() < 1e-12 {
                        if oo.abs() > h {
                            return None;
                        }
                    } else {
                        let (a, b) = ((-h - oo) / dd, (h - oo) / dd);
                        t0 = t0.max(a.min(b));
                        t1 = t1.min(a.max(b));
                    }
                }
                (t0 <= t1).then_some((t0, t1))
            }
        }
    }
}

/// Rotates `v` by `a` radians.
pub fn rotate(v: Vec2, a: f32) -> Vec2 {
    let (s, c) = a.sin_cos();
    Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// A scene: obstacles inside the rectangle `[min, max]` (closed by walls), a floor and a ceiling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Family.
    pub family: Family,
    /// Seed it was generated from.
    pub seed: u64,
    /// Lower corner of the walkable area (m).
    pub min: Vec2,
    /// Upper corner.
    pub max: Vec2,
    /// Obstacles, walls included.
    pub obstacles: Vec<Obstacle>,
    /// Floor colours (two tiles of a checker).
    pub floor: [[f32; 3]; 2],
    /// Floor tile size (m).
    pub tile: f32,
    /// Ceiling height (m).
    pub ceiling: f32,
}

/// Wall thickness (m).
const WALL: f32 = 0.12;

impl Scene {
    /// Generates the scene of `family` for `seed`.
    pub fn generate(family: Family, seed: u64) -> Scene {
        let mut rng = Rng::new(seed ^ 0x5EED_5CE7E ^ (family.index() << 56));
        let mut b = Builder {
            rng: &mut rng,
            obstacles: Vec::new(),
            keep_clear: Vec::new(),
        };
        let (min, max) = match family {
            Family::Home => b.home(),
            Family::Commercial => b.commercial(),
            Family::ClutteredEasy => b.cluttered(0.035, 0.25, 1.0),
            Family::ClutteredHard => b.cluttered(0.1, 0.45, 0.65),
        };
        let obstacles = b.obstacles;
        let base = [
            [0.55, 0.47, 0.38],
            [0.62, 0.60, 0.56],
            [0.42, 0.40, 0.45],
            [0.58, 0.52, 0.44],
        ][rng.below(4) as usize];
        let alt = [base[0] * 0.82, base[1] * 0.82, base[2] * 0.82];
        Scene {
            family,
            seed,
            min,
            max,
            obstacles,
            floor: [base, alt],
            tile: [0.4, 0.5, 0.6][rng.below(3) as usize],
            ceiling: match family {
                Family::Home => 2.6,
                _ => 3.5,
            },
        }
    }

    /// Signed clearance of point `p`: distance to the nearest obstacle footprint (negative inside
    /// one), capped by the distance to the area's bounds.
    pub fn clearance(&self, p: Vec2) -> f32 {
        self.nearest(p).map_or(f32::INFINITY, |(d, _)| d)
    }

    /// Distance to and index of the obstacle nearest to `p`.
    pub fn nearest(&self, p: Vec2) -> Option<(f32, usize)> {
        let mut best: Option<(f32, usize)> = None;
        for (i, o) in self.obstacles.iter().enumerate() {
            // Cheap reject with the bounding circle.
            let lower = (p - o.centre()).length() - o.bound_radius();
            if best.is_some_and(|(d, _)| lower >= d) {
                continue;
            }
            let d = o.distance(p);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, i));
            }
        }
        best
    }
}

struct Builder<'a> {
    rng: &'a mut Rng,
    obstacles: Vec<Obstacle>,
    /// Discs furniture must not overlap (door gaps).
    keep_clear: Vec<(Vec2, f32)>,
}

fn wall_color(rng: &mut Rng) -> [f32; 3] {
    let c = [
        [0.85, 0.83, 0.78],
        [0.78, 0.80, 0.82],
        [0.82, 0.76, 0.68],
        [0.70, 0.74, 0.70],
    ][rng.below(4) as usize];
    let k = rng.range(0.9, 1.05);
    [c[0] * k, c[1] * k, c[2] * k]
}

fn furniture_color(rng: &mut Rng) -> [f32; 3] {
    [
        [0.45, 0.30, 0.20],
        [0.30, 0.35, 0.55],
        [0.60, 0.25, 0.22],
        [0.25, 0.45, 0.30],
        [0.35, 0.35, 0.38],
        [0.70, 0.60, 0.35],
    ][rng.below(6) as usize]
}

impl Builder<'_> {
    fn push(&mut self, shape: Shape, height: f32, color: [f32; 3], kind: Kind) {
        self.obstacles.push(Obstacle {
            shape,
            height,
            color,
            kind,
        });
    }

    /// A wall segment from `a` to `b`.
    fn wall(&mut self, a: Vec2, b: Vec2, height: f32, color: [f32; 3]) {
        let d = b - a;
        let len = d.length();
        if len < 0.05 {
            return;
        }
        self.push(
            Shape::Box {
                c: (a + b) * 0.5,
                half: Vec2::new(len * 0.5, WALL * 0.5),
                yaw: d.y.atan2(d.x),
            },
            height,
            color,
            Kind::Wall,
        );
    }

    /// Axis-aligned wall from `a` to `b` with door gaps of `door` m at fractions `at`.
    fn wall_with_doors(
        &mut self,
        a: Vec2,
        b: Vec2,
        doors: &[f32],
        door: f32,
        h: f32,
        col: [f32; 3],
    ) {
        let len = (b - a).length();
        let dir = (b - a) / len;
        let mut s = 0.0;
        let mut cuts: Vec<f32> = doors.iter().map(|f| f * len).collect();
        cuts.sort_by(f32::total_cmp);
        for c in cuts {
            let (g0, g1) = (c - door * 0.5, c + door * 0.5);
            self.wall(a + dir * s, a + dir * g0.max(s), h, col);
            self.keep_clear.push((a + dir * c, door * 0.5 + 0.9));
            s = g1;
        }
        self.wall(a + dir * s, b, h, col);
    }

    fn enclosure(&mut self, min: Vec2, max: Vec2, h: f32) {
        let col = wall_color(self.rng);
        let e = WALL * 0.5;
        let (a, b) = (min - Vec2::splat(e), max + Vec2::splat(e));
        self.wall(Vec2::new(a.x, a.y), Vec2::new(b.x, a.y), h, col);
        self.wall(Vec2::new(b.x, a.y), Vec2::new(b.x, b.y), h, col);
        self.wall(Vec2::new(b.x, b.y), Vec2::new(a.x, b.y), h, col);
        self.wall(Vec2::new(a.x, b.y), Vec2::new(a.x, a.y), h, col);
    }

    /// True if a disc at `c` of radius `r` overlaps nothing placed so far (with `gap`) and stays
    /// inside `[lo, hi]`.
    fn fits(&self, c: Vec2, r: f32, gap: f32, lo: Vec2, hi: Vec2) -> bool {
        if c.x - r < lo.x || c.y - r < lo.y || c.x + r > hi.x || c.y + r > hi.y {
            return false;
        }
        self.keep_clear
            .iter()
            .all(|(k, kr)| (c - *k).length() > r + kr)
            && self.obstacles.iter().all(|o| o.distance(c) > r + gap)
    }

    /// Random furniture piece or clutter item inside `[lo, hi]`; `low_frac` of them below the
    /// camera height. Returns false when no free place was found.
    fn item(&mut self, lo: Vec2, hi: Vec2, low_frac: f32, gap: f32, kind_hint: Kind) -> bool {
        for _ in 0..40 {
            let low = self.rng.unit() < low_frac;
            let cyl = self.rng.unit() < 0.3;
            let c = Vec2::new(self.rng.range(lo.x, hi.x), self.rng.range(lo.y, hi.y));
            let (shape, r) = if cyl {
                let r = if low {
                    self.rng.range(0.15, 0.35)
                } else {
                    self.rng.range(0.12, 0.45)
                };
                (Shape::Cylinder { c, r }, r)
            } else {
                let half = if kind_hint == Kind::Furniture {
                    Vec2::new(self.rng.range(0.3, 1.0), self.rng.range(0.2, 0.5))
                } else {
                    Vec2::new(self.rng.range(0.15, 0.7), self.rng.range(0.15, 0.6))
                };
                let yaw = if self.rng.unit() < 0.5 {
                    0.0
                } else {
                    self.rng.range(0.0, std::f32::consts::PI)
                };
                (Shape::Box { c, half, yaw }, half.length())
            };
            if !self.fits(c, r, gap, lo, hi) {
                continue;
            }
            let (height, kind) = if low {
                (self.rng.range(0.15, 0.38), Kind::Low)
            } else if kind_hint == Kind::Furniture {
                (
                    [0.5, 0.75, 0.9, 1.8][self.rng.below(4) as usize],
                    Kind::Furniture,
                )
            } else {
                (self.rng.range(0.6, 1.8), kind_hint)
            };
            let color = furniture_color(self.rng);
            self.push(shape, height, color, kind);
            return true;
        }
        false
    }

    fn home(&mut self) -> (Vec2, Vec2) {
        let size = Vec2::new(self.rng.range(9.0, 14.0), self.rng.range(7.0, 11.0));
        let (min, max) = (Vec2::ZERO, size);
        self.enclosure(min, max, 2.6);
        // Rooms by recursive splits; every split wall gets a door, so all rooms connect.
        let col = wall_color(self.rng);
        let mut rooms = vec![(min, max)];
        let mut done = Vec::new();
        while let Some((lo, hi)) = rooms.pop() {
            let ext = hi - lo;
            let split_x = ext.x >= ext.y;
            let long = if split_x { ext.x } else { ext.y };
            if long < 4.5 || done.len() + rooms.len() >= 6 {
                done.push((lo, hi));
                continue;
            }
            let f = self.rng.range(0.38, 0.62);
            let door = self.rng.range(0.9, 1.1);
            let across = if split_x { ext.y } else { ext.x };
            let at = self.rng.range(0.2, 0.8);
            let doors: Vec<f32> = if across > 6.0 {
                vec![at * 0.5, 0.5 + at * 0.5]
            } else {
                vec![at]
            };
            if split_x {
                let x = lo.x + f * ext.x;
                self.wall_with_doors(
                    Vec2::new(x, lo.y),
                    Vec2::new(x, hi.y),
                    &doors,
                    door,
                    2.6,
                    col,
                );
                rooms.push((lo, Vec2::new(x, hi.y)));
                rooms.push((Vec2::new(x, lo.y), hi));
            } else {
                let y = lo.y + f * ext.y;
                self.wall_with_doors(
                    Vec2::new(lo.x, y),
                    Vec2::new(hi.x, y),
                    &doors,
                    door,
                    2.6,
                    col,
                );
                rooms.push((lo, Vec2::new(hi.x, y)));
                rooms.push((Vec2::new(lo.x, y), hi));
            }
        }
        for (lo, hi) in done {
            let m = Vec2::splat(0.15);
            let n = 2 + self.rng.below(4);
            for _ in 0..n {
                self.item(lo + m, hi - m, 0.3, 0.55, Kind::Furniture);
            }
        }
        (min, max)
    }

    fn commercial(&mut self) -> (Vec2, Vec2) {
        let size = Vec2::new(self.rng.range(18.0, 28.0), self.rng.range(14.0, 20.0));
        let (min, max) = (Vec2::ZERO, size);
        self.enclosure(min, max, 3.5);
        // Corridor walls parallel to x with wide gaps.
        let col = wall_color(self.rng);
        let n_walls = 1 + self.rng.below(3);
        for k in 0..n_walls {
            let y = size.y * (k + 1) as f32 / (n_walls + 1) as f32 + self.rng.range(-0.8, 0.8);
            let x0 = self.rng.range(0.0, 3.0);
            let x1 = size.x - self.rng.range(0.0, 3.0);
            let gaps: Vec<f32> = (0..2 + self.rng.below(2))
                .map(|i| (i as f32 + self.rng.range(0.3, 0.7)) / 3.0)
                .collect();
            let door = self.rng.range(1.6, 2.6);
            self.wall_with_doors(Vec2::new(x0, y), Vec2::new(x1, y), &gaps, door, 3.0, col);
        }
        // Pillars on a grid.
        let sp = self.rng.range(4.0, 6.0);
        let square = self.rng.unit() < 0.5;
        let pc = [0.75, 0.75, 0.72];
        let mut x = sp * 0.75;
        while x < size.x - 1.0 {
            let mut y = sp * 0.75;
            while y < size.y - 1.0 {
                let c = Vec2::new(x, y);
                let shape = if square {
                    Shape::Box {
                        c,
                        half: Vec2::splat(0.3),
                        yaw: 0.0,
                    }
                } else {
                    Shape::Cylinder { c, r: 0.3 }
                };
                if self.fits(c, 0.45, 0.6, min, max) {
                    self.push(shape, 3.5, pc, Kind::Pillar);
                }
                y += sp;
            }
            x += sp;
        }
        // Kiosks, benches, planters.
        let n = 10 + self.rng.below(10);
        for _ in 0..n {
            self.item(
                min + Vec2::splat(0.5),
                max - Vec2::splat(0.5),
                0.4,
                0.9,
                Kind::Clutter,
            );
        }
        (min, max)
    }

    fn cluttered(&mut self, density: f32, low_frac: f32, gap: f32) -> (Vec2, Vec2) {
        let size = Vec2::new(self.rng.range(26.0, 34.0), self.rng.range(26.0, 34.0));
        let (min, max) = (Vec2::ZERO, size);
        self.enclosure(min, max, 3.0);
        let n = (density * size.x * size.y) as usize;
        for _ in 0..n {
            self.item(
                min + Vec2::splat(0.3),
                max - Vec2::splat(0.3),
                low_frac,
                gap,
                Kind::Clutter,
            );
        }
        (min, max)
    }
}
