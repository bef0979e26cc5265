// Pixel ray ∩ ground plane, clamped along the bearing to `max_range` and into the BEV window.
// Shared by camera.wgsl (batch queries) and navigator.wgsl (the local goal g_t). Requires
// CameraParams and GridParams. Returns (x, y, flags, 0): flags bit 0 = clamped to the range,
// bit 1 = clipped into the window. CPU twin: camera::ray_ground_params.

const WINDOW_EPS: f32 = 1e-3;

fn ground_point(cam: CameraParams, grid: GridParams, uv: vec2<f32>, max_range: f32) -> vec4<f32> {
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
        hit = r <= max_range;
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
        px = cam.tx + max_range * dx;
        py = cam.ty + max_range * dy;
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
    return vec4<f32>(px, py, f32(flags), 0.0);
}
