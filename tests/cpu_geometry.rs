//! CPU references against closed forms, brute force and scipy fixtures
//! (tools/make_geometry_fixtures.py). No GPU needed.

mod common;

use common::*;
use glam::Vec3;
use safetensors::SafeTensors;
use tinynav::Error;
use tinynav::geometry::bspline::{self, BsplineParams};
use tinynav::geometry::camera::GroundFlags;
use tinynav::geometry::costmap::{bearing_ramp, costmap_cpu};
use tinynav::geometry::critic::{self, CriticParams};
use tinynav::geometry::depth_filter::{self, DepthFilter};
use tinynav::geometry::edt::{self, NO_OBSTACLE};
use tinynav::geometry::occupancy::{FREE, OCCUPIED, UNKNOWN, occupancy_cpu};
use tinynav::geometry::stage::geometry_cpu;
use tinynav::geometry::{Camera, GeometryConfig, GridSpec};

fn fixture() -> Vec<u8> {
    std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/geometry_scipy.safetensors"
    ))
    .expect("fixture file")
}

#[test]
fn edt_matches_scipy_fixture_exactly() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut checked = 0;
    for name in st.names() {
        let Some(case) = name
            .strip_prefix("edt.")
            .and_then(|n| n.strip_suffix(".occupied"))
        else {
            continue;
        };
        let occ = st.tensor(name).unwrap();
        let (rows, cols) = (occ.shape()[0], occ.shape()[1]);
        let state: Vec<u32> = occ
            .data()
            .iter()
            .map(|&b| if b != 0 { OCCUPIED } else { FREE })
            .collect();
        let want: Vec<u32> =
            bytemuck::pod_collect_to_vec(st.tensor(&format!("edt.{case}.sq")).unwrap().data());
        let got = edt::edt_sq_cpu(&state, rows, cols).unwrap();
        assert_eq!(got, want, "EDT case {case} ({rows}x{cols})");
        checked += 1;
    }
    assert_eq!(checked, 6);
}

#[test]
fn edt_matches_brute_force_on_random_odd_grids() {
    let mut rng = Rng::fresh("edt_brute");
    for _ in 0..40 {
        let (rows, cols) = (1 + rng.below(40) as usize, 1 + rng.below(40) as usize);
        let density = [0.0, 0.02, 0.2, 0.7, 1.0][rng.below(5) as usize];
        let state: Vec<u32> = (0..rows * cols)
            .map(|_| {
                if rng.f32() < density {
                    OCCUPIED
                } else {
                    [FREE, UNKNOWN][rng.below(2) as usize]
                }
            })
            .collect();
        assert_eq!(
            edt::edt_sq_cpu(&state, rows, cols).unwrap(),
            edt::edt_sq_brute(&state, rows, cols).unwrap(),
            "{rows}x{cols} density {density}"
        );
    }
}

#[test]
fn edt_edge_cases() {
    assert_eq!(
        edt::edt_sq_cpu(&[FREE; 12], 3, 4).unwrap(),
        vec![NO_OBSTACLE; 12]
    );
    assert_eq!(edt::edt_sq_cpu(&[OCCUPIED; 6], 2, 3).unwrap(), vec![0; 6]);
    assert!(matches!(
        edt::edt_sq_cpu(&[0; 5], 2, 3),
        Err(Error::Shape { .. })
    ));
    assert_eq!(edt::sq_to_metres(NO_OBSTACLE, 0.1), f32::INFINITY);
    assert!((edt::sq_to_metres(25, 0.1) - 0.5).abs() < 1e-7);
}

#[test]
fn bspline_matches_scipy_fixture() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut checked = 0;
    for name in st.names() {
        let Some(case) = name
            .strip_prefix("bspline.")
            .and_then(|n| n.strip_suffix(".ctrl"))
        else {
            continue;
        };
        let ctrl: Vec<f32> = bytemuck::pod_collect_to_vec(st.tensor(name).unwrap().data());
        let want: Vec<f32> = bytemuck::pod_collect_to_vec(
            st.tensor(&format!("bspline.{case}.samples"))
                .unwrap()
                .data(),
        );
        let p = BsplineParams::new(1, (ctrl.len() / 2) as u32, (want.len() / 2) as u32);
        let got = bspline::eval_cpu(&p, &ctrl).unwrap();
        for (a, b) in got.iter().zip(&want) {
            assert!(
                (a - b).abs() <= 2e-6 * (1.0 + b.abs()),
                "{case}: {a} vs {b}"
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 3);
}

#[test]
fn bspline_de_boor_equals_basis_matrix_and_interpolates_endpoints() {
    let mut rng = Rng::fresh("bspline_basis");
    for (n, s) in [(8u32, 32u32), (4, 2), (5, 9), (11, 50)] {
        let ctrl: Vec<f32> = (0..n * 2).map(|_| rng.range(-5.0, 5.0)).collect();
        let p = BsplineParams::new(1, n, s);
        let samples = bspline::eval_cpu(&p, &ctrl).unwrap();
        let b = bspline::basis_matrix(n, s);
        for k in 0..s as usize {
            let row = &b[k * n as usize..(k + 1) * n as usize];
            let sum: f32 = row.iter().sum();
            assert!((sum - 1.0).abs() < 1e-5, "partition of unity");
            assert!(row.iter().all(|&w| w >= -1e-7), "non-negative basis");
            for d in 0..2 {
                let v: f32 = (0..n as usize).map(|i| row[i] * ctrl[2 * i + d]).sum();
                assert!(
                    (v - samples[2 * k + d]).abs() < 1e-4,
                    "B·P vs de Boor at {k}"
                );
            }
        }
        let last = (s as usize - 1) * 2;
        let lc = (n as usize - 1) * 2;
        assert!((samples[0] - ctrl[0]).abs() < 1e-6 && (samples[1] - ctrl[1]).abs() < 1e-6);
        assert!(
            (samples[last] - ctrl[lc]).abs() < 1e-5
                && (samples[last + 1] - ctrl[lc + 1]).abs() < 1e-5
        );
    }
}

#[test]
fn bspline_is_c2_and_tangent_at_start() {
    // Straight control polygon → straight curve; first derivative at u=0 is 3·(P1−P0).
    let ctrl: Vec<f32> = (0..8).flat_map(|i| [i as f32, 2.0 * i as f32]).collect();
    let p = BsplineParams::new(1, 8, 101);
    let s = bspline::eval_cpu(&p, &ctrl).unwrap();
    for q in s.chunks(2) {
        assert!((q[1] - 2.0 * q[0]).abs() < 1e-4, "collinear");
    }
    let h = 1e-3f32;
    let pts: Vec<[f32; 2]> = ctrl.chunks(2).map(|c| [c[0], c[1]]).collect();
    let d0 = bspline::de_boor(&pts, h)[0] - bspline::de_boor(&pts, 0.0)[0];
    assert!((d0 / h - 3.0).abs() < 0.01, "end tangent {}", d0 / h);
    // Second differences stay bounded across knots (C²: no kinks).
    let mut rng = Rng::fresh("bspline_c2");
    let pts: Vec<[f32; 2]> = (0..8)
        .map(|_| [rng.range(-2.0, 2.0), rng.range(-2.0, 2.0)])
        .collect();
    for knot in 1..5 {
        let u = knot as f32;
        let e = 1e-2;
        let f = |u: f32| bspline::de_boor(&pts, u)[0];
        let left = (f(u) - 2.0 * f(u - e) + f(u - 2.0 * e)) / (e * e);
        let right = (f(u + 2.0 * e) - 2.0 * f(u + e) + f(u)) / (e * e);
        assert!(
            (left - right).abs() < 0.5,
            "second derivative jumps at knot {knot}: {left} {right}"
        );
    }
    assert!(matches!(
        bspline::eval_cpu(&BsplineParams::new(1, 3, 4), &[0.0; 6]),
        Err(Error::InvalidConfig { .. })
    ));
}

#[test]
fn unprojection_matches_closed_form() {
    let cam = Camera::default();
    let i = cam.intrinsics;
    assert!((i.fx - 476.2).abs() < 1.0, "fx {}", i.fx);
    // Level camera: pixel (u, v) at depth z is x = z, y = −(u−cx)/fx·z, z = h − (v−cy)/fy·z.
    let mut rng = Rng::fresh("unproject");
    for _ in 0..100 {
        let (u, v, z) = (
            rng.range(0.0, 640.0),
            rng.range(0.0, 360.0),
            rng.range(0.1, 5.0),
        );
        let p = cam.unproject(u, v, z);
        let want = Vec3::new(z, -(u - i.cx) / i.fx * z, 0.45 - (v - i.cy) / i.fy * z);
        assert!((p - want).abs().max_element() < 1e-5, "{p} vs {want}");
        let (uv, d) = cam.project(p).unwrap();
        assert!((uv.x - u).abs() < 1e-2 && (uv.y - v).abs() < 1e-2 && (d - z).abs() < 1e-4);
    }
    // Pitched camera: a floor pixel unprojected at its rendered depth lands on z = 0.
    let cam = small_camera(160, 90, 0.25);
    let depth = render_depth(&cam, &[]);
    for v in 50..90u32 {
        let u = 80u32;
        let z = depth[(v * 160 + u) as usize];
        if z.is_finite() {
            let p = cam.unproject(u as f32 + 0.5, v as f32 + 0.5, z);
            assert!(p.z.abs() < 1e-4, "floor point height {}", p.z);
        }
    }
}

#[test]
fn wall_scene_occupies_exactly_the_wall_cells() {
    let cam = small_camera(161, 91, 0.0);
    let grid = GridSpec::default();
    let wall = Box3 {
        lo: [2.05, -10.0, 0.0],
        hi: [2.5, 10.0, 2.0],
    };
    let depth = render_depth(&cam, &[wall]);
    let cfg = GeometryConfig {
        camera: cam,
        grid,
        ..Default::default()
    };
    let out = geometry_cpu(&cfg, &depth).unwrap();
    let half = cam.intrinsics.half_fov_left().tan() * 2.05;
    for r in 0..grid.rows {
        for c in 0..grid.cols {
            let p = grid.cell_centre(r, c);
            let s = out.occupancy[(r * grid.cols + c) as usize];
            if (p.x - 2.05).abs() < 0.05 && p.y.abs() < half - 0.1 {
                assert_eq!(s, OCCUPIED, "wall cell {r},{c} at {p}");
            }
            if p.x > 2.1 {
                assert_eq!(s, UNKNOWN, "behind the wall must be unknown at {p}");
            }
            if s == OCCUPIED {
                assert!(
                    (p.x - 2.05).abs() < 0.051,
                    "only the wall is occupied, not {p}"
                );
            }
            if p.x < 1.95 && p.x > 0.9 && p.y.abs() < 0.3 {
                assert_eq!(s, FREE, "in front of the wall is free at {p}");
            }
        }
    }
    // EDT of the wall: a cell 5 rows in front of it is 0.5 m away.
    let (r, c) = grid.cell_of(1.55, 0.05).unwrap();
    assert!((out.dist[(r * grid.cols + c) as usize] - 0.5).abs() < 1e-6);
}

#[test]
fn invalid_depth_is_masked_and_far_depth_clears() {
    let cam = small_camera(65, 37, 0.0);
    let cfg = GeometryConfig {
        camera: cam,
        ..Default::default()
    };
    let (cp, gp, op) = (
        cam.params(),
        cfg.grid.params(),
        cfg.occupancy.params(cam.intrinsics.width),
    );
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -2.0, 0.01] {
        let s = occupancy_cpu(&vec![bad; 65 * 37], &cp, &gp, &op).unwrap();
        assert!(
            s.iter().all(|&x| x == UNKNOWN),
            "depth {bad} must say nothing"
        );
    }
    let s = occupancy_cpu(&vec![9.0; 65 * 37], &cp, &gp, &op).unwrap();
    assert!(s.iter().all(|&x| x != OCCUPIED));
    assert!(
        s.iter().filter(|&&x| x == FREE).count() > 200,
        "far readings clear the view"
    );
    assert!(matches!(
        occupancy_cpu(&[1.0; 7], &cp, &gp, &op),
        Err(Error::Shape { .. })
    ));
}

#[test]
fn ray_ground_closed_form_and_clamps() {
    let cam = Camera::default();
    let grid = GridSpec::default();
    let i = cam.intrinsics;
    // Below the principal point: ground at distance h·fy/(v−cy), straight ahead.
    for v in [230.0f32, 250.0, 359.0] {
        let (p, f) = cam.ray_ground(i.cx, v, &grid, 6.4);
        assert!(f.is_direct_hit());
        assert!((p.x - 0.45 * i.fy / (v - i.cy)).abs() < 1e-4 && p.y.abs() < 1e-6);
    }
    // Horizon and above: clamped along the bearing, then into the window.
    let (p, f) = cam.ray_ground(i.cx, 100.0, &grid, 6.4);
    assert_eq!(
        f.0,
        GroundFlags::CLAMPED_RANGE | GroundFlags::CLIPPED_WINDOW
    );
    assert!(p.x < 6.4 && p.x > 6.39 && p.y.abs() < 1e-6);
    // Far left pixel near the horizon: bearing kept, point inside the window.
    let (p, f) = cam.ray_ground(0.5, 181.0, &grid, 6.4);
    assert!(f.0 & GroundFlags::CLIPPED_WINDOW != 0);
    let bearing = p.y.atan2(p.x);
    assert!((bearing - ((i.cx - 0.5) / i.fx).atan()).abs() < 1e-3);
    assert!(grid.cell_of(p.x, p.y).is_some());
}

#[test]
fn costmap_ramp_and_obstacle_term() {
    let cam = Camera::default();
    let grid = GridSpec::default();
    let p = tinynav::geometry::CostmapConfig::default().params(&cam);
    let half = cam.intrinsics.half_fov_left();
    assert_eq!(bearing_ramp(&p, 3.0, 0.0), 0.0);
    let at = |deg: f32| {
        let b = half + deg.to_radians();
        bearing_ramp(&p, b.cos(), b.sin())
    };
    assert!(at(-1.0) == 0.0 && (at(10.0) - 0.5).abs() < 1e-4 && at(25.0) == 1.0);
    assert_eq!(
        bearing_ramp(&p, -1.0, 0.0),
        1.0,
        "behind the robot costs fully"
    );
    let mut dist = vec![f32::INFINITY; grid.cells()];
    let (r, c) = grid.cell_of(3.0, 0.0).unwrap();
    dist[(r * 64 + c) as usize] = 0.0;
    dist[(r * 64 + c + 1) as usize] = 0.3;
    let cost = costmap_cpu(&dist, &grid, &p).unwrap();
    assert_eq!(cost[(r * 64 + c) as usize], 1.0);
    assert!((cost[(r * 64 + c + 1) as usize] - (-1.0f32).exp()).abs() < 1e-6);
    assert!(matches!(
        costmap_cpu(&dist[1..], &grid, &p),
        Err(Error::Shape { .. })
    ));
}

#[test]
fn critic_rejects_and_prefers_clearance() {
    let grid = GridSpec::default();
    let g = grid.params();
    let mut state = vec![FREE; grid.cells()];
    let (r, c) = grid.cell_of(2.0, 0.0).unwrap();
    state[(r * 64 + c) as usize] = OCCUPIED;
    let sq = edt::edt_sq_cpu(&state, 64, 64).unwrap();
    let dist: Vec<f32> = sq.iter().map(|&s| edt::sq_to_metres(s, 0.1)).collect();
    let line = |y: f32| {
        (0..16)
            .flat_map(move |k| [k as f32 * 0.25, y])
            .collect::<Vec<f32>>()
    };
    let samples: Vec<f32> = [line(0.0), line(0.5), line(1.5)].concat();
    let p = CriticParams::new(3, 16, 1.0 / 0.3, 0.0);
    let out = critic::critic_cpu(&p, &g, &samples, &dist, &state).unwrap();
    assert!(out.scores[0].is_infinite(), "straight through the obstacle");
    assert!(out.scores[2] < out.scores[1], "more clearance scores lower");
    assert_eq!(out.best, Some(2));
    // With a clearance, a candidate passing within it of an obstacle is rejected as well.
    let near = critic::critic_cpu(
        &CriticParams::new(3, 16, 1.0 / 0.3, 1e9),
        &g,
        &samples,
        &dist,
        &state,
    )
    .unwrap();
    assert_eq!(
        near.best, None,
        "every candidate comes closer to the obstacle than it starts (the clearance then \
         relaxes to the start's distance, no further)"
    );
    let p1 = CriticParams::new(1, 16, 1.0 / 0.3, 0.0);
    let all_bad = critic::critic_cpu(&p1, &g, &line(0.0), &dist, &state).unwrap();
    assert_eq!(all_bad.best, None, "all rejected → no plan");
    assert_eq!(
        critic::argmin(&[2.0, 1.0, 1.0, f32::INFINITY]),
        Some(1),
        "ties to the lowest index"
    );
}

#[test]
fn configs_are_validated() {
    let mut c = GeometryConfig::default();
    c.camera.intrinsics.fx = -1.0;
    assert!(matches!(c.validate(), Err(Error::InvalidConfig { .. })));
    let mut c = GeometryConfig::default();
    c.grid.rows = 0;
    assert!(matches!(c.validate(), Err(Error::InvalidConfig { .. })));
    let mut c = GeometryConfig::default();
    c.occupancy.min_height = 2.0;
    assert!(matches!(c.validate(), Err(Error::InvalidConfig { .. })));
    let mut c = GeometryConfig::default();
    c.costmap.lambda_d = 0.0;
    assert!(matches!(c.validate(), Err(Error::InvalidConfig { .. })));
    let mut c = GeometryConfig::default();
    c.occupancy.bin_px = 0;
    assert!(matches!(
        geometry_cpu(&c, &[]),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(GeometryConfig::default().validate().is_ok());
}

/// `min_points`: one stray obstacle point (a noisy floor pixel) makes an obstacle cell only when
/// a single point is enough; a real obstacle (many points per cell) survives the filter.
#[test]
fn occupancy_min_points_filters_isolated_points() {
    use tinynav::geometry::occupancy::OccupancyConfig;
    use tinynav::geometry::synthetic::{Box3, render_depth};
    let cam = Camera::default();
    let floor = render_depth(&cam, &[]);
    let w = cam.intrinsics.width as usize;
    // A pixel below the horizon, pulled 30 % closer: 0.45 · 0.3 = 13.5 cm above the floor.
    let mut depth = floor.clone();
    let k = 300 * w + 200;
    assert!(floor[k].is_finite() && floor[k] < 5.0);
    depth[k] *= 0.7;
    let occ = |d: &[f32], min_points: u32| {
        let cfg = GeometryConfig {
            occupancy: OccupancyConfig {
                min_points,
                ..Default::default()
            },
            ..Default::default()
        };
        geometry_cpu(&cfg, d).unwrap().occupancy
    };
    let count = |s: &[u32]| s.iter().filter(|&&x| x == OCCUPIED).count();
    assert_eq!(count(&occ(&floor, 1)), 0);
    assert_eq!(
        count(&occ(&depth, 1)),
        1,
        "one point is an obstacle with min_points 1"
    );
    assert_eq!(count(&occ(&depth, 2)), 0, "and noise with min_points 2");
    let wall = render_depth(
        &cam,
        &[Box3 {
            lo: [2.0, -0.5, 0.0],
            hi: [2.2, 0.5, 0.6],
        }],
    );
    assert!(count(&occ(&wall, 4)) >= 8, "a real obstacle survives");
    let bad = GeometryConfig {
        occupancy: OccupancyConfig {
            min_points: 0,
            ..Default::default()
        },
        ..Default::default()
    };
    assert!(geometry_cpu(&bad, &floor).is_err());
}

#[test]
fn depth_median_matches_scipy_fixture() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut checked = 0;
    for name in st.names() {
        let Some(case) = name
            .strip_prefix("median.")
            .and_then(|n| n.strip_suffix(".depth"))
        else {
            continue;
        };
        let t = st.tensor(name).unwrap();
        let (h, w) = (t.shape()[0] as u32, t.shape()[1] as u32);
        let depth = f32s(&st, name);
        let want = f32s(&st, &format!("median.{case}.out"));
        let cam = small_camera(w, h, 0.0).params();
        let got = depth_filter::median3_cpu(&depth, &cam).unwrap();
        // The median of an even count is (a + b) / 2: exact in f32 up to the final rounding,
        // which numpy's f64 mean then f32 cast does the same way — so equality is expected.
        assert_eq!(got, want, "median case {case} ({h}x{w})");
        checked += 1;
    }
    assert_eq!(checked, 5);
}

#[test]
fn depth_median_removes_floor_outliers_and_keeps_obstacles() {
    // A floor seen by the default camera, with 2 % of its pixels pulled 30 % closer (each would be
    // an obstacle ~13 cm above the floor), and a box: with the median the outliers are gone and
    // the box is still there.
    let cam = Camera::default();
    let boxes = [tinynav::geometry::synthetic::Box3 {
        lo: [2.0, -0.4, 0.0],
        hi: [2.3, 0.4, 0.5],
    }];
    let clean = tinynav::geometry::synthetic::render_depth(&cam, &boxes);
    let mut rng = Rng::fresh("median_outliers");
    let mut noisy = clean.clone();
    for d in noisy.iter_mut() {
        if d.is_finite() && rng.f32() < 0.02 {
            *d *= 0.7;
        }
    }
    let occupied = |depth: &[f32], filter| {
        let cfg = GeometryConfig {
            depth_filter: filter,
            ..Default::default()
        };
        let g = geometry_cpu(&cfg, depth).unwrap();
        let n = g.occupancy.iter().filter(|&&s| s == OCCUPIED).count();
        let far = (0..g.occupancy.len())
            .filter(|&i| g.occupancy[i] == OCCUPIED)
            .filter(|&i| {
                let gs = cfg.grid;
                let p = gs.cell_centre(i as u32 / gs.cols, i as u32 % gs.cols);
                !(p.x > 1.9 && p.x < 2.4 && p.y.abs() < 0.5)
            })
            .count();
        (n, far)
    };
    let (box_clean, stray_clean) = occupied(&clean, DepthFilter::None);
    let (_, stray_noisy) = occupied(&noisy, DepthFilter::None);
    let (box_median, stray_median) = occupied(&noisy, DepthFilter::Median3);
    assert_eq!(stray_clean, 0);
    assert!(
        stray_noisy > 20,
        "the outliers make obstacles: {stray_noisy}"
    );
    println!("stray cells: clean {stray_clean}, noisy {stray_noisy}, median {stray_median}");
    // A window with 5 outliers of 9 still passes one (~1e-7 per interior pixel; on the border
    // rows, repeated by the clamp, ~1e-4): a handful of cells at most, against hundreds.
    assert!(
        stray_median <= 6,
        "the median removes them: {stray_median} left"
    );
    assert!(
        box_median + 2 >= box_clean,
        "the box stays: {box_median} vs {box_clean} cells"
    );
    // Wrong size: a typed error, not a panic.
    let small = small_camera(5, 4, 0.0).params();
    assert!(matches!(
        depth_filter::median3_cpu(&[1.0; 19], &small),
        Err(Error::Shape { .. })
    ));
}

/// A wall cell row beside a straight 8-point curve: the refinement moves the curve out to the
/// clearance (min sampled EDT ≥ clearance − 2 cm), keeps its end points, leaves a curve that
/// already clears (and every curve on a grid without obstacles) bit-identical, skips a
/// non-finite candidate, and refuses bad shapes.
#[test]
fn refine_pushes_candidates_to_the_clearance() {
    use tinynav::geometry::refine::{self, RefineParams};
    let grid = GridSpec {
        rows: 40,
        cols: 31,
        resolution: 0.1,
        x_min: 0.0,
        y_min: -1.55,
    };
    let g = grid.params();
    // A wall along x at y ≈ −0.3 m (cells from x = 0.5 to 3.5 m).
    let state: Vec<u32> = (0..grid.cells() as u32)
        .map(|i| {
            let p = grid.cell_centre(i / grid.cols, i % grid.cols);
            if (p.y + 0.3).abs() < 0.05 && p.x > 0.5 && p.x < 3.5 {
                OCCUPIED
            } else {
                FREE
            }
        })
        .collect();
    let dist = edt::edt_cpu(&grid, &state).unwrap().dist;
    let (nk, ns) = (8u32, 32u32);
    let basis = bspline::basis_matrix(nk, ns);
    let line = |y_end: f32| -> Vec<f32> {
        bspline::GREVILLE_8
            .iter()
            .flat_map(|&a| [4.0 * a, y_end * a])
            .collect()
    };
    // Candidate 0 runs along y = −0.2 (0.1 m beside the wall), 1 heads left away from it,
    // 2 is not finite.
    let mut ctrl: Vec<f32> = [line(0.0), line(2.0), line(0.0)].concat();
    for k in 0..8 {
        ctrl[2 * k + 1] = -0.2;
    }
    ctrl[2 * 8 + 2 * 8 + 5] = f32::NAN;
    let before = ctrl.clone();
    let clearance = 0.35;
    let p = RefineParams::new(3, nk, ns, 20, clearance);
    refine::refine_cpu(&p, &g, &basis, &dist, &mut ctrl).unwrap();
    let min_d = |c: &[f32]| {
        let pts = bspline::eval_cpu(&BsplineParams::new(1, nk, 64), c).unwrap();
        pts.chunks_exact(2)
            .filter(|q| q[0] > 0.6 && q[0] < 3.4) // beside the wall, away from the pinned ends
            .map(|q| refine::distance_and_gradient(&g, &dist, q[0], q[1]).unwrap()[0])
            .fold(f32::INFINITY, f32::min)
    };
    let (d0, d1) = (min_d(&before[..16]), min_d(&ctrl[..16]));
    eprintln!("grazing candidate: min EDT {d0:.3} → {d1:.3} m (clearance {clearance})");
    assert!(d0 < 0.15, "the test's candidate grazes: {d0}");
    assert!(d1 >= clearance - 0.02, "refined to {d1}");
    assert!(ctrl[7] > before[7] + 0.1, "pushed away from the wall (+y)");
    assert_eq!(&ctrl[..2], &before[..2], "start pinned");
    assert_eq!(&ctrl[14..16], &before[14..16], "end pinned");
    assert_eq!(
        &ctrl[16..32],
        &before[16..32],
        "a clear candidate is untouched"
    );
    assert!(
        ctrl[32..]
            .iter()
            .zip(&before[32..])
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    // No obstacle anywhere: nothing moves.
    let free = edt::edt_cpu(&grid, &vec![FREE; grid.cells()]).unwrap().dist;
    let mut c2 = before.clone();
    refine::refine_cpu(&p, &g, &basis, &free, &mut c2).unwrap();
    assert!(
        c2.iter()
            .zip(&before)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    // Bad shapes are typed errors.
    assert!(refine::refine_cpu(&p, &g, &basis[1..], &dist, &mut ctrl.clone()).is_err());
    assert!(refine::refine_cpu(&p, &g, &basis, &dist[1..], &mut ctrl.clone()).is_err());
    assert!(refine::refine_cpu(&p, &g, &basis, &dist, &mut ctrl[1..].to_vec()).is_err());
    let big = RefineParams::new(1, 17, ns, 1, 0.3);
    let b17 = bspline::basis_matrix(17, ns);
    assert!(refine::refine_cpu(&big, &g, &b17, &dist, &mut [0.0; 34]).is_err());
}

/// The distance gradient is the derivative of the bilinear distance it comes with (central
/// differences inside cells, on random grids and points).
#[test]
fn refine_distance_gradient_matches_finite_differences() {
    use tinynav::geometry::refine::distance_and_gradient;
    let mut rng = Rng::fresh("refine_grad");
    let grid = GridSpec {
        rows: 27,
        cols: 33,
        resolution: 0.1,
        x_min: 0.0,
        y_min: -1.65,
    };
    let g = grid.params();
    let state: Vec<u32> = (0..grid.cells())
        .map(|_| if rng.f32() < 0.03 { OCCUPIED } else { FREE })
        .collect();
    let dist = edt::edt_cpu(&grid, &state).unwrap().dist;
    let h = 1e-3f32;
    let mut checked = 0;
    for _ in 0..400 {
        let (x, y) = (rng.range(0.1, 2.6), rng.range(-1.55, 1.55));
        // Skip points within h of a cell-centre line (the bilinear patch changes there).
        let near = |v: f32| (v - v.round()).abs() < 0.02;
        if near((g.x_max - x) / g.res - 0.5) || near((g.y_max - y) / g.res - 0.5) {
            continue;
        }
        let [_, gx, gy] = distance_and_gradient(&g, &dist, x, y).unwrap();
        let d = |x: f32, y: f32| distance_and_gradient(&g, &dist, x, y).unwrap()[0];
        let fx = (d(x + h, y) - d(x - h, y)) / (2.0 * h);
        let fy = (d(x, y + h) - d(x, y - h)) / (2.0 * h);
        assert!(
            (fx - gx).abs() < 2e-2 && (fy - gy).abs() < 2e-2,
            "({x},{y}): {gx},{gy} vs {fx},{fy}"
        );
        checked += 1;
    }
    assert!(checked > 200);
}

/// The critic on the costmap (`view_cost`): two candidates equally far from every obstacle, one
/// inside the camera's view and one leaving it — the plain critic scores them alike, the view cost
/// prefers the one in view (A*'s cost on `C`); without the costmap it is a shape error.
#[test]
fn critic_view_cost_prefers_candidates_in_view() {
    let cfg = GeometryConfig::default();
    let grid = cfg.grid;
    let g = grid.params();
    let n = grid.cells();
    let state = vec![FREE; n];
    let dist = vec![f32::INFINITY; n];
    let cost = costmap_cpu(&dist, &grid, &cfg.costmap.params(&cfg.camera)).unwrap();
    let line = |bearing: f32| -> Vec<f32> {
        (0..16)
            .flat_map(|k| {
                let r = 3.0 * k as f32 / 15.0;
                [r * bearing.cos(), r * bearing.sin()]
            })
            .collect()
    };
    let samples = [line(0.0), line(1.2)].concat(); // straight ahead, 69° left (out of view)
    let plain = CriticParams::new(2, 16, 1.0 / 0.3, 0.0);
    let a = critic::critic_cpu(&plain, &g, &samples, &dist, &state).unwrap();
    assert_eq!(
        a.scores[0], a.scores[1],
        "no obstacle: the plain critic cannot tell them apart"
    );
    let vc = plain.with_view_cost(true);
    let b = critic::critic_cpu_on(&vc, &g, &samples, &dist, &state, Some(&cost)).unwrap();
    assert!(b.scores[1] > b.scores[0] + 0.3, "{:?}", b.scores);
    assert_eq!(b.best, Some(0));
    assert!(critic::critic_cpu_on(&vc, &g, &samples, &dist, &state, None).is_err());
    assert!(critic::critic_cpu_on(&vc, &g, &samples, &dist, &state, Some(&cost[1..])).is_err());
}
