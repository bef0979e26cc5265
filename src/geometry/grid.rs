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
