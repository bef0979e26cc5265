//! Runs the geometry stage (unprojection → occupancy → EDT → costmap) on a synthetic depth image
//! of the built-in demo scene, prints timings and the pool's memory, and writes a PNG panel:
//! depth | occupancy | distance transform | costmap (BEV: forward is up, the robot at the bottom).
//!
//! `cargo run --release --example geometry_demo [-- --cpu] [--out geometry_demo.png]`

use std::sync::Arc;
use std::time::Instant;

use image::{Rgb, RgbImage};
use tinynav::geometry::stage::geometry_cpu;
use tinynav::geometry::synthetic::{demo_scene, render_depth};
use tinynav::geometry::{GeometryConfig, GeometryOutput, GeometryRunner};
use tinynav::gpu::GpuContext;

fn main() -> tinynav::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let cpu = args.iter().any(|a| a == "--cpu");
    let out_path = args
        .iter()
        .position(|a| a == "--out")
        .and_then(|i| args.get(i + 1))
        .cloned()
        .unwrap_or_else(|| "geometry_demo.png".into());
    let cfg = GeometryConfig::default();
    let depth = render_depth(&cfg.camera, &demo_scene());
    println!(
        "synthetic depth {}×{}, grid {}×{} @ {} m",
        cfg.camera.intrinsics.width,
        cfg.camera.intrinsics.height,
        cfg.grid.rows,
        cfg.grid.cols,
        cfg.grid.resolution
    );
    let out = if cpu {
        let t = Instant::now();
        let o = geometry_cpu(&cfg, &depth)?;
        println!("CPU geometry: {:.2} ms", t.elapsed().as_secs_f64() * 1e3);
        o
    } else {
        let ctx = Arc::new(GpuContext::new()?);
        println!("adapter: {}", ctx.describe());
        let runner = GeometryRunner::new(ctx, &cfg, true)?;
        runner.run(&depth)?; // warm-up (pipeline first use)
        let t = Instant::now();
        let o = runner.run(&depth)?;
        println!(
            "GPU geometry frame (upload + 1 submission + read-back): {:.2} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
        for (name, ms) in &o.pass_ms {
            println!("  {name:<12} {ms:8.3} ms (GPU timestamps)");
        }
        println!("{}", runner.pool().report());
        o
    };
    let occ = out.occupancy.iter().filter(|&&s| s == 2).count();
    let free = out.occupancy.iter().filter(|&&s| s == 1).count();
    println!(
        "cells: {occ} occupied, {free} free, {} unknown",
        out.occupancy.len() - occ - free
    );
    panel(&cfg, &depth, &out).save(&out_path)?;
    println!("wrote {out_path}");
    Ok(())
}

/// Turbo-like colour ramp for t in [0, 1].
fn ramp(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    let r = (255.0 * (1.5 - (4.0 * t - 3.0).abs()).clamp(0.0, 1.0)) as u8;
    let g = (255.0 * (1.5 - (4.0 * t - 2.0).abs()).clamp(0.0, 1.0)) as u8;
    let b = (255.0 * (1.5 - (4.0 * t - 1.0).abs()).clamp(0.0, 1.0)) as u8;
    Rgb([r, g, b])
}

fn panel(cfg: &GeometryConfig, depth: &[f32], out: &GeometryOutput) -> RgbImage {
    let (w, h) = (cfg.camera.intrinsics.width, cfg.camera.intrinsics.height);
    let (rows, cols) = (cfg.grid.rows, cfg.grid.cols);
    let side = 256u32;
    let dw = w * side / h;
    let gap = 8;
    let mut img = RgbImage::from_pixel(dw + 3 * (side + gap), side, Rgb([30, 30, 30]));
    for y in 0..side {
        for x in 0..dw {
            let d = depth[((y * h / side) * w + x * w / dw) as usize];
            let c = if d.is_finite() {
                ramp(d / cfg.occupancy.max_depth)
            } else {
                Rgb([0, 0, 0])
            };
            img.put_pixel(x, y, c);
        }
    }
    for (k, f) in [0u32, 1, 2].iter().enumerate() {
        let x0 = dw + gap + k as u32 * (side + gap);
        for y in 0..side {
            for x in 0..side {
                let i = ((y * rows / side) * cols + x * cols / side) as usize;
                let c = match f {
                    0 => match out.occupancy[i] {
                        2 => Rgb([220, 40, 40]),
                        1 => Rgb([235, 235, 235]),
                        _ => Rgb([90, 90, 90]),
                    },
                    1 => {
                        let d = out.dist[i];
                        if d.is_finite() {
                            ramp(1.0 - d / 2.0)
                        } else {
                            Rgb([0, 0, 80])
                        }
                    }
                    _ => ramp(out.cost[i]),
                };
                img.put_pixel(x0 + x, y, c);
            }
        }
    }
    img
}
