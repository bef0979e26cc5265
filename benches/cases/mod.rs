//! Bench cases shared by the criterion benches and the side-by-side ratio table: each case has a
//! GPU closure (submit + wait, inputs already uploaded) and a CPU closure (the reference).
#![allow(dead_code)]

use std::sync::Arc;
use std::time::Duration;

use tinynav::geometry::bspline::{self, BsplineGpu, BsplineParams};
use tinynav::geometry::critic::{self, CriticGpu, CriticParams};
use tinynav::geometry::edt::{self, EdtGpu};
use tinynav::geometry::occupancy::{FREE, OCCUPIED, occupancy_cpu};
use tinynav::geometry::refine::{self, RefineGpu, RefineParams};
use tinynav::geometry::stage::geometry_cpu;
use tinynav::geometry::synthetic::{demo_scene, render_depth};
use tinynav::geometry::{GeometryConfig, GeometryRunner, GridSpec, costmap};
use tinynav::gpu::{GpuContext, time_dispatches};

/// A bench case: name, GPU timing of `iters` runs, CPU run.
pub struct Case {
    pub name: String,
    pub gpu: Box<dyn FnMut(u64) -> Duration>,
    pub cpu: Box<dyn FnMut()>,
}

fn grid(side: u32) -> GridSpec {
    let res = 6.4 / side as f32;
    GridSpec {
        rows: side,
        cols: side,
        resolution: res,
        x_min: 0.0,
        y_min: -3.2,
    }
}

fn random_state(side: u32, seed: u64) -> Vec<u32> {
    let mut s = seed;
    (0..side * side)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            if (s >> 33) % 100 < 3 { OCCUPIED } else { FREE }
        })
        .collect()
}

pub fn cases(ctx: &Arc<GpuContext>) -> Vec<Case> {
    let mut out = Vec::new();
    // Occupancy (unprojection) of a 640×360 depth image, and the whole stage.
    let cfg = GeometryConfig::default();
    let depth = render_depth(&cfg.camera, &demo_scene());
    let runner = Arc::new(GeometryRunner::new(ctx.clone(), &cfg, false).unwrap());
    runner.run(&depth).unwrap();
    {
        let (r, c) = (runner.clone(), ctx.clone());
        let (d, cf) = (depth.clone(), cfg);
        out.push(Case {
            name: "occupancy 640x360 -> 64x64".into(),
            gpu: Box::new(move |n| {
                time_dispatches(&c, &r.stage().dispatches()[..2], r.pool(), n).unwrap()
            }),
            cpu: Box::new(move || {
                occupancy_cpu(
                    &d,
                    &cf.camera.params(),
                    &cf.grid.params(),
                    &cf.occupancy.params(cf.camera.intrinsics.width),
                )
                .unwrap();
            }),
        });
    }
    // The 3×3 depth median at the camera's size.
    {
        let k =
            Arc::new(tinynav::geometry::depth_filter::MedianGpu::new(ctx, &cfg.camera).unwrap());
        k.run(ctx, &depth).unwrap();
        let (c, k2, d, cam) = (ctx.clone(), k.clone(), depth.clone(), cfg.camera.params());
        out.push(Case {
            name: "depth median 3x3 640x360".into(),
            gpu: Box::new(move |n| {
                time_dispatches(&c, std::slice::from_ref(k2.dispatch()), k2.pool(), n).unwrap()
            }),
            cpu: Box::new(move || {
                tinynav::geometry::depth_filter::median3_cpu(&d, &cam).unwrap();
            }),
        });
    }
    for side in [64u32, 256, 512] {
        let g = grid(side);
        let state = random_state(side, side as u64);
        let k = Arc::new(EdtGpu::new(ctx, &g).unwrap());
        k.run(ctx, &state).unwrap();
        let c = ctx.clone();
        let k2 = k.clone();
        out.push(Case {
            name: format!("edt {side}x{side}"),
            gpu: Box::new(move |n| time_dispatches(&c, k2.dispatches(), k2.pool(), n).unwrap()),
            cpu: Box::new(move || {
                edt::edt_sq_cpu(&state, side as usize, side as usize).unwrap();
            }),
        });
    }
    for side in [64u32, 256] {
        let gcfg = GeometryConfig {
            grid: grid(side),
            ..cfg
        };
        let r = Arc::new(GeometryRunner::new(ctx.clone(), &gcfg, false).unwrap());
        let o = r.run(&depth).unwrap();
        let c = ctx.clone();
        let p = gcfg.costmap.params(&gcfg.camera);
        out.push(Case {
            name: format!("costmap {side}x{side}"),
            gpu: Box::new(move |n| {
                time_dispatches(&c, &r.stage().dispatches()[4..], r.pool(), n).unwrap()
            }),
            cpu: Box::new(move || {
                costmap::costmap_cpu(&o.dist, &gcfg.grid, &p).unwrap();
            }),
        });
    }
    for n_curves in [16u32, 1024] {
        let shape = BsplineParams::new(n_curves, 8, 32);
        let k = Arc::new(BsplineGpu::new(ctx, shape).unwrap());
        let ctrl: Vec<f32> = (0..n_curves * 16).map(|i| (i % 17) as f32 * 0.3).collect();
        k.run(ctx, &ctrl).unwrap();
        let c = ctx.clone();
        let k2 = k.clone();
        out.push(Case {
            name: format!("bspline {n_curves}x8 -> 32"),
            gpu: Box::new(move |n| {
                time_dispatches(&c, std::slice::from_ref(k2.dispatch()), k2.pool(), n).unwrap()
            }),
            cpu: Box::new(move || {
                bspline::eval_cpu(&shape, &ctrl).unwrap();
            }),
        });
    }
    for n_curves in [16u32, 1024] {
        let g = GridSpec::default();
        let state = random_state(64, 7);
        let sq = edt::edt_sq_cpu(&state, 64, 64).unwrap();
        let dist: Vec<f32> = sq.iter().map(|&s| edt::sq_to_metres(s, 0.1)).collect();
        let p = CriticParams::new(n_curves, 32, 1.0 / 0.3, 0.0);
        let samples: Vec<f32> = (0..n_curves * 32)
            .flat_map(|i| {
                let (cand, k) = (i / 32, (i % 32) as f32 / 31.0);
                [k * 5.0, k * k * (cand as f32 / n_curves as f32 - 0.5) * 4.0]
            })
            .collect();
        let k = Arc::new(CriticGpu::new(ctx, &g, p).unwrap());
        k.run(ctx, &samples, &dist, &state).unwrap();
        let c = ctx.clone();
        let k2 = k.clone();
        let gp = g.params();
        out.push(Case {
            name: format!("critic {n_curves}x32 on 64x64"),
            gpu: Box::new(move |n| {
                time_dispatches(&c, std::slice::from_ref(k2.dispatch()), k2.pool(), n).unwrap()
            }),
            cpu: Box::new(move || {
                critic::critic_cpu(&p, &gp, &samples, &dist, &state).unwrap();
            }),
        });
    }
    for n_curves in [16u32, 1024] {
        // The refinement's worst case: a clearance (100 m) no sample meets, so all 8 rounds run
        // for every candidate on every call (at a real clearance a cleared candidate stops early).
        let g = GridSpec::default();
        let state = random_state(64, 7);
        let dist = edt::edt_cpu(&g, &state).unwrap().dist;
        let p = RefineParams::new(n_curves, 8, 32, 8, 100.0);
        let ctrl: Vec<f32> = (0..n_curves)
            .flat_map(|cand| {
                let y = (cand as f32 / n_curves as f32 - 0.5) * 4.0;
                bspline::GREVILLE_8
                    .into_iter()
                    .flat_map(move |a| [5.0 * a, y * a])
            })
            .collect();
        let k = Arc::new(RefineGpu::new(ctx, &g, p).unwrap());
        k.run(ctx, &dist, &ctrl).unwrap();
        let c = ctx.clone();
        let k2 = k.clone();
        let gp = g.params();
        let basis = bspline::basis_matrix(8, 32);
        out.push(Case {
            name: format!("refine {n_curves}x8 (32 samples, 8 rounds) on 64x64"),
            gpu: Box::new(move |n| {
                time_dispatches(&c, std::slice::from_ref(k2.dispatch()), k2.pool(), n).unwrap()
            }),
            cpu: Box::new(move || {
                let mut x = ctrl.clone();
                refine::refine_cpu(&p, &gp, &basis, &dist, &mut x).unwrap();
            }),
        });
    }
    {
        let r = runner.clone();
        let d = depth.clone();
        out.push(Case {
            name: "geometry stage 640x360 end to end (upload+readback)".into(),
            gpu: Box::new(move |n| {
                let t = std::time::Instant::now();
                for _ in 0..n {
                    r.run(&d).unwrap();
                }
                t.elapsed()
            }),
            cpu: Box::new(move || {
                geometry_cpu(&cfg, &depth).unwrap();
            }),
        });
    }
    out
}
