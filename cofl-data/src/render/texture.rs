//! Procedural materials: the floor patterns (planks, tiles, carpet), the albedo of object tops
//! (wood grain, fabric, ceramic, plants, screens), their relief (plant domes, basins) and the
//! hash value noise they are all drawn from.

use super::height_field::Footprint;
use crate::scene::{Object, Shape};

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

/// `c` scaled by `f`, rounded and clamped to `[0, 255]`.
pub(super) fn mul_color(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| ((v as f64 * f).clamp(0.0, 255.0) + 0.5) as u8)
}

/// Edge darkening: 1 inside, `edge` at the boundary, over about two cells.
pub(super) fn bevel(edge_dist: f64, cell: f64, edge: f64) -> f64 {
    let t = (edge_dist / (2.0 * cell)).clamp(0.0, 1.0);
    edge + (1.0 - edge) * t
}

/// A soft rounded look for cushions: brighter in the middle.
pub(super) fn puff(edge_dist: f64, fp: &Footprint) -> f64 {
    let m = fp.hx.min(fp.hy).max(1e-3);
    0.9 + 0.12 * (edge_dist / m).clamp(0.0, 1.0)
}

/// How far below the object's height its top lies at `(lx, ly)`: plants are domes with a
/// leafy, uneven crown; everything else is flat.
pub(super) fn dome_drop(obj: &Object, fp: &Footprint, lx: f64, ly: f64, seed: u32) -> f32 {
    if material_of(obj.label) != Material::Plant {
        return 0.0;
    }
    let q = ((lx / fp.hx).powi(2) + (ly / fp.hy).powi(2)).min(1.0);
    let leaves = fbm(lx * 12.0, ly * 12.0, seed ^ 0x1eaf, 2);
    let crown = 0.35 * obj.height.min(1.0);
    (crown * (1.0 - (1.0 - q).sqrt()) + 0.06 * leaves) as f32
}

/// Depth of the basin of sinks and bathtubs (a lowered inner area), metres.
pub(super) fn basin_depth(obj: &Object, fp: &Footprint, lx: f64, ly: f64) -> f32 {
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
pub(super) fn object_texture(
    obj: &Object,
    fp: &Footprint,
    lx: f64,
    ly: f64,
    seed: u32,
    cell: f64,
) -> [u8; 3] {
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

/// Procedural floor texture (a brightness factor around 1).
pub(super) struct FloorTexture {
    pattern: u8,
    seed: u32,
    cell: f64,
    along_x: bool,
    width: f64,
    length: f64,
}

impl FloorTexture {
    pub(super) fn new(pattern: u8, seed: u32, cell: f64) -> Self {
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

    pub(super) fn factor(&self, x: f64, y: f64) -> f64 {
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

/// A 32-bit hash of a lattice point and a seed.
pub(super) fn hash3(x: i32, y: i32, s: u32) -> u32 {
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
pub(super) fn value_noise(x: f64, y: f64, s: u32) -> f64 {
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
pub(super) fn fbm(x: f64, y: f64, s: u32, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * f, y * f, s.wrapping_add(o.wrapping_mul(0x68e3_1da4)));
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}
