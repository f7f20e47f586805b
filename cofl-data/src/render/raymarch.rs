//! Visibility: the two-level DDA that marches a ray through the height field (blocks of
//! `BLOCK × BLOCK` cells skipped by their maximum height, then cells walked exactly), used for
//! the primary rays and the shadow rays.

use super::height_field::{BLOCK, HeightField};

/// The result of a march: the cell hit, the ray parameter, and which face.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hit {
    pub(super) t: f64,
    pub(super) ix: usize,
    pub(super) iy: usize,
    pub(super) top_face: bool,
    /// Axis of the cell boundary crossed when entering the cell (0 = x, 1 = y, 2 = from above).
    pub(super) axis: u8,
}

/// Borrowed, flat view of a height field for marching.
pub(super) struct Grid<'a> {
    nx: usize,
    ny: usize,
    nbx: usize,
    nby: usize,
    top: &'a [f32],
    coarse: &'a [f32],
    coarse_min: &'a [f32],
    pub(super) zmax: f64,
}

/// A ray `o + t d` in grid units (x, y in cells, z in metres) with its precomputed inverse.
#[derive(Debug, Clone, Copy)]
pub(super) struct Ray {
    o: [f64; 3],
    d: [f64; 3],
    /// `1 / d` for x and y (infinite for 0).
    inv: [f64; 2],
}

impl Ray {
    pub(super) fn new(o: [f64; 3], d: [f64; 3]) -> Self {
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
    pub(super) fn new(hf: &'a HeightField) -> Option<Self> {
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
    pub(super) fn march(&self, ray: &Ray, t0: f64, t1: f64) -> Option<Hit> {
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
    pub(super) fn occluded(&self, p: [f64; 3], dir: &Ray) -> bool {
        if dir.d[2] <= 1e-9 || p[2] >= self.zmax {
            return false;
        }
        let t1 = (self.zmax - p[2]) / dir.d[2];
        let ray = Ray { o: p, ..*dir };
        self.march(&ray, 0.0, t1).is_some()
    }
}
