//! The `cofl rollout` job: integrate a raster flow field from one or many starts.

use std::path::PathBuf;

use anyhow::{Result, bail};
use ndarray::{Array2, Ix2, Ix3};

use cofl_rollout::{
    DEFAULT_ALPHA, DEFAULT_BETA, RasterField, RolloutError, RolloutParams, TimeRule, rollout,
};

use crate::io::{read_npy, write_atomic_npy};

/// Everything `cofl rollout` needs.
#[derive(Debug, Clone)]
pub struct RolloutJob {
    /// Flow field `.npy`, f32 `[H, W, 2]`.
    pub field: PathBuf,
    /// One start (writes `[T+1, 2]`).
    pub start: Option<[f64; 2]>,
    /// Or a file of starts, f32/f64 `[N, 2]` (writes `[N, T+1, 2]`).
    pub starts: Option<PathBuf>,
    /// Steps and rule.
    pub params: RolloutParams,
    /// Output `.npy`.
    pub out: PathBuf,
}

/// The time rescaling rule named by `--mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RuleMode {
    /// `v/((1−t)+β·t^α)`.
    Stabilized,
    /// `v/(1−t)`.
    InverseTime,
    /// Unit speed.
    UnitSpeed,
}

/// The rollout settings of the `--steps`, `--mode`, `--alpha` and `--beta` flags (α and β
/// default to the paper's and apply only to the stabilized rule).
pub fn rollout_params(
    steps: usize,
    mode: RuleMode,
    alpha: Option<f64>,
    beta: Option<f64>,
) -> Result<RolloutParams> {
    crate::limits::check_range("--steps", steps, 1, crate::limits::MAX_STEPS)?;
    let rule = match mode {
        RuleMode::Stabilized => TimeRule::Stabilized {
            alpha: alpha.unwrap_or(DEFAULT_ALPHA),
            beta: beta.unwrap_or(DEFAULT_BETA),
        },
        other => {
            if alpha.is_some() || beta.is_some() {
                bail!("--alpha and --beta apply only to --mode stabilized");
            }
            match other {
                RuleMode::InverseTime => TimeRule::InverseTime,
                _ => TimeRule::UnitSpeed,
            }
        }
    };
    Ok(RolloutParams { steps, rule })
}

impl RolloutJob {
    /// The one-line summary `cofl rollout` prints after writing `n` trajectories.
    pub fn summary_line(&self, n: usize) -> String {
        format!(
            "wrote {} ({n} trajector{} of {} points, {})",
            self.out.display(),
            if n == 1 { "y" } else { "ies" },
            self.params.steps + 1,
            self.params.rule
        )
    }
}

/// The starts of a command: exactly one of a single start and a `.npy` file of f32/f64 `[N, 2]`.
pub fn read_starts(
    start: Option<[f64; 2]>,
    starts: Option<&std::path::Path>,
) -> Result<Vec<[f64; 2]>> {
    match (start, starts) {
        (Some(s), None) => Ok(vec![s]),
        (None, Some(p)) => {
            let a: Array2<f64> = match read_npy::<f64, Ix2>(p, "starts") {
                Ok(a) => a,
                Err(_) => {
                    read_npy::<f32, Ix2>(p, "starts (float32 or float64 [N, 2])")?.mapv(f64::from)
                }
            };
            if a.ncols() != 2 || a.nrows() == 0 {
                bail!(
                    "{}: starts must be [N, 2] with N >= 1, found {:?}",
                    p.display(),
                    a.shape()
                );
            }
            Ok(a.rows().into_iter().map(|r| [r[0], r[1]]).collect())
        }
        _ => bail!("give exactly one of --start X,Y and --starts STARTS.npy"),
    }
}

/// Run the job; returns the number of trajectories written.
pub fn run_rollout(job: &RolloutJob) -> Result<usize> {
    let field = read_npy::<f32, Ix3>(&job.field, "a flow field (float32 [H, W, 2])")?;
    let mut raster = RasterField::new(field.view())
        .map_err(|e| anyhow::anyhow!("{}: {e}", job.field.display()))?;
    let starts = read_starts(job.start, job.starts.as_deref())?;
    let trajs =
        rollout(&mut raster, &starts, &job.params).map_err(|e| match (&e, &job.starts) {
            (RolloutError::StartOutOfRange { .. }, Some(p)) => {
                anyhow::anyhow!("{}: {e}", p.display())
            }
            (RolloutError::StartOutOfRange { .. }, None) => anyhow::anyhow!("--start: {e}"),
            _ => anyhow::anyhow!("{e}"),
        })?;
    let arr = trajs.to_array();
    if job.start.is_some() {
        write_atomic_npy(&job.out, &arr.index_axis(ndarray::Axis(0), 0))?;
    } else {
        write_atomic_npy(&job.out, &arr)?;
    }
    Ok(trajs.count())
}
