// Pixel ray ∩ ground plane, clamped along the bearing to the range and into the BEV window.
// One invocation per query pixel. CPU twin: camera::ray_ground_params.

@group(0) @binding(0) var<uniform> cam: CameraParams;
@group(0) @binding(1) var<uniform> grid: GridParams;
@group(0) @binding(2) var<uniform> cfg: GroundParams;
@group(0) @binding(3) var<storage, read_write> pixels: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<vec4<f32>>;

const WINDOW_EPS: f32 = 1e-3;

@compute @workgroup_size(64, 1, 1)
fn ray_ground(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= cfg.n_points) {
        return;
    }
    let uv = pixels[i];
    let xc = (uv.x - cam.cx) / cam.fx;
    let yc = (uv.y - cam.cy) / cam.fy;
    let d = vec3<f32>(
        cam.r00 * xc + cam.r01 * yc + cam.r02,
        cam.r10 * xc + cam.r11 * yc + cam.r12,
        cam.r20 * xc + cam.r21 * yc + cam.r22,
    );
    var flags = 0u;
    var px = 0.0;
    var py = 0.0;
    var hit = false;
    if (d.z < -1e-6) {
        let s = -cam.tz / d.z;
        px = cam.tx + s * d.x;
        py = cam.ty + s * d.y;
        let r = sqrt((px - cam.tx) * (px - cam.tx) + (py - cam.ty) * (py - cam.ty));
        hit = r <= cfg.max_range;
    }
    if (!hit) {
        flags |= 1u;
        let h = sqrt(d.x * d.x + d.y * d.y);
        var dx = 1.0;
        var dy = 0.0;
        if (h > 1e-9) {
            dx = d.x / h;
            dy = d.y / h;
        }
        px = cam.tx + cfg.max_range * dx;
        py = cam.ty + cfg.max_range * dy;
    }
    let lox = grid.x_min + WINDOW_EPS;
    let hix = grid.x_max - WINDOW_EPS;
    let loy = grid.y_min + WINDOW_EPS;
    let hiy = grid.y_max - WINDOW_EPS;
    if (px < lox || px > hix || py < loy || py > hiy) {
        flags |= 2u;
        let vx = px - cam.tx;
        let vy = py - cam.ty;
        var k = 1.0;
        if (px > hix) { k = min(k, (hix - cam.tx) / vx); }
        if (px < lox) { k = min(k, (lox - cam.tx) / vx); }
        if (py > hiy) { k = min(k, (hiy - cam.ty) / vy); }
        if (py < loy) { k = min(k, (loy - cam.ty) / vy); }
        k = max(k, 0.0);
        px = clamp(cam.tx + k * vx, lox, hix);
        py = clamp(cam.ty + k * vy, loy, hiy);
    }
    out[i] = vec4<f32>(px, py, f32(flags), 0.0);
}
