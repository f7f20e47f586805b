//! Bilinear sampling of scalar `[H, W]` and 2-vector `[H, W, 2]` rasters at normalized points.
//!
//! A normalized point `(u, v)` is read at pixel-space `fx = u·W`, `fy = v·H`, clamped to
//! `[0, W−1] × [0, H−1]`, with the value of cell `(row, col)` located at `(col, row)`. So
//! sampling at `normalized_from_cell(cell)` returns exactly that cell's value, and points beyond
//! the last row/column read the border.
//!
//! The samplers validate their raster once and then answer any number of queries.

use std::borrow::Cow;

use ndarray::{ArrayView2, ArrayView3};

use crate::error::{GeomError, Result, check_nonempty};
use crate::math::{NormalizedPoint, Scalar};

/// Corner indices and weights of a bilinear lookup: flat offsets of `(y0,x0)`, `(y0,x1)`,
/// `(y1,x0)`, `(y1,x1)` (in cells) and the fractional parts `(tx, ty)`.
#[derive(Debug, Clone, Copy)]
struct Stencil {
    i00: usize,
    i01: usize,
    i10: usize,
    i11: usize,
    tx: Scalar,
    ty: Scalar,
}

#[inline]
fn stencil(p: NormalizedPoint, rows: usize, cols: usize) -> Stencil {
    let fx = (p[0] * cols as Scalar).clamp(0.0, (cols - 1) as Scalar);
    let fy = (p[1] * rows as Scalar).clamp(0.0, (rows - 1) as Scalar);
    // NaN survives `clamp`; the saturating cast sends it to index 0 and the weights stay NaN.
    let x0 = fx.floor() as usize;
    let y0 = fy.floor() as usize;
    let x1 = (x0 + 1).min(cols - 1);
    let y1 = (y0 + 1).min(rows - 1);
    Stencil {
        i00: y0 * cols + x0,
        i01: y0 * cols + x1,
        i10: y1 * cols + x0,
        i11: y1 * cols + x1,
        tx: fx - x0 as Scalar,
        ty: fy - y0 as Scalar,
    }
}

/// The four cells a bilinear lookup at a normalized point reads, and its weights, in `f64`: the
/// same rule as the samplers (`fx = u·W`, `fy = v·H`, clamped to `[0, W−1] × [0, H−1]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BilinearStencil {
    /// Left column.
    pub x0: usize,
    /// Right column (`x0 + 1`, or `x0` at the last column).
    pub x1: usize,
    /// Top row.
    pub y0: usize,
    /// Bottom row (`y0 + 1`, or `y0` at the last row).
    pub y1: usize,
    /// Weight of the right column, `fx − x0`.
    pub tx: f64,
    /// Weight of the bottom row, `fy − y0`.
    pub ty: f64,
}

impl BilinearStencil {
    /// The stencil of the normalized point `p` on a `rows × cols` raster (`rows, cols > 0`).
    /// A NaN coordinate reads cell 0 with NaN weights.
    #[inline]
    pub fn new(p: [f64; 2], rows: usize, cols: usize) -> Self {
        let fx = (p[0] * cols as f64).clamp(0.0, (cols - 1) as f64);
        let fy = (p[1] * rows as f64).clamp(0.0, (rows - 1) as f64);
        let x0 = fx.floor() as usize;
        let y0 = fy.floor() as usize;
        Self {
            x0,
            x1: (x0 + 1).min(cols - 1),
            y0,
            y1: (y0 + 1).min(rows - 1),
            tx: fx - x0 as f64,
            ty: fy - y0 as f64,
        }
    }

    /// Interpolate the values at `(y0, x0)`, `(y0, x1)`, `(y1, x0)`, `(y1, x1)`.
    #[inline]
    pub fn interpolate(&self, v00: f64, v01: f64, v10: f64, v11: f64) -> f64 {
        let top = v00 + (v01 - v00) * self.tx;
        let bottom = v10 + (v11 - v10) * self.tx;
        top + (bottom - top) * self.ty
    }
}

fn contiguous<'a>(
    view: Option<&'a [Scalar]>,
    iter: impl Iterator<Item = Scalar>,
) -> Cow<'a, [Scalar]> {
    match view {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(iter.collect()),
    }
}

/// Bilinear sampler of a scalar raster `[H, W]`.
#[derive(Debug, Clone)]
pub struct ScalarSampler<'a> {
    data: Cow<'a, [Scalar]>,
    rows: usize,
    cols: usize,
}

impl<'a> ScalarSampler<'a> {
    /// A sampler over `raster`; an empty raster is an error. Non-contiguous views are copied.
    pub fn new(raster: ArrayView2<'a, Scalar>) -> Result<Self> {
        let (rows, cols) = raster.dim();
        check_nonempty("raster", (rows, cols))?;
        let data = contiguous(raster.to_slice(), raster.iter().copied());
        Ok(Self { data, rows, cols })
    }

    /// Raster shape `(H, W)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The value at the normalized point `p`.
    #[inline]
    pub fn sample(&self, p: NormalizedPoint) -> Scalar {
        let s = stencil(p, self.rows, self.cols);
        let d = &self.data;
        let top = d[s.i00] + (d[s.i01] - d[s.i00]) * s.tx;
        let bottom = d[s.i10] + (d[s.i11] - d[s.i10]) * s.tx;
        top + (bottom - top) * s.ty
    }

    /// `out[i] = sample(points[i])`; the slices must have the same length.
    pub fn sample_batch(&self, points: &[NormalizedPoint], out: &mut [Scalar]) -> Result<()> {
        check_len(points.len(), out.len())?;
        for (o, &p) in out.iter_mut().zip(points) {
            *o = self.sample(p);
        }
        Ok(())
    }
}

/// Bilinear sampler of a 2-vector raster `[H, W, 2]` (a flow field: component 0 = x, 1 = y).
#[derive(Debug, Clone)]
pub struct VectorSampler<'a> {
    data: Cow<'a, [Scalar]>,
    rows: usize,
    cols: usize,
}

impl<'a> VectorSampler<'a> {
    /// A sampler over `field`, which must be `[H, W, 2]` with `H, W > 0`.
    pub fn new(field: ArrayView3<'a, Scalar>) -> Result<Self> {
        let (rows, cols, k) = field.dim();
        check_nonempty("field", (rows, cols))?;
        if k != 2 {
            return Err(GeomError::InvalidShape(format!(
                "a vector field must be [H, W, 2], got [{rows}, {cols}, {k}]"
            )));
        }
        let data = contiguous(field.to_slice(), field.iter().copied());
        Ok(Self { data, rows, cols })
    }

    /// Raster shape `(H, W)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The vector at the normalized point `p`, `[x, y]` components.
    #[inline]
    pub fn sample(&self, p: NormalizedPoint) -> [Scalar; 2] {
        let s = stencil(p, self.rows, self.cols);
        let d = &self.data;
        let mut out = [0.0; 2];
        for (k, o) in out.iter_mut().enumerate() {
            let (a, b, c, e) = (
                d[2 * s.i00 + k],
                d[2 * s.i01 + k],
                d[2 * s.i10 + k],
                d[2 * s.i11 + k],
            );
            let top = a + (b - a) * s.tx;
            let bottom = c + (e - c) * s.tx;
            *o = top + (bottom - top) * s.ty;
        }
        out
    }

    /// `out[i] = sample(points[i])`; the slices must have the same length.
    pub fn sample_batch(&self, points: &[NormalizedPoint], out: &mut [[Scalar; 2]]) -> Result<()> {
        check_len(points.len(), out.len())?;
        for (o, &p) in out.iter_mut().zip(points) {
            *o = self.sample(p);
        }
        Ok(())
    }

    /// The vector at `p`, with the lookup and interpolation in `f64`.
    #[inline]
    pub fn sample_f64(&self, p: [f64; 2]) -> [f64; 2] {
        let s = BilinearStencil::new(p, self.rows, self.cols);
        let d = &self.data;
        let at = |y: usize, x: usize, k: usize| f64::from(d[2 * (y * self.cols + x) + k]);
        [0, 1].map(|k| {
            s.interpolate(
                at(s.y0, s.x0, k),
                at(s.y0, s.x1, k),
                at(s.y1, s.x0, k),
                at(s.y1, s.x1, k),
            )
        })
    }
}

fn check_len(points: usize, out: usize) -> Result<()> {
    if points != out {
        return Err(GeomError::InvalidShape(format!(
            "{points} query points but an output buffer of {out}"
        )));
    }
    Ok(())
}

/// The value of `raster` at the normalized point `p` (see [`ScalarSampler`]).
pub fn sample_bilinear(raster: ArrayView2<'_, Scalar>, p: NormalizedPoint) -> Result<Scalar> {
    Ok(ScalarSampler::new(raster)?.sample(p))
}

/// The vector of `field` (`[H, W, 2]`) at the normalized point `p` (see [`VectorSampler`]).
pub fn sample_bilinear_vec2(
    field: ArrayView3<'_, Scalar>,
    p: NormalizedPoint,
) -> Result<[Scalar; 2]> {
    Ok(VectorSampler::new(field)?.sample(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f64_lookup_matches_f32_and_reads_cells_exactly() {
        let f = Array3::from_shape_fn((3, 4, 2), |(r, c, k)| (r * 10 + c + 100 * k) as f32);
        let s = VectorSampler::new(f.view()).unwrap();
        assert_eq!(s.sample_f64([0.25, 1.0 / 3.0]), [11.0, 111.0]);
        let a = s.sample_f64([0.4, 0.55]);
        let b = s.sample([0.4, 0.55]);
        assert!((a[0] - f64::from(b[0])).abs() < 1e-4 && (a[1] - f64::from(b[1])).abs() < 1e-4);
        // Beyond the last row/column: the border.
        assert_eq!(s.sample_f64([1.0, 1.0]), [23.0, 123.0]);
        let st = BilinearStencil::new([0.999, 0.0], 3, 4);
        assert_eq!((st.x0, st.x1), (3, 3));
    }
    use crate::math::normalized_from_cell;
    use ndarray::{Array2, Array3};

    #[test]
    fn grid_points_return_cell_values() {
        let r = Array2::from_shape_fn((4, 6), |(y, x)| (10 * y + x) as f32);
        let s = ScalarSampler::new(r.view()).unwrap();
        for ((y, x), &v) in r.indexed_iter() {
            assert!((s.sample(normalized_from_cell((y, x), (4, 6))) - v).abs() < 1e-4);
        }
    }

    #[test]
    fn interpolates_linearly_and_clamps() {
        // f = 2x + 3y is reproduced exactly inside the raster.
        let r = Array2::from_shape_fn((5, 8), |(y, x)| 2.0 * x as f32 + 3.0 * y as f32);
        let s = ScalarSampler::new(r.view()).unwrap();
        let (u, v) = (0.3f32, 0.55f32);
        let want = 2.0 * u * 8.0 + 3.0 * v * 5.0;
        assert!((s.sample([u, v]) - want).abs() < 1e-4);
        // Beyond the last column the border is read.
        assert!((s.sample([1.0, 0.0]) - 14.0).abs() < 1e-6);
        assert!((s.sample([-3.0, -1.0]) - 0.0).abs() < 1e-6);
    }

    #[test]
    fn vector_sampler_matches_two_scalar_samplers() {
        let f = Array3::from_shape_fn((6, 7, 2), |(y, x, k)| ((y * 7 + x) as f32).sin() + k as f32);
        let vs = VectorSampler::new(f.view()).unwrap();
        let sx = ScalarSampler::new(f.index_axis(ndarray::Axis(2), 0)).unwrap();
        let sy = ScalarSampler::new(f.index_axis(ndarray::Axis(2), 1)).unwrap();
        let pts: Vec<NormalizedPoint> = (0..50)
            .map(|i| [(i as f32 * 0.37) % 1.0, (i as f32 * 0.61) % 1.0])
            .collect();
        let mut out = vec![[0.0; 2]; pts.len()];
        vs.sample_batch(&pts, &mut out).unwrap();
        for (p, o) in pts.iter().zip(&out) {
            assert!((o[0] - sx.sample(*p)).abs() < 1e-6);
            assert!((o[1] - sy.sample(*p)).abs() < 1e-6);
        }
        assert!(vs.sample_batch(&pts, &mut out[..3]).is_err());
        let bad = Array3::<f32>::zeros((3, 3, 3));
        assert!(VectorSampler::new(bad.view()).is_err());
    }
}
