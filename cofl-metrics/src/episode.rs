//! All metrics of one episode.

use ndarray::{ArrayView2, ArrayView3};
use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::field::{angular_error_deg, check_fields, magnitude_error};
use crate::trajectory::{
    check_finite, check_unit_square, collision, curvature, fge, plr, resample,
};

/// The metrics of one episode (one predicted trajectory against its annotated reference).
///
/// JSON: `{"fge": …, "cr": 0|1, "curv": …, "plr": …|null}`, plus `"ae"` and `"me"` when the
/// episode was evaluated with flow fields (the keys are left out otherwise).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Final goal error: distance from the last resampled predicted point to the reference's last
    /// point (normalized units).
    pub fge: f64,
    /// Collision indicator: 1 if any resampled predicted point lies in an obstacle cell, else 0.
    pub cr: u8,
    /// Mean absolute heading change between consecutive valid segments (radians).
    pub curv: f64,
    /// Path length ratio of the resampled trajectories; `None` (JSON `null`) when the reference
    /// has length 0.
    pub plr: Option<f64>,
    /// Mean angular error of the flow field (degrees), when fields were given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ae: Option<f64>,
    /// Mean magnitude error of the flow field (normalized units), when fields were given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub me: Option<f64>,
}

/// Compute every metric of one episode, exactly as Appendix B: the predicted trajectory `pred`
/// and the reference `reference` are both resampled to `k` points by arc length ([`resample`]);
/// then FGE (resampled prediction's last point vs the reference's last point), CR (resampled
/// prediction against `obstacles`, `[H, W]`, `true` = obstacle), Curv (resampled prediction), PLR
/// (both resampled), and, when `fields = Some((predicted, reference))` (`[H, W, 2]` f32 each),
/// AE and ME over the full grid. `k` is normally [`crate::DEFAULT_K`].
///
/// Predicted points may lie outside `[0,1]²` (only CR clamps them); reference points must lie in
/// `[0,1]²`. All input is validated before anything is computed.
///
/// Errors: an empty trajectory; a non-finite coordinate; a reference point outside `[0,1]²`;
/// `k < 2`; an empty mask; fields that are not `[H, W, 2]`, differ in shape or hold non-finite
/// values.
pub fn episode_metrics(
    pred: &[[f64; 2]],
    reference: &[[f64; 2]],
    obstacles: ArrayView2<'_, bool>,
    fields: Option<(ArrayView3<'_, f32>, ArrayView3<'_, f32>)>,
    k: usize,
) -> Result<EpisodeMetrics> {
    check_finite(pred, "predicted")?;
    check_unit_square(reference, "reference")?;
    if k < 2 {
        return Err(MetricsError::InvalidK { k });
    }
    let (h, w) = obstacles.dim();
    if h == 0 || w == 0 {
        return Err(MetricsError::EmptyMask { rows: h, cols: w });
    }
    if let Some((fp, fr)) = &fields {
        check_fields(fp, fr)?;
    }
    let pred_r = resample(pred, k)?;
    let ref_r = cofl_geom::polyline::resample_by_arc_length(reference, k)?;
    let (ae, me) = match fields {
        Some((fp, fr)) => (
            Some(angular_error_deg(fp, fr)?),
            Some(magnitude_error(fp, fr)?),
        ),
        None => (None, None),
    };
    Ok(EpisodeMetrics {
        fge: fge(&pred_r, reference)?,
        cr: u8::from(collision(&pred_r, obstacles)?),
        curv: curvature(&pred_r)?,
        plr: plr(&pred_r, &ref_r)?,
        ae,
        me,
    })
}
