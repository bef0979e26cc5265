// Costmap C = max(exp(-d/lambda), rho(bearing)). One invocation per cell. CPU twin: costmap_cpu.

@group(0) @binding(0) var<uniform> grid: GridParams;
@group(0) @binding(1) var<uniform> cfg: CostmapParams;
@group(0) @binding(2) var<storage, read_write> dist_bits: array<u32>;
@group(0) @binding(3) var<storage, read_write> cost: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn costmap(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= grid.rows * grid.cols) {
        return;
    }
    let r = f32(i / grid.cols);
    let c = f32(i % grid.cols);
    let x = grid.x_max - (r + 0.5) * grid.res;
    let y = grid.y_max - (c + 0.5) * grid.res;
    let bits = dist_bits[i];
    var prox = 0.0;
    if (is_finite_bits(bits)) {
        prox = exp(-bitcast<f32>(bits) * cfg.inv_lambda);
    }
    let b = atan2(y - cfg.cam_y, x - cfg.cam_x);
    let edge = select(cfg.half_fov_right, cfg.half_fov_left, b >= 0.0);
    let rho = clamp((abs(b) - edge) * cfg.inv_ramp, 0.0, 1.0);
    cost[i] = max(prox, rho);
}
