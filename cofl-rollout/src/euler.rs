//! Forward Euler integration of a flow field with the paper's time rescaling rules (Table VII).

use std::fmt;
use std::str::FromStr;

use ndarray::Array3;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RolloutError};
use crate::field::FlowField;

/// Default `α` of the stabilized rule (see the crate README for how it was chosen).
pub const DEFAULT_ALPHA: f64 = 1.0;
/// Default `β` of the stabilized rule.
pub const DEFAULT_BETA: f64 = 0.01;
/// Default number of Euler steps `T` (the paper's 100).
pub const DEFAULT_STEPS: usize = 100;

/// How the field velocity `v` is rescaled at step `k` (`t_k = k/T`) before the Euler update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "mode", deny_unknown_fields)]
pub enum TimeRule {
    /// `ṽ = v / ((1 − t_k) + β·t_k^α)`, the paper's default.
    Stabilized {
        /// `α`.
        alpha: f64,
        /// `β`.
        beta: f64,
    },
    /// `ṽ = v / (1 − t_k)`, no stabilizer.
    InverseTime,
    /// `ṽ = v / ‖v‖` (0 where `v = 0`).
    UnitSpeed,
}

impl Default for TimeRule {
    fn default() -> Self {
        TimeRule::Stabilized {
            alpha: DEFAULT_ALPHA,
            beta: DEFAULT_BETA,
        }
    }
}

impl TimeRule {
    /// The rule's command-line name: `stabilized`, `inverse-time` or `unit-speed`.
    pub fn name(&self) -> &'static str {
        match self {
            TimeRule::Stabilized { .. } => "stabilized",
            TimeRule::InverseTime => "inverse-time",
            TimeRule::UnitSpeed => "unit-speed",
        }
    }

    /// `ṽ` for velocity `v` at time `t`.
    #[inline]
    pub fn rescale(&self, v: [f64; 2], t: f64) -> [f64; 2] {
        match *self {
            TimeRule::Stabilized { alpha, beta } => {
                let s = 1.0 / ((1.0 - t) + beta * t.powf(alpha));
                [v[0] * s, v[1] * s]
            }
            TimeRule::InverseTime => {
                let s = 1.0 / (1.0 - t);
                [v[0] * s, v[1] * s]
            }
            TimeRule::UnitSpeed => {
                let n = v[0].hypot(v[1]);
                if n > 0.0 {
                    [v[0] / n, v[1] / n]
                } else {
                    [0.0, 0.0]
                }
            }
        }
    }

    /// Checks the stabilizer's parameters (`α ≥ 0`, `β > 0`, both finite).
    pub fn validate(&self) -> Result<()> {
        if let TimeRule::Stabilized { alpha, beta } = *self
            && !(alpha.is_finite() && alpha >= 0.0 && beta.is_finite() && beta > 0.0)
        {
            return Err(RolloutError::InvalidParameter(format!(
                "stabilized rule needs finite alpha >= 0 and beta > 0 (got alpha {alpha}, beta {beta})"
            )));
        }
        Ok(())
    }
}

impl fmt::Display for TimeRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TimeRule::Stabilized { alpha, beta } => {
                write!(f, "stabilized (alpha {alpha}, beta {beta})")
            }
            other => f.write_str(other.name()),
        }
    }
}

impl FromStr for TimeRule {
    type Err = RolloutError;

    /// `stabilized` (default α, β), `inverse-time` or `unit-speed`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "stabilized" => Ok(TimeRule::default()),
            "inverse-time" => Ok(TimeRule::InverseTime),
            "unit-speed" => Ok(TimeRule::UnitSpeed),
            other => Err(RolloutError::InvalidParameter(format!(
                "unknown rollout mode {other:?} (expected stabilized, inverse-time or unit-speed)"
            ))),
        }
    }
}

/// Parameters of [`rollout`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RolloutParams {
    /// Number of Euler steps `T` (`Δt = 1/T`); trajectories have `T + 1` points.
    pub steps: usize,
    /// Time rescaling rule.
    pub rule: TimeRule,
}

/// Largest accepted number of Euler steps `T`.
pub const MAX_STEPS: usize = 100_000;

/// Largest accepted number of trajectory points of one rollout, `N·(T + 1)` over all starts
/// (16 bytes each).
pub const MAX_TRAJECTORY_POINTS: usize = 50_000_000;

impl RolloutParams {
    /// Checks the step count (`1..=`[`MAX_STEPS`]) and the rule's parameters.
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_STEPS).contains(&self.steps) {
            return Err(RolloutError::InvalidParameter(format!(
                "steps = {} must be in [1, {MAX_STEPS}]",
                self.steps
            )));
        }
        self.rule.validate()
    }
}

impl Default for RolloutParams {
    fn default() -> Self {
        Self {
            steps: DEFAULT_STEPS,
            rule: TimeRule::default(),
        }
    }
}

/// `N` trajectories of `T + 1` points each, stored start-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectories {
    len: usize,
    points: Vec<[f64; 2]>,
}

impl Trajectories {
    /// Number of trajectories.
    pub fn count(&self) -> usize {
        self.points.len().checked_div(self.len).unwrap_or(0)
    }

    /// Points per trajectory (`T + 1`).
    pub fn len_each(&self) -> usize {
        self.len
    }

    /// Trajectory `i`.
    pub fn get(&self, i: usize) -> &[[f64; 2]] {
        &self.points[i * self.len..(i + 1) * self.len]
    }

    /// Iterate over the trajectories.
    pub fn iter(&self) -> impl Iterator<Item = &[[f64; 2]]> {
        self.points.chunks_exact(self.len.max(1))
    }

    /// As an `[N, T+1, 2]` f32 array.
    pub fn to_array(&self) -> Array3<f32> {
        let n = self.count();
        Array3::from_shape_fn((n, self.len, 2), |(i, k, c)| {
            self.points[i * self.len + k][c] as f32
        })
    }
}

/// Check that every start is a finite point of `[0, 1]²`.
pub fn check_starts(starts: &[[f64; 2]]) -> Result<()> {
    for (index, &[x, y]) in starts.iter().enumerate() {
        if !(x.is_finite() && y.is_finite() && (0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y))
        {
            return Err(RolloutError::StartOutOfRange { index, x, y });
        }
    }
    Ok(())
}

/// Integrate `field` from every start with forward Euler:
/// `x_{k+1} = clip(x_k + ṽ_k·Δt, 0, 1)`, `Δt = 1/T`, `t_k = k/T`, `k = 0..T−1`, with `ṽ_k` the
/// rule's rescaling of `v(x_k)`. All starts advance together: one batched field query per step.
pub fn rollout<F: FlowField + ?Sized>(
    field: &mut F,
    starts: &[[f64; 2]],
    params: &RolloutParams,
) -> Result<Trajectories> {
    check_starts(starts)?;
    params.validate()?;
    let t_steps = params.steps;
    let n = starts.len();
    let len = t_steps + 1;
    if n.saturating_mul(len) > MAX_TRAJECTORY_POINTS {
        return Err(RolloutError::InvalidParameter(format!(
            "{n} starts × {len} points exceed the limit of {MAX_TRAJECTORY_POINTS} trajectory points"
        )));
    }
    let mut points = vec![[0.0; 2]; n * len];
    let mut current = starts.to_vec();
    let mut v = vec![[0.0; 2]; n];
    let dt = 1.0 / t_steps as f64;
    for (i, &s) in starts.iter().enumerate() {
        points[i * len] = s;
    }
    for k in 0..t_steps {
        field.query(&current, &mut v)?;
        let t = k as f64 / t_steps as f64;
        for (i, (x, &vi)) in current.iter_mut().zip(&v).enumerate() {
            let r = params.rule.rescale(vi, t);
            *x = [
                (x[0] + r[0] * dt).clamp(0.0, 1.0),
                (x[1] + r[1] * dt).clamp(0.0, 1.0),
            ];
            if !(x[0].is_finite() && x[1].is_finite()) {
                return Err(RolloutError::Field(
                    format!("the field returned a non-finite velocity at step {k} for start {i}")
                        .into(),
                ));
            }
            points[i * len + k + 1] = *x;
        }
    }
    Ok(Trajectories { len, points })
}
