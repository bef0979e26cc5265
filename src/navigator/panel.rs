//! A picture of one plan for people (the demo, `tinynav replay --out`): what the navigator saw,
//! the BEV maps it built and the trajectories it weighed.

use glam::Vec2;
use image::{Rgb, RgbImage};

use crate::navigator::{NavigatorConfig, Plan};

/// A blue → red colour ramp over `[0, 1]`.
pub fn ramp(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    let f = |c: f32| (255.0 * (1.5 - (4.0 * t - c).abs()).clamp(0.0, 1.0)) as u8;
    Rgb([f(3.0), f(2.0), f(1.0)])
}

/// A 5×7 bitmap font for the panel's captions (upper case, digits and a few signs; other
/// characters draw as blanks): each row's 5 low bits, the leftmost pixel in bit 4.
const FONT: &[(char, [u8; 7])] = &[
    (
        'A',
        [
            0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
    ),
    (
        'B',
        [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110,
        ],
    ),
    (
        'C',
        [
            0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110,
        ],
    ),
    (
        'D',
        [
            0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100,
        ],
    ),
    (
        'E',
        [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111,
        ],
    ),
    (
        'F',
        [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000,
        ],
    ),
    (
        'G',
        [
            0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111,
        ],
    ),
    (
        'H',
        [
            0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
    ),
    (
        'I',
        [
            0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
    ),
    (
        'J',
        [
            0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100,
        ],
    ),
    (
        'K',
        [
            0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001,
        ],
    ),
    (
        'L',
        [
            0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111,
        ],
    ),
    (
        'M',
        [
            0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001,
        ],
    ),
    (
        'N',
        [
            0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001,
        ],
    ),
    (
        'O',
        [
            0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        'P',
        [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000,
        ],
    ),
    (
        'Q',
        [
            0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101,
        ],
    ),
    (
        'R',
        [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001,
        ],
    ),
    (
        'S',
        [
            0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110,
        ],
    ),
    (
        'T',
        [
            0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
    ),
    (
        'U',
        [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        'V',
        [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100,
        ],
    ),
    (
        'W',
        [
            0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010,
        ],
    ),
    (
        'X',
        [
            0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001,
        ],
    ),
    (
        'Y',
        [
            0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100,
        ],
    ),
    (
        'Z',
        [
            0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111,
        ],
    ),
    (
        '0',
        [
            0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110,
        ],
    ),
    (
        '1',
        [
            0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
    ),
    (
        '2',
        [
            0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111,
        ],
    ),
    (
        '3',
        [
            0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110,
        ],
    ),
    (
        '4',
        [
            0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010,
        ],
    ),
    (
        '5',
        [
            0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110,
        ],
    ),
    (
        '6',
        [
            0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        '7',
        [
            0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000,
        ],
    ),
    (
        '8',
        [
            0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        '9',
        [
            0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100,
        ],
    ),
    (
        '.',
        [
            0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100,
        ],
    ),
    (
        '-',
        [
            0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000,
        ],
    ),
    (
        ':',
        [
            0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b01100, 0b00000,
        ],
    ),
    (
        '/',
        [
            0b00000, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b00000,
        ],
    ),
    (
        '=',
        [
            0b00000, 0b00000, 0b11111, 0b00000, 0b11111, 0b00000, 0b00000,
        ],
    ),
    (
        '(',
        [
            0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010,
        ],
    ),
    (
        ')',
        [
            0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000,
        ],
    ),
    (
        '%',
        [
            0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011,
        ],
    ),
    (
        '+',
        [
            0b00000, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0b00000,
        ],
    ),
    (
        '_',
        [
            0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b11111,
        ],
    ),
];

/// Draws `text` (upper-cased) at `(x, y)` with `scale`-pixel dots, clipped to the image.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, c: Rgb<u8>) {
    for (k, ch) in text.to_uppercase().chars().enumerate() {
        let Some((_, rows)) = FONT.iter().find(|(f, _)| *f == ch) else {
            continue;
        };
        let x0 = x + k as u32 * 6 * scale;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5u32 {
                if bits >> (4 - col) & 1 == 1 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let (px, py) = (x0 + col * scale + dx, y + r as u32 * scale + dy);
                            if px < img.width() && py < img.height() {
                                img.put_pixel(px, py, c);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Width in pixels of `text` drawn by [`draw_text`] at `scale`.
pub fn text_width(text: &str, scale: u32) -> u32 {
    (text.chars().count() as u32 * 6).saturating_sub(1) * scale
}

fn fill(img: &mut RgbImage, x: u32, y: u32, w: u32, h: u32, c: Rgb<u8>) {
    for yy in y..(y + h).min(img.height()) {
        for xx in x..(x + w).min(img.width()) {
            img.put_pixel(xx, yy, c);
        }
    }
}

/// A line of `r`-pixel dots from `a` to `b` (image pixels).
fn line(img: &mut RgbImage, a: Vec2, b: Vec2, r: i64, c: Rgb<u8>) {
    let n = (b - a).length().ceil().max(1.0) as i64;
    for k in 0..=n {
        let p = a + (b - a) * (k as f32 / n as f32);
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (p.x as i64 + dx, p.y as i64 + dy);
                if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                    img.put_pixel(x as u32, y as u32, c);
                }
            }
        }
    }
}

/// Height of the caption strip above the panels (px).
pub const CAPTION_H: u32 = 24;
/// Height of the legend strip below the panels (px).
pub const LEGEND_H: u32 = 22;

/// The plan as one picture, each panel captioned: RGB with the egress patch | occupancy |
/// costmap | posterior P_K | candidates (grey), the chosen trajectory (green, outlined) and g_t
/// (yellow) on the costmap, a 1 m scale bar, and — with `goal` (robot frame) — the episode goal's
/// bearing (magenta arrow from the robot). A legend strip below names the colours. `rgb` is the
/// frame the plan was made from (`H × W × 3`, the camera's size).
pub fn plan_panel(cfg: &NavigatorConfig, rgb: &[u8], p: &Plan, goal: Option<Vec2>) -> RgbImage {
    let l = Layout::of(cfg);
    let mut img = RgbImage::from_pixel(
        l.w + 4 * (l.side + 6),
        l.top + l.h + LEGEND_H,
        Rgb([25, 25, 25]),
    );
    draw_rgb(&mut img, &l, cfg, rgb, p.egress_cell);
    // A plan without its detail draws its grids blank (gray) and no candidates.
    let empty = super::PlanDetail::default();
    let d = p.detail.as_ref().unwrap_or(&empty);
    draw_grids(&mut img, &l, d);
    draw_candidates(&mut img, &l, d, p, goal);
    draw_captions_and_legends(&mut img, &l);
    img
}

/// Where [`plan_panel`] puts things: the image's size, the BEV panels' side (as tall as the
/// image) and the caption strip's height.
struct Layout {
    w: u32,
    h: u32,
    side: u32,
    top: u32,
    grid: crate::geometry::GridSpec,
}

const WHITE: Rgb<u8> = Rgb([235, 235, 235]);

impl Layout {
    fn of(cfg: &NavigatorConfig) -> Self {
        let cam = cfg.geometry.camera;
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        Self {
            w,
            h,
            side: h,
            top: CAPTION_H,
            grid: cfg.geometry.grid,
        }
    }

    /// The left edge of BEV panel `k` (0 occupancy, 1 costmap, 2 posterior, 3 candidates).
    fn panel_x(&self, k: u32) -> u32 {
        self.w + 6 + k * (self.side + 6)
    }
}

/// The RGB frame with the egress patch outlined (encoder grid over the raw image).
fn draw_rgb(
    img: &mut RgbImage,
    l: &Layout,
    cfg: &NavigatorConfig,
    rgb: &[u8],
    (gr, gc): (usize, usize),
) {
    let (w, h, top) = (l.w, l.h, l.top);
    // Inputs of the wrong size are drawn as far as they go, never indexed out of bounds.
    if rgb.len() == (w * h * 3) as usize {
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                img.put_pixel(x, top + y, Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
    }
    let size =
        crate::encoder::InputSize::for_image(w as usize, h as usize, cfg.encoder_long_side, 14)
            .unwrap_or(crate::encoder::InputSize {
                height: 126,
                width: 224,
            });
    let (pw, ph) = (
        w as f32 * 14.0 / size.width as f32,
        h as f32 * 14.0 / size.height as f32,
    );
    let (x0, y0) = ((gc as f32 * pw) as u32, (gr as f32 * ph) as u32);
    for k in 0..(pw as u32) {
        for (xx, yy) in [(x0 + k, y0), (x0 + k, y0 + ph as u32 - 1)] {
            if xx < w && yy < h {
                img.put_pixel(xx, top + yy, Rgb([255, 255, 0]));
            }
        }
    }
    for k in 0..(ph as u32) {
        for (xx, yy) in [(x0, y0 + k), (x0 + pw as u32 - 1, y0 + k)] {
            if xx < w && yy < h {
                img.put_pixel(xx, top + yy, Rgb([255, 255, 0]));
            }
        }
    }
}

/// The occupancy, costmap and posterior panels (and the costmap again under the candidates).
fn draw_grids(img: &mut RgbImage, l: &Layout, d: &super::PlanDetail) {
    let (side, top, g, white) = (l.side, l.top, l.grid, WHITE);
    let pmax = d
        .posterior
        .iter()
        .copied()
        .fold(0.0f32, f32::max)
        .max(1e-12);
    for k in 0..4u32 {
        let ox = l.panel_x(k);
        for y in 0..side {
            for x in 0..side {
                let i = ((y * g.rows / side) * g.cols + x * g.cols / side) as usize;
                let c = match k {
                    0 => match d.occupancy.get(i) {
                        Some(2) => Rgb([220, 40, 40]),
                        Some(1) => white,
                        _ => Rgb([90, 90, 90]),
                    },
                    1 | 3 => ramp(d.cost.get(i).copied().unwrap_or(0.0)),
                    _ => ramp((d.posterior.get(i).copied().unwrap_or(0.0) / pmax).sqrt()),
                };
                img.put_pixel(ox + x, top + y, c);
            }
        }
    }
}

/// The last panel's overlay: the candidates, the chosen trajectory (outlined), g_t, the goal's
/// bearing and a 1 m scale bar.
fn draw_candidates(
    img: &mut RgbImage,
    l: &Layout,
    d: &super::PlanDetail,
    p: &Plan,
    goal: Option<Vec2>,
) {
    let (side, top, g, white) = (l.side, l.top, l.grid, WHITE);
    // Robot-frame point → pixel of the last panel.
    let ox = l.panel_x(3);
    let px = |pt: Vec2| {
        Vec2::new(
            ox as f32 + (g.y_max() - pt.y) / g.resolution / g.cols as f32 * side as f32,
            top as f32 + (g.x_max() - pt.x) / g.resolution / g.rows as f32 * side as f32,
        )
    };
    let inside = |q: Vec2| {
        q.x >= ox as f32
            && q.x < (ox + side) as f32
            && q.y >= top as f32
            && q.y < (top + side) as f32
    };
    let dot = |img: &mut RgbImage, pt: Vec2, r: i64, c: Rgb<u8>| {
        let q = px(pt);
        if inside(q) {
            line(img, q, q, r, c);
        }
    };
    for c in &d.candidates {
        for q in c {
            dot(img, *q, 1, Rgb([170, 170, 170]));
        }
    }
    // The chosen trajectory stands out: outlined, thicker.
    let pts: Vec<Vec2> = p.trajectory.iter().map(|q| px(*q)).collect();
    for (r, c) in [(3, Rgb([0, 0, 0])), (1, Rgb([40, 230, 60]))] {
        for seg in pts.windows(2) {
            if inside(seg[0]) && inside(seg[1]) {
                line(img, seg[0], seg[1], r, c);
            }
        }
    }
    dot(img, p.local_goal, 3, Rgb([255, 255, 0]));
    // The episode goal's bearing: an arrow from the robot, 1.5 m long.
    if let Some(goal) = goal.filter(|v| v.is_finite() && v.length() > 1e-6) {
        let dir = goal.normalize();
        let (a, b) = (px(Vec2::ZERO), px(dir * 1.5));
        line(img, a, b, 1, Rgb([230, 60, 230]));
        let side_v = Vec2::new(-dir.y, dir.x);
        for s in [-1.0f32, 1.0] {
            line(
                img,
                b,
                px(dir * 1.2 + side_v * (0.15 * s)),
                1,
                Rgb([230, 60, 230]),
            );
        }
        let label = format!("GOAL {:.1} M", goal.length());
        draw_text(
            img,
            b.x as u32 + 4,
            (b.y as u32).max(top + 2),
            &label,
            1,
            Rgb([230, 60, 230]),
        );
    }
    // 1 m scale bar in the last panel's lower left corner.
    let m = side as f32 / (g.cols as f32 * g.resolution);
    let (bx, by) = (ox + 8, top + side - 14);
    fill(img, bx, by, m.round() as u32, 3, white);
    draw_text(img, bx + m.round() as u32 + 5, by - 2, "1 M", 1, white);
}

/// The captions above the panels and the colour keys below them.
fn draw_captions_and_legends(img: &mut RgbImage, l: &Layout) {
    let (w, h, side, top, white) = (l.w, l.h, l.side, l.top, WHITE);
    let panel_x = |k: u32| l.panel_x(k);
    // Captions.
    let captions = [
        (0, w, "RGB + EGRESS PATCH"),
        (panel_x(0), side, "OCCUPANCY"),
        (panel_x(1), side, "COSTMAP C"),
        (panel_x(2), side, "POSTERIOR P_K"),
        (panel_x(3), side, "CANDIDATES + CHOSEN"),
    ];
    for (x, width, text) in captions {
        let tw = text_width(text, 2);
        draw_text(img, x + width.saturating_sub(tw) / 2, 5, text, 2, white);
    }
    // Legends.
    let ly = top + h + 6;
    let key = |img: &mut RgbImage, x: u32, c: Rgb<u8>, text: &str| -> u32 {
        fill(img, x, ly, 10, 9, c);
        draw_text(img, x + 14, ly + 1, text, 1, white);
        x + 14 + text_width(text, 1) + 12
    };
    let x = key(img, panel_x(0) + 4, Rgb([220, 40, 40]), "OCCUPIED");
    let x = key(img, x, white, "FREE");
    key(img, x, Rgb([90, 90, 90]), "UNKNOWN");
    for (k, lo, hi) in [(1, "0", "1"), (2, "0", "MAX")] {
        let x = panel_x(k) + 4;
        draw_text(img, x, ly + 1, lo, 1, white);
        let (rx, rw) = (x + 10, side - 40);
        for i in 0..rw {
            fill(img, rx + i, ly, 1, 9, ramp(i as f32 / (rw - 1) as f32));
        }
        draw_text(img, rx + rw + 4, ly + 1, hi, 1, white);
    }
    let x = key(img, panel_x(3) + 4, Rgb([170, 170, 170]), "SAMPLES");
    let x = key(img, x, Rgb([40, 230, 60]), "CHOSEN");
    let x = key(img, x, Rgb([255, 255, 0]), "G_T");
    key(img, x, Rgb([230, 60, 230]), "GOAL");
}
