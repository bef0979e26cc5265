// Glue between the navigator's stages, so that a whole frame is one submission.
// CPU twins: the matching steps of Navigator::plan_with_odometry (navigator/mod.rs).
//   local_goal      egress logits → argmax patch → soft arg-max pixel (3×3) → its ray ∩ ground,
//                   no farther than the observed depth → g_t; the generator's
//                   [g_x/10, g_y/10, v, ω] row
//   mark_contacts   before the EDT: the obstacle memory's cells → occupied where the frame's
//                   cell is unknown (memory[] then holds the frame's own occupied cells, for
//                   the host's memory), and remembered contacts (robot frame) → occupied cells
//   bev_input       occupancy + g_t → the navigation predictor's 5 input channels
//   control_points  sampled residuals + g_t → 8 control points per candidate

@group(0) @binding(0) var<uniform> p: NavParams;
@group(0) @binding(1) var<uniform> fr: NavFrame;
@group(0) @binding(2) var<uniform> cam: CameraParams;
@group(0) @binding(3) var<uniform> grid: GridParams;
@group(0) @binding(4) var<storage, read_write> logits: array<f32>;
@group(0) @binding(5) var<storage, read_write> patch_px: array<vec2<f32>>;
// [g_x, g_y, bitcast(best patch, NO_PATCH if no logit is finite), ground flags]
@group(0) @binding(6) var<storage, read_write> goal: array<f32>;
@group(0) @binding(7) var<storage, read_write> goal_vel: array<f32>;
@group(0) @binding(8) var<storage, read_write> state: array<u32>;
@group(0) @binding(9) var<storage, read_write> contacts: array<vec2<f32>>;
@group(0) @binding(10) var<storage, read_write> bev: array<f32>;
@group(0) @binding(11) var<storage, read_write> x: array<f32>;
@group(0) @binding(12) var<storage, read_write> ctrl: array<f32>;
@group(0) @binding(13) var<storage, read_write> depth: array<f32>;
// In: 1 where the obstacle memory holds the cell; out: 1 where the depth saw it occupied.
@group(0) @binding(14) var<storage, read_write> memory: array<u32>;

const NO_PATCH: u32 = 0xffffffffu;
const UNKNOWN: u32 = 0u;
const FREE: u32 = 1u;
const OCCUPIED: u32 = 2u;
const OCCLUSION_TOL: f32 = 0.2;    // local_goal::OCCLUSION_TOL
const OCCLUSION_MARGIN: f32 = 0.3; // local_goal::OCCLUSION_MARGIN

var<workgroup> red_v: array<f32, 64>;
var<workgroup> red_i: array<u32, 64>;

// (v, i) beats (w, j): larger value, ties to the lower index, NO_PATCH loses.
fn better(v: f32, i: u32, w: f32, j: u32) -> bool {
    if (i == NO_PATCH) { return false; }
    if (j == NO_PATCH) { return true; }
    return v > w || (v == w && i < j);
}

// One workgroup. Argmax over the finite logits (first index of the maximum, as critic::argmax).
@compute @workgroup_size(64, 1, 1)
fn local_goal(@builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    var bv = 0.0;
    var bi = NO_PATCH;
    for (var j = lid; j < p.n_patches; j += 64u) {
        let v = logits[j];
        if (is_finite_bits(bitcast<u32>(v)) && better(v, j, bv, bi)) {
            bv = v;
            bi = j;
        }
    }
    red_v[lid] = bv;
    red_i[lid] = bi;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s /= 2u) {
        if (lid < s && better(red_v[lid + s], red_i[lid + s], red_v[lid], red_i[lid])) {
            red_v[lid] = red_v[lid + s];
            red_i[lid] = red_i[lid + s];
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        let best = red_i[0];
        var g = vec4<f32>(0.0, 0.0, 0.0, 0.0);
        if (best != NO_PATCH) {
            g = goal_from_pixel(soft_argmax_pixel(best));
        }
        // A g_t closer than min_local_goal says nothing: the goal clamped into the window
        // (host-computed) replaces it (CPU twin: Navigator::plan_cpu).
        if (length(g.xy) < fr.min_local_goal) {
            g.x = fr.fallback_goal_x;
            g.y = fr.fallback_goal_y;
        }
        goal[0] = g.x;
        goal[1] = g.y;
        goal[2] = bitcast<f32>(best);
        goal[3] = g.z;
        goal_vel[0] = g.x / 10.0;
        goal_vel[1] = g.y / 10.0;
        goal_vel[2] = fr.v;
        goal_vel[3] = fr.w;
    }
}

// Softmax-weighted mean of the patch centres in the 3×3 neighbourhood of the arg-max patch
// (CPU twin: local_goal::soft_argmax_pixel).
fn soft_argmax_pixel(best: u32) -> vec2<f32> {
    let gw = p.grid_w;
    let gh = p.n_patches / gw;
    let r0 = best / gw;
    let c0 = best % gw;
    let m = logits[best];
    var wsum = 0.0;
    var acc = vec2<f32>(0.0, 0.0);
    for (var r = max(r0, 1u) - 1u; r <= min(r0 + 1u, gh - 1u); r++) {
        for (var c = max(c0, 1u) - 1u; c <= min(c0 + 1u, gw - 1u); c++) {
            let z = logits[r * gw + c];
            if (!is_finite_bits(bitcast<u32>(z))) {
                continue;
            }
            let w = exp(z - m);
            wsum += w;
            acc += patch_px[r * gw + c] * w;
        }
    }
    return acc / wsum;
}

// Ray ∩ ground of a pixel, then no farther than the depth seen along the ray
// (CPU twin: local_goal::goal_from_pixel).
fn goal_from_pixel(px: vec2<f32>) -> vec4<f32> {
    var g = ground_point(cam, grid, px, p.max_range);
    let ui = min(u32(max(px.x, 0.0)), cam.width - 1u);
    let vi = min(u32(max(px.y, 0.0)), cam.height - 1u);
    let z_obs = depth[vi * cam.width + ui];
    let t = vec3<f32>(cam.tx, cam.ty, cam.tz);
    let fwd = vec3<f32>(cam.r02, cam.r12, cam.r22);
    let rel = vec3<f32>(g.x, g.y, 0.0) - t;
    let z_g = dot(rel, fwd);
    if (is_finite_bits(bitcast<u32>(z_obs)) && z_obs > 0.0 && z_g > 0.0
        && z_obs < z_g - OCCLUSION_TOL) {
        let s = max((z_obs - OCCLUSION_MARGIN) / z_g, 0.0);
        let q = t + rel * s;
        g = vec4<f32>(q.x, q.y, g.z, g.w);
    }
    return g;
}

fn cell_centre(i: u32) -> vec2<f32> {
    return grid_cell_centre(grid, i);
}

@compute @workgroup_size(64, 1, 1)
fn mark_contacts(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.cells) {
        return;
    }
    // Memory first, on the depth's own cells (memory::mark_remembered_cpu), then the contacts.
    if (fr.memory != 0u) {
        let s = state[i];
        if (memory[i] != 0u && s == UNKNOWN) {
            state[i] = OCCUPIED;
        }
        memory[i] = u32(s == OCCUPIED);
    }
    let q = cell_centre(i);
    for (var k = 0u; k < fr.n_contacts; k++) {
        let d = q - contacts[k];
        if (d.x * d.x + d.y * d.y <= p.contact_r2) {
            state[i] = OCCUPIED;
        }
    }
}

@compute @workgroup_size(64, 1, 1)
fn bev_input(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let n = p.cells;
    if (i >= n) {
        return;
    }
    let s = state[i];
    bev[i] = f32(s == OCCUPIED);
    bev[n + i] = f32(s == FREE);
    let d = cell_centre(i) - vec2<f32>(goal[0], goal[1]);
    bev[2u * n + i] = exp(-(d.x * d.x + d.y * d.y) * p.inv2s2);
    let side = f32(grid.cols);
    bev[3u * n + i] = 1.0 - (f32(i / grid.cols) + 0.5) * 2.0 / side;
    bev[4u * n + i] = 1.0 - (f32(i % grid.cols) + 0.5) * 2.0 / side;
}

// One invocation per (candidate, control point): the straight line origin → g_t plus the scaled
// residual on the 6 interior points (8 control points, 12 residual values per candidate).
@compute @workgroup_size(64, 1, 1)
fn control_points(@builtin(global_invocation_id) gid: vec3<u32>) {
    let k = gid.x;
    if (k >= p.n_cand * 8u) {
        return;
    }
    let cand = k / 8u;
    let i = k % 8u;
    // Greville abscissae: the straight line at uniform speed (bspline::GREVILLE_8).
    var greville = array<f32, 8>(0.0, 1.0 / 15.0, 0.2, 0.4, 0.6, 0.8, 14.0 / 15.0, 1.0);
    let t = greville[i];
    var q = vec2<f32>(goal[0] * t, goal[1] * t);
    if (i >= 1u && i <= 6u) {
        let r = cand * 12u + 2u * (i - 1u);
        q = q + p.residual_scale * vec2<f32>(x[r], x[r + 1u]);
        // A poisoned residual (see ddpm.wgsl) stays NaN, by the bits.
        if (!is_finite2(vec2<f32>(x[r], x[r + 1u]))) {
            q = vec2<f32>(bitcast<f32>(F32_NAN_BITS));
        }
    }
    ctrl[2u * k] = q.x;
    ctrl[2u * k + 1u] = q.y;
}
