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

/// A grouped bar chart as SVG text, drawn with plotters' SVG backend (no font dependency: the
/// viewer renders the labels): one group per entry of `groups`, one bar per series in each,
/// values from 0 (a non-finite value draws no bar); the y axis ends at 100 for percentages.
pub fn bar_chart_svg(
    title: &str,
    unit: &str,
    groups: &[String],
    series: &[(String, Vec<f32>)],
) -> Result<String> {
    use plotters::prelude::*;
    const COLOURS: [RGBColor; 8] = [
        RGBColor(0x4c, 0x72, 0xb0),
        RGBColor(0xdd, 0x84, 0x52),
        RGBColor(0x55, 0xa8, 0x68),
        RGBColor(0xc4, 0x4e, 0x52),
        RGBColor(0x81, 0x72, 0xb3),
        RGBColor(0x93, 0x78, 0x60),
        RGBColor(0xda, 0x8b, 0xc3),
        RGBColor(0x8c, 0x8c, 0x8c),
    ];
    let plot = |e: &dyn std::fmt::Display| Error::InvalidInput {
        what: "bar chart",
        reason: e.to_string(),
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
    let n = groups.len().max(1);
    let k = series.len().max(1);
    // Bars ≥ 14 px wide and room for a group's label; a legend line per series below, as wide
    // as its longest name (~7 px a character at 12 px).
    let longest = |names: &mut dyn Iterator<Item = &String>| {
        names.map(|s| s.chars().count()).max().unwrap_or(0) as u32
    };
    let group_w = (14 * k as u32 + 24).max(7 * longest(&mut groups.iter()) + 16);
    let legend_w = 90 + 7 * longest(&mut series.iter().map(|(s, _)| s));
    let (w, h) = ((80 + group_w * n as u32).max(legend_w), 360 + 18 * k as u32);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot(&e))?;
        let (chart_area, legend_area) = root.split_vertically(330);
        let mut chart = ChartBuilder::on(&chart_area)
            .caption(title, ("sans-serif", 15))
            .margin(10)
            .x_label_area_size(28)
            .y_label_area_size(44)
            .build_cartesian_2d(0f32..n as f32, 0f32..top)
            .map_err(|e| plot(&e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_x_axis()
            .y_desc(unit)
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .max_light_lines(0)
            .draw()
            .map_err(|e| plot(&e))?;
        let bar = 0.8 / k as f32;
        for (s, (_, vals)) in series.iter().enumerate() {
            let colour = COLOURS[s % COLOURS.len()];
            chart
                .draw_series(
                    vals.iter()
                        .take(n)
                        .enumerate()
                        .filter(|(_, v)| v.is_finite())
                        .map(|(g, &v)| {
                            let x0 = g as f32 + 0.1 + s as f32 * bar;
                            Rectangle::new(
                                [(x0, 0.0), (x0 + bar * 0.9, v.min(top))],
                                colour.filled(),
                            )
                        }),
                )
                .map_err(|e| plot(&e))?;
        }
        let label = ("sans-serif", 12).into_text_style(&root);
        chart
            .draw_series(groups.iter().enumerate().map(|(g, name)| {
                EmptyElement::at((g as f32 + 0.5, 0.0))
                    + Text::new(
                        name.clone(),
                        (0, 6),
                        label.pos(plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Top,
                        )),
                    )
            }))
            .map_err(|e| plot(&e))?;
        // The legend: a swatch and the series' name per line.
        for (s, (name, _)) in series.iter().enumerate() {
            let y = 18 * s as i32 + 8;
            let colour = COLOURS[s % COLOURS.len()];
            legend_area
                .draw(&Rectangle::new([(54, y), (66, y + 12)], colour.filled()))
                .map_err(|e| plot(&e))?;
            legend_area
                .draw(&Text::new(name.clone(), (72, y), label.clone()))
                .map_err(|e| plot(&e))?;
        }
        root.present().map_err(|e| plot(&e))?;
    }
    Ok(svg)
}
