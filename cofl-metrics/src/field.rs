//! Flow-field metrics of Appendix B: angular error (AE) and magnitude error (ME) over the full
//! grid of the annotated field.

use ndarray::ArrayView3;

use crate::error::{MetricsError, Result};

/// The `ε` added to both norms in AE's normalised dot product (the paper does not state its
/// value).
pub const FIELD_EPS: f64 = 1e-8;

fn shape_of(f: &ArrayView3<'_, f32>) -> [usize; 3] {
    let (h, w, c) = f.dim();
    [h, w, c]
}

/// Check that both fields are `[H, W, 2]` with `H, W ≥ 1`, share their shape and hold only finite
/// values.
pub(crate) fn check_fields(
    pred: &ArrayView3<'_, f32>,
    reference: &ArrayView3<'_, f32>,
) -> Result<()> {
    for (f, what) in [(pred, "predicted"), (reference, "reference")] {
        let shape = shape_of(f);
        if shape[0] == 0 || shape[1] == 0 || shape[2] != 2 {
            return Err(MetricsError::FieldShape { what, shape });
        }
    }
    let (sp, sr) = (shape_of(pred), shape_of(reference));
    if sp != sr {
        return Err(MetricsError::FieldShapeMismatch {
            pred: sp,
            reference: sr,
        });
    }
    for (f, what) in [(pred, "predicted"), (reference, "reference")] {
        for ((row, col, _), v) in f.indexed_iter() {
            if !v.is_finite() {
                return Err(MetricsError::NonFiniteField {
                    what,
                    row,
                    col,
                    value: [f[[row, col, 0]], f[[row, col, 1]]],
                });
            }
        }
    }
    Ok(())
}

/// Visit the `N = H·W` vector pairs `(V̂_n, V*_n)` in row-major order, converted to f64.
fn pairs<'a>(
    pred: &'a ArrayView3<'_, f32>,
    reference: &'a ArrayView3<'_, f32>,
) -> impl Iterator<Item = ([f64; 2], [f64; 2])> + 'a {
    let (h, w, _) = pred.dim();
    (0..h).flat_map(move |r| {
        (0..w).map(move |c| {
            (
                [f64::from(pred[[r, c, 0]]), f64::from(pred[[r, c, 1]])],
                [
                    f64::from(reference[[r, c, 0]]),
                    f64::from(reference[[r, c, 1]]),
                ],
            )
        })
    })
}

/// `Δφ_n` of one pair: `arccos(clip(p̂·r̂, −1, 1))` in degrees, with `ε` in both norms.
fn angle_deg(p: [f64; 2], r: [f64; 2]) -> f64 {
    let np = p[0].hypot(p[1]) + FIELD_EPS;
    let nr = r[0].hypot(r[1]) + FIELD_EPS;
    let c = ((p[0] / np) * (r[0] / nr) + (p[1] / np) * (r[1] / nr)).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Mean angular error in degrees (eq. AE) over every cell of the grid:
/// `c_n = clip((V̂_n/(‖V̂_n‖+ε))·(V*_n/(‖V*_n‖+ε)), −1, 1)`, `Δφ_n = arccos(c_n)·180/π`,
/// `AE = (1/N) Σ Δφ_n`, with `ε =` [`FIELD_EPS`], computed in f64.
///
/// Because of the `ε`, identical (or opposite) non-zero vectors give `c_n` slightly below 1 (above
/// −1), so their `Δφ_n` is not exactly 0° (180°): `arccos(|v|²/(|v|+ε)²)`, e.g. 0.0115° for unit
/// vectors. A zero vector on either side gives `c_n = 0`, i.e. 90°. Obstacle cells are included
/// (the paper evaluates the full grid).
///
/// Errors: a field that is not `[H, W, 2]`, fields of different shapes, a non-finite value.
pub fn angular_error_deg(pred: ArrayView3<'_, f32>, reference: ArrayView3<'_, f32>) -> Result<f64> {
    check_fields(&pred, &reference)?;
    let (h, w, _) = pred.dim();
    let sum: f64 = pairs(&pred, &reference).map(|(p, r)| angle_deg(p, r)).sum();
    Ok(sum / (h * w) as f64)
}

/// [`angular_error_deg`] over the cells where `mask` is `true` only (`None` when there are
/// none): the AE of one region of the grid, e.g. obstacles, free space along the path or near the
/// goal.
///
/// Errors: those of [`angular_error_deg`], and a mask of another `[H, W]`.
pub fn angular_error_masked_deg(
    pred: ArrayView3<'_, f32>,
    reference: ArrayView3<'_, f32>,
    mask: ndarray::ArrayView2<'_, bool>,
) -> Result<Option<f64>> {
    check_fields(&pred, &reference)?;
    let (h, w, _) = pred.dim();
    if mask.dim() != (h, w) {
        let (mh, mw) = mask.dim();
        return Err(MetricsError::FieldShapeMismatch {
            pred: [h, w, 2],
            reference: [mh, mw, 2],
        });
    }
    let (mut sum, mut n) = (0.0f64, 0usize);
    for ((p, r), &m) in pairs(&pred, &reference).zip(mask.iter()) {
        if m {
            sum += angle_deg(p, r);
            n += 1;
        }
    }
    Ok((n > 0).then(|| sum / n as f64))
}

/// Mean magnitude error (eq. ME) over every cell of the grid: `(1/N) Σ |‖V̂_n‖₂ − ‖V*_n‖₂|`, in
/// the fields' normalized units, computed in f64.
///
/// Errors: a field that is not `[H, W, 2]`, fields of different shapes, a non-finite value.
pub fn magnitude_error(pred: ArrayView3<'_, f32>, reference: ArrayView3<'_, f32>) -> Result<f64> {
    check_fields(&pred, &reference)?;
    let (h, w, _) = pred.dim();
    let sum: f64 = pairs(&pred, &reference)
        .map(|(p, r)| (p[0].hypot(p[1]) - r[0].hypot(r[1])).abs())
        .sum();
    Ok(sum / (h * w) as f64)
}
