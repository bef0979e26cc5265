// Exact EDT (Meijster), integer arithmetic. CPU twin: edt_sq_cpu.
// edt_columns: one invocation per column; edt_rows: one invocation per row.

@group(0) @binding(0) var<uniform> grid: GridParams;
@group(0) @binding(1) var<storage, read_write> state: array<u32>;
@group(0) @binding(2) var<storage, read_write> g: array<i32>;
@group(0) @binding(3) var<storage, read_write> env_s: array<i32>;
@group(0) @binding(4) var<storage, read_write> env_t: array<i32>;
@group(0) @binding(5) var<storage, read_write> sq: array<u32>;
@group(0) @binding(6) var<storage, read_write> dist: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn edt_columns(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.x;
    let rows = grid.rows;
    let cols = grid.cols;
    if (c >= cols) {
        return;
    }
    let inf = i32(rows + cols);
    g[c] = select(inf, 0, state[c] == 2u);
    for (var r = 1u; r < rows; r++) {
        let i = r * cols + c;
        g[i] = select(min(g[i - cols] + 1, inf), 0, state[i] == 2u);
    }
    for (var r = i32(rows) - 2; r >= 0; r--) {
        let i = u32(r) * cols + c;
        let below = g[i + cols];
        if (below < g[i]) {
            g[i] = below + 1;
        }
    }
}

var<private> row_base: u32;

fn gv(i: i32) -> i32 {
    return g[row_base + u32(i)];
}

fn f(x: i32, i: i32) -> i32 {
    let gi = gv(i);
    return (x - i) * (x - i) + gi * gi;
}

fn sep(i: i32, u: i32) -> i32 {
    let gu = gv(u);
    let gi = gv(i);
    return (u * u - i * i + gu * gu - gi * gi) / (2 * (u - i));
}

@compute @workgroup_size(64, 1, 1)
fn edt_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r = gid.x;
    if (r >= grid.rows) {
        return;
    }
    let m = i32(grid.cols);
    let base = r * grid.cols;
    row_base = base;
    let inf = i32(grid.rows + grid.cols);
    let inf2 = inf * inf;
    var q = 0;
    env_s[base] = 0;
    env_t[base] = 0;
    for (var u = 1; u < m; u++) {
        loop {
            if (q < 0) {
                break;
            }
            let tq = env_t[base + u32(q)];
            if (f(tq, env_s[base + u32(q)]) <= f(tq, u)) {
                break;
            }
            q--;
        }
        if (q < 0) {
            q = 0;
            env_s[base] = u;
        } else {
            let w = 1 + sep(env_s[base + u32(q)], u);
            if (w < m) {
                q++;
                env_s[base + u32(q)] = u;
                env_t[base + u32(q)] = w;
            }
        }
    }
    for (var u = m - 1; u >= 0; u--) {
        let d = f(u, env_s[base + u32(q)]);
        let idx = base + u32(u);
        if (d >= inf2) {
            sq[idx] = 0xffffffffu;
            dist[idx] = bitcast<f32>(F32_INF_BITS);
        } else {
            sq[idx] = u32(d);
            dist[idx] = sqrt(f32(d)) * grid.res;
        }
        if (u == env_t[base + u32(q)]) {
            q--;
        }
    }
}
