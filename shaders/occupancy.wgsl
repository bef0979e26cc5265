// Depth unprojection -> BEV occupancy. CPU twin: occupancy_cpu.
// occupancy_points: one invocation per depth pixel; counts obstacle points per cell (in `state`,
//   cleared before the frame) and raises the reach (farthest floor/obstacle range, f32 bits, which
//   order like u32 for positive values) of its bearing bin. occupancy_cells: one invocation per
//   cell; replaces the count by the state: occupied (2) with ≥ min_points points, else free (1)
//   if closer than its bin's reach, else unknown (0). atomicAdd / atomicMax: order-independent.

@group(0) @binding(0) var<uniform> cam: CameraParams;
@group(0) @binding(1) var<uniform> grid: GridParams;
@group(0) @binding(2) var<uniform> cfg: OccupancyParams;
@group(0) @binding(3) var<storage, read_write> depth_bits: array<u32>;
@group(0) @binding(4) var<storage, read_write> state: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> reach: array<atomic<u32>>;

fn unproject(u: f32, v: f32, z: f32) -> vec3<f32> {
    let xc = (u - cam.cx) / cam.fx * z;
    let yc = (v - cam.cy) / cam.fy * z;
    return vec3<f32>(
        cam.r00 * xc + cam.r01 * yc + cam.r02 * z + cam.tx,
        cam.r10 * xc + cam.r11 * yc + cam.r12 * z + cam.ty,
        cam.r20 * xc + cam.r21 * yc + cam.r22 * z + cam.tz,
    );
}

// (bin, range bits) of a point seen from the camera; bin -1 when not in front / outside bins.
fn bearing_bin(x: f32, y: f32) -> vec2<i32> {
    let dx = x - cam.tx;
    let dy = y - cam.ty;
    if (dx <= 1e-6) {
        return vec2<i32>(-1, 0);
    }
    let col = cam.cx - cam.fx * (dy / dx) + 0.5 * f32(cam.width);
    let b = floor(col / cfg.bin_px);
    if (b < 0.0 || b >= f32(cfg.n_bins)) {
        return vec2<i32>(-1, 0);
    }
    return vec2<i32>(i32(b), bitcast<i32>(sqrt(dx * dx + dy * dy)));
}

@compute @workgroup_size(16, 16, 1)
fn occupancy_points(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let j = gid.y;
    if (i >= cam.width || j >= cam.height) {
        return;
    }
    let bits = depth_bits[j * cam.width + i];
    if (!is_finite_bits(bits)) {
        return;
    }
    var d = bitcast<f32>(bits);
    if (d < cfg.min_depth) {
        return;
    }
    let far = d > cfg.max_depth;
    if (far) {
        d = cfg.max_depth;
    }
    let p = unproject(f32(i) + 0.5, f32(j) + 0.5, d);
    if (p.z > cfg.max_height) {
        return;
    }
    if (!far && p.z >= cfg.min_height) {
        let c = cell_of(grid, p.x, p.y);
        if (c.x >= 0) {
            atomicAdd(&state[u32(c.x) * grid.cols + u32(c.y)], 1u);
        }
    }
    let b = bearing_bin(p.x, p.y);
    if (b.x >= 0) {
        atomicMax(&reach[u32(b.x)], u32(b.y));
    }
}

@compute @workgroup_size(64, 1, 1)
fn occupancy_cells(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= grid.rows * grid.cols) {
        return;
    }
    let x = grid.x_max - (f32(i / grid.cols) + 0.5) * grid.res;
    let y = grid.y_max - (f32(i % grid.cols) + 0.5) * grid.res;
    let b = bearing_bin(x, y);
    var st = 0u;
    if (atomicLoad(&state[i]) >= cfg.min_points) {
        st = 2u;
    } else if (b.x >= 0 && bitcast<f32>(b.y) < bitcast<f32>(atomicLoad(&reach[u32(b.x)]))) {
        st = 1u;
    }
    atomicStore(&state[i], st);
}
