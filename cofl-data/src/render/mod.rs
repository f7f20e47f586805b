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
//!
//! Size: over 1,000 lines as one job, the 2.5D renderer: the height field, the camera and the
//! rasteriser share their calibration types and are tested together (`tests/render.rs`); the
//! candidate split is height field / camera / shading modules.

use image::{Rgb, RgbImage};
use ndarray::{Array2, Array3};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::scene::{Object, Scene, Shape};

/// mpcat40 `void`: nothing (outside the building, or a ray that hits nothing).
pub const LABEL_VOID: u16 = 0;
/// mpcat40 `wall`.
pub const LABEL_WALL: u16 = 1;
/// mpcat40 `floor`.
pub const LABEL_FLOOR: u16 = 2;
/// mpcat40 `door` (a free doorway strip).
pub const LABEL_DOOR: u16 = 4;

/// Side length, in cells, of the blocks of the coarse maximum-height grid used to skip space.
const BLOCK: usize = 8;

// ---------------------------------------------------------------------------------------------
// Height field
// ---------------------------------------------------------------------------------------------

/// Parameters of [`HeightField::build`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HeightFieldConfig {
    /// Resolution, cells per metre (default 50, i.e. 2 cm cells).
    pub px_per_m: f64,
    /// Walls are cut at this height, metres (default 1.0), like a dollhouse view; the cut top is
    /// drawn as a darker section.
    pub wall_cut_height: f64,
    /// Strength of the baked ambient occlusion (darkening of floors next to taller things), 0 to
    /// disable (default 1).
    pub ambient_occlusion: f64,
}

impl Default for HeightFieldConfig {
    fn default() -> Self {
        Self {
            px_per_m: 50.0,
            wall_cut_height: 1.0,
            ambient_occlusion: 1.0,
        }
    }
}

/// A scene rasterised top-down: per cell the label, the top height and the albedo.
///
/// Cell `(row, col)` covers `x ∈ [col, col + 1) / px_per_m`, `y ∈ [row, row + 1) / px_per_m`.
/// Floors are at height 0 (label 2 inside rooms, 4 in doorways, 0 outside the rooms); walls
/// (label 1) are cut at the configured height; objects carry their mpcat40 label and height,
/// details (pillows, …) add their extra height and keep the label of their object.
#[derive(Debug, Clone)]
pub struct HeightField {
    px_per_m: f64,
    wall_cut_height: f64,
    labels: Array2<u16>,
    top: Array2<f32>,
    albedo: Array3<u8>,
    /// `albedo` averaged over 2×2 cells.
    albedo_half: Array3<u8>,
    /// Surface id per cell: 0 floor / void, 1 wall, then objects and details (index into
    /// `side_colors`).
    owner: Array2<u16>,
    /// Outward horizontal normal of the footprint the cell belongs to, scaled by 127.
    normal: Array2<[i8; 2]>,
    /// Colour of the side faces of each surface id.
    side_colors: Vec<[u8; 3]>,
    /// Maximum of `top` over blocks of `BLOCK × BLOCK` cells.
    coarse: Array2<f32>,
    /// Minimum of `top` over the same blocks.
    coarse_min: Array2<f32>,
    max_height: f32,
}

/// An object or detail footprint with its frame.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    cx: f64,
    cy: f64,
    cos: f64,
    sin: f64,
    hx: f64,
    hy: f64,
    shape: Shape,
}

impl Footprint {
    fn new(center: [f64; 2], half: [f64; 2], yaw: f64, shape: Shape) -> Self {
        let (sin, cos) = yaw.sin_cos();
        Self {
            cx: center[0],
            cy: center[1],
            cos,
            sin,
            hx: half[0].abs().max(1e-6),
            hy: half[1].abs().max(1e-6),
            shape,
        }
    }

    /// World point → local frame.
    fn local(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.cx, y - self.cy);
        (
            self.cos * dx + self.sin * dy,
            -self.sin * dx + self.cos * dy,
        )
    }

    /// Local direction → world direction.
    fn world_dir(&self, lx: f64, ly: f64) -> (f64, f64) {
        (self.cos * lx - self.sin * ly, self.sin * lx + self.cos * ly)
    }

    fn inside(&self, lx: f64, ly: f64) -> bool {
        match self.shape {
            Shape::Box => lx.abs() <= self.hx && ly.abs() <= self.hy,
            Shape::Ellipse => (lx / self.hx).powi(2) + (ly / self.hy).powi(2) <= 1.0,
        }
    }

    /// Approximate distance to the boundary (inside points), metres.
    fn edge_distance(&self, lx: f64, ly: f64) -> f64 {
        match self.shape {
            Shape::Box => (self.hx - lx.abs()).min(self.hy - ly.abs()),
            Shape::Ellipse => {
                let q = ((lx / self.hx).powi(2) + (ly / self.hy).powi(2)).sqrt();
                (1.0 - q) * self.hx.min(self.hy)
            }
        }
    }

    /// Outward world normal of the nearest boundary.
    fn normal(&self, lx: f64, ly: f64) -> (f64, f64) {
        let (nx, ny) = match self.shape {
            Shape::Box => {
                if self.hx - lx.abs() < self.hy - ly.abs() {
                    (lx.signum(), 0.0)
                } else {
                    (0.0, ly.signum())
                }
            }
            Shape::Ellipse => {
                let (gx, gy) = (lx / (self.hx * self.hx), ly / (self.hy * self.hy));
                let n = (gx * gx + gy * gy).sqrt();
                if n > 0.0 {
                    (gx / n, gy / n)
                } else {
                    (1.0, 0.0)
                }
            }
        };
        self.world_dir(nx, ny)
    }

    /// World axis-aligned bounds `[x0, y0, x1, y1]`.
    fn bounds(&self) -> [f64; 4] {
        let ex = self.cos.abs() * self.hx + self.sin.abs() * self.hy;
        let ey = self.sin.abs() * self.hx + self.cos.abs() * self.hy;
        [self.cx - ex, self.cy - ey, self.cx + ex, self.cy + ey]
    }
}

/// How an object's top surface is textured.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Material {
    Wood,
    Fabric,
    Ceramic,
    Plant,
    Screen,
    Plain,
}

fn material_of(label: u16) -> Material {
    match label {
        3 | 5 | 7 | 13 | 19 | 27 | 31 | 36 => Material::Wood,
        8 | 10 | 11 | 12 | 34 | 38 => Material::Fabric,
        15 | 18 | 23 | 25 => Material::Ceramic,
        14 => Material::Plant,
        22 => Material::Screen,
        _ => Material::Plain,
    }
}

fn mul_color(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| ((v as f64 * f).clamp(0.0, 255.0) + 0.5) as u8)
}

impl HeightField {
    /// Rasterise `scene` (deterministic; the textures are seeded by the scene's
    /// `materials.texture_seed`).
    pub fn build(scene: &Scene, cfg: &HeightFieldConfig) -> Self {
        let res = if cfg.px_per_m.is_finite() && cfg.px_per_m > 0.0 {
            cfg.px_per_m
        } else {
            50.0
        };
        let nx = ((scene.width_m.max(0.0) * res).ceil() as usize).max(1);
        let ny = ((scene.height_m.max(0.0) * res).ceil() as usize).max(1);
        let mut labels = Array2::<u16>::zeros((ny, nx));
        let mut top = Array2::<f32>::zeros((ny, nx));
        let mut albedo = Array3::<u8>::zeros((ny, nx, 3));
        let mut owner = Array2::<u16>::zeros((ny, nx));
        let mut normal = Array2::from_elem((ny, nx), [0i8; 2]);
        let mats = &scene.materials;
        let seed = (mats.texture_seed ^ (mats.texture_seed >> 32)) as u32;
        let cell = 1.0 / res;
        let wall_cut = cfg.wall_cut_height.max(0.0);

        // Cell range covering the world interval [a, b).
        let span = |a: f64, b: f64, n: usize| -> std::ops::Range<usize> {
            let lo = ((a * res - 0.5).ceil().max(0.0) as usize).min(n);
            let hi = ((b * res - 0.5).ceil().max(0.0) as usize).min(n);
            lo..hi.max(lo)
        };
        let center = |i: usize| (i as f64 + 0.5) * cell;

        let mut side_colors: Vec<[u8; 3]> = vec![[0, 0, 0], mats.wall_color];

        // Floors.
        for room in &scene.rooms {
            let [x0, y0, x1, y1] = room.bounds;
            let base = mats
                .floor_colors
                .get(room.index)
                .copied()
                .unwrap_or([150, 130, 110]);
            let pattern = mats.floor_patterns.get(room.index).copied().unwrap_or(0);
            let rseed = hash3(room.index as i32, 17, seed);
            let tex = FloorTexture::new(pattern, rseed, cell);
            for r in span(y0, y1, ny) {
                for c in span(x0, x1, nx) {
                    let (x, y) = (center(c), center(r));
                    labels[[r, c]] = LABEL_FLOOR;
                    let f = tex.factor(x, y);
                    let col = mul_color(base, f);
                    for k in 0..3 {
                        albedo[[r, c, k]] = col[k];
                    }
                }
            }
        }

        // Doorways: strips across the wall gap, as thick as the thickest wall.
        let wall_t = scene
            .walls
            .iter()
            .map(|w| w.thickness)
            .fold(0.0f64, f64::max);
        let wall_t = if wall_t > 0.0 { wall_t } else { 0.15 };
        for door in &scene.doors {
            let (hx, hy) = if door.vertical {
                (0.5 * wall_t, 0.5 * door.width)
            } else {
                (0.5 * door.width, 0.5 * wall_t)
            };
            let [dx, dy] = door.center;
            for r in span(dy - hy, dy + hy, ny) {
                for c in span(dx - hx, dx + hx, nx) {
                    labels[[r, c]] = LABEL_DOOR;
                    let (x, y) = (center(c), center(r));
                    let along = if door.vertical { y } else { x };
                    let g = fbm(
                        along * 3.0,
                        (if door.vertical { x } else { y }) * 40.0,
                        seed ^ 0xd00,
                        2,
                    );
                    let col = mul_color([120, 92, 64], 0.9 + 0.2 * g);
                    for k in 0..3 {
                        albedo[[r, c, k]] = col[k];
                    }
                }
            }
        }

        // Walls: rectangles along the segments; ends are extended by half the thickness to close
        // corners, except where a doorway starts.
        let wall_top = {
            let w = mats.wall_color;
            [
                (w[0] as f64 * 0.55 + 40.0) as u8,
                (w[1] as f64 * 0.55 + 40.0) as u8,
                (w[2] as f64 * 0.55 + 40.0) as u8,
            ]
        };
        for wall in &scene.walls {
            let (ax, ay, bx, by) = (wall.a[0], wall.a[1], wall.b[0], wall.b[1]);
            let len = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt();
            if len <= 0.0 || wall.thickness <= 0.0 {
                continue;
            }
            let (ux, uy) = ((bx - ax) / len, (by - ay) / len);
            let (px, py) = (-uy, ux);
            let ht = 0.5 * wall.thickness;
            let near_door = |x: f64, y: f64| {
                scene.doors.iter().any(|d| {
                    let dist = ((x - d.center[0]).powi(2) + (y - d.center[1]).powi(2)).sqrt();
                    dist <= 0.5 * d.width + ht + 0.02
                })
            };
            let ext_a = if near_door(ax, ay) { 0.0 } else { ht };
            let ext_b = if near_door(bx, by) { 0.0 } else { ht };
            let h = wall.height.min(wall_cut) as f32;
            let xs = [ax - ext_a * ux, bx + ext_b * ux];
            let ys = [ay - ext_a * uy, by + ext_b * uy];
            let x0 = xs[0].min(xs[1]) - ht;
            let x1 = xs[0].max(xs[1]) + ht;
            let y0 = ys[0].min(ys[1]) - ht;
            let y1 = ys[0].max(ys[1]) + ht;
            for r in span(y0, y1 + cell, ny) {
                for c in span(x0, x1 + cell, nx) {
                    let (x, y) = (center(c), center(r));
                    let along = (x - ax) * ux + (y - ay) * uy;
                    let across = (x - ax) * px + (y - ay) * py;
                    if along < -ext_a || along > len + ext_b || across.abs() > ht {
                        continue;
                    }
                    labels[[r, c]] = LABEL_WALL;
                    top[[r, c]] = h;
                    owner[[r, c]] = 1;
                    let s = across.signum();
                    normal[[r, c]] = [(s * px * 127.0) as i8, (s * py * 127.0) as i8];
                    let g = value_noise(x * 12.0, y * 12.0, seed ^ 0x3a11);
                    let col = mul_color(wall_top, 0.93 + 0.1 * g);
                    for k in 0..3 {
                        albedo[[r, c, k]] = col[k];
                    }
                }
            }
        }

        // Objects, lowest first so that taller ones win where footprints overlap.
        let mut order: Vec<usize> = (0..scene.objects.len()).collect();
        order.sort_by(|&a, &b| scene.objects[a].height.total_cmp(&scene.objects[b].height));
        for &oi in &order {
            let obj = &scene.objects[oi];
            let id = side_id(&mut side_colors, mul_color(obj.color, 0.92));
            let fp = Footprint::new(obj.center, obj.half, obj.yaw, obj.shape);
            let oseed = hash3(oi as i32, 91, seed);
            let h = obj.height.max(0.0) as f32;
            let [x0, y0, x1, y1] = fp.bounds();
            for r in span(y0, y1 + cell, ny) {
                for c in span(x0, x1 + cell, nx) {
                    if labels[[r, c]] == LABEL_WALL || top[[r, c]] > h {
                        continue;
                    }
                    let (x, y) = (center(c), center(r));
                    let (lx, ly) = fp.local(x, y);
                    if !fp.inside(lx, ly) {
                        continue;
                    }
                    let col = object_texture(obj, &fp, lx, ly, oseed, cell);
                    let basin = basin_depth(obj, &fp, lx, ly);
                    labels[[r, c]] = obj.label;
                    top[[r, c]] = h - basin - dome_drop(obj, &fp, lx, ly, oseed);
                    owner[[r, c]] = id;
                    let (nxv, nyv) = fp.normal(lx, ly);
                    normal[[r, c]] = [(nxv * 127.0) as i8, (nyv * 127.0) as i8];
                    for k in 0..3 {
                        albedo[[r, c, k]] = col[k];
                    }
                }
            }
            for (di, det) in obj.details.iter().enumerate() {
                let (wx, wy) = fp.world_dir(det.center[0], det.center[1]);
                let dfp = Footprint::new(
                    [obj.center[0] + wx, obj.center[1] + wy],
                    det.half,
                    obj.yaw,
                    det.shape,
                );
                let did = side_id(&mut side_colors, mul_color(det.color, 0.9));
                let dh = (obj.height + det.height.max(0.0)) as f32;
                let dseed = hash3(di as i32, oi as i32, seed ^ 0x5eed);
                let [x0, y0, x1, y1] = dfp.bounds();
                for r in span(y0, y1 + cell, ny) {
                    for c in span(x0, x1 + cell, nx) {
                        if labels[[r, c]] == LABEL_WALL || top[[r, c]] > dh {
                            continue;
                        }
                        let (x, y) = (center(c), center(r));
                        let (lx, ly) = dfp.local(x, y);
                        if !dfp.inside(lx, ly) {
                            continue;
                        }
                        let e = dfp.edge_distance(lx, ly);
                        let n = fbm(lx * 60.0, ly * 60.0, dseed, 2);
                        let f = (0.94 + 0.1 * n) * bevel(e, cell, 0.8) * puff(e, &dfp);
                        let col = mul_color(det.color, f);
                        labels[[r, c]] = obj.label;
                        top[[r, c]] = dh;
                        owner[[r, c]] = did;
                        let (nxv, nyv) = dfp.normal(lx, ly);
                        normal[[r, c]] = [(nxv * 127.0) as i8, (nyv * 127.0) as i8];
                        for k in 0..3 {
                            albedo[[r, c, k]] = col[k];
                        }
                    }
                }
            }
        }

        if cfg.ambient_occlusion > 0.0 {
            bake_ambient_occlusion(&top, &labels, &mut albedo, res, cfg.ambient_occlusion);
        }

        let (hy, hx) = (ny.div_ceil(2), nx.div_ceil(2));
        let albedo_half = Array3::from_shape_fn((hy, hx, 3), |(r, c, k)| {
            let (r0, c0) = (2 * r, 2 * c);
            let (r1, c1) = ((r0 + 1).min(ny - 1), (c0 + 1).min(nx - 1));
            let sum = albedo[[r0, c0, k]] as u32
                + albedo[[r0, c1, k]] as u32
                + albedo[[r1, c0, k]] as u32
                + albedo[[r1, c1, k]] as u32;
            ((sum + 2) / 4) as u8
        });
        let nbx = nx.div_ceil(BLOCK);
        let nby = ny.div_ceil(BLOCK);
        let mut coarse = Array2::<f32>::zeros((nby, nbx));
        let mut coarse_min = Array2::<f32>::from_elem((nby, nbx), f32::INFINITY);
        for ((r, c), &t) in top.indexed_iter() {
            let b = &mut coarse[[r / BLOCK, c / BLOCK]];
            *b = b.max(t);
            let b = &mut coarse_min[[r / BLOCK, c / BLOCK]];
            *b = b.min(t);
        }
        let max_height = top.iter().fold(0.0f32, |a, &b| a.max(b));
        Self {
            px_per_m: res,
            wall_cut_height: wall_cut,
            labels,
            top,
            albedo,
            albedo_half,
            owner,
            normal,
            side_colors,
            coarse,
            coarse_min,
            max_height,
        }
    }

    /// Cells per metre.
    pub fn px_per_m(&self) -> f64 {
        self.px_per_m
    }

    /// The height walls were cut at, metres.
    pub fn wall_cut_height(&self) -> f64 {
        self.wall_cut_height
    }

    /// `(rows, cols)` of the grid.
    pub fn dim(&self) -> (usize, usize) {
        self.labels.dim()
    }

    /// mpcat40 label per cell.
    pub fn labels(&self) -> &Array2<u16> {
        &self.labels
    }

    /// Height of the top surface per cell, metres.
    pub fn top(&self) -> &Array2<f32> {
        &self.top
    }

    /// Albedo per cell, `(rows, cols, 3)` sRGB, textures and ambient occlusion included.
    pub fn albedo(&self) -> &Array3<u8> {
        &self.albedo
    }

    /// The tallest top in the field, metres.
    pub fn max_height(&self) -> f64 {
        self.max_height as f64
    }

    /// The cell `(row, col)` containing the world point `(x, y)`, if inside the grid.
    pub fn cell_at(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let (ny, nx) = self.dim();
        let (c, r) = ((x * self.px_per_m).floor(), (y * self.px_per_m).floor());
        (c >= 0.0 && r >= 0.0 && (c as usize) < nx && (r as usize) < ny)
            .then_some((r as usize, c as usize))
    }

    /// The label at the world point `(x, y)` (void outside the grid).
    pub fn label_at(&self, x: f64, y: f64) -> u16 {
        self.cell_at(x, y)
            .map_or(LABEL_VOID, |(r, c)| self.labels[[r, c]])
    }

    /// The top height at the world point `(x, y)` (0 outside the grid).
    pub fn top_at(&self, x: f64, y: f64) -> f64 {
        self.cell_at(x, y)
            .map_or(0.0, |(r, c)| self.top[[r, c]] as f64)
    }
}

fn side_id(colors: &mut Vec<[u8; 3]>, c: [u8; 3]) -> u16 {
    if colors.len() >= u16::MAX as usize {
        return 0;
    }
    colors.push(c);
    (colors.len() - 1) as u16
}

/// Edge darkening: 1 inside, `edge` at the boundary, over about two cells.
fn bevel(edge_dist: f64, cell: f64, edge: f64) -> f64 {
    let t = (edge_dist / (2.0 * cell)).clamp(0.0, 1.0);
    edge + (1.0 - edge) * t
}

/// A soft rounded look for cushions: brighter in the middle.
fn puff(edge_dist: f64, fp: &Footprint) -> f64 {
    let m = fp.hx.min(fp.hy).max(1e-3);
    0.9 + 0.12 * (edge_dist / m).clamp(0.0, 1.0)
}

/// How far below the object's height its top lies at `(lx, ly)`: plants are domes with a
/// leafy, uneven crown; everything else is flat.
fn dome_drop(obj: &Object, fp: &Footprint, lx: f64, ly: f64, seed: u32) -> f32 {
    if material_of(obj.label) != Material::Plant {
        return 0.0;
    }
    let q = ((lx / fp.hx).powi(2) + (ly / fp.hy).powi(2)).min(1.0);
    let leaves = fbm(lx * 12.0, ly * 12.0, seed ^ 0x1eaf, 2);
    let crown = 0.35 * obj.height.min(1.0);
    (crown * (1.0 - (1.0 - q).sqrt()) + 0.06 * leaves) as f32
}

/// Depth of the basin of sinks and bathtubs (a lowered inner area), metres.
fn basin_depth(obj: &Object, fp: &Footprint, lx: f64, ly: f64) -> f32 {
    let (frac, depth) = match obj.label {
        25 => (0.78, 0.6),
        15 => (0.65, 0.5),
        _ => return 0.0,
    };
    let inner = Footprint {
        hx: fp.hx * frac,
        hy: fp.hy * frac,
        shape: Shape::Ellipse,
        ..*fp
    };
    if inner.inside(lx, ly) {
        (obj.height * depth) as f32
    } else {
        0.0
    }
}

/// The albedo of an object's top at local `(lx, ly)`.
fn object_texture(obj: &Object, fp: &Footprint, lx: f64, ly: f64, seed: u32, cell: f64) -> [u8; 3] {
    let e = fp.edge_distance(lx, ly);
    let f = match material_of(obj.label) {
        Material::Wood => {
            let grain = fbm(lx * 2.5, ly * 45.0, seed, 3);
            let ring = (fbm(lx * 0.8, ly * 6.0, seed ^ 7, 2) * 18.0).sin();
            (0.9 + 0.18 * grain + 0.04 * ring) * bevel(e, cell, 0.72)
        }
        Material::Fabric => {
            let n = fbm(lx * 70.0, ly * 70.0, seed, 2);
            let low = value_noise(lx * 4.0, ly * 4.0, seed ^ 3);
            (0.9 + 0.1 * n + 0.06 * low) * bevel(e, cell, 0.75) * puff(e, fp)
        }
        Material::Ceramic => {
            let m = fp.hx.min(fp.hy).max(1e-3);
            let rim = if basin_depth(obj, fp, lx, ly) > 0.0 {
                0.86
            } else {
                1.0
            };
            (0.97 + 0.05 * (e / m).clamp(0.0, 1.0)) * rim * bevel(e, cell, 0.8)
        }
        Material::Plant => {
            let n = fbm(lx * 25.0, ly * 25.0, seed, 3);
            let m = fp.hx.min(fp.hy).max(1e-3);
            (0.45 + 0.9 * n) * (0.75 + 0.3 * (e / m).clamp(0.0, 1.0))
        }
        Material::Screen => {
            let n = value_noise(lx * 8.0, ly * 8.0, seed);
            0.85 + 0.15 * n
        }
        Material::Plain => {
            let n = fbm(lx * 20.0, ly * 20.0, seed, 2);
            (0.94 + 0.1 * n) * bevel(e, cell, 0.78)
        }
    };
    mul_color(obj.color, f)
}

/// Darken cells lower than their surroundings (floors next to walls and furniture).
fn bake_ambient_occlusion(
    top: &Array2<f32>,
    labels: &Array2<u16>,
    albedo: &mut Array3<u8>,
    res: f64,
    strength: f64,
) {
    let (ny, nx) = top.dim();
    let radius = ((0.1 * res).round() as usize).max(1);
    let blurred = box_blur(&box_blur(top, radius), radius);
    for r in 0..ny {
        for c in 0..nx {
            if labels[[r, c]] == LABEL_VOID {
                continue;
            }
            let occ = ((blurred[[r, c]] - top[[r, c]]) as f64 / 0.3).clamp(0.0, 1.0);
            if occ > 0.0 {
                let f = 1.0 - (0.45 * strength * occ).min(0.9);
                for k in 0..3 {
                    albedo[[r, c, k]] = (albedo[[r, c, k]] as f64 * f) as u8;
                }
            }
        }
    }
}

/// Separable box blur of radius `r` (clamped borders).
fn box_blur(a: &Array2<f32>, r: usize) -> Array2<f32> {
    let (ny, nx) = a.dim();
    let mut tmp = Array2::<f32>::zeros((ny, nx));
    let w = (2 * r + 1) as f32;
    for row in 0..ny {
        let mut acc = 0.0f32;
        for k in 0..=2 * r {
            acc += a[[row, k.saturating_sub(r).min(nx - 1)]];
        }
        for c in 0..nx {
            tmp[[row, c]] = acc / w;
            let add = (c + r + 1).min(nx - 1);
            let sub = c.saturating_sub(r);
            acc += a[[row, add]] - a[[row, sub]];
        }
    }
    let mut out = Array2::<f32>::zeros((ny, nx));
    for c in 0..nx {
        let mut acc = 0.0f32;
        for k in 0..=2 * r {
            acc += tmp[[k.saturating_sub(r).min(ny - 1), c]];
        }
        for row in 0..ny {
            out[[row, c]] = acc / w;
            let add = (row + r + 1).min(ny - 1);
            let sub = row.saturating_sub(r);
            acc += tmp[[add, c]] - tmp[[sub, c]];
        }
    }
    out
}

/// Procedural floor texture (a brightness factor around 1).
struct FloorTexture {
    pattern: u8,
    seed: u32,
    cell: f64,
    along_x: bool,
    width: f64,
    length: f64,
}

impl FloorTexture {
    fn new(pattern: u8, seed: u32, cell: f64) -> Self {
        let h1 = unit(hash3(1, 2, seed));
        let h2 = unit(hash3(3, 4, seed));
        let (width, length) = match pattern {
            0 => (0.12 + 0.08 * h1, 0.9 + 0.8 * h2),
            1 => {
                let s = 0.3 + 0.3 * h1;
                (s, s)
            }
            _ => (1.0, 1.0),
        };
        Self {
            pattern,
            seed,
            cell,
            along_x: hash3(5, 6, seed) & 1 == 0,
            width,
            length,
        }
    }

    fn factor(&self, x: f64, y: f64) -> f64 {
        let (a, b) = if self.along_x { (x, y) } else { (y, x) };
        match self.pattern {
            0 => {
                // Planks: rows across `b`, staggered joints along `a`, grain along `a`.
                let row = (b / self.width).floor();
                let off = unit(hash3(row as i32, 11, self.seed)) * self.length;
                let col = ((a + off) / self.length).floor();
                let tone = unit(hash3(row as i32, col as i32, self.seed ^ 0x9e37));
                let grain = fbm(a * 1.5, b * 30.0, self.seed ^ (col as u32), 3);
                let mut f = 0.9 + 0.16 * tone + 0.14 * (grain - 0.5);
                let fb = b - row * self.width;
                let fa = a + off - col * self.length;
                if fb < self.cell || fa < self.cell {
                    f *= 0.72;
                }
                f
            }
            1 => {
                // Tiles with grout lines.
                let (ti, tj) = ((a / self.width).floor(), (b / self.width).floor());
                let fa = a - ti * self.width;
                let fb = b - tj * self.width;
                if fa < self.cell || fb < self.cell {
                    return 1.12;
                }
                let tone = unit(hash3(ti as i32, tj as i32, self.seed));
                let marble = fbm(a * 6.0, b * 6.0, self.seed ^ 0x77, 3);
                0.95 + 0.07 * tone + 0.08 * (marble - 0.5)
            }
            _ => {
                // Carpet: fine fibre noise and slow mottling.
                let fine = unit(hash3(
                    (x / self.cell) as i32,
                    (y / self.cell) as i32,
                    self.seed,
                ));
                let mottle = fbm(x * 2.0, y * 2.0, self.seed ^ 0x51, 2);
                0.92 + 0.1 * fine + 0.12 * (mottle - 0.5)
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Hash noise
// ---------------------------------------------------------------------------------------------

fn hash3(x: i32, y: i32, s: u32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ s.wrapping_mul(0xcb1a_b31f).wrapping_add(0x9e37_79b9);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h
}

fn unit(h: u32) -> f64 {
    h as f64 / u32::MAX as f64
}

/// Smooth value noise in `[0, 1]`.
fn value_noise(x: f64, y: f64, s: u32) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i32, yf as i32);
    let (fx, fy) = (x - xf, y - yf);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let v00 = unit(hash3(ix, iy, s));
    let v10 = unit(hash3(ix.wrapping_add(1), iy, s));
    let v01 = unit(hash3(ix, iy.wrapping_add(1), s));
    let v11 = unit(hash3(ix.wrapping_add(1), iy.wrapping_add(1), s));
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

/// Fractal value noise in `[0, 1]`.
fn fbm(x: f64, y: f64, s: u32, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * f, y * f, s.wrapping_add(o.wrapping_mul(0x68e3_1da4)));
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

// ---------------------------------------------------------------------------------------------
// Camera
// ---------------------------------------------------------------------------------------------

/// A pinhole camera: intrinsics, extrinsics and the floor-plane homography.
///
/// `λ (u, v, 1)ᵀ = K (R X + t)` with `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, `R` the
/// world→camera rotation (determinant −1, see the module docs), `t = −R C` and `C` the camera
/// position. The floor homography is `H = K [r₁ r₂ t]` (`rᵢ` the columns of `R`): it maps a floor
/// point `(x, y, 1)` to `λ (u, v, 1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along `u`, pixels.
    pub fx: f64,
    /// Focal length along `v`, pixels.
    pub fy: f64,
    /// Principal point `u`, pixels.
    pub cx: f64,
    /// Principal point `v`, pixels.
    pub cy: f64,
    /// World→camera rotation `R` (row-major; rows are the camera axes in world coordinates).
    pub rotation: [[f64; 3]; 3],
    /// Translation `t = −R C`.
    pub translation: [f64; 3],
    /// Camera centre `C` in the world, metres.
    pub position: [f64; 3],
    /// Pitch below the horizon, degrees (90 = straight down).
    pub pitch_deg: f64,
    /// Yaw, degrees clockwise from north seen from above.
    pub yaw_deg: f64,
    /// Floor-plane homography `H` (row-major), world `(x, y, 1)` → pixel `λ (u, v, 1)`.
    pub homography: [[f64; 3]; 3],
    /// The region `[x0, y0, x1, y1]` (metres) the camera was framed on.
    pub region: [f64; 4],
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Camera {
    /// A camera at `position` whose axes (in world coordinates) are `right`, `down` and
    /// `forward`.
    #[allow(clippy::too_many_arguments)]
    fn from_axes(
        size: u32,
        focal: f64,
        position: [f64; 3],
        right: [f64; 3],
        down: [f64; 3],
        forward: [f64; 3],
        pitch_deg: f64,
        yaw_deg: f64,
        region: [f64; 4],
    ) -> Self {
        let rotation = [right, down, forward];
        let rc = mat_vec(&rotation, position);
        let translation = [-rc[0], -rc[1], -rc[2]];
        let c = 0.5 * size as f64;
        let mut cam = Self {
            width: size,
            height: size,
            fx: focal,
            fy: focal,
            cx: c,
            cy: c,
            rotation,
            translation,
            position,
            pitch_deg,
            yaw_deg,
            homography: [[0.0; 3]; 3],
            region,
        };
        let k = cam.intrinsics();
        let r = &cam.rotation;
        let m = [
            [r[0][0], r[0][1], translation[0]],
            [r[1][0], r[1][1], translation[1]],
            [r[2][0], r[2][1], translation[2]],
        ];
        let mut h = [[0.0; 3]; 3];
        for (i, row) in h.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|l| k[i][l] * m[l][j]).sum();
            }
        }
        cam.homography = h;
        cam
    }

    /// The intrinsic matrix `K`.
    pub fn intrinsics(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// The projection matrix `P = K [R | t]` (3×4, row-major).
    pub fn projection_matrix(&self) -> [[f64; 4]; 3] {
        let k = self.intrinsics();
        let mut p = [[0.0; 4]; 3];
        for (i, row) in p.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3)
                    .map(|l| {
                        let m = if j < 3 {
                            self.rotation[l][j]
                        } else {
                            self.translation[l]
                        };
                        k[i][l] * m
                    })
                    .sum();
            }
        }
        p
    }

    /// Whether this is a top-down view (pitch 90°).
    pub fn is_top_down(&self) -> bool {
        self.pitch_deg >= 90.0 - 1e-6
    }

    /// The point `p` in camera coordinates, `R p + t`.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let q = mat_vec(&self.rotation, p);
        [
            q[0] + self.translation[0],
            q[1] + self.translation[1],
            q[2] + self.translation[2],
        ]
    }

    /// Pixel `(u, v)` of the world point `p` (`None` when it is not in front of the camera).
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let q = self.to_camera(p);
        (q[2] > 1e-9).then(|| {
            [
                self.fx * q[0] / q[2] + self.cx,
                self.fy * q[1] / q[2] + self.cy,
            ]
        })
    }

    /// Pixel of the floor point `(x, y)` through the homography (`None` behind the camera).
    pub fn project_floor(&self, x: f64, y: f64) -> Option<[f64; 2]> {
        let h = mat_vec(&self.homography, [x, y, 1.0]);
        (h[2] > 1e-9).then(|| [h[0] / h[2], h[1] / h[2]])
    }

    /// The world direction (unit) of the ray through pixel `(u, v)`.
    pub fn ray_direction(&self, u: f64, v: f64) -> [f64; 3] {
        let a = (u - self.cx) / self.fx;
        let b = (v - self.cy) / self.fy;
        let r = &self.rotation;
        let d = [
            r[0][0] * a + r[1][0] * b + r[2][0],
            r[0][1] * a + r[1][1] * b + r[2][1],
            r[0][2] * a + r[1][2] * b + r[2][2],
        ];
        let n = dot(d, d).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    }

    /// The floor point `(x, y)` seen at pixel `(u, v)` (the inverse homography), if the ray
    /// goes down.
    pub fn floor_point(&self, u: f64, v: f64) -> Option<[f64; 2]> {
        let d = self.ray_direction(u, v);
        if d[2] >= -1e-12 {
            return None;
        }
        let t = -self.position[2] / d[2];
        Some([self.position[0] + t * d[0], self.position[1] + t * d[1]])
    }
}

/// A square camera of `size_px` pixels and field of view `fov_deg` (both axes), looking at the
/// region `bounds = [x0, y0, x1, y1]` (metres, on the floor) with the given pitch (degrees below
/// the horizon, 90 = top-down) and yaw (degrees clockwise from north, seen from above).
///
/// The camera is placed so that the region's floor rectangle fills the image: the projected
/// region is centred and its larger extent spans the image up to a 2 % margin.
pub fn look_at_region(
    bounds: [f64; 4],
    pitch_deg: f64,
    yaw_deg: f64,
    size_px: u32,
    fov_deg: f64,
) -> Camera {
    look_at_region_with_margin(bounds, pitch_deg, yaw_deg, size_px, fov_deg, 0.02)
}

/// [`look_at_region`] with an explicit margin, a fraction of the half image size left around
/// the region.
pub fn look_at_region_with_margin(
    bounds: [f64; 4],
    pitch_deg: f64,
    yaw_deg: f64,
    size_px: u32,
    fov_deg: f64,
    margin: f64,
) -> Camera {
    let size = size_px.max(1);
    let pitch = pitch_deg.clamp(1.0, 90.0);
    let fov = fov_deg.clamp(1.0, 170.0);
    let (th, ps) = (pitch.to_radians(), yaw_deg.to_radians());
    let heading = [ps.sin(), -ps.cos(), 0.0];
    let (st, ct) = th.sin_cos();
    let forward = [ct * heading[0], ct * heading[1], -st];
    let right = [-heading[1], heading[0], 0.0];
    let down = [-st * heading[0], -st * heading[1], -ct];
    let half_tan = (0.5 * fov).to_radians().tan() * (1.0 - margin.clamp(0.0, 0.9));
    let focal = 0.5 * size as f64 / (0.5 * fov).to_radians().tan();
    let [x0, y0, x1, y1] = bounds;
    let corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
    let extent = ((x1 - x0).abs().max((y1 - y0).abs())).max(1e-3);

    let place = |target: [f64; 2]| -> Camera {
        let mut dist: f64 = 0.0;
        for c in &corners {
            let p = [c[0] - target[0], c[1] - target[1], 0.0];
            let xc = dot(right, p);
            let yc = dot(down, p);
            let zc = dot(forward, p);
            dist = dist.max(xc.abs().max(yc.abs()) / half_tan - zc);
        }
        let dist = dist.max(0.1 * extent);
        let pos = [
            target[0] - dist * forward[0],
            target[1] - dist * forward[1],
            -dist * forward[2],
        ];
        Camera::from_axes(
            size, focal, pos, right, down, forward, pitch, yaw_deg, bounds,
        )
    };

    let mut target = [0.5 * (x0 + x1), 0.5 * (y0 + y1)];
    let mut cam = place(target);
    for _ in 0..8 {
        let mut bb = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for c in &corners {
            if let Some([u, v]) = cam.project_floor(c[0], c[1]) {
                bb = [bb[0].min(u), bb[1].min(v), bb[2].max(u), bb[3].max(v)];
            }
        }
        let Some(t) = cam.floor_point(0.5 * (bb[0] + bb[2]), 0.5 * (bb[1] + bb[3])) else {
            break;
        };
        if !(t[0].is_finite() && t[1].is_finite()) {
            break;
        }
        let moved = ((t[0] - target[0]).powi(2) + (t[1] - target[1]).powi(2)).sqrt();
        target = t;
        cam = place(target);
        if moved < 1e-6 * extent {
            break;
        }
    }
    cam
}

// ---------------------------------------------------------------------------------------------
// Views and rendering
// ---------------------------------------------------------------------------------------------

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
#[serde(default)]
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

/// Per-view lighting and sensor parameters, drawn from the seed and the difficulty.
#[derive(Debug, Clone)]
struct Appearance {
    /// Unit vector toward the sun.
    sun: [f64; 3],
    ambient: f64,
    direct: f64,
    gain: [f64; 3],
    vignette: f64,
    blur: f64,
    noise_sigma: f64,
    background: f64,
}

impl Appearance {
    fn sample(rng: &mut ChaCha8Rng, difficulty: f64) -> Self {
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

/// The result of a march: the cell hit, the ray parameter, and which face.
#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    ix: usize,
    iy: usize,
    top_face: bool,
    /// Axis of the cell boundary crossed when entering the cell (0 = x, 1 = y, 2 = from above).
    axis: u8,
}

/// Borrowed, flat view of a height field for marching.
struct Grid<'a> {
    nx: usize,
    ny: usize,
    nbx: usize,
    nby: usize,
    top: &'a [f32],
    coarse: &'a [f32],
    coarse_min: &'a [f32],
    zmax: f64,
}

/// A ray `o + t d` in grid units (x, y in cells, z in metres) with its precomputed inverse.
#[derive(Debug, Clone, Copy)]
struct Ray {
    o: [f64; 3],
    d: [f64; 3],
    /// `1 / d` for x and y (infinite for 0).
    inv: [f64; 2],
}

impl Ray {
    fn new(o: [f64; 3], d: [f64; 3]) -> Self {
        let inv = [
            if d[0] != 0.0 {
                1.0 / d[0]
            } else {
                f64::INFINITY
            },
            if d[1] != 0.0 {
                1.0 / d[1]
            } else {
                f64::INFINITY
            },
        ];
        Self { o, d, inv }
    }

    /// DDA state along axis `k` for cells of `size` starting in cell `cell`: step, first
    /// boundary crossing, crossing interval.
    #[inline]
    fn axis(&self, k: usize, cell: usize, size: f64) -> (isize, f64, f64) {
        let (o, d, inv) = (self.o[k], self.d[k], self.inv[k]);
        if d > 0.0 {
            (1, ((cell + 1) as f64 * size - o) * inv, size * inv)
        } else if d < 0.0 {
            (-1, (cell as f64 * size - o) * inv, -size * inv)
        } else {
            (0, f64::INFINITY, f64::INFINITY)
        }
    }
}

/// `min` without NaN handling (the arguments are never NaN here).
#[inline]
fn fmin(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// `⌊x⌋` clamped to `[lo, hi)` as an index (truncation is the floor for `x ≥ 0`).
#[inline]
fn cell_index(x: f64, lo: usize, hi: usize) -> usize {
    let i = if x > 0.0 { x as usize } else { 0 };
    i.clamp(lo, hi - 1)
}

impl<'a> Grid<'a> {
    fn new(hf: &'a HeightField) -> Option<Self> {
        let (ny, nx) = hf.top.dim();
        let (nby, nbx) = hf.coarse.dim();
        Some(Self {
            nx,
            ny,
            nbx,
            nby,
            top: hf.top.as_slice()?,
            coarse: hf.coarse.as_slice()?,
            coarse_min: hf.coarse_min.as_slice()?,
            zmax: hf.max_height as f64 + 1e-3,
        })
    }

    /// March `ray` over `t ∈ [t0, t1]`, clipped to the grid; returns the first cell whose top
    /// is reached.
    fn march(&self, ray: &Ray, t0: f64, t1: f64) -> Option<Hit> {
        let (o, d) = (ray.o, ray.d);
        let (mut t0, mut t1) = (t0, t1);
        let mut axis = 2u8;
        for (k, n) in [(0usize, self.nx), (1, self.ny)] {
            if d[k] != 0.0 {
                let a = (0.0 - o[k]) * ray.inv[k];
                let b = (n as f64 - o[k]) * ray.inv[k];
                let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                if lo > t0 {
                    t0 = lo;
                    axis = k as u8;
                }
                t1 = fmin(t1, hi);
            } else if o[k] < 0.0 || o[k] >= n as f64 {
                return None;
            }
        }
        if t0 >= t1 {
            return None;
        }
        let b = BLOCK as f64;
        let inv_b = 1.0 / b;
        let mut bx = cell_index((o[0] + t0 * d[0]) * inv_b, 0, self.nbx);
        let mut by = cell_index((o[1] + t0 * d[1]) * inv_b, 0, self.nby);
        let (sx, mut tmx, tdx) = ray.axis(0, bx, b);
        let (sy, mut tmy, tdy) = ray.axis(1, by, b);
        let mut t_enter = t0;
        loop {
            let t_exit = fmin(fmin(tmx, tmy), t1);
            let za = o[2] + t_enter * d[2];
            let zb = o[2] + t_exit * d[2];
            let bi = by * self.nbx + bx;
            let cmax = self.coarse[bi] as f64;
            if fmin(za, zb) <= cmax + 1e-9 {
                let hit = if self.coarse_min[bi] as f64 == cmax {
                    // A flat block (mostly bare floor): the hit is found in closed form.
                    self.flat_block_hit(ray, t_enter, t_exit, bx, by, axis, cmax)
                } else {
                    self.march_block(ray, t_enter, t_exit, bx, by, axis)
                };
                if hit.is_some() {
                    return hit;
                }
            }
            if t_exit >= t1 {
                return None;
            }
            if tmx < tmy {
                let nb = bx as isize + sx;
                if nb < 0 || nb as usize >= self.nbx {
                    return None;
                }
                bx = nb as usize;
                t_enter = tmx;
                tmx += tdx;
                axis = 0;
            } else {
                let nb = by as isize + sy;
                if nb < 0 || nb as usize >= self.nby {
                    return None;
                }
                by = nb as usize;
                t_enter = tmy;
                tmy += tdy;
                axis = 1;
            }
        }
    }

    /// The hit in a block whose cells all have the top `h`, over `t ∈ [ta, tb]`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn flat_block_hit(
        &self,
        ray: &Ray,
        ta: f64,
        tb: f64,
        bx: usize,
        by: usize,
        entry_axis: u8,
        h: f64,
    ) -> Option<Hit> {
        let (o, d) = (ray.o, ray.d);
        let za = o[2] + ta * d[2];
        let (t, top_face) = if za <= h {
            (ta, false)
        } else if d[2] < 0.0 && o[2] + tb * d[2] <= h + 1e-9 {
            (((h - o[2]) / d[2]).clamp(ta, tb), true)
        } else {
            return None;
        };
        let (x_lo, x_hi) = (bx * BLOCK, ((bx + 1) * BLOCK).min(self.nx));
        let (y_lo, y_hi) = (by * BLOCK, ((by + 1) * BLOCK).min(self.ny));
        Some(Hit {
            t,
            ix: cell_index(o[0] + t * d[0], x_lo, x_hi),
            iy: cell_index(o[1] + t * d[1], y_lo, y_hi),
            top_face,
            axis: entry_axis,
        })
    }

    /// Walk the cells of block `(bx, by)` over `t ∈ [ta, tb]`.
    fn march_block(
        &self,
        ray: &Ray,
        ta: f64,
        tb: f64,
        bx: usize,
        by: usize,
        entry_axis: u8,
    ) -> Option<Hit> {
        let (o, d) = (ray.o, ray.d);
        let (x_lo, x_hi) = (bx * BLOCK, ((bx + 1) * BLOCK).min(self.nx));
        let (y_lo, y_hi) = (by * BLOCK, ((by + 1) * BLOCK).min(self.ny));
        let mut ix = cell_index(o[0] + ta * d[0], x_lo, x_hi);
        let mut iy = cell_index(o[1] + ta * d[1], y_lo, y_hi);
        let (sx, mut tmx, tdx) = ray.axis(0, ix, 1.0);
        let (sy, mut tmy, tdy) = ray.axis(1, iy, 1.0);
        let mut t = ta;
        let mut axis = entry_axis;
        loop {
            let t_next = fmin(fmin(tmx, tmy), tb);
            let top = self.top[iy * self.nx + ix] as f64;
            let za = o[2] + t * d[2];
            if za <= top {
                return Some(Hit {
                    t,
                    ix,
                    iy,
                    top_face: false,
                    axis,
                });
            }
            let zb = o[2] + t_next * d[2];
            if zb <= top + 1e-9 {
                let th = if d[2] != 0.0 {
                    (top - o[2]) / d[2]
                } else {
                    t_next
                };
                return Some(Hit {
                    t: th.clamp(t, t_next),
                    ix,
                    iy,
                    top_face: true,
                    axis,
                });
            }
            if t_next >= tb {
                return None;
            }
            if tmx < tmy {
                let n = ix as isize + sx;
                if n < x_lo as isize || n >= x_hi as isize {
                    return None;
                }
                ix = n as usize;
                t = tmx;
                tmx += tdx;
                axis = 0;
            } else {
                let n = iy as isize + sy;
                if n < y_lo as isize || n >= y_hi as isize {
                    return None;
                }
                iy = n as usize;
                t = tmy;
                tmy += tdy;
                axis = 1;
            }
        }
    }

    /// Whether the ray from `p` (cells, cells, metres) toward `dir` is blocked before it rises
    /// above the tallest top.
    fn occluded(&self, p: [f64; 3], dir: &Ray) -> bool {
        if dir.d[2] <= 1e-9 || p[2] >= self.zmax {
            return false;
        }
        let t1 = (self.zmax - p[2]) / dir.d[2];
        let ray = Ray { o: p, ..*dir };
        self.march(&ray, 0.0, t1).is_some()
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

/// What [`shade`] needs to know about the primary ray.
struct Lookup<'a> {
    /// Ray origin (grid units).
    o: [f64; 3],
    /// Ray direction (grid units).
    d: [f64; 3],
    /// Pixel footprint on a top face, cells.
    foot: f64,
    /// Direction toward the sun (grid units).
    sun: &'a Ray,
    wall_rgb: [u8; 3],
    shadows: bool,
}

/// Colour (0–255 scale, before the sensor model) of a hit.
fn shade(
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
fn postprocess(buf: &mut [f32], w: usize, h: usize, app: &Appearance, rng: &mut ChaCha8Rng) {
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

/// The mpcat40 display colours, indexed by label (labels the table lacks are black).
pub fn mpcat40_colors() -> Vec<[u8; 3]> {
    let map = cofl_annotate::LabelMap::mpcat40();
    let n = map
        .entries()
        .iter()
        .map(|e| e.index as usize + 1)
        .max()
        .unwrap_or(0);
    let mut out = vec![[0u8; 3]; n];
    for e in map.entries() {
        if let Some(hex) = e.color.as_deref() {
            let hex = hex.trim_start_matches('#');
            if hex.len() == 6 {
                let p = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).unwrap_or(0);
                out[e.index as usize] = [p(0), p(2), p(4)];
            }
        }
    }
    out
}

/// A semantic map drawn with the mpcat40 display colours.
pub fn colorize_semantic(semantic: &Array2<u16>) -> RgbImage {
    let colors = mpcat40_colors();
    let (h, w) = semantic.dim();
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        Rgb(colors
            .get(semantic[[y as usize, x as usize]] as usize)
            .copied()
            .unwrap_or([0, 0, 0]))
    })
}
