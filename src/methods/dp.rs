//! `dp-c-ddpm`, `dp-t-ddpm`, `dp-c-flow`: the paper's Diffusion-Policy baselines as methods. Each
//! loads its own checkpoint (`models/<name>-tiny/` by default, `checkpoint=DIR` or `cofl eval
//! --method-checkpoint NAME=DIR` otherwise; `--checkpoint` stays CoFL's), encodes the view and
//! instruction once per episode, samples `T` normalised displacements from the start with
//! `steps` sampler steps and recovers `X = x0 + cumsum(s_Δ·ΔX̃)`. With `rh_segments = n > 1`
//! (the paper's pseudo receding horizon) segments 1 … n−1 execute the first `h = ⌊T/n⌋` steps
//! and re-query from the state reached; the last executes its whole prediction. Metrics are
//! averaged over `seeds` sampling seeds (`seed`, `seed + 1`, …; the noise of seed s is the same
//! in every episode). The trajectory is resampled to 100 points by arc length; the latency per
//! episode counts the encoder and every segment's sampling.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use serde::Deserialize;

use cofl_model::dp::DpMethod;
use cofl_model::dp::schedule::waypoints_from_displacements;

use super::{Episode, Method, MethodContext, MethodEntry, MethodOptions, MethodOutput};
use crate::checkpoint::{Checkpoint, DpModel};
use crate::limits::{MAX_DP_SEEDS, MAX_DP_STEPS, MAX_RH_SEGMENTS, check_range};

const OPTIONS: &str = "checkpoint=models/NAME-tiny (the baseline's checkpoint; --method-checkpoint \
                       NAME=DIR), steps=10 (sampler steps; --dp-steps), seeds=5 (metrics averaged \
                       over this many sampling seeds; --dp-seeds), seed=0 (the first seed), \
                       rh_segments=1 (pseudo receding-horizon segments; --rh-segments)";

/// The registry line of DP-C-DDPM.
pub(super) const C_DDPM: MethodEntry = MethodEntry {
    name: "dp-c-ddpm",
    help: "the Diffusion-Policy baseline DP-C-DDPM: temporal U-Net with FiLM, DDPM sampling",
    options: OPTIONS,
    needs_checkpoint: false,
    default: false,
    build: |ctx| build(DpMethod::CDdpm, ctx),
};

/// The registry line of DP-T-DDPM.
pub(super) const T_DDPM: MethodEntry = MethodEntry {
    name: "dp-t-ddpm",
    help: "the Diffusion-Policy baseline DP-T-DDPM: transformer with cross-attention, DDPM sampling",
    options: OPTIONS,
    needs_checkpoint: false,
    default: false,
    build: |ctx| build(DpMethod::TDdpm, ctx),
};

/// The registry line of DP-C-Flow/ODE.
pub(super) const C_FLOW: MethodEntry = MethodEntry {
    name: "dp-c-flow",
    help: "the Diffusion-Policy baseline DP-C-Flow/ODE: temporal U-Net with FiLM, flow matching, Euler ODE",
    options: OPTIONS,
    needs_checkpoint: false,
    default: false,
    build: |ctx| build(DpMethod::CFlow, ctx),
};

/// Options of the DP methods (`--method-opt NAME.KEY=VALUE` and the `--dp-*` flags).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpSettings {
    /// The checkpoint directory (`None`: [`default_checkpoint`]).
    pub checkpoint: Option<PathBuf>,
    /// Sampler steps (DDPM reverse steps or Euler steps).
    pub steps: usize,
    /// Sampling seeds the metrics are averaged over.
    pub seeds: usize,
    /// The first sampling seed.
    pub seed: u64,
    /// Pseudo receding-horizon segments `n` (1: one open-loop chunk).
    pub rh_segments: usize,
}

impl Default for DpSettings {
    fn default() -> Self {
        Self {
            checkpoint: None,
            steps: 10,
            seeds: 5,
            seed: 0,
            rh_segments: 1,
        }
    }
}

impl DpSettings {
    /// Checks every value against its limit, naming the flag.
    pub fn validate(&self, method: &str) -> Result<()> {
        check_range(
            &format!("{method}.steps (--dp-steps)"),
            self.steps,
            1,
            MAX_DP_STEPS,
        )?;
        check_range(
            &format!("{method}.seeds (--dp-seeds)"),
            self.seeds,
            1,
            MAX_DP_SEEDS,
        )?;
        check_range(
            &format!("{method}.rh_segments (--rh-segments)"),
            self.rh_segments,
            1,
            MAX_RH_SEGMENTS,
        )
    }
}

/// `models/<name>-tiny`, under the current directory when it holds a checkpoint there, else
/// under this crate's source tree.
pub fn default_checkpoint(method: DpMethod) -> PathBuf {
    let rel = PathBuf::from(format!("models/{}-tiny", method.name()));
    if rel.join("config.json").is_file() {
        return rel;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn build<'a>(method: DpMethod, ctx: &MethodContext<'a>) -> Result<Box<dyn Method + 'a>> {
    let s: DpSettings = ctx.options(method.name())?;
    Ok(Box::new(DpPolicyMethod::open(method, s)?))
}

/// A DP baseline with its checkpoint.
pub struct DpPolicyMethod {
    method: DpMethod,
    checkpoint: Checkpoint,
    settings: DpSettings,
}

impl DpPolicyMethod {
    /// Opens the checkpoint of `settings` (or the default) and checks it is `method`'s.
    pub fn open(method: DpMethod, settings: DpSettings) -> Result<Self> {
        settings.validate(method.name())?;
        let dir = settings
            .checkpoint
            .clone()
            .unwrap_or_else(|| default_checkpoint(method));
        let checkpoint = Checkpoint::open(&dir)
            .with_context(|| format!("method {}: checkpoint", method.name()))?;
        let Some(m) = checkpoint.model::<DpModel>() else {
            bail!(
                "{}: a checkpoint of kind {}, not a DP baseline (method {})",
                dir.display(),
                checkpoint.preset(),
                method.name()
            );
        };
        if m.config.method != method {
            bail!(
                "{}: holds {}, not {}",
                dir.display(),
                m.config.method.name(),
                method.name()
            );
        }
        Ok(Self {
            method,
            checkpoint,
            settings,
        })
    }

    fn model(&self) -> Result<&DpModel> {
        self.checkpoint
            .model::<DpModel>()
            .ok_or_else(|| anyhow::anyhow!("not a DP checkpoint"))
    }

    /// One trajectory (normalized, resampled to 100 points) of `ep` with sampling seed `seed`.
    pub fn trajectory(&self, ep: &Episode, seed: u64) -> Result<Vec<[f64; 2]>> {
        let m = self.model()?;
        let ctx = m.context(&ep.image, &ep.instruction)?;
        let horizon = m.config.dp.horizon;
        let n = self.settings.rh_segments.min(horizon).max(1);
        let h = horizon / n;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut pos = ep.start;
        let mut path = vec![ep.start];
        for i in 0..n {
            let d = m
                .policy()
                .sample_host(&ctx, pos, self.settings.steps, &mut rng)
                .context("DP sampling")?;
            let w = waypoints_from_displacements(pos, &d, m.s_delta);
            let keep = if i + 1 < n { h } else { horizon };
            path.extend_from_slice(&w[1..=keep]);
            pos = w[keep];
        }
        if path.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
            bail!("the sampled trajectory is not finite");
        }
        Ok(cofl_geom::polyline::resample_by_arc_length(&path, 100)?)
    }
}

impl Method for DpPolicyMethod {
    fn name(&self) -> &str {
        self.method.name()
    }
    fn display_name(&self) -> &str {
        self.method.display_name()
    }
    fn head_params(&self) -> Option<usize> {
        Some(self.checkpoint.head_param_count())
    }
    fn is_rollout(&self) -> bool {
        false
    }
    fn sampling_seeds(&self) -> usize {
        self.settings.seeds
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        self.run_seeded(ep, 0)
    }
    fn run_seeded(&mut self, ep: &Episode, k: usize) -> Result<MethodOutput> {
        let t = Instant::now();
        let trajectory = self.trajectory(ep, self.settings.seed.wrapping_add(k as u64))?;
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}

/// The `cofl eval` flags of the DP methods.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DpFlags {
    /// `--dp-steps K`.
    pub steps: Option<usize>,
    /// `--dp-seeds N`.
    pub seeds: Option<usize>,
    /// `--rh-segments n`.
    pub rh_segments: Option<usize>,
    /// `--method-checkpoint NAME=DIR`, repeatable.
    pub checkpoints: Vec<String>,
}

/// Merge the `--dp-*` and `--method-checkpoint` flags into the options of the DP methods among
/// `methods` (the flags set `steps`, `seeds`, `rh_segments` and `checkpoint`; a
/// `--method-opt` of the same key is an error). `--method-checkpoint` must name a DP method
/// that is evaluated.
pub fn apply_dp_flags(
    flags: &DpFlags,
    methods: &[String],
    options: &mut std::collections::BTreeMap<String, MethodOptions>,
) -> Result<()> {
    for (k, v) in [
        ("steps", flags.steps),
        ("seeds", flags.seeds),
        ("rh_segments", flags.rh_segments),
    ] {
        let Some(v) = v else { continue };
        for m in methods.iter().filter(|m| DpMethod::from_name(m).is_some()) {
            let o = options.entry(m.clone()).or_default();
            if o.contains_key(k) {
                bail!("--method-opt {m}.{k} and the flag that sets it are both given");
            }
            o.insert(k.into(), serde_json::json!(v));
        }
    }
    for f in &flags.checkpoints {
        let (name, dir) = f
            .split_once('=')
            .with_context(|| format!("--method-checkpoint {f:?}: expected NAME=DIR"))?;
        if DpMethod::from_name(name).is_none() {
            bail!(
                "--method-checkpoint {f:?}: {name} is not a DP method (dp-c-ddpm, dp-t-ddpm, dp-c-flow)"
            );
        }
        if !methods.iter().any(|m| m == name) {
            bail!("--method-checkpoint {f:?}: method {name} is not among --methods");
        }
        let o = options.entry(name.to_string()).or_default();
        if o.insert("checkpoint".into(), serde_json::json!(dir))
            .is_some()
        {
            bail!("--method-checkpoint {f:?}: the checkpoint of {name} is already set");
        }
    }
    Ok(())
}

/// Evaluates the DP baseline `method` with `settings` (sampler steps, pseudo receding-horizon
/// segments, seeds, checkpoint) on the episodes of `job`, beside the other methods of
/// `job.methods` (e.g. `cofl` as the reference line; a DP method among them is replaced): the
/// building block of a sweep over `steps` or `rh_segments` (the paper's two DP figures). The
/// report's summary of `method` is under its name.
pub fn evaluate_dp(
    job: &crate::eval_job::EvalJob,
    method: DpMethod,
    settings: &DpSettings,
    progress: bool,
) -> Result<crate::eval_job::EvalReport> {
    settings.validate(method.name())?;
    let mut job = job.clone();
    job.methods.retain(|m| DpMethod::from_name(m).is_none());
    job.methods.push(method.name().to_string());
    let mut o = MethodOptions::new();
    o.insert("steps".into(), serde_json::json!(settings.steps));
    o.insert("seeds".into(), serde_json::json!(settings.seeds));
    o.insert("seed".into(), serde_json::json!(settings.seed));
    o.insert(
        "rh_segments".into(),
        serde_json::json!(settings.rh_segments),
    );
    if let Some(c) = &settings.checkpoint {
        o.insert("checkpoint".into(), serde_json::json!(c));
    }
    job.method_options
        .retain(|k, _| DpMethod::from_name(k).is_none());
    job.method_options.insert(method.name().to_string(), o);
    crate::eval_job::run_eval(&job, progress)
}
