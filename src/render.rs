//! Pictures of maps, flow fields, goal sources and trajectories (`cofl render`).
//!
//! Everything is drawn on a canvas `scale` times the raster size. A normalized point `(u, v)` is
//! drawn at canvas pixel `(u·W·scale, v·H·scale)`, so cell `(r, c)` covers the canvas square
//! `[c·s, (c+1)·s) × [r·s, (r+1)·s)` — the collision rule of DESIGN.md, seen from above.

use image::RgbImage;
use ndarray::{Array2, Array3, ArrayView2, ArrayView3};

use cofl_annotate::LabelMap;
use cofl_geom::math::PixelPoint;
use cofl_geom::rasterize::fill_thick_line;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// How the flow field is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FlowStyle {
    /// Fixed-length arrows on a regular grid, coloured by magnitude.
    #[default]
    Arrows,
    /// Streamlines traced from a regular grid of seeds, coloured by magnitude.
    Streamlines,
    /// No flow.
    None,
}

/// What to draw over the background.
#[derive(Debug, Clone, Default)]
pub struct Overlay {
    /// `[H, W, 2]` flow field (normalized units).
    pub flow: Option<Array3<f32>>,
    /// Free mask; obstacles are darkened and get no arrows.
    pub free: Option<Array2<bool>>,
    /// Goal sources, drawn in magenta.
    pub sources: Option<Array2<bool>>,
    /// Trajectories in normalized coordinates, each in its own colour.
    pub trajectories: Vec<Vec<[f32; 2]>>,
    /// Flow style.
    pub style: FlowStyle,
    /// Canvas pixels per raster pixel (0 = choose so the longer side is ≥ 768 px).
    pub scale: usize,
    /// Grid spacing of arrows / streamline seeds in raster pixels (0 = about 28 across).
    pub step: usize,
}

/// Distinct colours for trajectories.
pub const TRAJECTORY_COLORS: [Rgb; 6] = [
    [255, 255, 255],
    [255, 140, 0],
    [0, 200, 255],
    [255, 60, 60],
    [120, 255, 120],
    [200, 120, 255],
];

const SOURCE_COLOR: Rgb = [255, 0, 200];

/// The viridis colour map at `t ∈ [0, 1]` (piecewise linear through five of its colours).
pub fn viridis(t: f32) -> Rgb {
    const ANCHORS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f32;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    [0, 1, 2].map(|k| (a[k] + f * (b[k] - a[k])).round() as u8)
}

/// Colour a semantic map with the table's colours (a fixed hash palette for labels without one,
/// [`cofl_data::render::hashed_label_color`]); the colouring is
/// [`cofl_data::render::colorize_labels`].
pub fn colorize_semantic(semantic: &ArrayView2<u16>, labels: &LabelMap) -> RgbImage {
    cofl_data::render::colorize_labels(semantic, labels, cofl_data::render::hashed_label_color)
}

/// A free mask as a background: light floor, dark obstacles.
pub fn free_background(free: &ArrayView2<bool>) -> RgbImage {
    let (h, w) = free.dim();
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        image::Rgb(if free[[y as usize, x as usize]] {
            [200, 200, 200]
        } else {
            [60, 60, 60]
        })
    })
}

struct Canvas {
    px: Array2<Rgb>,
    s: f64,
    shape: (usize, usize),
}

impl Canvas {
    fn pt(&self, p: [f32; 2]) -> PixelPoint {
        let (h, w) = self.shape;
        PixelPoint::new(
            f64::from(p[0]) * w as f64 * self.s,
            f64::from(p[1]) * h as f64 * self.s,
        )
    }

    fn line(&mut self, a: PixelPoint, b: PixelPoint, width: f64, color: Rgb) {
        // Finite points and a non-negative width by construction: rasterising cannot fail.
        let _ = fill_thick_line(&mut self.px.view_mut(), a, b, width, color);
    }
}

/// Draw `overlay` over `background` (which must be `H×W` like the overlay's rasters; it is
/// resampled with nearest neighbour otherwise).
pub fn render(background: &RgbImage, overlay: &Overlay) -> RgbImage {
    let shape = overlay
        .flow
        .as_ref()
        .map(|f| (f.dim().0, f.dim().1))
        .or_else(|| overlay.free.as_ref().map(Array2::dim))
        .or_else(|| overlay.sources.as_ref().map(Array2::dim))
        .unwrap_or((background.height() as usize, background.width() as usize));
    let (h, w) = shape;
    let s = if overlay.scale > 0 {
        overlay.scale
    } else {
        768usize.div_ceil(h.max(w)).max(1)
    };
    let (ch, cw) = (h * s, w * s);
    let (bh, bw) = (background.height() as usize, background.width() as usize);
    let mut px = Array2::from_shape_fn((ch, cw), |(y, x)| {
        let by = (y * bh / ch).min(bh - 1);
        let bx = (x * bw / cw).min(bw - 1);
        background.get_pixel(bx as u32, by as u32).0
    });
    let cell_of = |y: usize, x: usize| (y / s, x / s);
    if let Some(free) = &overlay.free {
        for ((y, x), p) in px.indexed_iter_mut() {
            if !free[cell_of(y, x)] {
                *p = p.map(|v| (f32::from(v) * 0.45) as u8);
            }
        }
    }
    if let Some(src) = &overlay.sources {
        for ((y, x), p) in px.indexed_iter_mut() {
            if src[cell_of(y, x)] {
                *p = [0, 1, 2]
                    .map(|k| ((u16::from(p[k]) + 3 * u16::from(SOURCE_COLOR[k])) / 4) as u8);
            }
        }
    }
    let mut canvas = Canvas {
        px,
        s: s as f64,
        shape,
    };
    if let Some(flow) = &overlay.flow {
        let step = if overlay.step > 0 {
            overlay.step
        } else {
            (h.max(w) / 28).max(1)
        };
        match overlay.style {
            FlowStyle::Arrows => {
                draw_arrows(&mut canvas, &flow.view(), overlay.free.as_ref(), step)
            }
            FlowStyle::Streamlines => {
                draw_streamlines(&mut canvas, &flow.view(), overlay.free.as_ref(), step)
            }
            FlowStyle::None => {}
        }
    }
    let width = (canvas.s * 0.6).max(2.0);
    for (i, traj) in overlay.trajectories.iter().enumerate() {
        let color = TRAJECTORY_COLORS[i % TRAJECTORY_COLORS.len()];
        let pts: Vec<PixelPoint> = traj.iter().map(|&p| canvas.pt(p)).collect();
        for seg in pts.windows(2) {
            canvas.line(seg[0], seg[1], width + 2.0, [0, 0, 0]);
        }
        for seg in pts.windows(2) {
            canvas.line(seg[0], seg[1], width, color);
        }
        if let (Some(&a), Some(&b)) = (pts.first(), pts.last()) {
            canvas.line(a, a, width * 3.0, [0, 0, 0]);
            canvas.line(a, a, width * 2.2, [60, 220, 60]);
            canvas.line(b, b, width * 3.0, [0, 0, 0]);
            canvas.line(b, b, width * 2.2, color);
        }
    }
    RgbImage::from_fn(cw as u32, ch as u32, |x, y| {
        image::Rgb(canvas.px[[y as usize, x as usize]])
    })
}

/// Largest flow magnitude over free cells (all cells when there is no mask).
fn max_magnitude(flow: &ArrayView3<f32>, free: Option<&Array2<bool>>) -> f32 {
    let (h, w, _) = flow.dim();
    let mut m = 0.0f32;
    for r in 0..h {
        for c in 0..w {
            if free.is_none_or(|f| f[[r, c]]) {
                m = m.max(flow[[r, c, 0]].hypot(flow[[r, c, 1]]));
            }
        }
    }
    m
}

fn draw_arrows(
    canvas: &mut Canvas,
    flow: &ArrayView3<f32>,
    free: Option<&Array2<bool>>,
    step: usize,
) {
    let (h, w, _) = flow.dim();
    let vmax = max_magnitude(flow, free).max(f32::MIN_POSITIVE);
    let s = canvas.s;
    let len = 0.8 * step as f64 * s;
    let width = (s * 0.25).max(1.0);
    for r in (step / 2..h).step_by(step) {
        for c in (step / 2..w).step_by(step) {
            if free.is_some_and(|f| !f[[r, c]]) {
                continue;
            }
            let (vx, vy) = (flow[[r, c, 0]], flow[[r, c, 1]]);
            let m = vx.hypot(vy);
            if m <= 0.0 || !m.is_finite() {
                continue;
            }
            // Direction in pixel space: V = (u_x·D/W, u_y·D/H), so u ∝ (V_x·W, V_y·H).
            let (dx, dy) = (f64::from(vx) * w as f64, f64::from(vy) * h as f64);
            let n = dx.hypot(dy);
            let (dx, dy) = (dx / n, dy / n);
            let color = viridis(m / vmax);
            let centre = PixelPoint::new((c as f64 + 0.5) * s, (r as f64 + 0.5) * s);
            let a = PixelPoint::new(centre.x - 0.5 * len * dx, centre.y - 0.5 * len * dy);
            let b = PixelPoint::new(centre.x + 0.5 * len * dx, centre.y + 0.5 * len * dy);
            canvas.line(a, b, width, color);
            let head = 0.35 * len;
            for sign in [-1.0, 1.0] {
                let (sn, cs) = (sign * 0.45f64).sin_cos();
                let hx = -(dx * cs - dy * sn);
                let hy = -(dx * sn + dy * cs);
                canvas.line(
                    b,
                    PixelPoint::new(b.x + head * hx, b.y + head * hy),
                    width,
                    color,
                );
            }
        }
    }
}

fn draw_streamlines(
    canvas: &mut Canvas,
    flow: &ArrayView3<f32>,
    free: Option<&Array2<bool>>,
    step: usize,
) {
    let (h, w, _) = flow.dim();
    let vmax = max_magnitude(flow, free).max(f32::MIN_POSITIVE);
    let s = canvas.s;
    let width = (s * 0.3).max(1.0);
    let sample = |x: f64, y: f64| -> Option<(f64, f64, f32)> {
        let (c, r) = (x.floor(), y.floor());
        if c < 0.0 || r < 0.0 || c >= w as f64 || r >= h as f64 {
            return None;
        }
        let (r, c) = (r as usize, c as usize);
        if free.is_some_and(|f| !f[[r, c]]) {
            return None;
        }
        let (vx, vy) = (flow[[r, c, 0]], flow[[r, c, 1]]);
        let m = vx.hypot(vy);
        if m <= 1e-9 || !m.is_finite() {
            return None;
        }
        let (dx, dy) = (f64::from(vx) * w as f64, f64::from(vy) * h as f64);
        let n = dx.hypot(dy);
        Some((dx / n, dy / n, m))
    };
    let max_len = 3.0 * step as f64;
    for r in (step / 2..h).step_by(step) {
        for c in (step / 2..w).step_by(step) {
            let (mut x, mut y) = (c as f64 + 0.5, r as f64 + 0.5);
            let mut travelled = 0.0;
            while travelled < max_len {
                let Some((dx, dy, m)) = sample(x, y) else {
                    break;
                };
                let (nx, ny) = (x + 0.5 * dx, y + 0.5 * dy);
                let t = (travelled / max_len) as f32;
                let base = viridis(m / vmax);
                let color = base.map(|v| (f32::from(v) * (0.55 + 0.45 * t)) as u8);
                canvas.line(
                    PixelPoint::new(x * s, y * s),
                    PixelPoint::new(nx * s, ny * s),
                    width,
                    color,
                );
                x = nx;
                y = ny;
                travelled += 0.5;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_ends_and_clamps() {
        assert_eq!(viridis(0.0), [68, 1, 84]);
        assert_eq!(viridis(1.0), [253, 231, 37]);
        assert_eq!(viridis(2.0), viridis(1.0));
        assert_eq!(viridis(f32::NAN), viridis(0.0));
    }

    #[test]
    fn arrows_are_drawn_in_free_space_only() {
        let (h, w) = (16, 16);
        let mut flow = Array3::<f32>::zeros((h, w, 2));
        flow.slice_mut(ndarray::s![.., .., 0]).fill(0.1);
        let mut free = Array2::from_elem((h, w), true);
        free.slice_mut(ndarray::s![.., 8..]).fill(false);
        let bg = free_background(&free.view());
        let overlay = Overlay {
            flow: Some(flow),
            free: Some(free),
            scale: 4,
            step: 4,
            ..Overlay::default()
        };
        let img = render(&bg, &overlay);
        assert_eq!((img.width(), img.height()), (64, 64));
        let bright = [253u8, 231, 37];
        let left = (0..64).flat_map(|y| (0..30).map(move |x| (x, y)));
        assert!(left.clone().any(|(x, y)| img.get_pixel(x, y).0 == bright));
        let right = (0..64).flat_map(|y| (36..64).map(move |x| (x, y)));
        assert!(!right.clone().any(|(x, y)| img.get_pixel(x, y).0 == bright));
    }
}
