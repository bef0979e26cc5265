//! GPU kernels vs their CPU references on fresh random inputs and odd sizes. These run on whatever
//! adapter wgpu picks (lavapipe in CI) and fail when there is none.

mod common;

use common::*;
use tinynav::Error;
use tinynav::geometry::bspline::{self, BsplineGpu, BsplineParams};
use tinynav::geometry::camera::RayGroundGpu;
use tinynav::geometry::costmap::{self, CostmapConfig, CostmapGpu};
use tinynav::geometry::critic::{self, CriticGpu, CriticParams};
use tinynav::geometry::depth_filter::{self, DepthFilter, MedianGpu};
use tinynav::geometry::edt::{self, NO_OBSTACLE};
use tinynav::geometry::occupancy::{FREE, OCCUPIED, UNKNOWN};
use tinynav::geometry::stage::{geometry_cpu, geometry_cpu_from_occupancy};
use tinynav::geometry::{GeometryConfig, GeometryRunner, GridSpec};

const POISON: u32 = 0xDEAD_BEEF;

#[test]
fn adapter_is_reported_and_expected() {
    let ctx = ctx();
    let name = ctx.adapter_info().name.to_lowercase();
    println!("adapter: {}", ctx.describe());
    if let Ok(want) = std::env::var("TINYNAV_EXPECT_ADAPTER") {
        assert!(
            name.contains(&want.to_lowercase()),
            "expected adapter containing {want:?}, got {}",
            ctx.describe()
        );
    }
}

/// Cells where GPU and CPU occupancy differ. Float rounding (FMA contraction on the GPU) can move a
/// point that lies within ~1e-6 m of a cell edge into the neighbour cell, so a few differences are
/// allowed: at most 0.5% of cells, and each must have a neighbour with the CPU's state.
fn occupancy_mismatch(gpu: &[u32], cpu: &[u32], rows: usize, cols: usize) -> usize {
    let mut bad = 0;
    for i in 0..rows * cols {
        if gpu[i] != cpu[i] {
            let (r, c) = ((i / cols) as i64, (i % cols) as i64);
            let near = (-1..=1).any(|dr| {
                (-1..=1).any(|dc| {
                    let (rr, cc) = (r + dr, c + dc);
                    rr >= 0
                        && cc >= 0
                        && (rr as usize) < rows
                        && (cc as usize) < cols
                        && gpu[rr as usize * cols + cc as usize] == cpu[i]
                })
            });
            assert!(
                near,
                "isolated occupancy mismatch at ({r},{c}): gpu {} cpu {}",
                gpu[i], cpu[i]
            );
            bad += 1;
        }
    }
    bad
}

#[test]
fn geometry_stage_matches_cpu_on_random_scenes() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("geometry_stage");
    // (width, height, pitch, grid, occupancy min_points)
    let cases = [
        (97u32, 61u32, 0.0f32, GridSpec::default(), 1u32),
        (
            160,
            90,
            0.15,
            GridSpec {
                rows: 37,
                cols: 53,
                resolution: 0.13,
                x_min: 0.0,
                y_min: -3.4,
            },
            3,
        ),
        (640, 360, 0.0, GridSpec::default(), 2),
    ];
    for (w, h, pitch, grid, min_points) in cases {
        let cfg = GeometryConfig {
            camera: small_camera(w, h, pitch),
            grid,
            occupancy: tinynav::geometry::occupancy::OccupancyConfig {
                min_points,
                ..Default::default()
            },
            ..Default::default()
        };
        let runner = GeometryRunner::new(ctx.clone(), &cfg, false).expect("runner");
        for frame in 0..2 {
            let n = 3 + rng.below(8) as usize;
            let boxes = random_boxes(&mut rng, n);
            let mut depth = render_depth(&cfg.camera, &boxes);
            corrupt(&mut rng, &mut depth, 0.05);
            let t = runner.stage().tensors();
            for id in [t.edt.sq, t.edt.dist, t.cost, t.edt.state] {
                runner.pool().fill_u32(&ctx, id, POISON).unwrap();
            }
            let gpu = runner.run(&depth).expect("gpu run");
            let cpu = geometry_cpu(&cfg, &depth).unwrap();
            let (rows, cols) = (grid.rows as usize, grid.cols as usize);
            let bad = occupancy_mismatch(&gpu.occupancy, &cpu.occupancy, rows, cols);
            eprintln!("{w}x{h} frame {frame}: {bad} occupancy cells differ at cell edges");
            assert!(
                bad * 200 <= rows * cols,
                "{w}x{h} frame {frame}: {bad} of {} occupancy cells differ",
                rows * cols
            );
            assert!(cpu.occupancy.contains(&OCCUPIED), "scene has obstacles");
            assert!(cpu.occupancy.contains(&FREE));
            // Downstream stages are exact functions of the occupancy: check them on the GPU's own
            // occupancy so a boundary cell does not mask a real error.
            let sq = edt::edt_sq_cpu(&gpu.occupancy, rows, cols).unwrap();
            assert_eq!(gpu.sq_dist, sq, "EDT squared distances must be identical");
            let dist: Vec<f32> = sq
                .iter()
                .map(|&s| edt::sq_to_metres(s, grid.resolution))
                .collect();
            for (a, b) in gpu.dist.iter().zip(&dist) {
                assert!(a == b || (a - b).abs() <= 1e-6 * b.abs(), "dist {a} vs {b}");
            }
            let cost = tinynav::geometry::costmap::costmap_cpu(
                &dist,
                &grid,
                &cfg.costmap.params(&cfg.camera),
            )
            .unwrap();
            for (a, b) in gpu.cost.iter().zip(&cost) {
                assert!((a - b).abs() <= 1e-5, "cost {a} vs {b}");
            }
        }
    }
}

#[test]
fn no_buffers_are_created_per_frame() {
    let _g = gpu_lock();
    let ctx = ctx();
    let cfg = GeometryConfig::default();
    let runner = GeometryRunner::new(ctx.clone(), &cfg, true).unwrap();
    let depth = render_depth(&cfg.camera, &[]);
    runner.run(&depth).unwrap();
    let before = ctx.buffers_created();
    for _ in 0..3 {
        let out = runner.run(&depth).unwrap();
        if ctx.has_timestamps() {
            assert_eq!(out.pass_ms.len(), 5, "one timing per pass");
            assert!(
                out.pass_ms
                    .iter()
                    .all(|(_, ms)| ms.is_finite() && *ms >= 0.0)
            );
        }
    }
    assert_eq!(
        ctx.buffers_created(),
        before,
        "buffers created during frames"
    );
    let r = runner.pool().report();
    println!("{r}");
    assert_eq!(r.chunks, 1);
    assert!(r.activation_bytes <= r.activation_unshared_bytes);
    assert!(
        r.activation_bytes < r.activation_unshared_bytes,
        "depth/scratch should share bytes"
    );
}

#[test]
fn all_invalid_depth_gives_unknown_grid_and_no_obstacle() {
    let _g = gpu_lock();
    let ctx = ctx();
    let cfg = GeometryConfig {
        camera: small_camera(33, 19, 0.0),
        ..Default::default()
    };
    let runner = GeometryRunner::new(ctx, &cfg, false).unwrap();
    let depth = vec![f32::NAN; 33 * 19];
    let out = runner.run(&depth).unwrap();
    assert!(out.occupancy.iter().all(|&s| s == UNKNOWN));
    assert!(out.sq_dist.iter().all(|&s| s == NO_OBSTACLE));
    assert!(out.dist.iter().all(|d| d.is_infinite()));
    let cpu = geometry_cpu(&cfg, &depth).unwrap();
    for (a, b) in out.cost.iter().zip(&cpu.cost) {
        assert!((a - b).abs() <= 1e-5, "cost {a} vs {b}");
    }
}

#[test]
fn bad_inputs_are_typed_errors() {
    let _g = gpu_lock();
    let ctx = ctx();
    let cfg = GeometryConfig::default();
    let runner = GeometryRunner::new(ctx.clone(), &cfg, false).unwrap();
    assert!(matches!(runner.run(&[1.0; 10]), Err(Error::Shape { .. })));
    let mut bad = cfg;
    bad.grid.resolution = 0.0;
    assert!(matches!(
        GeometryRunner::new(ctx.clone(), &bad, false),
        Err(Error::InvalidConfig { .. })
    ));
    let mut bad = cfg;
    bad.occupancy.max_depth = f32::NAN;
    assert!(matches!(
        GeometryRunner::new(ctx.clone(), &bad, false),
        Err(Error::InvalidConfig { .. })
    ));
    let shape = BsplineParams::new(2, 8, 5);
    let k = BsplineGpu::new(&ctx, shape).unwrap();
    assert!(matches!(k.run(&ctx, &[0.0; 3]), Err(Error::Shape { .. })));
}

#[test]
fn edt_gpu_is_identical_on_odd_sizes() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("edt_gpu");
    for (rows, cols) in [
        (1u32, 1u32),
        (1, 17),
        (13, 7),
        (64, 64),
        (63, 129),
        (200, 3),
    ] {
        for density in [0.0f32, 0.03, 0.3, 1.0] {
            let grid = GridSpec {
                rows,
                cols,
                resolution: 0.07,
                x_min: 0.0,
                y_min: -(cols as f32) * 0.035,
            };
            let state: Vec<u32> = (0..rows * cols)
                .map(|_| if rng.f32() < density { OCCUPIED } else { FREE })
                .collect();
            let k = edt::EdtGpu::new(&ctx, &grid).unwrap();
            k.pool().fill_u32(&ctx, k.tensors().sq, POISON).unwrap();
            k.pool().fill_u32(&ctx, k.tensors().dist, POISON).unwrap();
            let gpu = k.run(&ctx, &state).unwrap();
            let cpu = edt::edt_cpu(&grid, &state).unwrap();
            assert_eq!(
                cpu.sq_dist,
                edt::edt_sq_cpu(&state, rows as usize, cols as usize).unwrap()
            );
            assert_eq!(gpu.sq_dist, cpu.sq_dist, "{rows}x{cols} density {density}");
            for (a, b) in gpu.dist.iter().zip(&cpu.dist) {
                assert!(a == b || (a - b).abs() <= 1e-6 * b, "dist {a} vs {b}");
            }
        }
    }
}

#[test]
fn bspline_gpu_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("bspline_gpu");
    for (n_curves, n_ctrl, n_samples) in [(16u32, 8u32, 32u32), (7, 5, 9), (1, 4, 2), (33, 13, 17)]
    {
        let shape = BsplineParams::new(n_curves, n_ctrl, n_samples);
        bspline_gpu_equals_cpu(&ctx, &mut rng, shape);
    }
}

/// Random control points in `shape` through the GPU kernel (poisoned output) and the CPU
/// reference: ≤ 1e-5 relative per sample.
fn bspline_gpu_equals_cpu(ctx: &tinynav::gpu::GpuContext, rng: &mut Rng, shape: BsplineParams) {
    let k = BsplineGpu::new(ctx, shape).unwrap();
    let ctrl: Vec<f32> = (0..shape.n_curves * shape.n_ctrl * 2)
        .map(|_| rng.range(-3.0, 6.0))
        .collect();
    k.pool().fill_u32(ctx, k.samples_tensor(), POISON).unwrap();
    let gpu = k.run(ctx, &ctrl).unwrap();
    let cpu = bspline::eval_cpu(&shape, &ctrl).unwrap();
    assert_eq!(gpu.len(), cpu.len());
    for (a, b) in gpu.iter().zip(&cpu) {
        assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

#[test]
fn critic_gpu_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("critic_gpu");
    for (rows, cols, n_curves, n_samples, min_clearance, view_cost) in [
        (64u32, 64u32, 16u32, 32u32, 0.0f32, false),
        (23, 41, 7, 9, 0.0, false),
        (64, 64, 130, 5, 0.0, false),
        (64, 64, 40, 32, 0.25, false),
        (37, 29, 9, 17, 0.11, false),
        (64, 64, 16, 32, 0.0, true),
        (31, 43, 11, 13, 0.15, true),
    ] {
        let grid = GridSpec {
            rows,
            cols,
            resolution: 0.1,
            x_min: 0.0,
            y_min: -(cols as f32) * 0.05,
        };
        let state: Vec<u32> = (0..rows * cols)
            .map(|_| if rng.f32() < 0.01 { OCCUPIED } else { FREE })
            .collect();
        let sq = edt::edt_sq_cpu(&state, rows as usize, cols as usize).unwrap();
        let dist: Vec<f32> = sq.iter().map(|&s| edt::sq_to_metres(s, 0.1)).collect();
        let p = CriticParams::new(n_curves, n_samples, 1.0 / 0.3, min_clearance)
            .with_view_cost(view_cost);
        let k = CriticGpu::new(&ctx, &grid, p).unwrap();
        let cost: Vec<f32> = (0..rows * cols).map(|_| rng.f32()).collect();
        let mut samples = Vec::new();
        for _ in 0..n_curves {
            let (gx, gy) = (rng.range(0.5, 7.0), rng.range(-4.0, 4.0));
            for s in 0..n_samples {
                let a = s as f32 / (n_samples - 1).max(1) as f32;
                samples.push(gx * a + rng.range(-0.05, 0.05));
                samples.push(gy * a * a + rng.range(-0.05, 0.05));
            }
        }
        samples[3] = f32::NAN; // candidate 0 carries a non-finite sample: rejected
        k.pool().fill_u32(&ctx, k.tensors().scores, POISON).unwrap();
        k.pool().fill_u32(&ctx, k.tensors().best, POISON).unwrap();
        let gpu = k
            .run_on(&ctx, &samples, &dist, &state, Some(&cost))
            .unwrap();
        let cpu = critic::critic_cpu_on(&p, &grid.params(), &samples, &dist, &state, Some(&cost))
            .unwrap();
        if view_cost {
            // Scored on the costmap, not the proximity: the scores differ from the plain critic's.
            let plain = CriticParams::new(n_curves, n_samples, 1.0 / 0.3, min_clearance);
            let c0 = critic::critic_cpu(&plain, &grid.params(), &samples, &dist, &state).unwrap();
            assert!(
                cpu.scores
                    .iter()
                    .zip(&c0.scores)
                    .any(|(a, b)| a.is_finite() && a != b)
            );
            assert!(
                k.run(&ctx, &samples, &dist, &state).is_err(),
                "view cost needs the costmap"
            );
        }
        assert!(cpu.scores[0].is_infinite());
        for (a, b) in gpu.scores.iter().zip(&cpu.scores) {
            assert!(a == b || (a - b).abs() <= 1e-5, "score {a} vs {b}");
        }
        match (gpu.best, cpu.best) {
            (Some(a), Some(b)) => assert!(a == b || (cpu.scores[a] - cpu.scores[b]).abs() <= 1e-5),
            (a, b) => assert_eq!(a, b),
        }
    }
    // The clearance acts (not vacuous): one obstacle cell, a straight candidate passing one cell
    // beside it (0.1 m) — kept without clearance, rejected with 0.15 m, on both backends.
    let grid = GridSpec {
        rows: 20,
        cols: 21,
        resolution: 0.1,
        x_min: 0.0,
        y_min: -1.05,
    };
    let mut state = vec![FREE; 20 * 21];
    let (r, c) = grid.cell_of(1.05, 0.1).unwrap();
    state[(r * grid.cols + c) as usize] = OCCUPIED;
    let sq = edt::edt_sq_cpu(&state, 20, 21).unwrap();
    let dist: Vec<f32> = sq.iter().map(|&s| edt::sq_to_metres(s, 0.1)).collect();
    let samples: Vec<f32> = (0..9).flat_map(|k| [0.25 * k as f32, 0.0]).collect();
    for (clearance, kept) in [(0.0f32, true), (0.15, false)] {
        let p = CriticParams::new(1, 9, 1.0 / 0.3, clearance);
        let cpu = critic::critic_cpu(&p, &grid.params(), &samples, &dist, &state).unwrap();
        let gpu = CriticGpu::new(&ctx, &grid, p)
            .unwrap()
            .run(&ctx, &samples, &dist, &state)
            .unwrap();
        assert_eq!(cpu.best.is_some(), kept, "clearance {clearance}");
        assert_eq!(gpu.best, cpu.best, "clearance {clearance}");
    }
    // 0.3 m required. A robot starting inside it (its cell 0.1 m beside the obstacle cell) is
    // not left without a plan: moving away is kept, and so is going on past it (never closer
    // than it starts); a candidate from 0.63 m off that comes to 0.1 m is rejected.
    let run = |samples: &[f32]| {
        let p = CriticParams::new(1, (samples.len() / 2) as u32, 1.0 / 0.3, 0.3);
        let cpu = critic::critic_cpu(&p, &grid.params(), samples, &dist, &state).unwrap();
        let gpu = CriticGpu::new(&ctx, &grid, p)
            .unwrap()
            .run(&ctx, samples, &dist, &state)
            .unwrap();
        assert_eq!(gpu.best, cpu.best);
        cpu.best.is_some()
    };
    let away: Vec<f32> = (0..9).flat_map(|k| [1.05, -0.1 * k as f32]).collect();
    let along: Vec<f32> = (0..9).flat_map(|k| [1.05 + 0.1 * k as f32, 0.0]).collect();
    let closer: Vec<f32> = (0..9)
        .flat_map(|k| [0.45 + 0.1 * k as f32, -0.1 + 0.012 * k as f32])
        .collect();
    assert!(run(&away), "moving away from a close obstacle is kept");
    assert!(run(&along), "never closer than the start is kept");
    assert!(
        !run(&closer),
        "coming closer than the start and the clearance is rejected"
    );
}

#[test]
fn ray_ground_gpu_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("ray_ground_gpu");
    for pitch in [0.0f32, 0.3, -0.1] {
        let cam = small_camera(640, 360, pitch);
        let grid = GridSpec::default();
        let mut k = RayGroundGpu::new(&ctx, &cam, &grid, 6.4, 257).unwrap();
        let px: Vec<[f32; 2]> = (0..257)
            .map(|_| [rng.range(0.0, 640.0), rng.range(0.0, 360.0)])
            .collect();
        let gpu = k.run(&ctx, &px).unwrap();
        for (q, (p, f)) in px.iter().zip(&gpu) {
            let (pc, fc) = cam.ray_ground(q[0], q[1], &grid, 6.4);
            assert_eq!(*f, fc, "flags at {q:?}");
            assert!(
                (*p - pc).abs().max_element() <= 1e-4 * (1.0 + pc.length()),
                "{p} vs {pc}"
            );
        }
    }
}

#[test]
fn depth_median_gpu_matches_cpu_on_odd_sizes() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("depth_median_gpu");
    for (w, h, frac) in [
        (1u32, 1u32, 0.0f32),
        (1, 9, 0.3),
        (13, 1, 0.3),
        (37, 23, 0.1),
        (97, 61, 0.6),
    ] {
        let cam = small_camera(w, h, 0.0);
        let k = MedianGpu::new(&ctx, &cam).unwrap();
        let mut depth: Vec<f32> = (0..w * h).map(|_| 0.2 + 6.0 * rng.f32()).collect();
        corrupt(&mut rng, &mut depth, frac);
        k.pool().fill_u32(&ctx, k.output(), POISON).unwrap();
        let gpu = k.run(&ctx, &depth).unwrap();
        let cpu = depth_filter::median3_cpu(&depth, &cam.params()).unwrap();
        // Same comparisons and the same (a + b) · 0.5: identical values expected.
        assert_eq!(gpu, cpu, "{w}x{h}, {frac} invalid");
    }
    assert!(matches!(
        MedianGpu::new(&ctx, &small_camera(5, 4, 0.0))
            .unwrap()
            .run(&ctx, &[1.0; 7]),
        Err(Error::Shape { .. })
    ));
}

#[test]
fn geometry_stage_with_median_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("geometry_median");
    let cfg = GeometryConfig {
        camera: small_camera(161, 89, 0.1),
        depth_filter: DepthFilter::Median3,
        ..Default::default()
    };
    let runner = GeometryRunner::new(ctx.clone(), &cfg, false).unwrap();
    assert_eq!(runner.stage().dispatches()[0].label, "depth_median3");
    for _ in 0..2 {
        let boxes = random_boxes(&mut rng, 6);
        let mut depth = render_depth(&cfg.camera, &boxes);
        corrupt(&mut rng, &mut depth, 0.1);
        let t = runner.stage().tensors();
        for id in [t.depth, t.edt.sq, t.cost] {
            runner.pool().fill_u32(&ctx, id, POISON).unwrap();
        }
        let gpu = runner.run(&depth).unwrap();
        let cpu = geometry_cpu(&cfg, &depth).unwrap();
        let (rows, cols) = (cfg.grid.rows as usize, cfg.grid.cols as usize);
        let bad = occupancy_mismatch(&gpu.occupancy, &cpu.occupancy, rows, cols);
        assert!(bad * 200 <= rows * cols, "{bad} occupancy cells differ");
        // The filter changed something, so the test is not vacuous.
        let plain = geometry_cpu(
            &GeometryConfig {
                depth_filter: DepthFilter::None,
                ..cfg
            },
            &depth,
        )
        .unwrap();
        assert_ne!(plain.occupancy, cpu.occupancy);
    }
}

/// Sizes the constructors accept run past 65 535 workgroups of 64 (the dispatch folds into y):
/// 4200 curves × 1000 samples, a 2101 × 2099 grid, 4.2 M ray queries — poisoned outputs, every
/// value checked against the CPU.
#[test]
fn dispatches_past_the_workgroup_limit() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("big_dispatch");
    let limit = 65_535usize * 64;
    // B-spline.
    let shape = BsplineParams::new(4200, 8, 1000);
    assert!((shape.n_curves * shape.n_samples) as usize > limit);
    bspline_gpu_equals_cpu(&ctx, &mut rng, shape);
    // Geometry stage (occupancy cells, costmap) on a big odd grid.
    let grid = GridSpec {
        rows: 2101,
        cols: 2099,
        resolution: 0.005,
        x_min: 0.0,
        y_min: -5.2,
    };
    assert!(grid.cells() > limit);
    let cfg = GeometryConfig {
        camera: small_camera(160, 90, 0.1),
        grid,
        ..Default::default()
    };
    let runner = GeometryRunner::new(ctx.clone(), &cfg, false).expect("runner");
    let depth = render_depth(&cfg.camera, &random_boxes(&mut rng, 6));
    let t = runner.stage().tensors();
    for id in [t.edt.sq, t.edt.dist, t.cost, t.edt.state] {
        runner.pool().fill_u32(&ctx, id, POISON).unwrap();
    }
    let g = runner.run(&depth).expect("gpu run");
    let c = geometry_cpu(&cfg, &depth).unwrap();
    let bad = occupancy_mismatch(&g.occupancy, &c.occupancy, 2101, 2099);
    assert!(bad * 200 <= grid.cells(), "{bad} occupancy cells differ");
    assert!(
        g.occupancy.iter().all(|&s| s <= OCCUPIED),
        "every cell written"
    );
    let sq = edt::edt_sq_cpu(&g.occupancy, 2101, 2099).unwrap();
    assert_eq!(g.sq_dist, sq);
    let dist: Vec<f32> = sq
        .iter()
        .map(|&s| edt::sq_to_metres(s, grid.resolution))
        .collect();
    let cost =
        tinynav::geometry::costmap::costmap_cpu(&dist, &grid, &cfg.costmap.params(&cfg.camera))
            .unwrap();
    for (i, (a, b)) in g.cost.iter().zip(&cost).enumerate() {
        assert!((a - b).abs() <= 1e-5, "cost {i}: {a} vs {b}");
    }
    // Ray ∩ ground for more queries than one row of workgroups holds.
    let cam = small_camera(640, 360, 0.2);
    let n = limit + 37;
    let mut k = RayGroundGpu::new(&ctx, &cam, &GridSpec::default(), 6.4, n as u32).unwrap();
    let px: Vec<[f32; 2]> = (0..n)
        .map(|_| [rng.range(0.0, 640.0), rng.range(0.0, 360.0)])
        .collect();
    let out = k.run(&ctx, &px).unwrap();
    for i in (0..n).step_by(997).chain(n - 50..n) {
        let (pc, fc) = cam.ray_ground(px[i][0], px[i][1], &GridSpec::default(), 6.4);
        assert_eq!(out[i].1, fc, "flags at {i}");
        assert!((out[i].0 - pc).abs().max_element() <= 1e-4 * (1.0 + pc.length()));
    }
}

/// The standalone GPU costmap (its own pool, no step numbers) equals the CPU reference on a random
/// odd-sized distance map with `+∞` cells; NaN, negative and mis-sized inputs are typed errors.
#[test]
fn costmap_gpu_standalone_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("costmap_gpu");
    let grid = GridSpec {
        rows: 37,
        cols: 53,
        resolution: 0.09,
        x_min: 0.1,
        y_min: -53.0 * 0.045,
    };
    let camera = small_camera(41, 23, 0.2);
    let cfg = CostmapConfig {
        lambda_d: 0.25 + rng.f32(),
        ramp_deg: 5.0 + 30.0 * rng.f32(),
    };
    let k = CostmapGpu::new(&ctx, &grid, &camera, &cfg).unwrap();
    let dist: Vec<f32> = (0..grid.cells())
        .map(|_| {
            if rng.f32() < 0.1 {
                f32::INFINITY
            } else {
                3.0 * rng.f32()
            }
        })
        .collect();
    k.pool().fill_u32(&ctx, k.output(), POISON).unwrap();
    let gpu = k.run(&ctx, &dist).unwrap();
    let cpu = costmap::costmap_cpu(&dist, &grid, &cfg.params(&camera)).unwrap();
    assert_eq!(gpu.len(), grid.cells());
    for (a, b) in gpu.iter().zip(&cpu) {
        assert!((a - b).abs() <= 1e-5, "cost {a} vs {b}");
    }
    for bad in [f32::NAN, -0.5] {
        let mut d = dist.clone();
        d[17] = bad;
        assert!(matches!(k.run(&ctx, &d), Err(Error::InvalidConfig { .. })));
        assert!(matches!(
            costmap::costmap_cpu(&d, &grid, &cfg.params(&camera)),
            Err(Error::InvalidConfig { .. })
        ));
    }
    assert!(matches!(k.run(&ctx, &dist[1..]), Err(Error::Shape { .. })));
}

/// `GeometryRunner::run_occupancy` (a robot's own occupancy map instead of depth) equals the CPU
/// path from the same map; after it, a depth frame still runs as before. Bad maps are typed errors.
#[test]
fn geometry_runner_from_occupancy_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("geometry_from_occupancy");
    let cfg = GeometryConfig {
        camera: small_camera(67, 41, 0.25),
        grid: GridSpec {
            rows: 45,
            cols: 39,
            resolution: 0.08,
            x_min: 0.0,
            y_min: -39.0 * 0.04,
        },
        ..Default::default()
    };
    let runner = GeometryRunner::new(ctx.clone(), &cfg, false).unwrap();
    let occ: Vec<u32> = (0..cfg.grid.cells())
        .map(|_| match rng.below(10) {
            0 => OCCUPIED,
            1..=3 => UNKNOWN,
            _ => FREE,
        })
        .collect();
    let t = runner.stage().tensors();
    for id in [t.edt.sq, t.edt.dist, t.cost] {
        runner.pool().fill_u32(&ctx, id, POISON).unwrap();
    }
    let gpu = runner.run_occupancy(&occ).unwrap();
    let cpu = geometry_cpu_from_occupancy(&cfg, &occ).unwrap();
    assert_eq!(gpu.occupancy, occ);
    assert_eq!(gpu.sq_dist, cpu.sq_dist);
    for (a, b) in gpu.dist.iter().zip(&cpu.dist) {
        assert!(a == b || (a - b).abs() <= 1e-6 * b.abs(), "dist {a} vs {b}");
    }
    for (a, b) in gpu.cost.iter().zip(&cpu.cost) {
        assert!((a - b).abs() <= 1e-5, "cost {a} vs {b}");
    }
    // The depth path afterwards is unaffected (its occupancy is cleared per frame).
    let depth = render_depth(&cfg.camera, &random_boxes(&mut rng, 4));
    let from_depth = runner.run(&depth).unwrap();
    let cpu_depth = geometry_cpu(&cfg, &depth).unwrap();
    let (rows, cols) = (cfg.grid.rows as usize, cfg.grid.cols as usize);
    assert!(
        occupancy_mismatch(&from_depth.occupancy, &cpu_depth.occupancy, rows, cols) * 200
            <= rows * cols
    );
    let mut bad = occ.clone();
    bad[5] = 7;
    for r in [
        runner.run_occupancy(&bad),
        geometry_cpu_from_occupancy(&cfg, &bad),
    ] {
        assert!(matches!(r, Err(Error::InvalidConfig { .. })), "{r:?}");
    }
    for r in [
        runner.run_occupancy(&occ[1..]),
        geometry_cpu_from_occupancy(&cfg, &occ[1..]),
    ] {
        assert!(matches!(r, Err(Error::Shape { .. })), "{r:?}");
    }
}

/// `refine.wgsl` vs `refine_cpu` on random grids, odd sizes and curves that cross obstacles
/// (the output buffer is the input, poisoned first then written). Tolerance 1e-3 m per control
/// point: the kernel repeats the CPU's operations, but FMA contraction can move a sample across
/// a cell's edge and change its gradient patch, so up to 2 % of candidates may differ by more —
/// each of those by ≤ 5 cm.
#[test]
fn refine_gpu_matches_cpu() {
    use tinynav::geometry::refine::{self, RefineGpu, RefineParams};
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("refine_gpu");
    let (mut moved, mut off) = (0usize, 0usize);
    let mut total = 0usize;
    for (rows, cols, n_curves, n_ctrl, n_samples, iters, clearance) in [
        (64u32, 64u32, 16u32, 8u32, 32u32, 8u32, 0.30f32),
        (23, 41, 7, 8, 9, 3, 0.25),
        (37, 29, 65, 5, 17, 12, 0.4),
        (64, 64, 130, 11, 33, 1, 0.2),
    ] {
        let grid = GridSpec {
            rows,
            cols,
            resolution: 0.1,
            x_min: 0.0,
            y_min: -(cols as f32) * 0.05,
        };
        let state: Vec<u32> = (0..rows * cols)
            .map(|_| if rng.f32() < 0.02 { OCCUPIED } else { FREE })
            .collect();
        let dist = edt::edt_cpu(&grid, &state).unwrap().dist;
        let p = RefineParams::new(n_curves, n_ctrl, n_samples, iters, clearance);
        let k = RefineGpu::new(&ctx, &grid, p).unwrap();
        let mut ctrl = Vec::new();
        for _ in 0..n_curves {
            let (gx, gy) = (rng.range(0.5, 6.0), rng.range(-3.0, 3.0));
            for i in 0..n_ctrl {
                let a = i as f32 / (n_ctrl - 1) as f32;
                ctrl.push(gx * a + rng.range(-0.2, 0.2));
                ctrl.push(gy * a * a + rng.range(-0.2, 0.2));
            }
        }
        ctrl[2 * n_ctrl as usize + 3] = f32::NAN; // candidate 1 is left as it is
        k.pool().fill_u32(&ctx, k.tensors().ctrl, POISON).unwrap();
        let gpu = k.run(&ctx, &dist, &ctrl).unwrap();
        let basis = bspline::basis_matrix(n_ctrl, n_samples);
        let mut cpu = ctrl.clone();
        refine::refine_cpu(&p, &grid.params(), &basis, &dist, &mut cpu).unwrap();
        let w = 2 * n_ctrl as usize;
        for (c, ((g, r), x)) in gpu
            .chunks_exact(w)
            .zip(cpu.chunks_exact(w))
            .zip(ctrl.chunks_exact(w))
            .enumerate()
        {
            total += 1;
            if c == 1 {
                assert!(g.iter().zip(x).all(|(a, b)| a.to_bits() == b.to_bits()));
                continue;
            }
            moved += r.iter().zip(x).any(|(a, b)| a != b) as usize;
            let err = g
                .iter()
                .zip(r)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(err <= 0.05, "candidate {c}: GPU and CPU differ by {err} m");
            off += (err > 1e-3) as usize;
        }
    }
    eprintln!("refine: {moved}/{total} candidates moved, {off} beyond 1e-3 m");
    assert!(
        moved * 4 > total,
        "the test must exercise the refinement: {moved}/{total} moved"
    );
    assert!(
        off * 50 <= total,
        "{off} of {total} candidates beyond 1e-3 m"
    );
}
