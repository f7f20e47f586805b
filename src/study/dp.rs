//! The Diffusion-Policy studies (the paper's two DP figures), no training, on one DP checkpoint
//! (`--checkpoint`, e.g. `models/dp-t-ddpm-tiny`) or, without `--checkpoint`, on each shipped
//! baseline (`models/dp-*-tiny`, one series per method, as the paper's figure draws them):
//!
//! - `dp-steps`: the sampler steps K ∈ {1, 2, 3, 5, 7, 10, 15, 20} — accuracy and latency;
//! - `rh-segments`: the pseudo receding horizon, n ∈ {1, 2, 3, 4, 5, 10} segments at 5 sampler
//!   steps (the paper's appendix protocol: segments 1 … n−1 execute ⌊T/n⌋ steps and re-query
//!   from the state reached, the last executes its whole prediction).
//!
//! Both sample with one fixed noise seed (42, as the paper's appendix does, so that the sampler
//! setting is the only thing that changes) through `cofl eval`'s DP method
//! ([`crate::methods::dp::evaluate_dp`]), on the same validation episodes as every study, beside
//! the shipped CoFL checkpoint at g̃ = 100 as the reference row (the paper's red line).

use anyhow::{Context, Result, bail};

use cofl_model::dp::DpMethod;

use super::inference::{summary_values, val_eval_job};
use super::{Column, Panel, StudyEntry, StudyJob, StudyRow, StudyTable};
use crate::checkpoint::{Checkpoint, DpModel, shipped_checkpoint_dir};
use crate::methods::dp::{DpSettings, default_checkpoint, evaluate_dp};

/// The registry line of `dp-steps`.
pub(super) const STEPS: StudyEntry = StudyEntry {
    name: "dp-steps",
    help: "the sampler steps K in {1, 2, 3, 5, 7, 10, 15, 20} of the DP checkpoint (default: each shipped DP baseline): accuracy and latency (the paper's DP steps figure)",
    trains: false,
    needs_checkpoint: false,
    run: run_steps,
};

/// The registry line of `rh-segments`.
pub(super) const SEGMENTS: StudyEntry = StudyEntry {
    name: "rh-segments",
    help: "the pseudo receding-horizon segments n in {1, 2, 3, 4, 5, 10} at 5 sampler steps of the DP checkpoint (default: each shipped DP baseline) (the paper's appendix figure)",
    trains: false,
    needs_checkpoint: false,
    run: run_segments,
};

/// The paper's sampler step counts.
pub const STEP_COUNTS: [usize; 8] = [1, 2, 3, 5, 7, 10, 15, 20];
/// Segment counts of the pseudo receding horizon.
pub const SEGMENT_COUNTS: [usize; 6] = [1, 2, 3, 4, 5, 10];
/// Sampler steps of the receding-horizon study (the paper's appendix: 5).
pub const RH_STEPS: usize = 5;
/// The noise seed of both studies (the paper's appendix: 42).
pub const SEED: u64 = 42;

/// The DP checkpoints of `job` with their methods: `--checkpoint`, or each shipped baseline.
fn dp_checkpoints(job: &StudyJob) -> Result<Vec<(DpMethod, std::path::PathBuf)>> {
    match &job.checkpoint {
        Some(dir) => Ok(vec![dp_method(dir)?]),
        None => DpMethod::ALL
            .iter()
            .map(|&m| dp_method(&default_checkpoint(m)))
            .collect(),
    }
}

/// The DP method of the checkpoint `dir`.
fn dp_method(dir: &std::path::Path) -> Result<(DpMethod, std::path::PathBuf)> {
    let dir = dir.to_path_buf();
    let ck = Checkpoint::open(&dir)?;
    match ck.model::<DpModel>() {
        Some(m) => Ok((m.config.method, dir)),
        None => bail!(
            "{}: a checkpoint of kind {}; the DP studies need a DP baseline's (e.g. models/dp-t-ddpm-tiny)",
            dir.display(),
            ck.preset()
        ),
    }
}

/// Evaluates each DP checkpoint once per `(variant, x, settings)`, the shipped CoFL alongside
/// the first, and makes the table.
fn sweep(
    job: &StudyJob,
    what: &str,
    x_label: &str,
    variants: Vec<(String, f64, DpSettings)>,
) -> Result<StudyTable> {
    let checkpoints = dp_checkpoints(job)?;
    let cofl = shipped_checkpoint_dir();
    let base = val_eval_job(job, cofl.clone(), vec!["cofl".into()])?;
    let mut rows = Vec::new();
    let mut episodes = 0.0;
    for (c, (method, dir)) in checkpoints.iter().enumerate() {
        // Several baselines: each row names its method.
        let prefix = if checkpoints.len() > 1 {
            format!("{} ", method.display_name())
        } else {
            String::new()
        };
        for (i, (variant, x, settings)) in variants.iter().enumerate() {
            let mut eval = base.clone();
            if c > 0 || i > 0 {
                eval.methods.clear();
            }
            let settings = DpSettings {
                checkpoint: Some(dir.clone()),
                ..settings.clone()
            };
            let report = evaluate_dp(&eval, *method, &settings, job.progress)
                .with_context(|| format!("{} {variant}", method.name()))?;
            for (name, s) in &report.summaries {
                let values = summary_values(s, "");
                if name == "cofl" {
                    rows.insert(
                        0,
                        StudyRow {
                            variant: "CoFL (shipped, reference)".into(),
                            series: "CoFL".into(),
                            x: f64::NAN,
                            values,
                        },
                    );
                } else if name == method.name() {
                    episodes = s.episodes as f64;
                    rows.push(StudyRow {
                        variant: format!("{prefix}{variant}"),
                        series: method.display_name().into(),
                        x: *x,
                        values,
                    });
                }
            }
        }
    }
    let names: Vec<String> = checkpoints
        .iter()
        .map(|(m, dir)| format!("{} ({})", m.display_name(), dir.display()))
        .collect();
    let col = |key, header, digits| Column {
        key,
        header,
        digits,
    };
    Ok(StudyTable {
        title: format!(
            "{what} of {}, {episodes} validation episodes of {}, noise seed {SEED}; the reference row is {} at g̃ = {}.",
            names.join(", "),
            job.data.display(),
            cofl.display(),
            job.settings.grid
        ),
        columns: vec![
            col("fge", "FGE", 3),
            col("success", "FGE ≤ 0.1", 2),
            col("cr", "CR", 3),
            col("curv", "Curv", 3),
            col("plr", "PLR", 2),
            col("latency_ms", "latency (ms)", 1),
        ],
        rows,
        paper: vec![
            "The paper gives both sweeps as figures (no numbers): on its DP-T-DDPM, more sampler steps cost latency without closing the gap to CoFL, and the pseudo receding horizon changes the metrics only mildly, without a consistent trend.".into(),
        ],
        notes: vec![
            "Latency: mean wall-clock per episode (the encoder once, then every segment's sampling) on this machine; the trajectories are resampled to 100 points by arc length before the metrics, as for every method.".into(),
        ],
        x_label: x_label.into(),
        panels: vec![
            Panel {
                key: "fge",
                title: "FGE",
            },
            Panel { key: "cr", title: "CR" },
            Panel {
                key: "curv",
                title: "Curv",
            },
            Panel {
                key: "latency_ms",
                title: "latency (ms)",
            },
        ],
    })
}

fn settings(steps: usize, rh_segments: usize) -> DpSettings {
    DpSettings {
        checkpoint: None,
        steps,
        seeds: 1,
        seed: SEED,
        rh_segments,
    }
}

fn run_steps(job: &StudyJob) -> Result<StudyTable> {
    let variants = STEP_COUNTS
        .iter()
        .map(|&k| (format!("K = {k}"), k as f64, settings(k, 1)))
        .collect();
    sweep(job, "The sampler steps K", "sampler steps K", variants)
}

fn run_segments(job: &StudyJob) -> Result<StudyTable> {
    let variants = SEGMENT_COUNTS
        .iter()
        .map(|&n| (format!("n = {n}"), n as f64, settings(RH_STEPS, n)))
        .collect();
    sweep(
        job,
        "The pseudo receding-horizon segments n (5 sampler steps)",
        "segments n",
        variants,
    )
}
