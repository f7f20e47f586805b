//! Exact Euclidean distance transforms in linear time (Meijster, Roerdink & Hesselink, 2000).
//!
//! All functions measure distances between cell centres, in pixels, exactly as
//! `scipy.ndimage.distance_transform_edt` does: [`distance_transform_edt`] gives every set pixel
//! its distance to the nearest unset pixel and unset pixels 0. The squared distances are computed
//! in exact integer arithmetic; only the final square root rounds.
//!
//! The two directions the annotator needs have their own names:
//! [`distance_to_obstacles`] (positive in free space) and [`distance_to_free`] (positive inside
//! obstacles); [`distance_to_sources`] measures the distance to an arbitrary set of pixels.

use ndarray::{Array2, ArrayView2};

use crate::error::{GeomError, Result, check_nonempty};
use crate::math::Scalar;

/// Squared distances that mean "no target pixel anywhere".
pub const UNREACHABLE_SQUARED: u64 = u64::MAX;

/// Exact squared Euclidean distance from every cell to the nearest cell for which `target` is true,
/// in pixels². [`UNREACHABLE_SQUARED`] everywhere when no cell is a target.
///
/// `target` must be in standard (row-major) layout; its length is `rows * cols`.
fn squared_distance_to_targets(target: &[bool], rows: usize, cols: usize) -> Vec<u64> {
    debug_assert_eq!(target.len(), rows * cols);
    if !target.iter().any(|&t| t) {
        return vec![UNREACHABLE_SQUARED; rows * cols];
    }
    // Phase 1: g = distance along the column to the nearest target (sentinel `big` when none).
    // Rows are processed whole so the inner loops run over contiguous memory.
    let big = (rows + cols) as u32;
    let mut g = vec![big; rows * cols];
    for c in 0..cols {
        if target[c] {
            g[c] = 0;
        }
    }
    for r in 1..rows {
        let (prev, cur) = g.split_at_mut(r * cols);
        let prev = &prev[(r - 1) * cols..];
        let cur = &mut cur[..cols];
        let t = &target[r * cols..(r + 1) * cols];
        for c in 0..cols {
            cur[c] = if t[c] { 0 } else { (prev[c] + 1).min(big) };
        }
    }
    for r in (0..rows.saturating_sub(1)).rev() {
        let (cur, next) = g.split_at_mut((r + 1) * cols);
        let cur = &mut cur[r * cols..];
        let next = &next[..cols];
        for c in 0..cols {
            cur[c] = cur[c].min(next[c] + 1);
        }
    }
    // Phase 2: per row, the lower envelope of the parabolas (x - i)² + g(i)².
    let mut out = vec![0u64; rows * cols];
    let mut s = vec![0usize; cols];
    let mut t = vec![0i64; cols];
    let mut g2 = vec![0i64; cols];
    for r in 0..rows {
        let grow = &g[r * cols..(r + 1) * cols];
        for (dst, &v) in g2.iter_mut().zip(grow) {
            *dst = (v as i64) * (v as i64);
        }
        let f = |x: i64, i: usize| (x - i as i64) * (x - i as i64) + g2[i];
        let mut q: isize = 0;
        s[0] = 0;
        t[0] = 0;
        for u in 1..cols {
            while q >= 0 && f(t[q as usize], s[q as usize]) > f(t[q as usize], u) {
                q -= 1;
            }
            if q < 0 {
                q = 0;
                s[0] = u;
            } else {
                let i = s[q as usize];
                let (ui, ii) = (u as i64, i as i64);
                let num = ui * ui - ii * ii + g2[u] - g2[i];
                let w = 1 + num.div_euclid(2 * (ui - ii));
                if w < cols as i64 {
                    q += 1;
                    s[q as usize] = u;
                    t[q as usize] = w;
                }
            }
        }
        let orow = &mut out[r * cols..(r + 1) * cols];
        for u in (0..cols).rev() {
            orow[u] = f(u as i64, s[q as usize]) as u64;
            if u as i64 == t[q as usize] {
                q -= 1;
            }
        }
    }
    out
}

fn finish(sq: Vec<u64>, shape: (usize, usize)) -> Array2<Scalar> {
    let data = sq
        .into_iter()
        .map(|d| {
            if d == UNREACHABLE_SQUARED {
                Scalar::INFINITY
            } else {
                (d as f64).sqrt() as Scalar
            }
        })
        .collect();
    Array2::from_shape_vec(shape, data).expect("length equals rows * cols")
}

fn targets_from(mask: &ArrayView2<bool>, target_value: bool) -> Vec<bool> {
    mask.iter().map(|&m| m == target_value).collect()
}

/// Exact squared distance from every cell to the nearest cell where `mask` is `target_value`, in
/// pixels²; [`UNREACHABLE_SQUARED`] everywhere when there is none.
pub fn squared_distance_transform(
    mask: &ArrayView2<bool>,
    target_value: bool,
) -> Result<Array2<u64>> {
    let shape = mask.dim();
    check_nonempty("mask", shape)?;
    let sq = squared_distance_to_targets(&targets_from(mask, target_value), shape.0, shape.1);
    Ok(Array2::from_shape_vec(shape, sq).expect("length equals rows * cols"))
}

/// `scipy.ndimage.distance_transform_edt(mask)`: for every set (`true`) pixel the Euclidean
/// distance, in pixels, to the nearest unset pixel; 0 on unset pixels. When no pixel is unset
/// every distance is `+inf`.
pub fn distance_transform_edt(mask: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    let shape = mask.dim();
    check_nonempty("mask", shape)?;
    let sq = squared_distance_to_targets(&targets_from(mask, false), shape.0, shape.1);
    Ok(finish(sq, shape))
}

/// `D_free`: for every free cell the distance, in pixels, to the nearest obstacle cell; 0 on
/// obstacles; `+inf` everywhere when the map has no obstacle. `free` is `true` on free cells.
pub fn distance_to_obstacles(free: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    distance_transform_edt(free)
}

/// `D_obs`: for every obstacle cell the distance, in pixels, to the nearest free cell; 0 on free
/// cells; `+inf` everywhere when the map has no free cell. `free` is `true` on free cells.
pub fn distance_to_free(free: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    let shape = free.dim();
    check_nonempty("free", shape)?;
    let sq = squared_distance_to_targets(&targets_from(free, true), shape.0, shape.1);
    Ok(finish(sq, shape))
}

/// For every cell the distance, in pixels, to the nearest source (`true`) cell; 0 on sources.
/// An empty source set is an error.
pub fn distance_to_sources(sources: &ArrayView2<bool>) -> Result<Array2<Scalar>> {
    let shape = sources.dim();
    check_nonempty("sources", shape)?;
    let target = targets_from(sources, true);
    if !target.iter().any(|&t| t) {
        return Err(GeomError::EmptySources { what: "sources" });
    }
    Ok(finish(
        squared_distance_to_targets(&target, shape.0, shape.1),
        shape,
    ))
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
