//! Top-down pictures of scenes and episodes (PNG): obstacles (low ones in orange), the
//! reference path (green), the robot's path (blue), contact onsets (red; hard ones larger),
//! start (blue disc) and goal (red disc with the success radius).

use glam::Vec2;

use crate::error::{Error, Result};
use crate::sim::bench::{EpisodeResult, PlannerOutput};
use crate::sim::scene::{Kind, Scene};

/// An RGB canvas over a scene's area.
pub struct Canvas {
    /// Pixels per metre.
    pub scale: f32,
    origin: Vec2,
    w: u32,
    h: u32,
    img: image::RgbImage,
}

impl Canvas {
    /// Draws the scene's floor and obstacles at `scale` px/m.
    pub fn scene(scene: &Scene, scale: f32) -> Self {
        let origin = scene.min - Vec2::splat(0.5);
        let ext = scene.max - scene.min + Vec2::splat(1.0);
        let (w, h) = ((ext.x * scale) as u32, (ext.y * scale) as u32);
        let mut img = image::RgbImage::new(w, h);
        for py in 0..h {
            for px in 0..w {
                let p = origin + Vec2::new(px as f32 + 0.5, (h - 1 - py) as f32 + 0.5) / scale;
                let c = match scene.nearest(p) {
                    Some((d, i)) if d <= 0.0 => match scene.obstacles[i].kind {
                        Kind::Low => [230, 150, 60],
                        Kind::Wall => [70, 70, 75],
                        _ => [120, 120, 128],
                    },
                    _ => [245, 245, 240],
                };
                img.put_pixel(px, py, image::Rgb(c));
            }
        }
        Self {
            scale,
            origin,
            w,
            h,
            img,
        }
    }

    fn px(&self, p: Vec2) -> (f32, f32) {
        let q = (p - self.origin) * self.scale;
        (q.x, self.h as f32 - q.y)
    }

    /// A filled disc of `r` metres (at least 1.5 px).
    pub fn disc(&mut self, c: Vec2, r: f32, col: [u8; 3]) {
        let (cx, cy) = self.px(c);
        let rp = (r * self.scale).max(1.5);
        let (x0, x1) = (
            (cx - rp).floor().max(0.0) as u32,
            ((cx + rp).ceil() as u32).min(self.w),
        );
        let (y0, y1) = (
            (cy - rp).floor().max(0.0) as u32,
            ((cy + rp).ceil() as u32).min(self.h),
        );
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
                if dx * dx + dy * dy <= rp * rp {
                    self.img.put_pixel(x, y, image::Rgb(col));
                }
            }
        }
    }

    /// A ring of `r` metres.
    pub fn ring(&mut self, c: Vec2, r: f32, col: [u8; 3]) {
        let n = ((r * self.scale * 6.0) as usize).max(16);
        let pts: Vec<Vec2> = (0..=n)
            .map(|k| {
                let a = k as f32 / n as f32 * std::f32::consts::TAU;
                c + Vec2::new(a.cos(), a.sin()) * r
            })
            .collect();
        self.polyline(&pts, col);
    }

    /// A 1-px polyline.
    pub fn polyline(&mut self, pts: &[Vec2], col: [u8; 3]) {
        for w in pts.windows(2) {
            let (a, b) = (self.px(w[0]), self.px(w[1]));
            let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for k in 0..=n {
                let t = k as f32 / n as f32;
                let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                if x >= 0.0 && y >= 0.0 && (x as u32) < self.w && (y as u32) < self.h {
                    self.img.put_pixel(x as u32, y as u32, image::Rgb(col));
                }
            }
        }
    }

    /// Overlays an episode.
    pub fn episode(&mut self, r: &EpisodeResult, success_radius: f32) {
        let e = &r.episode;
        self.polyline(&e.reference, [40, 170, 60]);
        self.polyline(&r.robot_path, [40, 80, 220]);
        for c in &r.contacts {
            self.disc(c.at, if c.hard { 0.15 } else { 0.08 }, [220, 30, 30]);
        }
        self.disc(Vec2::new(e.start.x, e.start.y), 0.25, [40, 80, 220]);
        self.disc(e.goal, 0.15, [220, 30, 30]);
        self.ring(e.goal, success_radius, [220, 30, 30]);
    }

    /// Overlays every recorded replanning step ([`EpisodeResult::plans`]) under the driven path:
    /// candidates faint (rejected ones fainter), the chosen trajectory in purple, the local goal
    /// as a small dark-yellow disc and a "rotate in place" step as a purple ring.
    pub fn plans(&mut self, r: &EpisodeResult) {
        for p in &r.plans {
            if let Some(d) = &p.detail {
                for (k, c) in d.candidates.iter().enumerate() {
                    let rejected = d.rejected.get(k).copied().unwrap_or(false);
                    self.polyline(
                        c,
                        if rejected {
                            [235, 215, 215]
                        } else {
                            [200, 200, 225]
                        },
                    );
                }
            }
        }
        for p in &r.plans {
            let at = Vec2::new(p.pose.x, p.pose.y);
            match &p.output {
                PlannerOutput::Trajectory(t) => {
                    let pts: Vec<Vec2> = std::iter::once(at).chain(t.iter().copied()).collect();
                    self.polyline(&pts, [150, 40, 170]);
                }
                _ => self.ring(at, 0.12, [150, 40, 170]),
            }
            if let Some(g) = p.detail.as_ref().and_then(|d| d.local_goal) {
                self.disc(g, 0.04, [170, 140, 0]);
            }
        }
    }

    /// Writes the PNG.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        self.img.save(path).map_err(|e| Error::Io {
            path: path.display().to_string(),
            source: std::io::Error::other(e.to_string()),
        })
    }

    /// The image.
    pub fn image(&self) -> &image::RgbImage {
        &self.img
    }
}

/// A grouped bar chart as SVG text (no font or plotting dependency: the viewer renders the
/// labels): one group per entry of `groups`, one bar per series in each, values in `0..=max`.
pub fn bar_chart_svg(
    title: &str,
    unit: &str,
    groups: &[String],
    series: &[(String, Vec<f32>)],
) -> String {
    const COLOURS: [&str; 8] = [
        "#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3", "#8c8c8c",
    ];
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let max = series
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0f32, f32::max)
        .max(1e-6);
    let top = if max <= 100.0 && max > 50.0 {
        100.0
    } else {
        max * 1.1
    };
    let (left, right, upper, lower) = (60.0f32, 20.0f32, 40.0f32, 60.0f32);
    let bar = 14.0f32;
    let group_w = bar * series.len() as f32 + 24.0;
    let plot_h = 260.0f32;
    let legend_h = 18.0 * series.len() as f32;
    let w = left + right + group_w * groups.len() as f32;
    let h = upper + plot_h + lower + legend_h;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" \
         font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{:.0}\" y=\"22\" font-size=\"15\" text-anchor=\"middle\">{}</text>\n",
        w / 2.0,
        esc(title)
    );
    let y_of = |v: f32| upper + plot_h * (1.0 - (v / top).clamp(0.0, 1.0));
    for k in 0..=5 {
        let v = top * k as f32 / 5.0;
        let y = y_of(v);
        s += &format!(
            "<line x1=\"{left}\" x2=\"{:.0}\" y1=\"{y:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>\
             <text x=\"{:.0}\" y=\"{:.1}\" text-anchor=\"end\">{v:.0}</text>\n",
            w - right,
            left - 6.0,
            y + 4.0
        );
    }
    s += &format!(
        "<text x=\"14\" y=\"{:.0}\" transform=\"rotate(-90 14 {:.0})\" text-anchor=\"middle\">{}</text>\n",
        upper + plot_h / 2.0,
        upper + plot_h / 2.0,
        esc(unit)
    );
    for (g, name) in groups.iter().enumerate() {
        let x0 = left + g as f32 * group_w + 12.0;
        for (k, (_, vals)) in series.iter().enumerate() {
            let v = vals.get(g).copied().unwrap_or(f32::NAN);
            if !v.is_finite() {
                continue;
            }
            let (x, y) = (x0 + k as f32 * bar, y_of(v));
            s += &format!(
                "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\">\
                 <title>{}: {v:.1}</title></rect>\n",
                bar - 2.0,
                upper + plot_h - y,
                COLOURS[k % COLOURS.len()],
                esc(&series[k].0)
            );
        }
        s += &format!(
            "<text x=\"{:.1}\" y=\"{:.0}\" text-anchor=\"middle\">{}</text>\n",
            x0 + bar * series.len() as f32 / 2.0,
            upper + plot_h + 18.0,
            esc(name)
        );
    }
    for (k, (name, _)) in series.iter().enumerate() {
        let y = upper + plot_h + lower - 10.0 + 18.0 * k as f32;
        s += &format!(
            "<rect x=\"{left}\" y=\"{:.0}\" width=\"12\" height=\"12\" fill=\"{}\"/>\
             <text x=\"{:.0}\" y=\"{:.0}\">{}</text>\n",
            y - 10.0,
            COLOURS[k % COLOURS.len()],
            left + 18.0,
            y,
            esc(name)
        );
    }
    s + "</svg>\n"
}
