// Pixel ray ∩ ground plane for a batch of query pixels (ground_point in ground.wgsl).
// One invocation per query pixel. CPU twin: camera::ray_ground_params.

@group(0) @binding(0) var<uniform> cam: CameraParams;
@group(0) @binding(1) var<uniform> grid: GridParams;
@group(0) @binding(2) var<uniform> cfg: GroundParams;
@group(0) @binding(3) var<storage, read_write> pixels: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn ray_ground(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= cfg.n_points) {
        return;
    }
    out[i] = ground_point(cam, grid, pixels[i], cfg.max_range);
}
