//! Rendering of scenes into BEV views (top-down and oblique) with semantic maps and calibration.
//!
//! The paper (§IV-A) renders, for every region, one top-down view and eight oblique views with
//! random pitch in 45°–80° and random yaw, each as an RGB image with a semantic map in the same
//! image frame and its camera calibration. This module does the same for the procedural
//! [`Scene`]s of this crate, without a mesh renderer:
//!
//! 1. [`HeightField::build`] rasterises a scene top-down at a fine resolution (default 50 px/m):
//!    per cell the mpcat40 label, the height of the top surface, the albedo (procedural floor
//!    planks / tiles / carpet, wood grain and fabric noise on objects, details such as pillows
//!    drawn on top with their extra height, baked ambient occlusion) and the outward normal of
//!    the footprint edge. Walls are cut at [`HeightFieldConfig::wall_cut_height`] like a dollhouse
//!    so that rooms stay visible from oblique angles. This is done once per scene.
//! 2. [`look_at_region`] builds a pinhole [`Camera`] framing a region at a pitch and yaw, with
//!    its intrinsics, extrinsics and floor-plane homography.
//! 3. [`render_view`] casts one ray per pixel into the height field (a two-level DDA: 8×8-cell
//!    blocks with their maximum height are skipped when the ray passes above them, then the
//!    cells of a block are walked exactly), so tall objects occlude what lies behind them; the
//!    hit surface is a cell top or the side face of a taller cell. The semantic map is the label
//!    of the hit cell. The colour is albedo × (ambient + sun · cos · shadow), shadows are cast by
//!    marching toward the sun, then exposure, white balance, vignetting, blur and Gaussian sensor
//!    noise are applied, all scaled by [`RenderConfig::difficulty`].
//! 4. [`render_region_views`] renders the 1 + [`RenderConfig::oblique_views`] views of a region.
//!
//! [`colorize_semantic`] (mpcat40) and [`colorize_labels`] (any label table) draw semantic maps
//! with their display colours, for pictures.
//!
//! The code is split by job: `height_field` (step 1), `texture` (its procedural materials and
//! hash noise), `camera` (step 2), `raymarch` (the DDA of step 3, for primary and shadow rays),
//! `shade` (lighting, the sensor model and the display colours); the entry points of steps 3 and
//! 4 are here.
//!
//! # Frames and conventions
//!
//! World: metres, `x` right (east), `y` down (south) in the top-down view, `z` up, floor `z = 0`.
//! This frame is *left-handed* (east × south = down). The camera frame is the usual computer
//! vision one (`x` right, `y` down in the image, `z` forward along the optical axis), which is
//! right-handed, so the world→camera rotation `R` of a [`Camera`] is orthogonal with
//! determinant −1. Projection is `λ (u, v, 1)ᵀ = K (R X + t)`. Pixel `(u, v)` coordinates are
//! continuous: the centre of the pixel in column `i`, row `j` is `(i + ½, j + ½)`, and the
//! semantic map / image are indexed `[row, col]` = `[v, u]`.
//!
//! Yaw is measured clockwise when seen from above (from north, `−y`, toward east, `+x`): at yaw 0
//! the camera looks north, so the top of the image is north (for the top-down view, image axes
//! equal world axes); at yaw 90° it looks east. Pitch is the angle of the optical axis below the
//! horizon: 90° is straight down.
//!
//! # Difficulty
//!
//! [`RenderConfig::difficulty`] `d ∈ [0, 1]` (default 0.5) scales every photometric nuisance
//! linearly; geometry and semantics never change with it:
//!
//! | effect | `d = 0` | `d = 1` |
//! |---|---|---|
//! | sun elevation | 75°–85° (short shadows) | 35°–75° (long shadows) |
//! | ambient share of the light | 0.60 (soft shadows) | 0.30–0.60 (dark shadows) |
//! | exposure gain | 1 | 0.65–1.35 |
//! | white balance (per channel) | neutral | ±12 % |
//! | vignetting (corner darkening) | none | up to 30 % |
//! | optical blur (3×3 Gaussian mix) | none | 30–100 % |
//! | Gaussian sensor noise σ (of 255) | 0 | 6–12 |
//! | background (outside the building) grey | 16 | 16–56 |
//!
//! Everything is deterministic in the seed.

mod camera;
mod height_field;
mod raymarch;
mod shade;
mod texture;

use image::{Rgb, RgbImage};
use ndarray::Array2;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::scene::Scene;

pub use camera::{Camera, look_at_region, look_at_region_with_margin};
pub use height_field::{
    HeightField, HeightFieldConfig, MAX_HEIGHTFIELD_CELLS, MAX_SCENE_SIDE_M, check_scene_extent,
};
pub use shade::{
    colorize_labels, colorize_semantic, hashed_label_color, label_colors, mpcat40_colors,
    parse_hex_color,
};

use raymarch::{Grid, Ray};
use shade::{Appearance, Lookup, postprocess, shade};

/// mpcat40 `void`: nothing (outside the building, or a ray that hits nothing).
pub const LABEL_VOID: u16 = 0;
/// mpcat40 `wall`.
pub const LABEL_WALL: u16 = 1;
/// mpcat40 `floor`.
pub const LABEL_FLOOR: u16 = 2;
/// mpcat40 `door` (a free doorway strip).
pub const LABEL_DOOR: u16 = 4;

/// Whether a view looks straight down or obliquely.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewKind {
    /// Pitch 90°.
    TopDown,
    /// Pitch below 90°.
    Oblique,
}

/// A rendered view: RGB, semantic map in the same image frame, and calibration.
#[derive(Debug, Clone)]
pub struct View {
    /// Top-down or oblique.
    pub kind: ViewKind,
    /// The region `[x0, y0, x1, y1]` (metres) the view frames.
    pub region: [f64; 4],
    /// Index of the view within its region (0 = top-down, then the oblique views).
    pub index: usize,
    /// Calibration.
    pub camera: Camera,
    /// Colour image, `width × height`.
    pub rgb: RgbImage,
    /// mpcat40 label per pixel, `[row, col]` = `[v, u]`; 0 (void) where the ray hits nothing.
    pub semantic: Array2<u16>,
}

/// Rendering parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Image side, pixels (square images; default 224).
    pub size: u32,
    /// Oblique views per region (default 8).
    pub oblique_views: usize,
    /// Range of the oblique pitch, degrees (default `[45, 80]`).
    pub pitch_range_deg: [f64; 2],
    /// Field of view of the oblique views, degrees (default 50).
    pub fov_deg: f64,
    /// Field of view of the top-down view, degrees (default 20: a long lens, so that the view is
    /// close to orthographic and walls and furniture lean little).
    pub topdown_fov_deg: f64,
    /// Strength of the photometric nuisances in `[0, 1]` (default 0.5; see the module docs).
    pub difficulty: f64,
    /// Whether to cast shadows (default true).
    pub shadows: bool,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            size: 224,
            oblique_views: 8,
            pitch_range_deg: [45.0, 80.0],
            fov_deg: 50.0,
            topdown_fov_deg: 20.0,
            difficulty: 0.5,
            shadows: true,
        }
    }
}

/// Render one view of `scene` (whose height field is `hf`) through `camera`.
///
/// Deterministic in `seed` (which draws the lighting and sensor parameters and the noise). The
/// view's kind follows the camera's pitch, its region is the camera's region and its index 0.
pub fn render_view(
    scene: &Scene,
    hf: &HeightField,
    camera: &Camera,
    cfg: &RenderConfig,
    seed: u64,
) -> View {
    let w = camera.width.max(1) as usize;
    let h = camera.height.max(1) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let app = Appearance::sample(&mut rng, cfg.difficulty);
    let mut semantic = Array2::<u16>::zeros((h, w));
    let mut buf = vec![0.0f32; w * h * 3];
    let bg = app.background as f32;
    let kind = if camera.is_top_down() {
        ViewKind::TopDown
    } else {
        ViewKind::Oblique
    };

    if let Some(grid) = Grid::new(hf) {
        let res = hf.px_per_m;
        let r = &camera.rotation;
        let c = camera.position;
        let o = [c[0] * res, c[1] * res, c[2]];
        let sun_ray = Ray::new([0.0; 3], [app.sun[0] * res, app.sun[1] * res, app.sun[2]]);
        let wall_rgb = scene.materials.wall_color;
        for v in 0..h {
            let b = (v as f64 + 0.5 - camera.cy) / camera.fy;
            for u in 0..w {
                let a = (u as f64 + 0.5 - camera.cx) / camera.fx;
                let dw = [
                    r[0][0] * a + r[1][0] * b + r[2][0],
                    r[0][1] * a + r[1][1] * b + r[2][1],
                    r[0][2] * a + r[1][2] * b + r[2][2],
                ];
                let idx = (v * w + u) * 3;
                let mut color = [bg; 3];
                if dw[2] < 0.0 {
                    let d = [dw[0] * res, dw[1] * res, dw[2]];
                    let t_floor = -o[2] / d[2];
                    let t_top = if o[2] > grid.zmax {
                        (grid.zmax - o[2]) / d[2]
                    } else {
                        0.0
                    };
                    let ray = Ray::new(o, d);
                    if let Some(hit) = grid.march(&ray, t_top, t_floor) {
                        let label = hf.labels[[hit.iy, hit.ix]];
                        if label != LABEL_VOID {
                            semantic[[v, u]] = label;
                            // Pixel footprint on a top face, in cells (for texture filtering).
                            let len = (dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2]).sqrt();
                            let foot = hit.t * res / camera.fx * (len / -dw[2]).sqrt();
                            let lookup = Lookup {
                                o,
                                d,
                                foot,
                                sun: &sun_ray,
                                wall_rgb,
                                shadows: cfg.shadows,
                            };
                            color = shade(hf, &grid, &app, hit, &lookup);
                        }
                    }
                }
                buf[idx..idx + 3].copy_from_slice(&color);
            }
        }
    }

    postprocess(&mut buf, w, h, &app, &mut rng);
    let mut rgb = RgbImage::new(w as u32, h as u32);
    for (i, px) in rgb.pixels_mut().enumerate() {
        let k = i * 3;
        let q = |x: f32| (x.clamp(0.0, 255.0) + 0.5) as u8;
        *px = Rgb([q(buf[k]), q(buf[k + 1]), q(buf[k + 2])]);
    }
    View {
        kind,
        region: camera.region,
        index: 0,
        camera: camera.clone(),
        rgb,
        semantic,
    }
}

/// Render the views of one region: a top-down view (index 0) and `cfg.oblique_views` oblique
/// views (indices 1…) with pitch uniform in `cfg.pitch_range_deg` and yaw uniform in
/// `[0, 360)`, all `cfg.size` pixels square. Deterministic in `seed`.
pub fn render_region_views(
    scene: &Scene,
    hf: &HeightField,
    region_bounds: [f64; 4],
    cfg: &RenderConfig,
    seed: u64,
) -> Vec<View> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cams = Vec::with_capacity(cfg.oblique_views + 1);
    cams.push(look_at_region(
        region_bounds,
        90.0,
        0.0,
        cfg.size,
        cfg.topdown_fov_deg,
    ));
    let [p0, p1] = cfg.pitch_range_deg;
    let (p0, p1) = (p0.min(p1), p0.max(p1));
    for _ in 0..cfg.oblique_views {
        let pitch = if p1 > p0 {
            rng.random_range(p0..p1)
        } else {
            p0
        };
        let yaw = rng.random_range(0.0..360.0);
        cams.push(look_at_region(
            region_bounds,
            pitch,
            yaw,
            cfg.size,
            cfg.fov_deg,
        ));
    }
    cams.iter()
        .enumerate()
        .map(|(i, cam)| {
            let s = rng.next_u64();
            let mut view = render_view(scene, hf, cam, cfg, s);
            view.index = i;
            view.kind = if i == 0 {
                ViewKind::TopDown
            } else {
                ViewKind::Oblique
            };
            view
        })
        .collect()
}
