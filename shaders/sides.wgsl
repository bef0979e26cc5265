// Side-conditioned posteriors: P_K's halves left and right of the straight line robot → g_t,
// each scaled to P's own mass — or P itself where a half holds less than MIN_SIDE_MASS of it (no
// way on that side). Cells within half a cell of the line belong to both halves. One workgroup:
// the masses are a workgroup reduction. CPU twin: navigator::sides::side_posterior.

@group(0) @binding(0) var<uniform> grid: GridParams;
@group(0) @binding(1) var<storage, read_write> post: array<f32>;
// [g_x, g_y, ...]: the frame's local goal (navigator.wgsl's `goal`).
@group(0) @binding(2) var<storage, read_write> goal: array<f32>;
@group(0) @binding(3) var<storage, read_write> left: array<f32>;
@group(0) @binding(4) var<storage, read_write> right: array<f32>;

// sides::MIN_SIDE_MASS.
const MIN_SIDE_MASS: f32 = 0.02;
const WG: u32 = 256u;

var<workgroup> red: array<vec3<f32>, 256>;

// Signed distance of cell i's centre to the line along `dir` (positive left of it).
fn offset(i: u32, dir: vec2<f32>) -> f32 {
    let c = grid_cell_centre(grid, i);
    return dir.x * c.y - dir.y * c.x;
}

@compute @workgroup_size(256, 1, 1)
fn side_posterior(@builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let cells = grid.rows * grid.cols;
    let g = vec2<f32>(goal[0], goal[1]);
    let len = length(g);
    // No line (g_t at the origin or not finite): both halves are P.
    let has_line = len > 0.0 && len < 3.0e38;
    var dir = vec2<f32>(1.0, 0.0);
    if (has_line) {
        dir = g / len;
    }
    let half_cell = 0.5 * grid.res;
    // (total, left, right) masses.
    var m = vec3<f32>(0.0);
    for (var i = lid; i < cells; i += WG) {
        let v = post[i];
        let d = offset(i, dir);
        m += vec3<f32>(v, select(0.0, v, d > -half_cell), select(0.0, v, -d > -half_cell));
    }
    red[lid] = m;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s /= 2u) {
        if (lid < s) {
            red[lid] += red[lid + s];
        }
        workgroupBarrier();
    }
    let tot = red[0];
    let ok_l = has_line && tot.y >= MIN_SIDE_MASS * tot.x && tot.y > 0.0;
    let ok_r = has_line && tot.z >= MIN_SIDE_MASS * tot.x && tot.z > 0.0;
    let s_l = select(1.0, tot.x / tot.y, ok_l);
    let s_r = select(1.0, tot.x / tot.z, ok_r);
    for (var i = lid; i < cells; i += WG) {
        let v = post[i];
        let d = offset(i, dir);
        left[i] = select(v, select(0.0, v * s_l, d > -half_cell), ok_l);
        right[i] = select(v, select(0.0, v * s_r, -d > -half_cell), ok_r);
    }
}
