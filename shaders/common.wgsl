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

// Robot-frame centre of cell i (row-major). CPU twin: GridSpec::cell_centre.
fn grid_cell_centre(grid: GridParams, i: u32) -> vec2<f32> {
    return vec2<f32>(
        grid.x_max - (f32(i / grid.cols) + 0.5) * grid.res,
        grid.y_max - (f32(i % grid.cols) + 0.5) * grid.res,
    );
}

// The bilinear patch between cell centres holding robot-frame point (x, y), edges clamped: the
// corners' indices (r0c0, r0c1, r1c0, r1c1), the weights, and whether each axis lies inside (a
// clamped axis has derivative 0). CPU twin: grid::Bilinear.
struct Bilinear {
    cells: vec4<u32>,
    wr: f32,
    wc: f32,
    in_rows: bool,
    in_cols: bool,
}

fn bilinear_at(grid: GridParams, x: f32, y: f32) -> Bilinear {
    let rr = (grid.x_max - x) / grid.res - 0.5;
    let rc = (grid.y_max - y) / grid.res - 0.5;
    let fr = clamp(rr, 0.0, f32(grid.rows - 1u));
    let fc = clamp(rc, 0.0, f32(grid.cols - 1u));
    let r0 = u32(floor(fr));
    let c0 = u32(floor(fc));
    let r1 = min(r0 + 1u, grid.rows - 1u);
    let c1 = min(c0 + 1u, grid.cols - 1u);
    var b: Bilinear;
    b.cells = vec4<u32>(r0 * grid.cols + c0, r0 * grid.cols + c1, r1 * grid.cols + c0, r1 * grid.cols + c1);
    b.wr = fr - f32(r0);
    b.wc = fc - f32(c0);
    b.in_rows = rr >= 0.0 && rr <= f32(grid.rows - 1u);
    b.in_cols = rc >= 0.0 && rc <= f32(grid.cols - 1u);
    return b;
}

// The interpolation of corner values v (CPU twin: Bilinear::value).
fn bilinear_value(b: Bilinear, v: vec4<f32>) -> f32 {
    let top = v.x * (1.0 - b.wc) + v.y * b.wc;
    let bot = v.z * (1.0 - b.wc) + v.w * b.wc;
    return top * (1.0 - b.wr) + bot * b.wr;
}

// (d/dx, d/dy) per metre of that interpolation (CPU twin: Bilinear::gradient).
fn bilinear_gradient(b: Bilinear, v: vec4<f32>, res: f32) -> vec2<f32> {
    let top = v.x * (1.0 - b.wc) + v.y * b.wc;
    let bot = v.z * (1.0 - b.wc) + v.w * b.wc;
    var g = vec2<f32>(0.0);
    if (b.in_rows) {
        g.x = -(bot - top) / res;
    }
    if (b.in_cols) {
        g.y = -((1.0 - b.wr) * (v.y - v.x) + b.wr * (v.w - v.z)) / res;
    }
    return g;
}
