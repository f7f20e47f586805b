//! Why an episode missed its goal: a coarse, geometric classification of each rollout's end,
//! used to report *what limits* FGE (not a metric of the paper).
//!
//! An episode is a [`Outcome::Success`] when its FGE is at most [`OutcomeThresholds::success`].
//! A miss is classified by how the rollout ended:
//!
//! - [`Outcome::Short`]: it came to rest on the reference route (within
//!   [`OutcomeThresholds::on_route`] of the reference polyline) but before the goal: the predicted
//!   magnitude fell to zero too early, or the rollout stalled on the right way.
//! - [`Outcome::Elsewhere`]: it came to rest away from the route: a wrong target, a wrong side, a
//!   wrong door.
//! - [`Outcome::Unsettled`]: it was still moving when the steps ran out (sliding along a wall,
//!   oscillating, or simply too slow).
//!
//! "At rest" means the last tenth of the rollout's points span at most
//! [`OutcomeThresholds::rest`] (normalized units). A path that is not a rollout (a planner's,
//! resampled by arc length) never comes to rest; [`classify_path`] sorts its misses into short and
//! elsewhere only.

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::trajectory::{check_finite, check_unit_square};

/// The class of one episode's end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// FGE within the success threshold.
    Success,
    /// At rest on the reference route, before the goal.
    Short,
    /// At rest off the reference route.
    Elsewhere,
    /// Still moving at the last step.
    Unsettled,
}

impl Outcome {
    /// Every class, in report order.
    pub const ALL: [Outcome; 4] = [
        Outcome::Success,
        Outcome::Short,
        Outcome::Elsewhere,
        Outcome::Unsettled,
    ];

    /// The class's name, as in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Short => "short",
            Outcome::Elsewhere => "elsewhere",
            Outcome::Unsettled => "unsettled",
        }
    }
}

/// Thresholds of [`classify`], in normalized units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutcomeThresholds {
    /// FGE at or below this is a success (0.1, the "within 0.1" rate of the reports).
    pub success: f64,
    /// A rest point within this distance of the reference polyline is on the route.
    pub on_route: f64,
    /// The last tenth of the points spanning at most this is "at rest".
    pub rest: f64,
}

impl Default for OutcomeThresholds {
    fn default() -> Self {
        Self {
            success: 0.1,
            on_route: 0.05,
            rest: 0.01,
        }
    }
}

/// Distance from `p` to the segment `a`–`b`.
fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * d[0], a[1] + t * d[1]];
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
}

/// Distance from `p` to the polyline `line` (a single point when it has one).
pub fn distance_to_polyline(p: [f64; 2], line: &[[f64; 2]]) -> f64 {
    match line {
        [] => f64::INFINITY,
        [a] => ((p[0] - a[0]).powi(2) + (p[1] - a[1]).powi(2)).sqrt(),
        _ => line
            .windows(2)
            .map(|w| point_segment_distance(p, w[0], w[1]))
            .fold(f64::INFINITY, f64::min),
    }
}

/// Classify one episode from its raw predicted trajectory `pred` (the rollout's points, in
/// order; not resampled, since resampling hides where it slowed down) and the reference
/// trajectory.
///
/// Errors: an empty or non-finite trajectory, a reference point outside `[0,1]²`.
pub fn classify(
    pred: &[[f64; 2]],
    reference: &[[f64; 2]],
    thresholds: &OutcomeThresholds,
) -> Result<Outcome> {
    if let Some(o) = success_or_route(pred, reference, thresholds, true)? {
        return Ok(o);
    }
    let end = pred[pred.len() - 1];
    let tail = &pred[pred.len() - pred.len().div_ceil(10).max(2).min(pred.len())..];
    let spread = tail
        .iter()
        .map(|p| ((p[0] - end[0]).powi(2) + (p[1] - end[1]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    if spread > thresholds.rest {
        return Ok(Outcome::Unsettled);
    }
    Ok(on_route(end, reference, thresholds))
}

/// [`classify`] for a path that is not a rollout (no rest test): success, short or elsewhere.
///
/// Errors: as [`classify`].
pub fn classify_path(
    pred: &[[f64; 2]],
    reference: &[[f64; 2]],
    thresholds: &OutcomeThresholds,
) -> Result<Outcome> {
    Ok(success_or_route(pred, reference, thresholds, false)?
        .unwrap_or_else(|| on_route(pred[pred.len() - 1], reference, thresholds)))
}

/// Validates the input; `Some(Success)` within the success threshold; otherwise `None`, or the
/// route class at once when `defer` is false.
fn success_or_route(
    pred: &[[f64; 2]],
    reference: &[[f64; 2]],
    thresholds: &OutcomeThresholds,
    defer: bool,
) -> Result<Option<Outcome>> {
    check_finite(pred, "predicted")?;
    check_unit_square(reference, "reference")?;
    let end = pred[pred.len() - 1];
    let goal = reference[reference.len() - 1];
    let fge = ((end[0] - goal[0]).powi(2) + (end[1] - goal[1]).powi(2)).sqrt();
    if fge <= thresholds.success {
        Ok(Some(Outcome::Success))
    } else if defer {
        Ok(None)
    } else {
        Ok(Some(on_route(end, reference, thresholds)))
    }
}

fn on_route(end: [f64; 2], reference: &[[f64; 2]], thresholds: &OutcomeThresholds) -> Outcome {
    if distance_to_polyline(end, reference) <= thresholds.on_route {
        Outcome::Short
    } else {
        Outcome::Elsewhere
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(a: [f64; 2], b: [f64; 2], n: usize) -> Vec<[f64; 2]> {
        (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
            })
            .collect()
    }

    /// A rollout that moves to `end` in the first half and rests there.
    fn rest_at(start: [f64; 2], end: [f64; 2]) -> Vec<[f64; 2]> {
        let mut v = line(start, end, 50);
        v.extend(std::iter::repeat_n(end, 50));
        v
    }

    #[test]
    fn classes() {
        let th = OutcomeThresholds::default();
        let reference = line([0.1, 0.1], [0.9, 0.1], 20);
        let c = |pred: &[[f64; 2]]| classify(pred, &reference, &th).unwrap();
        assert_eq!(c(&rest_at([0.1, 0.1], [0.85, 0.12])), Outcome::Success);
        assert_eq!(c(&rest_at([0.1, 0.1], [0.5, 0.12])), Outcome::Short);
        assert_eq!(c(&rest_at([0.1, 0.1], [0.5, 0.5])), Outcome::Elsewhere);
        // Constant speed to the end: never at rest.
        assert_eq!(c(&line([0.1, 0.1], [0.5, 0.6], 100)), Outcome::Unsettled);
        // One point: at rest where it starts.
        assert_eq!(c(&[[0.1, 0.1]]), Outcome::Short);
        // A path is never unsettled.
        let p = |pred: &[[f64; 2]]| classify_path(pred, &reference, &th).unwrap();
        assert_eq!(p(&line([0.1, 0.1], [0.5, 0.6], 100)), Outcome::Elsewhere);
        assert_eq!(p(&line([0.1, 0.1], [0.5, 0.1], 100)), Outcome::Short);
        assert_eq!(p(&line([0.1, 0.1], [0.88, 0.1], 100)), Outcome::Success);
    }

    #[test]
    fn polyline_distance() {
        let l = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
        assert!((distance_to_polyline([0.5, 0.25], &l) - 0.25).abs() < 1e-12);
        assert!((distance_to_polyline([1.5, 0.5], &l) - 0.5).abs() < 1e-12);
        assert!((distance_to_polyline([-3.0, 4.0], &l) - 5.0).abs() < 1e-12);
        assert!((distance_to_polyline([3.0, 4.0], &[[0.0, 0.0]]) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_an_error() {
        let th = OutcomeThresholds::default();
        assert!(classify(&[], &[[0.5, 0.5]], &th).is_err());
        assert!(classify(&[[f64::NAN, 0.0]], &[[0.5, 0.5]], &th).is_err());
        assert!(classify(&[[0.5, 0.5]], &[[2.0, 0.5]], &th).is_err());
    }
}
