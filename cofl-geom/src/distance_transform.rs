//! Exact Euclidean distance transforms in linear time (Felzenszwalb & Huttenlocher, 2012, in exact
//! integer arithmetic).
//!
//! All functions measure distances between cell centres, in pixels, exactly as
//! `scipy.ndimage.distance_transform_edt` does: [`distance_transform_edt`] gives every set pixel
//! its distance to the nearest unset pixel and unset pixels 0. The squared distances are computed
//! in exact integer arithmetic; only the final square root rounds.
//!
//! The two directions the annotator needs have their own names:
//! [`distance_to_obstacles`] (positive in free space) and [`distance_to_free`] (positive inside
//! obstacles); [`distance_to_sources`] measures the distance to an arbitrary set of pixels.

use std::borrow::Cow;

use ndarray::{Array2, ArrayView2};

use crate::error::{GeomError, Result, check_nonempty};
use crate::math::Scalar;

/// Squared distances that mean "no target pixel anywhere".
pub const UNREACHABLE_SQUARED: u64 = u64::MAX;

/// Rows whose column distances `g` are all at most this use the windowed kernel.
const WINDOW_MAX: usize = 16;

/// One row of squared distances, as produced by [`squared_distance_rows`].
enum SquaredRow<'a> {
    /// Squared distances of any size.
    Exact(&'a [i64]),
    /// Squared distances below 2^24, exact in `f32`.
    Small(&'a [f32]),
}

/// Squared distances of one row whose column distances `g` are all `<= w`: the nearest target
/// is then within `w` columns, so `min_{|d| <= w} d² + g(x+d)²` is exact. Branch-free and
/// vectorised over `x`; all values stay below 2^24, so `f32` is exact.
fn window_row<'a>(g: &[u32], w: usize, out: &'a mut [f32], padded: &mut [f32]) -> &'a [f32] {
    let cols = g.len();
    let padded = &mut padded[..cols + 2 * w];
    padded.fill(f32::INFINITY);
    for (p, &gv) in padded[w..w + cols].iter_mut().zip(g) {
        *p = (gv * gv) as f32;
    }
    out.copy_from_slice(&padded[w..w + cols]);
    for d in 1..=w {
        let dd = (d * d) as f32;
        let left = &padded[w - d..w - d + cols];
        let right = &padded[w + d..w + d + cols];
        for ((o, &l), &r) in out.iter_mut().zip(left).zip(right) {
            *o = o.min(dd + l.min(r));
        }
    }
    out
}

/// Exact squared Euclidean distances from every cell to the nearest cell for which `target` is
/// true, in pixels², handed to `emit(row, squared distances of that row)` one row at a time.
/// Returns `false` (and emits nothing) when no cell is a target.
///
/// `target` is in row-major order and holds `rows * cols` flags.
fn squared_distance_rows(
    mask: &[bool],
    target_value: bool,
    rows: usize,
    cols: usize,
    mut emit: impl FnMut(usize, SquaredRow<'_>),
) -> bool {
    debug_assert_eq!(mask.len(), rows * cols);
    if !mask.contains(&target_value) {
        return false;
    }
    // Phase 1: g = distance along the column to the nearest target (sentinel `big` when none).
    // Whole rows are processed at once so the inner loops run over contiguous memory.
    let big = (rows + cols) as u32;
    let mut g = vec![big; rows * cols];
    for (gc, &m) in g[..cols].iter_mut().zip(&mask[..cols]) {
        if m == target_value {
            *gc = 0;
        }
    }
    for r in 1..rows {
        let (prev, cur) = g.split_at_mut(r * cols);
        let prev = &prev[(r - 1) * cols..];
        let m = &mask[r * cols..(r + 1) * cols];
        for ((c, &p), &m) in cur[..cols].iter_mut().zip(prev).zip(m) {
            *c = if m == target_value {
                0
            } else {
                (p + 1).min(big)
            };
        }
    }
    for r in (0..rows.saturating_sub(1)).rev() {
        let (cur, next) = g.split_at_mut((r + 1) * cols);
        for (c, &n) in cur[r * cols..].iter_mut().zip(&next[..cols]) {
            *c = (*c).min(n + 1);
        }
    }
    // Phase 2: per row, the lower envelope of the parabolas (x − i)² + g(i)² (Felzenszwalb &
    // Huttenlocher). Envelope boundaries are kept as exact fractions `zn / zd`, so the scan needs
    // only integer multiplications; the few divisions happen once per envelope segment.
    // Every squared distance is at most (rows − 1)² + (cols − 1)²: below 2^24 they are exact in
    // `f32`, and the rows are handed out as such.
    let fits_f32 = (rows - 1).pow(2) + (cols - 1).pow(2) < 1 << 24;
    let mut v = vec![0usize; cols]; // columns of the parabolas on the envelope
    let mut zn = vec![0i64; cols]; // left boundary of each parabola's segment: zn / zd
    let mut zd = vec![1i64; cols];
    let mut g2 = vec![0i64; cols];
    let mut out = vec![0i64; cols];
    let mut mark = vec![0usize; cols + 1]; // parabola of the segment starting at each column
    let mut small = vec![0f32; cols];
    let mut padded = vec![0f32; cols + 2 * WINDOW_MAX];
    for r in 0..rows {
        let grow = &g[r * cols..(r + 1) * cols];
        let row_max = grow.iter().copied().max().unwrap_or(0) as usize;
        if row_max <= WINDOW_MAX {
            emit(
                r,
                SquaredRow::Small(window_row(grow, row_max, &mut small, &mut padded)),
            );
            continue;
        }
        for (dst, &gv) in g2.iter_mut().zip(grow) {
            *dst = (gv as i64) * (gv as i64);
        }
        // The top of the envelope stack lives in locals (`tv`, `tn`, `td`, with `tk` its height)
        // so the common no-pop step needs no memory round trip; `v`/`zn`/`zd` hold the entries
        // below it.
        let mut k = 0usize;
        let (mut tv, mut tn, mut td) = (0usize, 0i64, 1i64);
        let mut tq2 = g2[0];
        for q in 1..cols {
            let q2 = g2[q] + (q * q) as i64;
            let (num, den) = loop {
                // Intersection of parabolas q and tv at x = num / den (den > 0).
                let num = q2 - tq2;
                let den = 2 * (q - tv) as i64;
                if k > 0 && num * td <= tn * den {
                    k -= 1;
                    (tv, tn, td) = (v[k], zn[k], zd[k]);
                    tq2 = g2[tv] + (tv * tv) as i64;
                } else {
                    break (num, den);
                }
            };
            (v[k], zn[k], zd[k]) = (tv, tn, td);
            k += 1;
            (tv, tn, td, tq2) = (q, num, den, q2);
        }
        (v[k], zn[k], zd[k]) = (tv, tn, td);
        // Segment j covers the integer columns x with zn[j]/zd[j] <= x < zn[j+1]/zd[j+1]. Mark the
        // first column of every segment with its parabola; the apexes `v` increase with `j`, so a
        // running maximum over the marks gives every column its parabola without a branch.
        // (The bottom of the stack is never popped: v[0] = 0, the initial owner.)
        mark.fill(0);
        for j in 1..=k {
            // ⌈zn/zd⌉ through f64: the quotient is a rational with denominator ≤ 2W, never within
            // rounding error of an integer unless it is one, so this is exact.
            let x = zn[j] as f64 / zd[j] as f64;
            let trunc = x as i64;
            let ceil = trunc + i64::from((trunc as f64) < x);
            mark[ceil.clamp(0, cols as i64) as usize] = v[j];
        }
        let mut owner = 0;
        let mut sq = |x: usize, m: usize| {
            owner = owner.max(m);
            let dx = x as i64 - owner as i64;
            dx * dx + g2[owner]
        };
        if fits_f32 {
            for (x, (o, &m)) in small.iter_mut().zip(&mark[..cols]).enumerate() {
                *o = sq(x, m) as f32;
            }
            emit(r, SquaredRow::Small(&small));
        } else {
            for (x, (o, &m)) in out.iter_mut().zip(&mark[..cols]).enumerate() {
                *o = sq(x, m);
            }
            emit(r, SquaredRow::Exact(&out));
        }
    }
    true
}

/// Euclidean distances (square roots of [`squared_distance_rows`]) to the cells where `mask` is
/// `target_value`; `+inf` everywhere when there is none.
fn distance_to_value(mask: &ArrayView2<bool>, target_value: bool) -> Array2<Scalar> {
    let shape = mask.dim();
    let (rows, cols) = shape;
    let mask = contiguous(mask);
    let mut out = Array2::from_elem(shape, Scalar::INFINITY);
    let flat = out
        .as_slice_mut()
        .expect("freshly allocated, standard layout");
    squared_distance_rows(&mask, target_value, rows, cols, |r, sq| {
        let dst = &mut flat[r * cols..(r + 1) * cols];
        match sq {
            SquaredRow::Small(sq) => {
                for (o, &d) in dst.iter_mut().zip(sq) {
                    *o = d.sqrt();
                }
            }
            // Squared distances below 2^24 are exact in f32 and its square root rounds correctly.
            SquaredRow::Exact(sq) => {
                for (o, &d) in dst.iter_mut().zip(sq) {
                    *o = if d < (1 << 24) {
                        (d as f32).sqrt()
                    } else {
                        (d as f64).sqrt() as Scalar
                    };
                }
            }
        }
    });
    out
}

/// [`distance_to_value`] with `f64` output: the square roots of the exact integer squared
/// distances, correctly rounded in `f64`.
fn distance_to_value_f64(mask: &ArrayView2<bool>, target_value: bool) -> Array2<f64> {
    let shape = mask.dim();
    let (rows, cols) = shape;
    let mask = contiguous(mask);
    let mut out = Array2::from_elem(shape, f64::INFINITY);
    let flat = out
        .as_slice_mut()
        .expect("freshly allocated, standard layout");
    squared_distance_rows(&mask, target_value, rows, cols, |r, sq| {
        let dst = &mut flat[r * cols..(r + 1) * cols];
        match sq {
            SquaredRow::Small(sq) => {
                for (o, &d) in dst.iter_mut().zip(sq) {
                    *o = f64::from(d).sqrt();
                }
            }
            SquaredRow::Exact(sq) => {
                for (o, &d) in dst.iter_mut().zip(sq) {
                    *o = (d as f64).sqrt();
                }
            }
        }
    });
    out
}

/// The mask as a row-major slice, borrowed when it already is one.
fn contiguous<'a>(mask: &'a ArrayView2<bool>) -> Cow<'a, [bool]> {
    match mask.as_slice() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(mask.iter().copied().collect()),
    }
}

/// Exact squared distance from every cell to the nearest cell where `mask` is `target_value`, in
/// pixels²; [`UNREACHABLE_SQUARED`] everywhere when there is none.
pub fn squared_distance_transform(
    mask: &ArrayView2<bool>,
    target_value: bool,
) -> Result<Array2<u64>> {
    let shape = mask.dim();
    check_nonempty("mask", shape)?;
    let mut out = Array2::from_elem(shape, UNREACHABLE_SQUARED);
    let cols = shape.1;
    let flat = out
        .as_slice_mut()
        .expect("freshly allocated, standard layout");
    squared_distance_rows(&contiguous(mask), target_value, shape.0, cols, |r, sq| {
        let dst = &mut flat[r * cols..(r + 1) * cols];
        match sq {
            SquaredRow::Small(sq) => dst.iter_mut().zip(sq).for_each(|(o, &d)| *o = d as u64),
            SquaredRow::Exact(sq) => dst.iter_mut().zip(sq).for_each(|(o, &d)| *o = d as u64),
        }
    });
    Ok(out)
}

/// `scipy.ndimage.distance_transform_edt(mask)`: for every set (`true`) pixel the Euclidean
/// distance, in pixels, to the nearest unset pixel; 0 on unset pixels. When no pixel is unset
/// every distance is `+inf`.
pub fn distance_transform_edt(mask: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    check_nonempty("mask", mask.dim())?;
    Ok(distance_to_value(mask, false))
}

/// `D_free`: for every free cell the distance, in pixels, to the nearest obstacle cell; 0 on
/// obstacles; `+inf` everywhere when the map has no obstacle. `free` is `true` on free cells.
pub fn distance_to_obstacles(free: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    distance_transform_edt(free)
}

/// `D_obs`: for every obstacle cell the distance, in pixels, to the nearest free cell; 0 on free
/// cells; `+inf` everywhere when the map has no free cell. `free` is `true` on free cells.
pub fn distance_to_free(free: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    check_nonempty("free", free.dim())?;
    Ok(distance_to_value(free, true))
}

/// The exact Euclidean distance, in `f64` pixels, from every cell to the nearest cell where `mask`
/// equals `target_value` (0 on those cells, `+inf` everywhere when there is none):
/// `distance_to_nearest(free, false)` is `D_free` and `distance_to_nearest(free, true)` is `D_obs`
/// at full precision (the `f32` functions round the same values to `f32`).
pub fn distance_to_nearest(mask: &ArrayView2<bool>, target_value: bool) -> Result<Array2<f64>> {
    check_nonempty("mask", mask.dim())?;
    Ok(distance_to_value_f64(mask, target_value))
}

/// For every cell the distance, in pixels, to the nearest source (`true`) cell; 0 on sources.
/// An empty source set is an error.
pub fn distance_to_sources(sources: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    check_nonempty("sources", sources.dim())?;
    if !sources.iter().any(|&s| s) {
        return Err(GeomError::EmptySources { what: "sources" });
    }
    Ok(distance_to_value(sources, true))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn single_obstacle_gives_euclidean_distances() {
        let mut free = Array2::from_elem((5, 7), true);
        free[[2, 3]] = false;
        let d = distance_to_obstacles(&free.view()).unwrap();
        assert_eq!(d[[2, 3]], 0.0);
        assert_eq!(d[[2, 4]], 1.0);
        assert!((d[[0, 0]] - (4.0f32 + 9.0).sqrt()).abs() < 1e-6);
        assert!((d[[4, 6]] - (4.0f32 + 9.0).sqrt()).abs() < 1e-6);
    }

    #[test]
    fn both_directions_are_complementary() {
        let free = array![
            [true, true, false, false],
            [true, true, false, false],
            [true, true, true, false]
        ];
        let dfree = distance_to_obstacles(&free.view()).unwrap();
        let dobs = distance_to_free(&free.view()).unwrap();
        for ((&f, &a), &b) in free.iter().zip(dfree.iter()).zip(dobs.iter()) {
            if f {
                assert!(a >= 1.0 && b == 0.0);
            } else {
                assert!(b >= 1.0 && a == 0.0);
            }
        }
        assert!((dobs[[0, 3]] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn no_unset_pixel_is_infinite_and_empty_sources_is_an_error() {
        let all = Array2::from_elem((3, 4), true);
        assert!(
            distance_transform_edt(&all.view())
                .unwrap()
                .iter()
                .all(|d| d.is_infinite())
        );
        let none = Array2::from_elem((3, 4), false);
        assert_eq!(
            distance_to_sources(&none.view()),
            Err(GeomError::EmptySources { what: "sources" })
        );
        let empty = Array2::from_elem((0, 4), true);
        assert!(matches!(
            distance_transform_edt(&empty.view()),
            Err(GeomError::EmptyRaster { .. })
        ));
    }

    #[test]
    fn single_row_and_single_column() {
        let row = array![[true, false, true, true, true]];
        let d = distance_transform_edt(&row.view()).unwrap();
        assert_eq!(d.row(0).to_vec(), vec![1.0, 0.0, 1.0, 2.0, 3.0]);
        let col = row.t().to_owned();
        let d = distance_transform_edt(&col.view()).unwrap();
        assert_eq!(d.column(0).to_vec(), vec![1.0, 0.0, 1.0, 2.0, 3.0]);
    }
}
