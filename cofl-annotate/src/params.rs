//! Every parameter of the annotation, with documented defaults (TOML / serde).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{AnnotateError, Result};

/// The parameters of [`crate::annotate`]. Lengths are in pixels of the semantic map; the
/// defaults are chosen for 224×224 maps (see the crate README, "Why these defaults").
///
/// In TOML every field is optional (missing fields take their default) and unknown fields are an
/// error:
///
/// ```
/// let p = cofl_annotate::AnnotateParams::from_toml_str("sigma = 2.0\nband = 3.0").unwrap();
/// assert_eq!((p.sigma, p.band, p.w_obs), (2.0, 3.0, 10.0));
/// assert!(cofl_annotate::AnnotateParams::from_toml_str("sigmaa = 2.0").is_err());
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AnnotateParams {
    /// `λ_safe`: slope of the cost penalty inside the safety radius (default 1).
    pub lambda_safe: f64,
    /// `ρ_safe`: safety radius in pixels; free pixels closer to an obstacle cost more (default 5).
    pub rho_safe: f64,
    /// `w_g`: weight of the geodesic distance in the potential (default 1).
    pub w_goal: f64,
    /// `w_obs`: weight of the inner distance-to-free in obstacles, `≫ w_goal` (default 10).
    pub w_obs: f64,
    /// Standard deviation, in pixels, of the Gaussian that smooths the potential; 0 turns the
    /// smoothing off (default 1).
    pub sigma: f64,
    /// Width of the goal band: free pixels within this distance of the target instance are goal
    /// sources (default 2).
    pub band: f64,
    /// `ε` of the unit direction `−∇Φ/(‖∇Φ‖+ε)` (default 1e-6).
    pub epsilon: f64,
    /// Number of points of a resampled reference trajectory (default 100).
    pub points: usize,
    /// Sampled starts have at least this pixel distance to go, `D_pix` (default 20).
    pub min_start_goal_px: f64,
    /// Sampled starts have at least this clearance from obstacles, `D_free` (default 3).
    pub min_start_clearance_px: f64,
}

impl Default for AnnotateParams {
    fn default() -> Self {
        Self {
            lambda_safe: 1.0,
            rho_safe: 5.0,
            w_goal: 1.0,
            w_obs: 10.0,
            sigma: 1.0,
            band: 2.0,
            epsilon: 1e-6,
            points: 100,
            min_start_goal_px: 20.0,
            min_start_clearance_px: 3.0,
        }
    }
}

/// Largest accepted smoothing σ, in pixels.
pub const MAX_SIGMA: f64 = 64.0;

/// Largest accepted goal band width and safety radius, in pixels (the band's cost grows with the
/// square of its width; a map has at most 4096 pixels a side).
pub const MAX_BAND_PX: f64 = 256.0;

/// Largest accepted number of points of a resampled reference trajectory.
pub const MAX_POINTS: usize = 100_000;

impl AnnotateParams {
    /// Check every parameter's domain.
    pub fn validate(&self) -> Result<()> {
        let check = |name: &'static str, value: f64, ok: bool, reason: &'static str| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(AnnotateError::InvalidParameter {
                    name,
                    value,
                    reason,
                })
            }
        };
        let v = self;
        check(
            "lambda_safe",
            v.lambda_safe,
            v.lambda_safe >= 0.0,
            "must be finite and >= 0",
        )?;
        check(
            "rho_safe",
            v.rho_safe,
            (0.0..=MAX_BAND_PX).contains(&v.rho_safe),
            "must be in [0, 256] pixels",
        )?;
        check("w_goal", v.w_goal, v.w_goal > 0.0, "must be finite and > 0")?;
        check("w_obs", v.w_obs, v.w_obs > 0.0, "must be finite and > 0")?;
        check(
            "sigma",
            v.sigma,
            (0.0..=MAX_SIGMA).contains(&v.sigma),
            "must be in [0, 64] pixels",
        )?;
        check(
            "band",
            v.band,
            (1.0..=MAX_BAND_PX).contains(&v.band),
            "must be in [1, 256] pixels",
        )?;
        check(
            "epsilon",
            v.epsilon,
            v.epsilon > 0.0,
            "must be finite and > 0",
        )?;
        check(
            "points",
            v.points as f64,
            (2..=MAX_POINTS).contains(&v.points),
            "must be in [2, 100000]",
        )?;
        check(
            "min_start_goal_px",
            v.min_start_goal_px,
            v.min_start_goal_px >= 0.0,
            "must be finite and >= 0",
        )?;
        check(
            "min_start_clearance_px",
            v.min_start_clearance_px,
            v.min_start_clearance_px >= 0.0,
            "must be finite and >= 0",
        )
    }

    /// Parse from TOML text (missing fields default) and validate.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let p: Self = toml::from_str(text).map_err(|e| AnnotateError::Params {
            path: "<toml>".into(),
            reason: e.message().to_string(),
        })?;
        p.validate()?;
        Ok(p)
    }

    /// Read and validate a TOML file.
    pub fn from_toml_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| AnnotateError::Params {
            path: path.to_path_buf(),
            reason: format!("cannot read: {e}"),
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            AnnotateError::Params { reason, .. } => AnnotateError::Params {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })
    }

    /// The parameters as TOML text.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("plain numbers always serialise")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_round_trip() {
        let p = AnnotateParams::default();
        p.validate().unwrap();
        assert_eq!(
            AnnotateParams::from_toml_str(&p.to_toml_string()).unwrap(),
            p
        );
    }

    #[test]
    fn bad_values_are_rejected_by_name() {
        for (text, name) in [
            ("sigma = -1.0", "sigma"),
            ("band = 0.5", "band"),
            ("w_obs = 0.0", "w_obs"),
            ("lambda_safe = nan", "lambda_safe"),
            ("points = 1", "points"),
            ("epsilon = 0.0", "epsilon"),
        ] {
            let e = AnnotateParams::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(name), "{text}: {e}");
        }
    }
}
