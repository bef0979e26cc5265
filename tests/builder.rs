//! `Navigator::builder()`: finds the shipped heads, refuses heads trained on another encoder
//! unless told, and warms up so the next plan equals a fresh navigator's.

use glam::Vec2;
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::{Error, Navigator, NavigatorConfig};

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

#[test]
fn builder_checks_the_encoder_and_warm_up_changes_no_plan() {
    // The shipped heads were trained on stand-in seed 0: seed 1 is another encoder.
    let e = Navigator::builder()
        .standin_encoder(1)
        .warm_up(false)
        .build()
        .err()
        .expect("mismatched heads refused");
    assert!(
        matches!(&e, Error::InvalidConfig { field: "heads", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("standin-vits14-seed1"), "{e}");
    Navigator::builder()
        .standin_encoder(1)
        .allow_encoder_mismatch()
        .warm_up(false)
        .build()
        .expect("the explicit override builds");
    // Missing heads: an I/O error naming the file.
    let e = Navigator::builder()
        .heads("/nonexistent/heads.safetensors")
        .warm_up(false)
        .build()
        .err()
        .unwrap();
    assert!(e.to_string().contains("/nonexistent/heads"), "{e}");

    let cam = NavigatorConfig::default().geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let goal = Vec2::new(6.0, 1.0);
    let heads = format!("{FIX}heads_random.safetensors");
    let builder = Navigator::builder().heads(&heads).allow_encoder_mismatch();
    let mut cold = builder.clone().warm_up(false).build().unwrap();
    let mut warm = builder.build().unwrap();
    for _ in 0..2 {
        let a = cold.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
        let b = warm.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
        assert_eq!(
            a.trajectory, b.trajectory,
            "warm-up leaves no trace in the plans"
        );
        assert_eq!(a.scores, b.scores);
        // The default plan is lean: no grids, no candidates, and asking says how to get them.
        assert!(a.detail.is_none());
        let e = a.detail().unwrap_err().to_string();
        assert!(e.contains("plan_detail"), "{e}");
    }
}
