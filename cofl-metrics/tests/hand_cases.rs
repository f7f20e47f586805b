#![allow(clippy::unwrap_used)]
//! Hand-computed cases of every metric (the expected values are derived in the comments).

use std::f64::consts::{PI, SQRT_2};

use cofl_metrics::{
    DEFAULT_K, EpisodeMetrics, MetricsError, angular_error_deg, collision, curvature,
    episode_metrics, fge, magnitude_error, path_length, plr, resample,
};
use ndarray::{Array2, Array3};

const TOL: f64 = 1e-12;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOL * (1.0 + b.abs())
}

fn free(h: usize, w: usize) -> Array2<bool> {
    Array2::from_elem((h, w), false)
}

fn assert_points(got: &[[f64; 2]], want: &[[f64; 2]]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!(
            close(g[0], w[0]) && close(g[1], w[1]),
            "{got:?} vs {want:?}"
        );
    }
}

#[test]
fn straight_line() {
    // Prediction (0.1,0.5) → (0.9,0.5); reference with a midpoint on the same line.
    // FGE = 0 (same end), CR = 0 (free mask), every heading 0 so Curv = 0,
    // L(pred) = L(ref) = 0.8 so PLR = 1.
    let pred = [[0.1, 0.5], [0.9, 0.5]];
    let reference = [[0.1, 0.5], [0.5, 0.5], [0.9, 0.5]];
    let m = episode_metrics(&pred, &reference, free(10, 10).view(), None, DEFAULT_K).unwrap();
    assert!(m.fge.abs() < TOL);
    assert_eq!(m.cr, 0);
    assert!(m.curv.abs() < TOL);
    assert!(close(m.plr.unwrap(), 1.0));
    assert_eq!(m.ae, None);
    assert_eq!(m.me, None);
    // Resampling to K = 5 spaces the points 0.2 apart.
    let r = resample(&pred, 5).unwrap();
    assert_points(
        &r,
        &[[0.1, 0.5], [0.3, 0.5], [0.5, 0.5], [0.7, 0.5], [0.9, 0.5]],
    );
}

#[test]
fn right_angle() {
    // Prediction (0.1,0.1) → (0.5,0.1) → (0.5,0.5): length 0.8; K = 5 → spacing 0.2, points
    // (0.1,0.1) (0.3,0.1) (0.5,0.1) (0.5,0.3) (0.5,0.5) (the corner is a sample, nothing is cut).
    // Headings 0, 0, π/2, π/2 (y down: +v is heading π/2); turns 0, π/2, 0 over M − 1 = 3 pairs
    // → Curv = π/6. Reference: the straight diagonal to (0.5,0.5), L = 0.4·√2 → PLR = √2.
    // FGE = 0.
    let pred = [[0.1, 0.1], [0.5, 0.1], [0.5, 0.5]];
    let reference = [[0.1, 0.1], [0.5, 0.5]];
    let r = resample(&pred, 5).unwrap();
    assert_points(
        &r,
        &[[0.1, 0.1], [0.3, 0.1], [0.5, 0.1], [0.5, 0.3], [0.5, 0.5]],
    );
    assert!(close(curvature(&r).unwrap(), PI / 6.0));
    let m = episode_metrics(&pred, &reference, free(4, 4).view(), None, 5).unwrap();
    assert!(m.fge.abs() < TOL);
    assert!(close(m.curv, PI / 6.0));
    assert!(close(m.plr.unwrap(), SQRT_2));
    assert_eq!(m.cr, 0);
    // With K = 100 the corner is cut by one chord: 99 segments of length 0.8/99, the corner
    // lies 49.5 spacings in, so the chord between samples 49 and 50 spans it symmetrically
    // (heading π/4): M = 99 valid segments, turns π/4 twice → Curv = (π/2)/98.
    let r = resample(&pred, 100).unwrap();
    assert!(close(curvature(&r).unwrap(), (PI / 2.0) / 98.0));
}

#[test]
fn zig_zag() {
    // (0,0) (0.25,0.25) (0.5,0) (0.75,0.25) (1,0): four segments of length 0.25·√2, total √2;
    // K = 5 reproduces the vertices. Headings π/4, −π/4, π/4, −π/4 → three turns of π/2 → Curv =
    // π/2. Reference (0,0) → (1,0): L = 1 → PLR = √2. FGE = 0.
    let pred = [
        [0.0, 0.0],
        [0.25, 0.25],
        [0.5, 0.0],
        [0.75, 0.25],
        [1.0, 0.0],
    ];
    let reference = [[0.0, 0.0], [1.0, 0.0]];
    let r = resample(&pred, 5).unwrap();
    assert_points(&r, &pred);
    assert!(close(path_length(&r), SQRT_2));
    // CR on a 3×3 mask: the samples hit cells (py,px) = (0,0) (0,0) (0,1) (0,2) (0,2), since
    // 0.25·3 = 0.75 → 0, 0.5·3 = 1.5 → 1, 0.75·3 = 2.25 → 2, 1·3 = 3 → clipped to 2.
    let mut mask = free(3, 3);
    mask[[0, 1]] = true;
    let m = episode_metrics(&pred, &reference, mask.view(), None, 5).unwrap();
    assert_eq!(
        (m.cr, m.fge.abs() < TOL),
        (1, true),
        "the middle vertex lies in cell (0,1)"
    );
    assert!(close(m.curv, PI / 2.0));
    assert!(close(m.plr.unwrap(), SQRT_2));
    // An obstacle at (2,2) is never sampled (only points are tested, not segments).
    let mut mask = free(3, 3);
    mask[[2, 2]] = true;
    assert!(!collision(&r, mask.view()).unwrap());
}

#[test]
fn zero_length_prediction() {
    // A single point (or repeats of it): K copies, every segment degenerate → M = 0 → Curv = 0;
    // L(pred) = 0 → PLR = 0; FGE = ‖(0.3,0.4) − (0.6,0.8)‖ = 0.5.
    let reference = [[0.3, 0.4], [0.6, 0.8]];
    for pred in [vec![[0.3, 0.4]], vec![[0.3, 0.4]; 7]] {
        let r = resample(&pred, DEFAULT_K).unwrap();
        assert_eq!(r, vec![[0.3, 0.4]; DEFAULT_K]);
        let m = episode_metrics(&pred, &reference, free(5, 5).view(), None, DEFAULT_K).unwrap();
        assert!(close(m.fge, 0.5));
        assert_eq!(m.curv, 0.0);
        assert_eq!(m.plr, Some(0.0));
        assert_eq!(m.cr, 0);
    }
}

#[test]
fn zero_length_reference_gives_null_plr() {
    let pred = [[0.1, 0.1], [0.2, 0.1]];
    let reference = [[0.5, 0.5], [0.5, 0.5]];
    let m = episode_metrics(&pred, &reference, free(2, 2).view(), None, DEFAULT_K).unwrap();
    assert_eq!(m.plr, None);
    // FGE = ‖(0.2,0.1) − (0.5,0.5)‖ = ‖(0.3,0.4)‖ = 0.5.
    assert!(close(m.fge, 0.5));
    let json = serde_json::to_value(m).unwrap();
    assert!(json["plr"].is_null());
    assert!(json.get("ae").is_none() && json.get("me").is_none());
    let back: EpisodeMetrics = serde_json::from_value(json).unwrap();
    assert_eq!(back, m);
}

#[test]
fn single_valid_segment_has_zero_curvature() {
    // M = 1 valid segment → Curv = 0 by definition.
    assert_eq!(curvature(&[[0.1, 0.1], [0.4, 0.7]]).unwrap(), 0.0);
    // A degenerate segment in the middle is dropped: headings 0 and π/2 become consecutive,
    // M = 2 → Curv = π/2.
    let c = curvature(&[[0.0, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.5]]).unwrap();
    assert!(close(c, PI / 2.0));
}

#[test]
fn u_turn_is_pi() {
    // Out and back along x: headings 0 then π; WrapToPi(π) = −π, |−π| = π → Curv = π.
    let c = curvature(&[[0.2, 0.5], [0.6, 0.5], [0.2, 0.5]]).unwrap();
    assert!(close(c, PI));
}

#[test]
fn trajectory_clipped_at_the_border() {
    // (0.5,0.5) → (1,1) on a 4×4 mask: the last sample (1,1) has 1·4 = 4 → clipped to cell 3, so
    // an obstacle at (3,3) is hit; intermediate samples are inside cells ≤ 3 as well.
    let pred = [[0.5, 0.5], [1.0, 1.0]];
    let reference = [[0.5, 0.5], [1.0, 1.0]];
    let mut mask = free(4, 4);
    mask[[3, 3]] = true;
    let m = episode_metrics(&pred, &reference, mask.view(), None, DEFAULT_K).unwrap();
    assert_eq!(m.cr, 1);
    // Only the corner cell: the point (1,1) alone hits it.
    assert!(collision(&[[1.0, 1.0]], mask.view()).unwrap());
    assert!(!collision(&[[0.74, 0.74]], mask.view()).unwrap());
    // Predicted points beyond the border are clamped for CR: (1.3, 1.2) → (1,1) → cell (3,3);
    // (1.3, −0.2) → (1,0) → cell (0,3).
    assert!(collision(&[[1.3, 1.2]], mask.view()).unwrap());
    assert!(!collision(&[[1.3, -0.2]], mask.view()).unwrap());
    let mut top_right = free(4, 4);
    top_right[[0, 3]] = true;
    assert!(collision(&[[1.3, -0.2]], top_right.view()).unwrap());
    // ... but FGE uses the unclamped point: ‖(1.3,1.2) − (1,1)‖ = ‖(0.3,0.2)‖.
    let out = [[0.5, 0.5], [1.3, 1.2]];
    let m = episode_metrics(&out, &reference, mask.view(), None, DEFAULT_K).unwrap();
    assert!(close(m.fge, 0.3f64.hypot(0.2)));
    assert_eq!(m.cr, 1);
}

#[test]
fn non_square_mask_indexing() {
    // H = 2, W = 4: (u,v) = (0.9, 0.2) → px = ⌊3.6⌋ = 3, py = ⌊0.4⌋ = 0.
    let mut mask = free(2, 4);
    mask[[0, 3]] = true;
    assert!(collision(&[[0.9, 0.2]], mask.view()).unwrap());
    assert!(!collision(&[[0.2, 0.9]], mask.view()).unwrap());
}

#[test]
fn fge_and_plr_directly() {
    // FGE: last predicted (0.4,0.1), reference end (0.1,0.5) → ‖(0.3,−0.4)‖ = 0.5.
    assert!(close(
        fge(&[[0.0, 0.0], [0.4, 0.1]], &[[0.9, 0.9], [0.1, 0.5]]).unwrap(),
        0.5
    ));
    // PLR: 0.6 / 0.3 = 2.
    let p = plr(&[[0.0, 0.0], [0.6, 0.0]], &[[0.0, 0.0], [0.0, 0.3]]).unwrap();
    assert!(close(p.unwrap(), 2.0));
}

fn close_deg(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9
}

fn field(h: usize, w: usize, v: [f32; 2]) -> Array3<f32> {
    Array3::from_shape_fn((h, w, 2), |(_, _, c)| v[c])
}

/// `arccos(|v|²/(|v|+ε)²)` in degrees: the angle the paper's `ε` leaves between equal vectors.
/// `arccos` has slope ≈ 1/√(4ε) = 5000 there, so one rounding of `c` moves the angle by ≈ 3e-11°;
/// compare with [`close_deg`].
fn eps_angle(norm: f64) -> f64 {
    let c = norm * norm / ((norm + 1e-8) * (norm + 1e-8));
    c.acos().to_degrees()
}

#[test]
fn angular_error_cases() {
    let a = field(3, 4, [1.0, 0.0]);
    // Identical unit vectors: c = 1/(1+ε)² ≈ 1 − 2ε → Δφ ≈ √(4ε) rad = 2e-4 rad ≈ 0.0115°.
    let same = angular_error_deg(a.view(), a.view()).unwrap();
    assert!(close_deg(same, eps_angle(1.0)));
    assert!(same < 0.012);
    // Opposite: c = −1/(1+ε)² → 180° − 0.0115°.
    let b = field(3, 4, [-1.0, 0.0]);
    let opp = angular_error_deg(a.view(), b.view()).unwrap();
    assert!(close_deg(opp, 180.0 - eps_angle(1.0)));
    assert!((opp - 180.0).abs() < 0.012);
    // Perpendicular: c = 0 exactly → 90°.
    let c = field(3, 4, [0.0, 2.0]);
    assert_eq!(angular_error_deg(a.view(), c.view()).unwrap(), 90.0);
    // A zero vector gives c = 0 → 90°.
    let z = field(3, 4, [0.0, 0.0]);
    assert_eq!(angular_error_deg(z.view(), a.view()).unwrap(), 90.0);
    // Mixed: 2 cells, one perpendicular (90°) and one equal (0.0115°) → mean (90 + e)/2.
    let mut p = field(1, 2, [1.0, 0.0]);
    p[[0, 1, 0]] = 0.0;
    p[[0, 1, 1]] = 1.0;
    let r = field(1, 2, [1.0, 0.0]);
    let mixed = angular_error_deg(p.view(), r.view()).unwrap();
    assert!(close_deg(mixed, (90.0 + eps_angle(1.0)) / 2.0));
}

#[test]
fn magnitude_error_cases() {
    // Equal fields → 0.
    let a = field(2, 2, [0.3, 0.4]);
    assert_eq!(magnitude_error(a.view(), a.view()).unwrap(), 0.0);
    // |‖(3,4)‖ − ‖(1,0)‖| = |5 − 1| = 4 everywhere.
    let p = field(2, 3, [3.0, 4.0]);
    let r = field(2, 3, [1.0, 0.0]);
    assert!(close(magnitude_error(p.view(), r.view()).unwrap(), 4.0));
    // Direction does not matter: (−0.6, 0.8) vs (0, 1) → |1 − 1| = 0.
    let p = field(1, 1, [-0.6, 0.8]);
    let r = field(1, 1, [0.0, 1.0]);
    assert!(magnitude_error(p.view(), r.view()).unwrap() < 1e-7);
    // Two cells: |0.5 − 0| and |0 − 0.25| → mean 0.375.
    let mut p = Array3::<f32>::zeros((1, 2, 2));
    let mut r = Array3::<f32>::zeros((1, 2, 2));
    p[[0, 0, 0]] = 0.5;
    r[[0, 1, 1]] = -0.25;
    assert!(close(magnitude_error(p.view(), r.view()).unwrap(), 0.375));
}

#[test]
fn episode_with_fields() {
    let pred = [[0.1, 0.5], [0.9, 0.5]];
    let fp = field(2, 2, [0.0, 0.5]);
    let fr = field(2, 2, [1.0, 0.0]);
    let m = episode_metrics(
        &pred,
        &pred,
        free(2, 2).view(),
        Some((fp.view(), fr.view())),
        DEFAULT_K,
    )
    .unwrap();
    // Perpendicular everywhere → AE = 90; |0.5 − 1| = 0.5 → ME = 0.5.
    assert_eq!(m.ae, Some(90.0));
    assert!(close(m.me.unwrap(), 0.5));
    let json = serde_json::to_string(&m).unwrap();
    assert!(
        json.contains("\"ae\":90.0") && json.contains("\"me\":0.5"),
        "{json}"
    );
}

#[test]
fn errors() {
    let ok = [[0.1, 0.1], [0.2, 0.2]];
    let mask = free(2, 2);
    let e = |p: &[[f64; 2]], r: &[[f64; 2]]| episode_metrics(p, r, mask.view(), None, 10);
    assert_eq!(
        e(&[], &ok).unwrap_err(),
        MetricsError::EmptyTrajectory { what: "predicted" }
    );
    assert_eq!(
        e(&ok, &[]).unwrap_err(),
        MetricsError::EmptyTrajectory { what: "reference" }
    );
    assert!(matches!(
        e(&[[0.1, f64::NAN]], &ok).unwrap_err(),
        MetricsError::NonFiniteCoordinate {
            what: "predicted",
            index: 0,
            ..
        }
    ));
    assert!(matches!(
        e(&ok, &[[0.1, 0.1], [f64::INFINITY, 0.0]]).unwrap_err(),
        MetricsError::NonFiniteCoordinate {
            what: "reference",
            index: 1,
            ..
        }
    ));
    // Predicted points outside [0,1]² are fine; reference points are not.
    assert!(e(&[[-0.5, 2.0]], &ok).is_ok());
    assert_eq!(
        e(&ok, &[[0.1, 0.1], [12.0, 3.0]]).unwrap_err(),
        MetricsError::OutsideUnitSquare {
            what: "reference",
            index: 1,
            point: [12.0, 3.0]
        }
    );
    assert_eq!(
        episode_metrics(&ok, &ok, mask.view(), None, 1).unwrap_err(),
        MetricsError::InvalidK { k: 1 }
    );
    assert_eq!(
        resample(&ok, 0).unwrap_err(),
        MetricsError::InvalidK { k: 0 }
    );
    let empty = Array2::<bool>::from_elem((0, 3), false);
    assert_eq!(
        episode_metrics(&ok, &ok, empty.view(), None, 10).unwrap_err(),
        MetricsError::EmptyMask { rows: 0, cols: 3 }
    );
    let a = field(2, 2, [1.0, 0.0]);
    let b = field(2, 3, [1.0, 0.0]);
    assert_eq!(
        angular_error_deg(a.view(), b.view()).unwrap_err(),
        MetricsError::FieldShapeMismatch {
            pred: [2, 2, 2],
            reference: [2, 3, 2]
        }
    );
    let three = Array3::<f32>::zeros((2, 2, 3));
    assert_eq!(
        magnitude_error(three.view(), three.view()).unwrap_err(),
        MetricsError::FieldShape {
            what: "predicted",
            shape: [2, 2, 3]
        }
    );
    let none = Array3::<f32>::zeros((0, 2, 2));
    assert!(matches!(
        magnitude_error(a.view(), none.view()).unwrap_err(),
        MetricsError::FieldShape {
            what: "reference",
            ..
        }
    ));
    let mut nan = a.clone();
    nan[[1, 0, 1]] = f32::NAN;
    assert!(matches!(
        episode_metrics(&ok, &ok, mask.view(), Some((a.view(), nan.view())), 10).unwrap_err(),
        MetricsError::NonFiniteField {
            what: "reference",
            row: 1,
            col: 0,
            ..
        }
    ));
    // Messages are one line naming the argument.
    let msg = e(&ok, &[[0.1, 0.1], [12.0, 3.0]]).unwrap_err().to_string();
    assert!(msg.starts_with("reference trajectory point 1") && !msg.contains('\n'));
}

/// Masked AE: a right angle in the masked cells and agreement elsewhere gives 90° (up to the
/// normalisation ε); an all-true mask equals the full-grid AE; an empty mask gives `None`.
#[test]
fn masked_angular_error_averages_only_the_masked_cells() {
    use cofl_metrics::angular_error_masked_deg;
    let mut pred = Array3::<f32>::zeros((2, 3, 2));
    let mut reference = Array3::<f32>::zeros((2, 3, 2));
    for r in 0..2 {
        for c in 0..3 {
            reference[[r, c, 0]] = 1.0;
            pred[[r, c, if c == 1 { 1 } else { 0 }]] = 1.0;
        }
    }
    let mut mask = Array2::from_elem((2, 3), false);
    mask[[0, 1]] = true;
    mask[[1, 1]] = true;
    let got = angular_error_masked_deg(pred.view(), reference.view(), mask.view())
        .unwrap()
        .unwrap();
    assert!((got - 90.0).abs() < 1e-9, "{got}");
    let all = Array2::from_elem((2, 3), true);
    let full = angular_error_deg(pred.view(), reference.view()).unwrap();
    let masked = angular_error_masked_deg(pred.view(), reference.view(), all.view())
        .unwrap()
        .unwrap();
    assert!(close(masked, full));
    let none = Array2::from_elem((2, 3), false);
    assert_eq!(
        angular_error_masked_deg(pred.view(), reference.view(), none.view()).unwrap(),
        None
    );
    assert!(
        angular_error_masked_deg(
            pred.view(),
            reference.view(),
            Array2::from_elem((3, 2), true).view()
        )
        .is_err()
    );
}
