//! Image formation after the hit: the per-view lighting and sensor parameters, the colour of a
//! hit (albedo × (ambient + sun · cos · shadow)), the sensor model (exposure, white balance,
//! vignetting, blur, noise), and the display colours of semantic maps.

use image::{Rgb, RgbImage};
use ndarray::{Array2, ArrayView2};
use rand::{Rng, RngExt};
use rand_chacha::ChaCha8Rng;

use cofl_annotate::LabelMap;

use super::height_field::HeightField;
use super::raymarch::{Grid, Hit, Ray};
use super::texture::mul_color;

/// Per-view lighting and sensor parameters, drawn from the seed and the difficulty.
#[derive(Debug, Clone)]
pub(super) struct Appearance {
    /// Unit vector toward the sun.
    pub(super) sun: [f64; 3],
    ambient: f64,
    direct: f64,
    gain: [f64; 3],
    vignette: f64,
    blur: f64,
    noise_sigma: f64,
    pub(super) background: f64,
}

impl Appearance {
    pub(super) fn sample(rng: &mut ChaCha8Rng, difficulty: f64) -> Self {
        let d = difficulty.clamp(0.0, 1.0);
        let mut u = || rng.random_range(0.0..1.0f64);
        let elev_lo = 75.0 - 40.0 * d;
        let elev_hi = 85.0 - 10.0 * d;
        let elev = (elev_lo + (elev_hi - elev_lo) * u()).to_radians();
        let az = std::f64::consts::TAU * u();
        let sun = [elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin()];
        let ambient = 0.6 - 0.3 * d * u();
        // A fully lit top face receives exactly 1.
        let direct = (1.0 - ambient) / elev.sin();
        let exposure = 1.0 + 0.35 * d * (2.0 * u() - 1.0);
        let mut wb = [0.0; 3];
        for w in &mut wb {
            *w = 1.0 + 0.12 * d * (2.0 * u() - 1.0);
        }
        let mean = (wb[0] + wb[1] + wb[2]) / 3.0;
        let gain = wb.map(|w| exposure * w / mean);
        let vignette = 0.3 * d * u();
        let blur = d * (0.3 + 0.7 * u());
        let noise_sigma = d * (6.0 + 6.0 * u());
        let background = 16.0 + 40.0 * d * u();
        Self {
            sun,
            ambient,
            direct,
            gain,
            vignette,
            blur,
            noise_sigma,
            background,
        }
    }
}

/// What [`shade`] needs to know about the primary ray.
pub(super) struct Lookup<'a> {
    /// Ray origin (grid units).
    pub(super) o: [f64; 3],
    /// Ray direction (grid units).
    pub(super) d: [f64; 3],
    /// Pixel footprint on a top face, cells.
    pub(super) foot: f64,
    /// Direction toward the sun (grid units).
    pub(super) sun: &'a Ray,
    /// Colour of the wall side faces.
    pub(super) wall_rgb: [u8; 3],
    /// Whether to cast shadows.
    pub(super) shadows: bool,
}

/// Colour (0–255 scale, before the sensor model) of a hit.
pub(super) fn shade(
    hf: &HeightField,
    grid: &Grid<'_>,
    app: &Appearance,
    hit: Hit,
    lk: &Lookup<'_>,
) -> [f32; 3] {
    let (o, d, shadows, wall_rgb) = (lk.o, lk.d, lk.shadows, lk.wall_rgb);
    let (iy, ix) = (hit.iy, hit.ix);
    let p = [
        o[0] + hit.t * d[0],
        o[1] + hit.t * d[1],
        o[2] + hit.t * d[2],
    ];
    let (albedo, cos, start, ambient_f) = if hit.top_face {
        // Far or grazing pixels cover several cells: read the half-resolution albedo there so
        // that plank seams and grain do not alias.
        let a = if lk.foot > 1.6 {
            let (r, c) = (iy / 2, ix / 2);
            [
                hf.albedo_half[[r, c, 0]],
                hf.albedo_half[[r, c, 1]],
                hf.albedo_half[[r, c, 2]],
            ]
        } else {
            [
                hf.albedo[[iy, ix, 0]],
                hf.albedo[[iy, ix, 1]],
                hf.albedo[[iy, ix, 2]],
            ]
        };
        (a, app.sun[2], [p[0], p[1], p[2] + 1e-3], 1.0)
    } else {
        // Side face: the stored footprint normal when it faces the viewer, else the crossed
        // cell boundary.
        let sn = hf.normal[[iy, ix]];
        let (mut nx, mut ny) = (sn[0] as f64 / 127.0, sn[1] as f64 / 127.0);
        if nx * d[0] + ny * d[1] >= -1e-6 {
            (nx, ny) = match hit.axis {
                0 => (-d[0].signum(), 0.0),
                _ => (0.0, -d[1].signum()),
            };
        }
        let owner = hf.owner[[iy, ix]] as usize;
        let base = if owner == 1 {
            wall_rgb
        } else {
            hf.side_colors
                .get(owner)
                .copied()
                .unwrap_or([128, 128, 128])
        };
        let top = hf.top[[iy, ix]].max(1e-3) as f64;
        let grad = 0.72 + 0.28 * (p[2] / top).clamp(0.0, 1.0);
        let a = mul_color(base, grad);
        let cos = nx * app.sun[0] + ny * app.sun[1];
        // Step back out of the tall cell before looking for the sun.
        let start = match hit.axis {
            0 => [p[0] - 0.5 * d[0].signum(), p[1], p[2] + 1e-3],
            1 => [p[0], p[1] - 0.5 * d[1].signum(), p[2] + 1e-3],
            _ => [p[0] + 0.5 * nx, p[1] + 0.5 * ny, p[2] + 1e-3],
        };
        (a, cos, start, 0.85)
    };
    let mut light = app.ambient * ambient_f;
    if cos > 0.0 {
        let lit = !shadows || !grid.occluded(start, lk.sun);
        if lit {
            light += app.direct * cos;
        }
    }
    let l = light as f32;
    [
        albedo[0] as f32 * l,
        albedo[1] as f32 * l,
        albedo[2] as f32 * l,
    ]
}

/// Exposure, white balance, vignetting, blur and sensor noise, in place.
pub(super) fn postprocess(
    buf: &mut [f32],
    w: usize,
    h: usize,
    app: &Appearance,
    rng: &mut ChaCha8Rng,
) {
    let g = app.gain.map(|x| x as f32);
    let (hw, hh) = (0.5 * w as f32, 0.5 * h as f32);
    let vig = app.vignette as f32;
    for v in 0..h {
        let dy = (v as f32 + 0.5 - hh) / hh;
        for u in 0..w {
            let dx = (u as f32 + 0.5 - hw) / hw;
            let f = 1.0 - vig * 0.5 * (dx * dx + dy * dy);
            let i = (v * w + u) * 3;
            for k in 0..3 {
                buf[i + k] *= g[k] * f;
            }
        }
    }
    if app.blur > 0.0 && w > 2 && h > 2 {
        let mix = app.blur as f32;
        let mut tmp = vec![0.0f32; buf.len()];
        for v in 0..h {
            for u in 0..w {
                let (l, r) = (u.saturating_sub(1), (u + 1).min(w - 1));
                for k in 0..3 {
                    let row = v * w;
                    tmp[(row + u) * 3 + k] = 0.25
                        * (buf[(row + l) * 3 + k]
                            + 2.0 * buf[(row + u) * 3 + k]
                            + buf[(row + r) * 3 + k]);
                }
            }
        }
        for v in 0..h {
            let (t, b) = (v.saturating_sub(1), (v + 1).min(h - 1));
            for u in 0..w {
                for k in 0..3 {
                    let s = 0.25
                        * (tmp[(t * w + u) * 3 + k]
                            + 2.0 * tmp[(v * w + u) * 3 + k]
                            + tmp[(b * w + u) * 3 + k]);
                    let i = (v * w + u) * 3 + k;
                    buf[i] += mix * (s - buf[i]);
                }
            }
        }
    }
    if app.noise_sigma > 0.0 {
        // Irwin–Hall approximation of a Gaussian: four 16-bit uniforms per sample.
        let scale = (app.noise_sigma * 3.0f64.sqrt() / 65535.0) as f32;
        for x in buf.iter_mut() {
            let r = rng.next_u64();
            let s = (r & 0xffff) + ((r >> 16) & 0xffff) + ((r >> 32) & 0xffff) + (r >> 48);
            *x += (s as f32 - 2.0 * 65535.0) * scale;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Display colours of semantic maps
// ---------------------------------------------------------------------------------------------

/// A display colour written `#rrggbb` (a `#` then six hexadecimal digits) as RGB; `None` when
/// it is malformed.
pub fn parse_hex_color(s: &str) -> Option<[u8; 3]> {
    let s = s.strip_prefix('#')?;
    if s.len() != 6 {
        return None;
    }
    let p = |i: usize| u8::from_str_radix(s.get(i..i + 2)?, 16).ok();
    Some([p(0)?, p(2)?, p(4)?])
}

/// The display colours of a label table indexed by pixel value, as long as the largest index
/// plus one: `Some` where the entry has a well-formed `#rrggbb` colour ([`parse_hex_color`]),
/// `None` where the entry has none (or a malformed one) and for indices the table lacks.
pub fn label_colors(labels: &LabelMap) -> Vec<Option<[u8; 3]>> {
    let index = |i: u32| u16::try_from(i).ok().map(usize::from);
    let n = labels
        .entries()
        .iter()
        .filter_map(|e| index(e.index))
        .map(|i| i + 1)
        .max()
        .unwrap_or(0);
    let mut out = vec![None; n];
    // In reverse so that the first entry of an index wins, like `LabelMap::get`.
    for e in labels.entries().iter().rev() {
        if let Some(i) = index(e.index) {
            out[i] = e.color.as_deref().and_then(parse_hex_color);
        }
    }
    out
}

/// A fixed pseudo-random colour for `label` (every channel at least `0x40`), for labels
/// without a display colour.
pub fn hashed_label_color(label: u16) -> [u8; 3] {
    let x = u32::from(label).wrapping_mul(2_654_435_761);
    [
        (x >> 8) as u8 | 0x40,
        (x >> 16) as u8 | 0x40,
        (x >> 24) as u8 | 0x40,
    ]
}

/// A semantic map drawn with the display colours of `labels` ([`label_colors`]); pixels whose
/// label has no colour there get `fallback(label)` (e.g. [`hashed_label_color`], or black).
pub fn colorize_labels(
    semantic: &ArrayView2<u16>,
    labels: &LabelMap,
    fallback: impl Fn(u16) -> [u8; 3],
) -> RgbImage {
    let colors = label_colors(labels);
    let (h, w) = semantic.dim();
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let v = semantic[[y as usize, x as usize]];
        Rgb(colors
            .get(usize::from(v))
            .copied()
            .flatten()
            .unwrap_or_else(|| fallback(v)))
    })
}

/// The mpcat40 display colours, indexed by label (labels the table lacks are black).
pub fn mpcat40_colors() -> Vec<[u8; 3]> {
    label_colors(&LabelMap::mpcat40())
        .into_iter()
        .map(|c| c.unwrap_or([0, 0, 0]))
        .collect()
}

/// A semantic map drawn with the mpcat40 display colours (labels the table lacks are black).
pub fn colorize_semantic(semantic: &Array2<u16>) -> RgbImage {
    colorize_labels(&semantic.view(), &LabelMap::mpcat40(), |_| [0, 0, 0])
}
