//! Gaussian smoothing and Sobel derivatives with the semantics of `scipy.ndimage`.
//!
//! Boundaries use scipy's mode `'reflect'` (half-sample symmetric: `d c b a | a b c d | d c b a`),
//! repeated for kernels wider than the raster. [`gaussian_filter`] is
//! `scipy.ndimage.gaussian_filter(x, sigma, mode='reflect', truncate=4.0)`; [`sobel`] is
//! `scipy.ndimage.sobel(x, axis, mode='reflect')` (unnormalised, smoothing weights `[1, 2, 1]`);
//! [`sobel_gradient`] computes both Sobel derivatives in one pass.
//!
//! Every filter works on `f32` and `f64` rasters alike ([`Real`]); the arithmetic runs in the
//! raster's own precision, as scipy's does for `float32` and `float64` input.

use ndarray::{Array2, ArrayView2};

use crate::error::{GeomError, Result, check_nonempty};
pub use crate::math::Real;

/// scipy's default `truncate` of the Gaussian kernel, in standard deviations.
pub const GAUSSIAN_TRUNCATE: f64 = 4.0;

/// Reflect an out-of-range index into `0..n` with scipy's `'reflect'` rule (period `2n`).
fn reflect_index(i: isize, n: usize) -> usize {
    let n = n as isize;
    let m = i.rem_euclid(2 * n);
    (if m < n { m } else { 2 * n - 1 - m }) as usize
}

/// The normalised 1-D Gaussian kernel of scipy: radius `⌊truncate·σ + ½⌋`, weights
/// `exp(−x²/2σ²)` summing to one. Returned as `(radius, weights)` with `2·radius + 1` taps, rounded
/// to `T` after normalising in `f64`.
pub fn gaussian_kernel<T: Real>(sigma: f64, truncate: f64) -> Result<(usize, Vec<T>)> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "sigma",
            value: sigma,
            reason: "must be finite and non-negative",
        });
    }
    if !(truncate.is_finite() && truncate >= 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "truncate",
            value: truncate,
            reason: "must be finite and non-negative",
        });
    }
    let radius = (truncate * sigma + 0.5) as usize;
    if sigma == 0.0 || radius == 0 {
        return Ok((0, vec![T::from_f64(1.0)]));
    }
    let w: Vec<f64> = (-(radius as isize)..=radius as isize)
        .map(|x| (-0.5 * (x * x) as f64 / (sigma * sigma)).exp())
        .collect();
    let sum: f64 = w.iter().sum();
    Ok((radius, w.iter().map(|v| T::from_f64(v / sum)).collect()))
}

/// Correlate along axis 0 (down the rows) with a symmetric kernel given by its centre and right
/// half `half = [w0, w1, ..., wR]`.
fn correlate_rows_symmetric<T: Real>(input: &[T], rows: usize, cols: usize, half: &[T]) -> Vec<T> {
    let radius = half.len() - 1;
    let mut out = vec![T::default(); rows * cols];
    for r in 0..rows {
        let acc = &mut out[r * cols..(r + 1) * cols];
        let centre = &input[r * cols..(r + 1) * cols];
        for (a, &x) in acc.iter_mut().zip(centre) {
            *a = half[0] * x;
        }
        for (k, &wk) in half.iter().enumerate().skip(1).take(radius) {
            let up = reflect_index(r as isize - k as isize, rows);
            let dn = reflect_index(r as isize + k as isize, rows);
            let up = &input[up * cols..(up + 1) * cols];
            let dn = &input[dn * cols..(dn + 1) * cols];
            for ((a, &u), &d) in acc.iter_mut().zip(up).zip(dn) {
                *a += wk * (u + d);
            }
        }
    }
    out
}

/// Correlate along axis 1 (along each row) with a symmetric kernel `half = [w0, ..., wR]`.
fn correlate_cols_symmetric<T: Real>(input: &[T], rows: usize, cols: usize, half: &[T]) -> Vec<T> {
    let radius = half.len() - 1;
    let mut out = vec![T::default(); rows * cols];
    let mut buf = vec![T::default(); cols + 2 * radius];
    for r in 0..rows {
        let row = &input[r * cols..(r + 1) * cols];
        buf[radius..radius + cols].copy_from_slice(row);
        for j in (0..radius).chain(radius + cols..cols + 2 * radius) {
            buf[j] = row[reflect_index(j as isize - radius as isize, cols)];
        }
        let acc = &mut out[r * cols..(r + 1) * cols];
        for (a, &x) in acc.iter_mut().zip(&buf[radius..]) {
            *a = half[0] * x;
        }
        for (k, &wk) in half.iter().enumerate().skip(1).take(radius) {
            let left = &buf[radius - k..radius - k + cols];
            let right = &buf[radius + k..radius + k + cols];
            for ((a, &l), &rr) in acc.iter_mut().zip(left).zip(right) {
                *a += wk * (l + rr);
            }
        }
    }
    out
}

fn standard_vec<T: Real>(input: &ArrayView2<T>) -> Vec<T> {
    match input.as_slice() {
        Some(s) => s.to_vec(),
        None => input.iter().copied().collect(),
    }
}

/// `scipy.ndimage.gaussian_filter(input, (sigma_rows, sigma_cols), mode='reflect', truncate)`:
/// separable Gaussian smoothing, axis 0 first. A σ of 0 leaves that axis untouched.
pub fn gaussian_filter_axes<T: Real>(
    input: &ArrayView2<T>,
    sigma_rows: f64,
    sigma_cols: f64,
    truncate: f64,
) -> Result<Array2<T>> {
    let (rows, cols) = input.dim();
    check_nonempty("input", (rows, cols))?;
    let (r0, k0) = gaussian_kernel::<T>(sigma_rows, truncate)?;
    let (r1, k1) = gaussian_kernel::<T>(sigma_cols, truncate)?;
    let mut data = standard_vec(input);
    if r0 > 0 {
        data = correlate_rows_symmetric(&data, rows, cols, &k0[r0..]);
    }
    if r1 > 0 {
        data = correlate_cols_symmetric(&data, rows, cols, &k1[r1..]);
    }
    Ok(Array2::from_shape_vec((rows, cols), data).expect("length equals rows * cols"))
}

/// `scipy.ndimage.gaussian_filter(input, sigma)` (mode `'reflect'`, truncate 4.0).
pub fn gaussian_filter<T: Real>(input: &ArrayView2<T>, sigma: f64) -> Result<Array2<T>> {
    gaussian_filter_axes(input, sigma, sigma, GAUSSIAN_TRUNCATE)
}

/// `scipy.ndimage.sobel(input, axis, mode='reflect')`: the Sobel derivative along `axis`
/// (0 = down the rows, ∂/∂y; 1 = along the columns, ∂/∂x), unnormalised.
pub fn sobel<T: Real>(input: &ArrayView2<T>, axis: usize) -> Result<Array2<T>> {
    if axis > 1 {
        return Err(GeomError::InvalidParameter {
            name: "axis",
            value: axis as f64,
            reason: "must be 0 (rows) or 1 (columns)",
        });
    }
    let (gx, gy) = sobel_gradient(input)?;
    Ok(if axis == 0 { gy } else { gx })
}

/// Both Sobel derivatives in one pass: `(gx, gy)` with `gx = sobel(input, 1)` (∂/∂x, along the
/// columns) and `gy = sobel(input, 0)` (∂/∂y, down the rows).
#[allow(clippy::type_complexity)]
pub fn sobel_gradient<T: Real>(input: &ArrayView2<T>) -> Result<(Array2<T>, Array2<T>)> {
    let (rows, cols) = input.dim();
    check_nonempty("input", (rows, cols))?;
    // Pad by one reflected cell on every side (for a one-cell border 'reflect' repeats the edge).
    let (pr, pc) = (rows + 2, cols + 2);
    let data = standard_vec(input);
    let zero = T::default();
    let two = T::from_f64(2.0);
    let mut pad = vec![zero; pr * pc];
    for i in 0..pr {
        let src = reflect_index(i as isize - 1, rows);
        let dst = &mut pad[i * pc..(i + 1) * pc];
        let row = &data[src * cols..(src + 1) * cols];
        dst[1..=cols].copy_from_slice(row);
        dst[0] = row[0];
        dst[cols + 1] = row[cols - 1];
    }
    let mut gx = vec![zero; rows * cols];
    let mut gy = vec![zero; rows * cols];
    // Central differences along x of three consecutive padded rows, used as a ring buffer.
    let mut dxs = [vec![zero; cols], vec![zero; cols], vec![zero; cols]];
    let mut dy = vec![zero; pc];
    let diff_x = |row: &[T], out: &mut [T]| {
        for ((o, &l), &r) in out.iter_mut().zip(&row[..cols]).zip(&row[2..]) {
            *o = r - l;
        }
    };
    diff_x(&pad[0..pc], &mut dxs[0]);
    diff_x(&pad[pc..2 * pc], &mut dxs[1]);
    for r in 0..rows {
        let up = &pad[r * pc..(r + 1) * pc];
        let dn = &pad[(r + 2) * pc..(r + 3) * pc];
        diff_x(dn, &mut dxs[(r + 2) % 3]);
        let (a, b, c) = (&dxs[r % 3], &dxs[(r + 1) % 3], &dxs[(r + 2) % 3]);
        let gxr = &mut gx[r * cols..(r + 1) * cols];
        for (((g, &a), &b), &c) in gxr.iter_mut().zip(a).zip(b).zip(c) {
            *g = a + two * b + c;
        }
        for ((d, &u), &n) in dy.iter_mut().zip(up).zip(dn) {
            *d = n - u;
        }
        let gyr = &mut gy[r * cols..(r + 1) * cols];
        for (((g, &l), &m), &rr) in gyr.iter_mut().zip(&dy[..cols]).zip(&dy[1..]).zip(&dy[2..]) {
            *g = l + two * m + rr;
        }
    }
    Ok((
        Array2::from_shape_vec((rows, cols), gx).expect("length equals rows * cols"),
        Array2::from_shape_vec((rows, cols), gy).expect("length equals rows * cols"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn reflect_matches_scipy_rule() {
        // n = 3: ... 1 2 2 1 0 | 0 1 2 | 2 1 0 0 1 ...
        let got: Vec<usize> = (-5..8).map(|i| reflect_index(i, 3)).collect();
        assert_eq!(got, vec![1, 2, 2, 1, 0, 0, 1, 2, 2, 1, 0, 0, 1]);
        assert_eq!(reflect_index(-7, 1), 0);
    }

    #[test]
    fn gaussian_kernel_is_normalised_with_scipy_radius() {
        let (r, k) = gaussian_kernel::<f32>(1.5, 4.0).unwrap();
        assert_eq!(r, 6);
        assert_eq!(k.len(), 13);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(gaussian_kernel::<f32>(f64::NAN, 4.0).is_err());
        assert!(gaussian_kernel::<f64>(-1.0, 4.0).is_err());
    }

    #[test]
    fn gaussian_preserves_constants_and_mass_direction() {
        let x = Array2::from_elem((7, 5), 3.0f32);
        let y = gaussian_filter(&x.view(), 2.0).unwrap();
        assert!(y.iter().all(|v| (v - 3.0).abs() < 1e-5));
        let z = gaussian_filter(&x.view(), 0.0).unwrap();
        assert_eq!(z, x);
    }

    #[test]
    fn sobel_of_a_ramp() {
        // f = 2x + 3y → sobel_x = 8·2 in the interior, sobel_y = 8·3.
        let f = Array2::from_shape_fn((5, 6), |(r, c)| 2.0 * c as f32 + 3.0 * r as f32);
        let (gx, gy) = sobel_gradient(&f.view()).unwrap();
        assert_eq!(gx[[2, 2]], 16.0);
        assert_eq!(gy[[2, 2]], 24.0);
        // At the border 'reflect' halves the central difference.
        assert_eq!(gx[[2, 0]], 8.0);
        assert_eq!(sobel(&f.view(), 1).unwrap(), gx);
        assert!(sobel(&f.view(), 2).is_err());
    }

    #[test]
    fn f64_filters_agree_with_f32() {
        let f = Array2::from_shape_fn((9, 11), |(r, c)| ((r * 7 + c * 3) % 5) as f64 * 0.7);
        let g64 = gaussian_filter(&f.view(), 1.3).unwrap();
        let g32 = gaussian_filter(&f.mapv(|v| v as f32).view(), 1.3).unwrap();
        let (gx64, _) = sobel_gradient(&g64.view()).unwrap();
        let (gx32, _) = sobel_gradient(&g32.view()).unwrap();
        for (a, b) in gx64.iter().zip(&gx32) {
            assert!((a - f64::from(*b)).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn sobel_single_pixel_rasters() {
        let one = array![[4.0f32]];
        let (gx, gy) = sobel_gradient(&one.view()).unwrap();
        assert_eq!((gx[[0, 0]], gy[[0, 0]]), (0.0, 0.0));
    }
}
