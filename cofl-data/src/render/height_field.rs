//! The height field: a scene rasterised top-down once, per cell the label, the top height, the
//! albedo, the owning surface and the outward footprint normal, with the coarse block grids the
//! ray marcher skips space with.

use ndarray::{Array2, Array3};
use serde::{Deserialize, Serialize};

use super::texture::{
    FloorTexture, basin_depth, bevel, dome_drop, fbm, hash3, mul_color, object_texture, puff,
    value_noise,
};
use super::{LABEL_DOOR, LABEL_FLOOR, LABEL_VOID, LABEL_WALL};
use crate::scene::{Scene, Shape};

/// Side length, in cells, of the blocks of the coarse maximum-height grid used to skip space.
pub(super) const BLOCK: usize = 8;

/// Parameters of [`HeightField::build`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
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

/// Largest side of a scene, metres (`scene.max_size_m`, a scene file's `width_m`/`height_m`).
pub const MAX_SCENE_SIDE_M: f64 = 100.0;
/// Most cells of a scene's height field (each side × `heightfield.px_per_m`, multiplied).
pub const MAX_HEIGHTFIELD_CELLS: f64 = 25e6;

/// Check a scene extent `width_m × height_m` against [`MAX_SCENE_SIDE_M`] and, rasterised at
/// `px_per_m`, [`MAX_HEIGHTFIELD_CELLS`], before any raster is allocated; `what` names the
/// source (a file, a key) in the error.
pub fn check_scene_extent(
    what: &str,
    width_m: f64,
    height_m: f64,
    px_per_m: f64,
) -> Result<(), String> {
    for (k, v) in [("width_m", width_m), ("height_m", height_m)] {
        if !(v.is_finite() && v > 0.0 && v <= MAX_SCENE_SIDE_M) {
            return Err(format!(
                "{what}{k} = {v}: expected a finite number in (0, {MAX_SCENE_SIDE_M}] metres"
            ));
        }
    }
    let cells = (width_m * px_per_m).ceil() * (height_m * px_per_m).ceil();
    if !(cells.is_finite() && cells <= MAX_HEIGHTFIELD_CELLS) {
        return Err(format!(
            "{what}{width_m} x {height_m} m at {px_per_m} cells per metre is {cells} height-field cells, more than {MAX_HEIGHTFIELD_CELLS}"
        ));
    }
    Ok(())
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
    pub(super) px_per_m: f64,
    wall_cut_height: f64,
    pub(super) labels: Array2<u16>,
    pub(super) top: Array2<f32>,
    pub(super) albedo: Array3<u8>,
    /// `albedo` averaged over 2×2 cells.
    pub(super) albedo_half: Array3<u8>,
    /// Surface id per cell: 0 floor / void, 1 wall, then objects and details (index into
    /// `side_colors`).
    pub(super) owner: Array2<u16>,
    /// Outward horizontal normal of the footprint the cell belongs to, scaled by 127.
    pub(super) normal: Array2<[i8; 2]>,
    /// Colour of the side faces of each surface id.
    pub(super) side_colors: Vec<[u8; 3]>,
    /// Maximum of `top` over blocks of `BLOCK × BLOCK` cells.
    pub(super) coarse: Array2<f32>,
    /// Minimum of `top` over the same blocks.
    pub(super) coarse_min: Array2<f32>,
    pub(super) max_height: f32,
}

/// An object or detail footprint with its frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct Footprint {
    pub(super) cx: f64,
    pub(super) cy: f64,
    pub(super) cos: f64,
    pub(super) sin: f64,
    pub(super) hx: f64,
    pub(super) hy: f64,
    pub(super) shape: Shape,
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

    pub(super) fn inside(&self, lx: f64, ly: f64) -> bool {
        match self.shape {
            Shape::Box => lx.abs() <= self.hx && ly.abs() <= self.hy,
            Shape::Ellipse => (lx / self.hx).powi(2) + (ly / self.hy).powi(2) <= 1.0,
        }
    }

    /// Approximate distance to the boundary (inside points), metres.
    pub(super) fn edge_distance(&self, lx: f64, ly: f64) -> f64 {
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
