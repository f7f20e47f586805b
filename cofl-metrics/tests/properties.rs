#![allow(clippy::unwrap_used)]
//! Property tests: invariances of the metrics.

use cofl_metrics::{
    DEFAULT_K, angular_error_deg, curvature, episode_metrics, magnitude_error, resample,
};
use ndarray::{Array2, Array3};
use proptest::prelude::*;

fn point() -> impl Strategy<Value = [f64; 2]> {
    (0.0..=1.0f64, 0.0..=1.0f64).prop_map(|(u, v)| [u, v])
}

fn field(h: usize, w: usize) -> impl Strategy<Value = Array3<f32>> {
    proptest::collection::vec(-2.0f32..2.0, h * w * 2)
        .prop_map(move |v| Array3::from_shape_vec((h, w, 2), v).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Repeating points of the predicted trajectory changes neither its arc length nor its
    /// resampling, so every metric stays the same (up to rounding).
    #[test]
    fn metrics_ignore_duplicated_points(
        pred in proptest::collection::vec(point(), 2..10),
        reference in proptest::collection::vec(point(), 1..6),
        dup in proptest::collection::vec((0usize..10, 1usize..4), 0..6),
        cells in proptest::collection::vec(any::<bool>(), 64),
    ) {
        let mask = Array2::from_shape_vec((8, 8), cells).unwrap();
        let mut doubled = pred.clone();
        for &(i, times) in dup.iter().rev() {
            let i = i % doubled.len();
            for _ in 0..times {
                doubled.insert(i, doubled[i]);
            }
        }
        let a = episode_metrics(&pred, &reference, mask.view(), None, DEFAULT_K).unwrap();
        let b = episode_metrics(&doubled, &reference, mask.view(), None, DEFAULT_K).unwrap();
        prop_assert!((a.fge - b.fge).abs() < 1e-12);
        prop_assert_eq!(a.cr, b.cr);
        prop_assert!((a.curv - b.curv).abs() < 1e-6, "{} vs {}", a.curv, b.curv);
        match (a.plr, b.plr) {
            (Some(x), Some(y)) => prop_assert!((x - y).abs() < 1e-9 * (1.0 + x)),
            (x, y) => prop_assert_eq!(x, y),
        }
    }

    /// A straight line has zero curvature whatever its direction, length and vertex spacing.
    #[test]
    fn straight_line_has_zero_curvature(
        start in point(),
        angle in -std::f64::consts::PI..=std::f64::consts::PI,
        length in 0.01..1.0f64,
        mut cuts in proptest::collection::vec(0.0..1.0f64, 0..6),
    ) {
        cuts.sort_by(f64::total_cmp);
        let d = [length * angle.cos(), length * angle.sin()];
        let mut pts = vec![start];
        pts.extend(cuts.iter().map(|&t| [start[0] + t * d[0], start[1] + t * d[1]]));
        pts.push([start[0] + d[0], start[1] + d[1]]);
        let r = resample(&pts, DEFAULT_K).unwrap();
        let c = curvature(&r).unwrap();
        prop_assert!(c < 1e-9, "curvature {c}");
    }

    /// AE and ME do not depend on which field is called the prediction; AE lies in [0°, 180°],
    /// and ME of a field against itself is 0.
    #[test]
    fn field_metrics_are_symmetric(a in field(3, 4), b in field(3, 4)) {
        let ab = angular_error_deg(a.view(), b.view()).unwrap();
        let ba = angular_error_deg(b.view(), a.view()).unwrap();
        prop_assert_eq!(ab, ba);
        prop_assert!((0.0..=180.0).contains(&ab));
        let mab = magnitude_error(a.view(), b.view()).unwrap();
        let mba = magnitude_error(b.view(), a.view()).unwrap();
        prop_assert_eq!(mab, mba);
        prop_assert_eq!(magnitude_error(a.view(), a.view()).unwrap(), 0.0);
    }

    /// Resampling keeps both endpoints and yields `k` points.
    #[test]
    fn resampling_keeps_endpoints(
        pts in proptest::collection::vec(point(), 1..12),
        k in 2usize..200,
    ) {
        let r = resample(&pts, k).unwrap();
        prop_assert_eq!(r.len(), k);
        prop_assert_eq!(r[0], pts[0]);
        let (last, end) = (r[k - 1], pts[pts.len() - 1]);
        prop_assert!((last[0] - end[0]).abs() < 1e-12 && (last[1] - end[1]).abs() < 1e-12);
    }
}

#[test]
fn heading_pi_and_minus_pi_are_the_same_direction() {
    // Δ = (−1, +0.0) has heading π, Δ = (−1, −0.0) has heading −π: the difference −2π wraps to 0.
    let c = curvature(&[[0.0, 0.0], [-1.0, 0.0], [-2.0, -0.0]]).unwrap();
    assert_eq!(c, 0.0);
}
