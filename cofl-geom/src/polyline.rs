//! Polylines: arc length, resampling to equally spaced points, the nearest point of a segment.

use crate::error::{GeomError, Result};

/// Total Euclidean length of a polyline.
pub fn polyline_length(points: &[[f64; 2]]) -> f64 {
    points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// The nearest point of segment `a`–`b` to `p`, as `(t, distance)`: the point is `a + t·(b − a)`,
/// `t ∈ [0, 1]` (`t = 0` for a segment of zero length).
pub fn project_on_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (t, (a[0] + t * dx - p[0]).hypot(a[1] + t * dy - p[1]))
}

/// Resample a polyline to `k ≥ 2` points equally spaced in arc length: point `i` lies at arc
/// length `i·L/(k−1)` along it (linear interpolation, as `numpy.interp` of each coordinate over the
/// cumulative length), so the first and last points are kept. A polyline of zero length (one point,
/// or all points equal) gives `k` copies of its first point.
///
/// Errors: an empty polyline, `k < 2` or a non-finite coordinate.
pub fn resample_by_arc_length(points: &[[f64; 2]], k: usize) -> Result<Vec<[f64; 2]>> {
    if points.is_empty() {
        return Err(GeomError::EmptySources { what: "polyline" });
    }
    if k < 2 {
        return Err(GeomError::InvalidParameter {
            name: "k",
            value: k as f64,
            reason: "at least two resampled points are needed",
        });
    }
    if points.iter().flatten().any(|v| !v.is_finite()) {
        return Err(GeomError::InvalidParameter {
            name: "polyline",
            value: f64::NAN,
            reason: "coordinates must be finite",
        });
    }
    let mut cum = Vec::with_capacity(points.len());
    let mut s = 0.0;
    cum.push(0.0);
    for w in points.windows(2) {
        s += (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        cum.push(s);
    }
    let total = s;
    if total == 0.0 {
        return Ok(vec![points[0]; k]);
    }
    let mut out = Vec::with_capacity(k);
    let mut seg = 0;
    for i in 0..k {
        let target = if i == k - 1 {
            total
        } else {
            total * i as f64 / (k - 1) as f64
        };
        // Advance to the segment [cum[seg], cum[seg+1]] holding `target` with positive length.
        while seg + 1 < points.len() - 1 && cum[seg + 1] <= target {
            seg += 1;
        }
        let (s0, s1) = (cum[seg], cum[seg + 1]);
        let t = if s1 > s0 {
            ((target - s0) / (s1 - s0)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let (a, b) = (points[seg], points[seg + 1]);
        out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_on_a_segment_clamps_to_its_ends() {
        let (a, b) = ([0.0, 0.0], [4.0, 0.0]);
        assert_eq!(project_on_segment([1.0, 3.0], a, b), (0.25, 3.0));
        assert_eq!(project_on_segment([-3.0, 4.0], a, b), (0.0, 5.0));
        assert_eq!(project_on_segment([7.0, 4.0], a, b), (1.0, 5.0));
        assert_eq!(project_on_segment([3.0, 4.0], a, a), (0.0, 5.0));
    }

    #[test]
    fn straight_line_is_evenly_spaced() {
        let r = resample_by_arc_length(&[[0.0, 0.0], [3.0, 0.0]], 4).unwrap();
        assert_eq!(r, vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]);
    }

    #[test]
    fn right_angle_and_repeated_points() {
        let p = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
        let r = resample_by_arc_length(&p, 5).unwrap();
        let want = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 1.0]];
        for (a, b) in r.iter().zip(&want) {
            assert!(
                (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12,
                "{a:?} {b:?}"
            );
        }
        assert!((polyline_length(&p) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_inputs() {
        assert_eq!(
            resample_by_arc_length(&[[2.0, 3.0]], 3).unwrap(),
            vec![[2.0, 3.0]; 3]
        );
        assert!(resample_by_arc_length(&[], 3).is_err());
        assert!(resample_by_arc_length(&[[0.0, 0.0], [1.0, 0.0]], 1).is_err());
        assert!(resample_by_arc_length(&[[f64::NAN, 0.0], [1.0, 0.0]], 3).is_err());
    }

    #[test]
    fn matches_numpy_interp_on_a_zigzag() {
        // numpy: s = [0, √2, 2√2, 3√2]; np.interp(np.linspace(0, 3√2, 7), s, x) etc.
        let p = [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0]];
        let r = resample_by_arc_length(&p, 7).unwrap();
        let want_x = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0];
        let want_y = [0.0, 0.5, 1.0, 0.5, 0.0, 0.5, 1.0];
        for (i, q) in r.iter().enumerate() {
            assert!((q[0] - want_x[i]).abs() < 1e-12 && (q[1] - want_y[i]).abs() < 1e-12);
        }
    }
}
