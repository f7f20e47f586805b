//! Trajectory metrics of Appendix B: arc-length resampling, FGE, CR, Curv and PLR.

use ndarray::ArrayView2;

use crate::error::{MetricsError, Result};

/// Number of points every trajectory is resampled to before its metrics are computed (the
/// paper's `K = 100`).
pub const DEFAULT_K: usize = 100;

/// Segments of the resampled trajectory with `‖Δ_j‖ ≤ SEGMENT_EPS` are degenerate and dropped
/// before headings are computed (the paper's `ε` of Curv, whose value it does not state).
pub const SEGMENT_EPS: f64 = 1e-8;

/// Check that `points` is non-empty and every coordinate is finite.
pub(crate) fn check_finite(points: &[[f64; 2]], what: &'static str) -> Result<()> {
    if points.is_empty() {
        return Err(MetricsError::EmptyTrajectory { what });
    }
    match points
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        Some(index) => Err(MetricsError::NonFiniteCoordinate {
            what,
            index,
            point: points[index],
        }),
        None => Ok(()),
    }
}

/// Check that `points` is non-empty, finite and inside the closed unit square `[0,1]²`.
pub(crate) fn check_unit_square(points: &[[f64; 2]], what: &'static str) -> Result<()> {
    check_finite(points, what)?;
    let inside = |v: f64| (0.0..=1.0).contains(&v);
    match points.iter().position(|p| !(inside(p[0]) && inside(p[1]))) {
        Some(index) => Err(MetricsError::OutsideUnitSquare {
            what,
            index,
            point: points[index],
        }),
        None => Ok(()),
    }
}

/// Resample a trajectory to `k ≥ 2` points equally spaced in arc length (Appendix B.1):
/// cumulative lengths `s_i`, targets `j·s_{N−1}/(k−1)`, linear interpolation within the segment
/// that holds each target (`numpy.interp` semantics), so the first and last points are kept. A
/// trajectory of zero length (one point, or all points equal) gives `k` copies of its first point.
///
/// Points outside `[0,1]²` are resampled as they are (only the collision test clamps).
///
/// Errors: an empty trajectory, a non-finite coordinate, `k < 2`.
pub fn resample(points: &[[f64; 2]], k: usize) -> Result<Vec<[f64; 2]>> {
    check_finite(points, "predicted")?;
    if k < 2 {
        return Err(MetricsError::InvalidK { k });
    }
    Ok(cofl_geom::polyline::resample_by_arc_length(points, k)?)
}

/// Grid cell `(py, px)` hit by the normalized point `(u, v)` on an `h × w` mask, the paper's
/// collision rule: clamp the point to `[0,1]²`, then `px = clip(⌊u·W⌋, 0, W−1)`,
/// `py = clip(⌊v·H⌋, 0, H−1)`. A coordinate of exactly `1.0` lands in the last row or column.
///
/// The caller guarantees `h, w ≥ 1` and finite coordinates (a NaN would index cell 0).
pub fn cell_index(point: [f64; 2], h: usize, w: usize) -> (usize, usize) {
    let axis = |c: f64, n: usize| -> usize {
        let c = c.clamp(0.0, 1.0);
        // `c·n ∈ [0, n]`, so the float-to-int cast is exact after `floor` and never saturates.
        let i = (c * n as f64).floor() as usize;
        i.min(n.saturating_sub(1))
    };
    (axis(point[1], h), axis(point[0], w))
}

/// Final goal error (eq. FGE): `‖x̄_{K−1} − x_end‖₂`, where `x̄_{K−1}` is the last point of the
/// resampled predicted trajectory `resampled_pred` and `x_end` the last point of the annotated
/// (reference) trajectory `reference`.
///
/// Errors: either trajectory empty or non-finite; a reference point outside `[0,1]²`.
pub fn fge(resampled_pred: &[[f64; 2]], reference: &[[f64; 2]]) -> Result<f64> {
    check_finite(resampled_pred, "predicted")?;
    check_unit_square(reference, "reference")?;
    let (Some(p), Some(e)) = (resampled_pred.last(), reference.last()) else {
        return Err(MetricsError::EmptyTrajectory { what: "predicted" });
    };
    Ok((p[0] - e[0]).hypot(p[1] - e[1]))
}

/// Collision indicator (eq. CR): whether any point of the resampled predicted trajectory lies in
/// an obstacle cell of `obstacles` (`[H, W]`, `true` = obstacle, indexed `mask[py, px]` by
/// [`cell_index`]). Only the sampled points are tested, not the segments between them.
///
/// Errors: an empty or non-finite trajectory, an empty mask.
pub fn collision(resampled_pred: &[[f64; 2]], obstacles: ArrayView2<'_, bool>) -> Result<bool> {
    check_finite(resampled_pred, "predicted")?;
    let (h, w) = obstacles.dim();
    if h == 0 || w == 0 {
        return Err(MetricsError::EmptyMask { rows: h, cols: w });
    }
    Ok(resampled_pred.iter().any(|&p| {
        let (py, px) = cell_index(p, h, w);
        obstacles[[py, px]]
    }))
}

/// Wrap an angle into `[−π, π)`: `((a + π) mod 2π) − π` with the Euclidean remainder.
pub fn wrap_to_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let r = (a + PI).rem_euclid(TAU) - PI;
    // `rem_euclid` may round up to exactly 2π; keep the half-open interval.
    if r >= PI { r - TAU } else { r }
}

/// Curvature-based smoothness (eq. Curv) of a resampled trajectory: segment vectors
/// `Δ_j = x̄_{j+1} − x̄_j`, segments with `‖Δ_j‖ ≤` [`SEGMENT_EPS`] dropped, headings
/// `ψ = atan2(Δv, Δu)` of the `M` remaining segments, and
/// `Curv = (1/(M−1)) Σ |WrapToPi(ψ_{i+1} − ψ_i)|` over consecutive remaining segments (a dropped
/// segment is skipped, so its neighbours become consecutive). Radians. `Curv = 0` when `M < 2`
/// (a trajectory of zero length or a single valid segment has no turn).
///
/// Errors: an empty or non-finite trajectory.
pub fn curvature(resampled_pred: &[[f64; 2]]) -> Result<f64> {
    check_finite(resampled_pred, "predicted")?;
    let headings: Vec<f64> = resampled_pred
        .windows(2)
        .map(|s| [s[1][0] - s[0][0], s[1][1] - s[0][1]])
        .filter(|d| d[0].hypot(d[1]) > SEGMENT_EPS)
        .map(|d| d[1].atan2(d[0]))
        .collect();
    let m = headings.len();
    if m < 2 {
        return Ok(0.0);
    }
    let total: f64 = headings
        .windows(2)
        .map(|h| wrap_to_pi(h[1] - h[0]).abs())
        .sum();
    Ok(total / (m - 1) as f64)
}

/// Polyline length `L = Σ ‖x̄_{j+1} − x̄_j‖₂` (0 for fewer than two points; NaN propagates).
pub fn path_length(points: &[[f64; 2]]) -> f64 {
    cofl_geom::polyline::polyline_length(points)
}

/// Path length ratio (eq. PLR): `L(τ̄) / L(τ̄*)` of the resampled predicted and the resampled
/// reference trajectories, or `None` when the reference has length 0 (the ratio is undefined).
///
/// Errors: either trajectory empty or non-finite.
pub fn plr(resampled_pred: &[[f64; 2]], resampled_reference: &[[f64; 2]]) -> Result<Option<f64>> {
    check_finite(resampled_pred, "predicted")?;
    check_finite(resampled_reference, "reference")?;
    let lr = path_length(resampled_reference);
    if lr > 0.0 {
        Ok(Some(path_length(resampled_pred) / lr))
    } else {
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn wrap_to_pi_is_half_open() {
        assert_eq!(wrap_to_pi(0.0), 0.0);
        assert_eq!(wrap_to_pi(PI), -PI);
        assert_eq!(wrap_to_pi(-PI), -PI);
        assert!((wrap_to_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_to_pi(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert!(wrap_to_pi(2.0 * PI).abs() < 1e-12);
        for i in -100..100 {
            let r = wrap_to_pi(f64::from(i) * 0.37);
            assert!((-PI..PI).contains(&r), "{r}");
        }
    }

    #[test]
    fn cell_index_follows_the_paper() {
        // W = 4, H = 2: u·W and v·H floored, clipped to the last cell.
        assert_eq!(cell_index([0.0, 0.0], 2, 4), (0, 0));
        assert_eq!(cell_index([1.0, 1.0], 2, 4), (1, 3));
        assert_eq!(cell_index([0.25, 0.5], 2, 4), (1, 1));
        assert_eq!(cell_index([0.2499, 0.4999], 2, 4), (0, 0));
        // Outside the square: clamped first.
        assert_eq!(cell_index([1.7, -0.3], 2, 4), (0, 3));
        assert_eq!(cell_index([-5.0, 9.0], 2, 4), (1, 0));
    }
}
