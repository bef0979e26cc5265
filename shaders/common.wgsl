// Shared helpers (prepended after the struct declarations). Same arithmetic as GridSpec::cell_of.

// (finite.wgsl comes first: is_finite_bits and the F32_*_BITS constants.)

// Cell (row, col) holding robot-frame point (x, y), or (-1, -1) outside the window.
fn cell_of(grid: GridParams, x: f32, y: f32) -> vec2<i32> {
    let fr = floor((grid.x_max - x) / grid.res);
    let fc = floor((grid.y_max - y) / grid.res);
    if (fr >= 0.0 && fc >= 0.0 && fr < f32(grid.rows) && fc < f32(grid.cols)) {
        return vec2<i32>(i32(fr), i32(fc));
    }
    return vec2<i32>(-1, -1);
}
