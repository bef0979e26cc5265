// Trajectory critic: mean bilinear exp(-d/lambda) along each candidate (with view_cost: the costmap
// C), rejection through occupied cells, argmin. One workgroup; invocations stride over
// candidates. CPU twin: critic_cpu_on.

@group(0) @binding(0) var<uniform> grid: GridParams;
@group(0) @binding(1) var<uniform> cfg: CriticParams;
@group(0) @binding(2) var<storage, read_write> samples: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> dist_bits: array<u32>;
@group(0) @binding(4) var<storage, read_write> state: array<u32>;
@group(0) @binding(5) var<storage, read_write> scores: array<f32>;
@group(0) @binding(6) var<storage, read_write> best: array<i32>;
@group(0) @binding(7) var<storage, read_write> cost: array<f32>;

const WG: u32 = 64u;
var<workgroup> wg_score: array<f32, 64>;
var<workgroup> wg_index: array<i32, 64>;

fn prox(i: u32) -> f32 {
    let bits = dist_bits[i];
    if (!is_finite_bits(bits)) {
        return 0.0;
    }
    return exp(-bitcast<f32>(bits) * cfg.inv_lambda);
}

fn sample_prox(x: f32, y: f32) -> f32 {
    let b = bilinear_at(grid, x, y);
    return bilinear_value(b, vec4<f32>(prox(b.cells.x), prox(b.cells.y), prox(b.cells.z), prox(b.cells.w)));
}

// Bilinear costmap value (CPU twin: critic::sample_grid).
fn sample_cost(x: f32, y: f32) -> f32 {
    let b = bilinear_at(grid, x, y);
    return bilinear_value(b, vec4<f32>(cost[b.cells.x], cost[b.cells.y], cost[b.cells.z], cost[b.cells.w]));
}

// More than one window extent beyond the window's edges (CPU twin: critic::far_outside).
fn far_outside(x: f32, y: f32) -> bool {
    let ex = f32(grid.rows) * grid.res;
    let ey = f32(grid.cols) * grid.res;
    return x > grid.x_max + ex || x < grid.x_max - 2.0 * ex || y > grid.y_max + ey
        || y < grid.y_max - 2.0 * ey;
}

// Score of one candidate; returns false when it is rejected.
fn score(cand: u32, out: ptr<function, f32>) -> bool {
    var sum = 0.0;
    // A robot already closer than min_clearance (after a contact) may keep its distance.
    var need = cfg.min_clearance;
    let q0 = samples[cand * cfg.n_samples];
    let c0 = cell_of(grid, q0.x, q0.y);
    if (is_finite2(q0) && c0.x >= 0) {
        let d0 = dist_bits[u32(c0.x) * grid.cols + u32(c0.y)];
        if (is_finite_bits(d0)) {
            need = min(need, bitcast<f32>(d0));
        }
    }
    for (var k = 0u; k < cfg.n_samples; k++) {
        let q = samples[cand * cfg.n_samples + k];
        if (!is_finite2(q) || far_outside(q.x, q.y)) {
            return false;
        }
        let c = cell_of(grid, q.x, q.y);
        if (c.x >= 0) {
            let i = u32(c.x) * grid.cols + u32(c.y);
            // dist is +inf (not finite) without obstacles: never closer than min_clearance.
            let db = dist_bits[i];
            if (state[i] == 2u || (is_finite_bits(db) && bitcast<f32>(db) < need)) {
                return false;
            }
        }
        if (cfg.view_cost != 0u) {
            sum += sample_cost(q.x, q.y);
        } else {
            sum += sample_prox(q.x, q.y);
        }
    }
    *out = sum / f32(cfg.n_samples);
    return true;
}

// True when (s, i) beats (bs, bi): lower score, ties to the lower index; index -1 = none.
fn better(s: f32, i: i32, bs: f32, bi: i32) -> bool {
    if (i < 0) {
        return false;
    }
    if (bi < 0) {
        return true;
    }
    return s < bs || (s == bs && i < bi);
}

@compute @workgroup_size(64, 1, 1)
fn critic(@builtin(local_invocation_index) lid: u32) {
    var bs = 0.0;
    var bi = -1;
    for (var cand = lid; cand < cfg.n_curves; cand += WG) {
        var s = 0.0;
        if (score(cand, &s)) {
            scores[cand] = s;
            if (better(s, i32(cand), bs, bi)) {
                bs = s;
                bi = i32(cand);
            }
        } else {
            scores[cand] = bitcast<f32>(F32_INF_BITS);
        }
    }
    wg_score[lid] = bs;
    wg_index[lid] = bi;
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride /= 2u) {
        if (lid < stride) {
            let os = wg_score[lid + stride];
            let oi = wg_index[lid + stride];
            if (better(os, oi, wg_score[lid], wg_index[lid])) {
                wg_score[lid] = os;
                wg_index[lid] = oi;
            }
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        best[0] = wg_index[0];
    }
}
