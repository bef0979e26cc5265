//! The bird's-eye-view grid in the robot frame.
//!
//! Convention (used everywhere, CPU and GPU): row 0 is the **far** edge (largest x), column 0 the
//! **left** edge (largest y, since y points left). Cell `(r, c)` covers
//! `x ∈ [x_max − (r+1)·res, x_max − r·res)`, `y ∈ [y_max − (c+1)·res, y_max − c·res)`, so the grid
//! reads like a top-down picture with the robot at the bottom centre, facing up.

use glam::Vec2;

use crate::error::{Error, Result};

/// Largest rows/cols accepted: keeps the EDT's integer arithmetic inside i32.
pub const MAX_GRID_SIDE: u32 = 4096;

/// Shape and placement of the BEV grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Cells along x (forward).
    pub rows: u32,
    /// Cells along y (left).
    pub cols: u32,
    /// Cell size in metres.
    pub resolution: f32,
    /// Near edge of the window in x (metres).
    pub x_min: f32,
    /// Right edge of the window in y (metres).
    pub y_min: f32,
}

impl Default for GridSpec {
    /// 64×64 at 0.1 m: x ∈ [0, 6.4), y ∈ [−3.2, 3.2).
    fn default() -> Self {
        Self {
            rows: 64,
            cols: 64,
            resolution: 0.1,
            x_min: 0.0,
            y_min: -3.2,
        }
    }
}

crate::gpu_struct! {
    /// GPU twin of [`GridSpec`] (with the derived far/left edges).
    pub struct GridParams {
        pub rows: u32,
        pub cols: u32,
        pub res: f32,
        pub x_min: f32,
        pub y_min: f32,
        pub x_max: f32,
        pub y_max: f32,
    }
}

impl GridSpec {
    /// Far edge in x.
    pub fn x_max(&self) -> f32 {
        self.x_min + self.rows as f32 * self.resolution
    }

    /// Left edge in y.
    pub fn y_max(&self) -> f32 {
        self.y_min + self.cols as f32 * self.resolution
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.rows as usize * self.cols as usize
    }

    /// Checks sizes and resolution.
    pub fn validate(&self) -> Result<()> {
        if self.rows == 0
            || self.cols == 0
            || self.rows > MAX_GRID_SIDE
            || self.cols > MAX_GRID_SIDE
        {
            return Err(Error::config(
                "grid",
                format!(
                    "rows and cols must be in 1..={MAX_GRID_SIDE}, got {}×{}",
                    self.rows, self.cols
                ),
            ));
        }
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return Err(Error::config(
                "grid.resolution",
                format!("must be finite and > 0, got {}", self.resolution),
            ));
        }
        if !(self.x_min.is_finite() && self.y_min.is_finite()) {
            return Err(Error::config("grid", "x_min and y_min must be finite"));
        }
        Ok(())
    }

    /// The cell holding robot-frame point `(x, y)`, if inside the window. Same arithmetic as
    /// `cell_of` in the shaders.
    pub fn cell_of(&self, x: f32, y: f32) -> Option<(u32, u32)> {
        let fr = ((self.x_max() - x) / self.resolution).floor();
        let fc = ((self.y_max() - y) / self.resolution).floor();
        if fr >= 0.0 && fc >= 0.0 && fr < self.rows as f32 && fc < self.cols as f32 {
            Some((fr as u32, fc as u32))
        } else {
            None
        }
    }

    /// Robot-frame centre of cell `(r, c)`.
    pub fn cell_centre(&self, r: u32, c: u32) -> Vec2 {
        Vec2::new(
            self.x_max() - (r as f32 + 0.5) * self.resolution,
            self.y_max() - (c as f32 + 0.5) * self.resolution,
        )
    }

    /// Uniform values for the shaders.
    pub fn params(&self) -> GridParams {
        GridParams {
            rows: self.rows,
            cols: self.cols,
            res: self.resolution,
            x_min: self.x_min,
            y_min: self.y_min,
            x_max: self.x_max(),
            y_max: self.y_max(),
            ..Default::default()
        }
    }
}

/// One value per cell of a [`GridSpec`], owning its spec: the shape is checked once, when the
/// grid is made ([`Grid::new`]), and every function that takes a `&Grid` reads a value that
/// fits its spec (a second grid is checked by comparing specs, not lengths). Dereferences to
/// the row-major cells (`&[T]`; in place through `&mut`, which cannot change the length).
///
/// ```
/// use tinynav::geometry::{Grid, GridSpec};
///
/// let spec = GridSpec::default(); // 64 × 64 at 0.1 m
/// assert!(Grid::new("cost", spec, vec![0.0f32; 100]).is_err()); // the shape, checked once
/// let mut cost = Grid::filled(spec, 0.0f32);
/// let (r, c) = spec.cell_of(2.0, 0.0).unwrap();
/// cost[(r * spec.cols + c) as usize] = 1.0; // a slice from here on
/// assert_eq!(cost.iter().sum::<f32>(), 1.0);
/// let other = Grid::filled(GridSpec { rows: 32, ..spec }, 0u32);
/// assert!(cost.check_same("other grid", &other).is_err()); // grids agree by spec, not length
/// # Ok::<(), tinynav::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    spec: GridSpec,
    cells: Vec<T>,
}

impl<T> Grid<T> {
    /// `cells` (row-major) as a grid of `spec`; an error names `what` when the count differs.
    pub fn new(what: &'static str, spec: GridSpec, cells: Vec<T>) -> Result<Self> {
        if cells.len() != spec.cells() {
            return Err(Error::Shape {
                what,
                expected: format!("{} cells ({}×{})", spec.cells(), spec.rows, spec.cols),
                got: format!("{}", cells.len()),
            });
        }
        Ok(Self { spec, cells })
    }

    /// Every cell set to `value`.
    pub fn filled(spec: GridSpec, value: T) -> Self
    where
        T: Clone,
    {
        Self {
            spec,
            cells: vec![value; spec.cells()],
        }
    }

    /// The grid's shape and placement.
    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// The cells, row-major.
    pub fn cells(&self) -> &[T] {
        &self.cells
    }

    /// The cells, giving up the spec.
    pub fn into_cells(self) -> Vec<T> {
        self.cells
    }

    /// Checks that `other` lies on the same cells as this grid (`what` names it in the error).
    pub fn check_same<U>(&self, what: &'static str, other: &Grid<U>) -> Result<()> {
        other.check_spec(what, &self.spec)
    }

    /// Checks that this grid lies on `spec`'s cells (`what` names it in the error).
    pub fn check_spec(&self, what: &'static str, spec: &GridSpec) -> Result<()> {
        if self.spec != *spec {
            return Err(Error::Shape {
                what,
                expected: format!("{spec:?}"),
                got: format!("{:?}", self.spec),
            });
        }
        Ok(())
    }
}

impl<T> std::ops::Deref for Grid<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &self.cells
    }
}

/// A grid equals the cells of a plain vector holding the same values (its spec aside).
impl<T: PartialEq> PartialEq<Vec<T>> for Grid<T> {
    fn eq(&self, other: &Vec<T>) -> bool {
        self.cells == *other
    }
}

impl<'a, T> IntoIterator for &'a Grid<T> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.cells.iter()
    }
}

impl<T> std::ops::DerefMut for Grid<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        &mut self.cells
    }
}

/// The bilinear patch between cell centres that holds a robot-frame point (edges clamped): its
/// four cells, the weights, and whether each axis lies inside (a clamped axis has derivative 0).
/// One definition for the critic's and the refinement's interpolation (their shaders repeat it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bilinear {
    /// Row-major indices of the corners `(r0,c0), (r0,c1), (r1,c0), (r1,c1)`.
    pub cells: [usize; 4],
    /// Weight of the second row.
    pub wr: f32,
    /// Weight of the second column.
    pub wc: f32,
    /// The point lies between row centres (not clamped in x).
    pub in_rows: bool,
    /// The point lies between column centres (not clamped in y).
    pub in_cols: bool,
}

impl Bilinear {
    /// The patch of `(x, y)` on `g`.
    pub fn at(g: &GridParams, x: f32, y: f32) -> Self {
        let (rr, rc) = ((g.x_max - x) / g.res - 0.5, (g.y_max - y) / g.res - 0.5);
        let fr = rr.clamp(0.0, (g.rows - 1) as f32);
        let fc = rc.clamp(0.0, (g.cols - 1) as f32);
        let r0 = fr.floor() as u32;
        let c0 = fc.floor() as u32;
        let r1 = (r0 + 1).min(g.rows - 1);
        let c1 = (c0 + 1).min(g.cols - 1);
        let i = |r: u32, c: u32| (r * g.cols + c) as usize;
        Self {
            cells: [i(r0, c0), i(r0, c1), i(r1, c0), i(r1, c1)],
            wr: fr - r0 as f32,
            wc: fc - c0 as f32,
            in_rows: (0.0..=(g.rows - 1) as f32).contains(&rr),
            in_cols: (0.0..=(g.cols - 1) as f32).contains(&rc),
        }
    }

    /// The corners' values of a per-cell field, in [`cells`](Self::cells) order.
    pub fn corners(&self, f: impl Fn(usize) -> f32) -> [f32; 4] {
        self.cells.map(f)
    }

    /// The interpolated value of corner values `v`.
    pub fn value(&self, v: [f32; 4]) -> f32 {
        let top = v[0] * (1.0 - self.wc) + v[1] * self.wc;
        let bot = v[2] * (1.0 - self.wc) + v[3] * self.wc;
        top * (1.0 - self.wr) + bot * self.wr
    }

    /// `(∂/∂x, ∂/∂y)` (per metre) of the interpolation of `v` on a grid of resolution `res`:
    /// rows run towards −x and columns towards −y.
    pub fn gradient(&self, v: [f32; 4], res: f32) -> [f32; 2] {
        let top = v[0] * (1.0 - self.wc) + v[1] * self.wc;
        let bot = v[2] * (1.0 - self.wc) + v[3] * self.wc;
        let gx = if self.in_rows {
            -(bot - top) / res
        } else {
            0.0
        };
        let gy = if self.in_cols {
            -((1.0 - self.wr) * (v[1] - v[0]) + self.wr * (v[3] - v[2])) / res
        } else {
            0.0
        };
        [gx, gy]
    }
}
