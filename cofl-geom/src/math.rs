//! Scalars, points and the coordinate conventions that every cofl kernel shares.
//!
//! Three spaces appear in cofl:
//!
//! * **cells** — a raster of `H` rows and `W` columns is indexed `[row, col]` (`row = py`,
//!   `col = px`), a [`Cell`] is `(row, col)`;
//! * **pixel space** — continuous `(x, y)` with `x` along columns (right) and `y` along rows (down);
//!   the cell `(row, col)` covers the unit square `[col, col+1) × [row, row+1)` and its centre is
//!   `(col + ½, row + ½)`. Shapes are rasterised in this space ([`PixelPoint`]);
//! * **normalized space** — `(u, v) ∈ [0,1]²` with `u = x / W`, `v = y / H` ([`NormalizedPoint`]).
//!   A cell is stored as the normalized point `(px/W, py/H)` (its top-left corner), a normalized
//!   point hits the cell `(clip(⌊v·H⌋, 0, H−1), clip(⌊u·W⌋, 0, W−1))` (the paper's collision rule),
//!   and bilinear sampling reads raster values as located at `(px, py)` in pixel space
//!   (see [`crate::bilinear`]).

use std::ops::{Add, AddAssign, Mul, Sub};

/// The floating-point raster types the kernels accept: `f32` and `f64`.
pub trait Real:
    Copy
    + Default
    + PartialOrd
    + Add<Output = Self>
    + AddAssign
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
{
    /// Round an `f64` to this type.
    fn from_f64(v: f64) -> Self;
    /// Widen (or keep) as `f64`.
    fn to_f64(self) -> f64;
    /// Whether the value is neither NaN nor infinite.
    fn finite(self) -> bool;
}

impl Real for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    fn finite(self) -> bool {
        self.is_finite()
    }
}

impl Real for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn finite(self) -> bool {
        self.is_finite()
    }
}

/// The scalar type of rasters (distances, filtered fields, flow components).
pub type Scalar = f32;

/// A cell index `(row, col)`.
pub type Cell = (usize, usize);

/// A point in normalized space: `[u, v]`, `u = x/W` to the right, `v = y/H` down.
pub type NormalizedPoint = [f32; 2];

/// A point in pixel space: `x` along columns, `y` along rows, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PixelPoint {
    /// Horizontal coordinate in pixels (column direction).
    pub x: f64,
    /// Vertical coordinate in pixels (row direction, down).
    pub y: f64,
}

impl PixelPoint {
    /// A pixel-space point.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// Whether both coordinates are finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

/// The normalized point `(col/W, row/H)` that stands for `cell` in a raster of `shape = (H, W)`.
pub fn normalized_from_cell(cell: Cell, shape: (usize, usize)) -> NormalizedPoint {
    [
        cell.1 as f32 / shape.1 as f32,
        cell.0 as f32 / shape.0 as f32,
    ]
}

/// The cell hit by the normalized point `p` in a raster of `shape = (H, W)`:
/// `(clip(⌊v·H⌋, 0, H−1), clip(⌊u·W⌋, 0, W−1))`. NaN coordinates map to index 0.
pub fn cell_from_normalized(p: NormalizedPoint, shape: (usize, usize)) -> Cell {
    (
        index_from_coordinate(p[1] as f64 * shape.0 as f64, shape.0),
        index_from_coordinate(p[0] as f64 * shape.1 as f64, shape.1),
    )
}

/// The cell containing the pixel-space point `p` in a raster of `shape = (H, W)`, clipped to it.
pub fn cell_from_pixel(p: PixelPoint, shape: (usize, usize)) -> Cell {
    (
        index_from_coordinate(p.y, shape.0),
        index_from_coordinate(p.x, shape.1),
    )
}

/// The pixel-space point `(u·W, v·H)` of the normalized point `p`.
pub fn pixel_from_normalized(p: NormalizedPoint, shape: (usize, usize)) -> PixelPoint {
    PixelPoint::new(p[0] as f64 * shape.1 as f64, p[1] as f64 * shape.0 as f64)
}

/// The normalized point `(x/W, y/H)` of the pixel-space point `p`.
pub fn normalized_from_pixel(p: PixelPoint, shape: (usize, usize)) -> NormalizedPoint {
    [(p.x / shape.1 as f64) as f32, (p.y / shape.0 as f64) as f32]
}

/// The centre `(col + ½, row + ½)` of `cell` in pixel space.
pub fn pixel_center_of_cell(cell: Cell) -> PixelPoint {
    PixelPoint::new(cell.1 as f64 + 0.5, cell.0 as f64 + 0.5)
}

/// `clip(⌊c⌋, 0, n−1)`, with NaN mapped to 0.
fn index_from_coordinate(c: f64, n: usize) -> usize {
    if c.is_nan() || c < 0.0 {
        return 0;
    }
    (c.floor() as usize).min(n.saturating_sub(1))
}

/// The 8-neighbourhood as `(d_row, d_col, step length)`: axial moves cost 1, diagonal √2.
pub const NEIGHBORS_8: [(isize, isize, f64); 8] = [
    (-1, -1, std::f64::consts::SQRT_2),
    (-1, 0, 1.0),
    (-1, 1, std::f64::consts::SQRT_2),
    (0, -1, 1.0),
    (0, 1, 1.0),
    (1, -1, std::f64::consts::SQRT_2),
    (1, 0, 1.0),
    (1, 1, std::f64::consts::SQRT_2),
];

/// The 4-neighbourhood as `(d_row, d_col)`.
pub const NEIGHBORS_4: [(isize, isize); 4] = [(-1, 0), (0, -1), (0, 1), (1, 0)];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collision_rule_clips_and_floors() {
        let shape = (10, 20);
        assert_eq!(cell_from_normalized([0.0, 0.0], shape), (0, 0));
        assert_eq!(cell_from_normalized([1.0, 1.0], shape), (9, 19));
        assert_eq!(cell_from_normalized([0.049, 0.15], shape), (1, 0));
        assert_eq!(cell_from_normalized([0.05, 0.0999], shape), (0, 1));
        assert_eq!(cell_from_normalized([-0.5, 2.0], shape), (9, 0));
        assert_eq!(cell_from_normalized([f32::NAN, 0.5], shape), (5, 0));
    }

    #[test]
    fn cell_round_trips_through_normalized() {
        let shape = (37, 53);
        for row in 0..shape.0 {
            for col in 0..shape.1 {
                let p = normalized_from_cell((row, col), shape);
                // The corner of a cell lies in the cell itself (up to f32 rounding, nudge inward).
                let q = [p[0] + 1e-4, p[1] + 1e-4];
                assert_eq!(cell_from_normalized(q, shape), (row, col));
            }
        }
    }

    #[test]
    fn pixel_and_normalized_are_inverse() {
        let shape = (40, 80);
        let p = PixelPoint::new(12.5, 30.25);
        let n = normalized_from_pixel(p, shape);
        let back = pixel_from_normalized(n, shape);
        assert!((back.x - p.x).abs() < 1e-5 && (back.y - p.y).abs() < 1e-5);
        assert_eq!(cell_from_pixel(p, shape), (30, 12));
        assert_eq!(cell_from_pixel(pixel_center_of_cell((3, 4)), shape), (3, 4));
    }
}
