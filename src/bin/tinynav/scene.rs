//! `tinynav scene` (a generated scene from above, a camera view) and `tinynav chart` (SR per
//! family of eval runs).

use std::path::PathBuf;
use std::time::Instant;

use tinynav::sim::draw::Canvas;
use tinynav::sim::gridplan::TrueMap;
use tinynav::sim::render::Renderer;
use tinynav::sim::robot::RobotSpec;
use tinynav::sim::{Episode, Family, Scene};
use tinynav::{Error, Result};

use crate::{io_err, png_scale};

/// Generate a scene and draw it from above (and optionally render a camera view).
#[derive(clap::Args)]
pub(crate) struct SceneArgs {
    /// home, commercial, cluttered-easy or cluttered-hard.
    #[arg(long, default_value = "home")]
    family: String,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Top-down PNG.
    #[arg(long)]
    png: PathBuf,
    /// Also render the camera view of the first episode's start (RGB PNG beside depth).
    #[arg(long)]
    view: Option<PathBuf>,
}

/// Runs `tinynav scene`.
pub(crate) fn scene(a: SceneArgs) -> Result<()> {
    let SceneArgs {
        family,
        seed,
        png,
        view,
    } = a;
    let fam = Family::parse(&family)?;
    let scene = Scene::generate(fam, seed);
    let spec = RobotSpec::default();
    let map = TrueMap::new(&scene, tinynav::sim::bench::MAP_RES);
    let mut c = Canvas::scene(&scene, png_scale(&scene));
    let ep = Episode::sample(&scene, &map, 0, fam.goal_range(), &spec);
    if let Some(e) = &ep {
        c.polyline(&e.reference, [40, 170, 60]);
        c.disc(glam::Vec2::new(e.start.x, e.start.y), 0.25, [40, 80, 220]);
        c.disc(e.goal, 0.15, [220, 30, 30]);
    }
    c.save(&png)?;
    out!(
        "{} scene, seed {seed}: {:.1} × {:.1} m, {} obstacles → {}",
        fam.name(),
        scene.max.x - scene.min.x,
        scene.max.y - scene.min.y,
        scene.obstacles.len(),
        png.display()
    );
    if let (Some(view), Some(e)) = (view, ep) {
        let cam = tinynav::geometry::Camera::default();
        let r = Renderer::new(cam);
        let t0 = Instant::now();
        let f = r.render(&scene, e.start.into());
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        let mut img = image::RgbImage::new(2 * w, h);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                img.put_pixel(
                    x,
                    y,
                    image::Rgb([f.rgb[3 * i], f.rgb[3 * i + 1], f.rgb[3 * i + 2]]),
                );
                let d = f.depth[i];
                let g = if d.is_finite() {
                    (255.0 * (1.0 - (d / 10.0).min(1.0))) as u8
                } else {
                    0
                };
                img.put_pixel(w + x, y, image::Rgb([g, g, g]));
            }
        }
        img.save(&view)?;
        out!(
            "camera view at the first episode's start ({ms:.1} ms) → {}",
            view.display()
        );
    }
    Ok(())
}

/// A grouped bar chart (SVG) of SR per family from `eval` output folders.
#[derive(clap::Args)]
pub(crate) struct ChartArgs {
    /// `eval --out` folders (each with results.json), one bar series each.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// SVG file to write.
    #[arg(long)]
    out: PathBuf,
    /// Chart title.
    #[arg(long, default_value = "Success rate per family")]
    title: String,
}

/// Runs `tinynav chart`.
pub(crate) fn chart(a: ChartArgs) -> Result<()> {
    let ChartArgs { runs, out, title } = a;
    let mut series = Vec::new();
    let mut groups: Vec<String> = Vec::new();
    for dir in &runs {
        let path = dir.join("results.json");
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let r: tinynav::sim::SuiteReport =
            serde_json::from_str(&text).map_err(|e| Error::InvalidInput {
                what: "eval results.json",
                reason: format!("{}: {e}", path.display()),
            })?;
        let mut names: Vec<String> = r
            .families
            .iter()
            .map(|(f, _)| f.name().to_string())
            .collect();
        names.push("overall".into());
        if groups.is_empty() {
            groups = names;
        } else if groups != names {
            return Err(Error::config(
                "chart",
                format!("{} has other families than the first run", dir.display()),
            ));
        }
        let mut vals: Vec<f32> = r.families.iter().map(|(_, m)| m.sr).collect();
        vals.push(r.overall.sr);
        // The suite in the legend too: the same planner on two suites is two series.
        series.push((format!("{} — {}", r.planner, r.suite), vals));
    }
    let svg = tinynav::sim::draw::bar_chart_svg(&title, "SR %", &groups, &series)?;
    std::fs::write(&out, svg).map_err(io_err(&out))?;
    out!("wrote {}", out.display());
    Ok(())
}
