// Depth unprojection -> BEV occupancy. One invocation per depth pixel. CPU twin: occupancy_cpu.
// States combine with atomicMax (unknown 0 < free 1 < occupied 2): order-independent.

@group(0) @binding(0) var<uniform> cam: CameraParams;
@group(0) @binding(1) var<uniform> grid: GridParams;
@group(0) @binding(2) var<uniform> cfg: OccupancyParams;
@group(0) @binding(3) var<storage, read_write> depth_bits: array<u32>;
@group(0) @binding(4) var<storage, read_write> state: array<atomic<u32>>;

fn mark(x: f32, y: f32, v: u32) {
    let c = cell_of(grid, x, y);
    if (c.x >= 0) {
        atomicMax(&state[u32(c.x) * grid.cols + u32(c.y)], v);
    }
}

fn unproject(u: f32, v: f32, z: f32) -> vec3<f32> {
    let xc = (u - cam.cx) / cam.fx * z;
    let yc = (v - cam.cy) / cam.fy * z;
    return vec3<f32>(
        cam.r00 * xc + cam.r01 * yc + cam.r02 * z + cam.tx,
        cam.r10 * xc + cam.r11 * yc + cam.r12 * z + cam.ty,
        cam.r20 * xc + cam.r21 * yc + cam.r22 * z + cam.tz,
    );
}

fn free_ray(bx: f32, by: f32) {
    let dx = bx - cam.tx;
    let dy = by - cam.ty;
    let len = sqrt(dx * dx + dy * dy);
    let n = min(u32(ceil(len / (0.5 * grid.res))), 4u * (grid.rows + grid.cols));
    for (var k = 0u; k < n; k++) {
        let s = f32(k) / f32(n);
        mark(cam.tx + dx * s, cam.ty + dy * s, 1u);
    }
}

@compute @workgroup_size(16, 16, 1)
fn occupancy(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let j = gid.y;
    if (i >= cam.width || j >= cam.height) {
        return;
    }
    let bits = depth_bits[j * cam.width + i];
    if (!is_finite_bits(bits)) {
        return;
    }
    let d = bitcast<f32>(bits);
    if (d < cfg.min_depth) {
        return;
    }
    let u = f32(i) + 0.5;
    let v = f32(j) + 0.5;
    let on_stride = (i % cfg.free_stride) == 0u && (j % cfg.free_stride) == 0u;
    if (d > cfg.max_depth) {
        if (on_stride) {
            let p = unproject(u, v, cfg.max_depth);
            free_ray(p.x, p.y);
        }
        return;
    }
    let p = unproject(u, v, d);
    if (on_stride) {
        free_ray(p.x, p.y);
    }
    let obstacle = p.z >= cfg.min_height && p.z <= cfg.max_height;
    mark(p.x, p.y, select(1u, 2u, obstacle));
}
