// Costmap C = max(exp(-d/lambda), rho(bearing)), rho read from the host's table (see
// costmap.rs). One invocation per cell. CPU twin: costmap_cpu.

@group(0) @binding(0) var<uniform> grid: GridParams;
@group(0) @binding(1) var<uniform> cfg: CostmapParams;
@group(0) @binding(2) var<storage, read_write> dist_bits: array<u32>;
@group(0) @binding(3) var<storage, read_write> cost: array<f32>;
@group(0) @binding(4) var<storage, read_write> ramp: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn costmap(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= grid.rows * grid.cols) {
        return;
    }
    let bits = dist_bits[i];
    var prox = 0.0;
    if (is_finite_bits(bits)) {
        prox = exp(-bitcast<f32>(bits) * cfg.inv_lambda);
    }
    cost[i] = max(prox, ramp[i]);
}
