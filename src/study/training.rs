//! The training studies: variants of one base configuration (the tiny recipe by default), each
//! trained by `cofl train --budget` into `OUT/runs/VARIANT` (resumable: a finished variant is not
//! retrained, an unfinished one resumes) and evaluated by `cofl eval --methods cofl --split val
//! --limit N` on the same episodes (cached in `OUT/runs/VARIANT/study-eval.json` until the run
//! changes).
//!
//! | study | variants |
//! |---|---|
//! | `fusion-depth` | L ∈ {2, 4, 6} fusion layers |
//! | `decoder-depth` | L̃ ∈ {1, 2, 3} query-decoder layers (at the base width) |
//! | `width` | d ∈ {d₀/2, d₀, 3d₀/2} (with `--preset paper`: {2d₀/3, d₀, 4d₀/3}, the paper's 512 / 768 / 1024; FFN 4d, head MLPs scaled alike; encoder tokens kept) |
//! | `query-self-attention` | the decoder without / with query self-attention |
//! | `coverage` | training queries stratified over the workspace / in the tube of half-width 0.15 around τ* / on τ* only (validation loss on the stratified queries for all three) |
//!
//! `--preset paper` varies the paper preset instead (`PaperTrainConfig`: the head on frozen
//! SigLIP 2 towers, `--siglip`), each variant trained by `run_train_paper` at the same budget.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};

use cofl_data::sampler::QuerySampler;
use cofl_rollout::RolloutParams;

use super::inference::{summary_values, val_eval_job};
use super::{Column, Panel, StudyEntry, StudyJob, StudyPreset, StudyRow, StudyTable};
use crate::checkpoint::Checkpoint;
use crate::eval_job::{EvalJob, run_eval};
use crate::io::write_atomic;
use crate::paper_train::{PaperTrainConfig, run_train_paper};
use crate::train_job::{RunOptions, TrainConfig, TrainState, run_train};
use cofl_model::cofl::CoflConfig;

/// The default base configuration: the tiny recipe (`models/cofl-tiny/train.toml`).
const TINY_RECIPE: &str = include_str!("../../models/cofl-tiny/train.toml");

/// The training study families.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Family {
    FusionDepth,
    DecoderDepth,
    Width,
    QuerySelfAttention,
    Coverage,
}

macro_rules! entry {
    ($name:literal, $help:literal, $family:expr) => {
        StudyEntry {
            name: $name,
            help: $help,
            trains: true,
            needs_checkpoint: false,
            run: |job| run_family(job, $family),
        }
    };
}

/// `fusion-depth`.
pub(super) const FUSION_DEPTH: StudyEntry = entry!(
    "fusion-depth",
    "fusion depth L in {2, 4, 6}",
    Family::FusionDepth
);
/// `decoder-depth`.
pub(super) const DECODER_DEPTH: StudyEntry = entry!(
    "decoder-depth",
    "query-decoder depth L~ in {1, 2, 3} at the base width",
    Family::DecoderDepth
);
/// `width`.
pub(super) const WIDTH: StudyEntry = entry!(
    "width",
    "hidden width d in {d0/2, d0, 3d0/2} around the base configuration's d0 ({2d0/3, d0, 4d0/3} with --preset paper: 512, 768, 1024)",
    Family::Width
);
/// `query-self-attention`.
pub(super) const QUERY_SELF_ATTENTION: StudyEntry = entry!(
    "query-self-attention",
    "the query decoder without / with query self-attention",
    Family::QuerySelfAttention
);
/// `coverage`.
pub(super) const COVERAGE: StudyEntry = entry!(
    "coverage",
    "supervision coverage: stratified over the workspace / tube of half-width 0.15 around the reference / on the reference only",
    Family::Coverage
);

/// The configuration a study varies: the tiny recipe's or the paper preset's.
#[derive(Debug, Clone)]
enum RunConfig {
    Tiny(Box<TrainConfig>),
    Paper(Box<PaperTrainConfig>),
}

impl RunConfig {
    fn model(&self) -> &CoflConfig {
        match self {
            Self::Tiny(c) => &c.model,
            Self::Paper(c) => &c.model,
        }
    }
    fn model_mut(&mut self) -> &mut CoflConfig {
        match self {
            Self::Tiny(c) => &mut c.model,
            Self::Paper(c) => &mut c.model,
        }
    }
    fn sampler(&self) -> QuerySampler {
        match self {
            Self::Tiny(c) => c.sampler,
            Self::Paper(c) => c.sampler,
        }
    }
    /// Train on `sampler`, validate on `val`.
    fn set_samplers(&mut self, sampler: QuerySampler, val: QuerySampler) {
        match self {
            Self::Tiny(c) => {
                c.sampler = sampler;
                c.val_sampler = Some(val);
            }
            Self::Paper(c) => {
                c.sampler = sampler;
                c.val_sampler = Some(val);
            }
        }
    }
    fn validate(&self, prefix: &str) -> Result<()> {
        match self {
            Self::Tiny(c) => c.validate(prefix),
            Self::Paper(c) => c.validate(prefix),
        }
    }
    /// Whether the field takes the goal-hint channel (evaluated with the true goal's hint).
    fn goal_hint(&self) -> bool {
        match self {
            Self::Tiny(c) => c.goal_hint,
            Self::Paper(_) => false,
        }
    }
}

/// One variant: its row name, run directory name, plot x and configuration.
struct Variant {
    name: String,
    dir: String,
    x: f64,
    cfg: RunConfig,
}

/// `x` rounded to a positive multiple of `m`.
fn round_to(x: f64, m: usize) -> usize {
    ((x / m as f64).round() as usize).max(1) * m
}

fn variants(family: Family, base: &RunConfig) -> Result<Vec<Variant>> {
    let with = |name: String, dir: String, x: f64, f: &dyn Fn(&mut RunConfig)| {
        let mut cfg = base.clone();
        f(&mut cfg);
        Variant { name, dir, x, cfg }
    };
    Ok(match family {
        Family::FusionDepth => [2usize, 4, 6]
            .map(|l| {
                with(format!("L = {l}"), format!("fusion-{l}"), l as f64, &|c| {
                    c.model_mut().num_fusion_layers = l
                })
            })
            .into(),
        Family::DecoderDepth => [1usize, 2, 3]
            .map(|l| {
                with(
                    format!("L̃ = {l}"),
                    format!("decoder-{l}"),
                    l as f64,
                    &|c| c.model_mut().num_decoder_layers = l,
                )
            })
            .into(),
        Family::Width => {
            let (d0, h) = (base.model().hidden_size, base.model().num_attention_heads);
            // The tiny preset halves and adds half at a fixed head count; the paper preset takes
            // the paper's own rows, 512 / 768 / 1024 around its d = 768, at a fixed head width
            // (64: 8, 12 and 16 heads).
            let paper = matches!(base, RunConfig::Paper(_));
            let (lo, hi, unit) = if paper {
                (2.0 / 3.0, 4.0 / 3.0, (d0 / h.max(1)).max(1))
            } else {
                (0.5, 1.5, h)
            };
            let widths = [
                round_to(d0 as f64 * lo, unit),
                d0,
                round_to(d0 as f64 * hi, unit),
            ];
            if !(widths[0] < widths[1] && widths[1] < widths[2]) {
                bail!(
                    "the width study needs a base hidden_size of at least 2 x num_attention_heads (got {d0} and {h})"
                );
            }
            let scale = |sizes: &[usize], d: usize| -> Vec<usize> {
                sizes
                    .iter()
                    .map(|&s| ((s * d) as f64 / d0 as f64).round().max(1.0) as usize)
                    .collect()
            };
            widths
                .map(|d| {
                    with(format!("d = {d}"), format!("width-{d}"), d as f64, &|c| {
                        let m = c.model_mut();
                        if paper {
                            m.num_attention_heads = (d / unit).max(1);
                        }
                        m.hidden_size = d;
                        m.intermediate_size = 4 * d;
                        m.magnitude_hidden_sizes = scale(&base.model().magnitude_hidden_sizes, d);
                        m.direction_hidden_sizes = scale(&base.model().direction_hidden_sizes, d);
                    })
                })
                .into()
        }
        Family::QuerySelfAttention => [(false, "without"), (true, "with")]
            .map(|(on, name)| {
                with(
                    format!("{name} query self-attention"),
                    format!("query-self-attention-{}", if on { "on" } else { "off" }),
                    f64::from(u8::from(on)),
                    &|c| c.model_mut().query_self_attention = on,
                )
            })
            .into(),
        Family::Coverage => {
            let full = match base.sampler() {
                s @ QuerySampler::Stratified { .. } => s,
                _ => QuerySampler::Stratified { grid: 11 },
            };
            [
                ("full workspace (stratified)", "coverage-full", full),
                (
                    "tube (half-width 0.15)",
                    "coverage-tube",
                    QuerySampler::Tube { half_width: 0.15 },
                ),
                (
                    "on-trajectory",
                    "coverage-on-trajectory",
                    QuerySampler::OnTrajectory,
                ),
            ]
            .into_iter()
            .enumerate()
            .map(|(i, (name, dir, sampler))| {
                with(name.into(), dir.into(), i as f64, &|c| {
                    c.set_samplers(sampler, full)
                })
            })
            .collect()
        }
    })
}

/// The paper's table of the same ablation (its d = 768 model on SigLIP 2, a GPU).
fn paper_rows(family: Family) -> &'static [&'static str] {
    match family {
        Family::FusionDepth => &[
            "| L (paper) | encoder param (M) | FGE | CR | AE | ME | latency (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|",
            "| 2 | 395.28 | 0.14 | 0.22 | 18.73° | 0.06 | 15.08 |",
            "| 4 | 414.18 | 0.13 | 0.22 | 18.16° | 0.06 | 15.81 |",
            "| 6 | 433.08 | 0.13 | 0.24 | 18.76° | 0.06 | 16.21 |",
        ],
        Family::DecoderDepth => &[
            "| L̃ (paper) | head param (M) | FGE | CR | AE | ME | latency (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|",
            "| 1 | 8.27 | 0.14 | 0.23 | 18.55° | 0.06 | 12.41 |",
            "| 2 | 15.36 | 0.13 | 0.22 | 18.16° | 0.06 | 15.81 |",
            "| 3 | 22.45 | 0.14 | 0.22 | 18.01° | 0.06 | 20.69 |",
        ],
        Family::Width => &[
            "| d (paper) | overall param (M) | FGE | CR | AE | ME | latency (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|",
            "| 512 | 399.63 | 0.13 | 0.26 | 18.67° | 0.07 | 12.29 |",
            "| 768 | 429.54 | 0.13 | 0.22 | 18.16° | 0.06 | 15.81 |",
            "| 1024 | 471.25 | 0.13 | 0.22 | 17.90° | 0.06 | 22.55 |",
        ],
        Family::QuerySelfAttention => &[
            "| variant (paper) | head param (M) | FGE | CR | AE | ME | latency (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|",
            "| without | 15.36 | 0.13 | 0.22 | 17.89° | 0.07 | 15.93 |",
            "| with | 20.09 | 0.14 | 0.23 | 18.30° | 0.07 | 49.34 |",
        ],
        Family::Coverage => &[
            "| variant (paper) | FGE | CR | Curv | PLR | AE | ME |",
            "|---|---:|---:|---:|---:|---:|---:|",
            "| full workspace | 0.13 | 0.22 | 0.11 | 0.87 | 18.73° | 0.06 |",
            "| tube | 0.12 | 0.61 | 1.66 | 3.70 | 24.14° | 0.08 |",
            "| on-trajectory | 0.34 | 0.91 | 0.52 | 2.48 | 71.71° | 0.46 |",
            "| DP-T-DDPM | 0.16 | 0.78 | 0.08 | 0.91 | -- | -- |",
        ],
    }
}

fn x_label(family: Family) -> &'static str {
    match family {
        Family::FusionDepth => "fusion layers L",
        Family::DecoderDepth => "query-decoder layers L~",
        Family::Width => "hidden width d",
        Family::QuerySelfAttention => "query self-attention (0 = without, 1 = with)",
        Family::Coverage => "coverage (0 = full workspace, 1 = tube, 2 = on-trajectory)",
    }
}

/// The base configuration: `--config` or, with the tiny preset, the tiny recipe (with the paper
/// preset, `PaperTrainConfig`'s defaults: the paper's head and schedule).
fn base_config(job: &StudyJob) -> Result<RunConfig> {
    if job.preset == StudyPreset::Paper {
        let mut cfg: PaperTrainConfig = crate::io::read_toml_or_default(job.config.as_deref())?;
        if let Some(s) = &job.siglip {
            cfg.siglip = s.clone();
        }
        let prefix = job
            .config
            .as_ref()
            .map_or_else(String::new, |p| format!("{}: ", p.display()));
        cfg.validate(&prefix)?;
        return Ok(RunConfig::Paper(Box::new(cfg)));
    }
    let (cfg, prefix): (TrainConfig, String) = match &job.config {
        Some(p) => (
            crate::io::read_toml_or_default(Some(p))?,
            format!("{}: ", p.display()),
        ),
        None => (
            toml::from_str(TINY_RECIPE)
                .map_err(|e| anyhow!("the built-in tiny recipe: {}", e.message()))?,
            "the built-in tiny recipe: ".into(),
        ),
    };
    cfg.validate(&prefix)?;
    Ok(RunConfig::Tiny(Box::new(cfg)))
}

fn read_state(run: &Path) -> Option<TrainState> {
    let text = std::fs::read_to_string(run.join("state.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// Whether the run in `run` has spent `budget_s` (then `run_train` returns without a step).
fn finished(run: &Path, budget_s: f64) -> bool {
    read_state(run).is_some_and(|s| s.elapsed_s >= budget_s)
}

fn train_variant(job: &StudyJob, v: &Variant, run: &Path) -> Result<()> {
    if job.progress && !finished(run, job.budget_s) {
        eprintln!(
            "study: training {} for {:.0} s into {}",
            v.name,
            job.budget_s,
            run.display()
        );
    }
    let opts = RunOptions::new(job.progress && job.jobs == 1, None);
    match &v.cfg {
        RunConfig::Tiny(c) => {
            let mut cfg = TrainConfig::clone(c);
            cfg.budget_s = Some(job.budget_s);
            run_train(&job.data, &cfg, run, &opts)
        }
        RunConfig::Paper(c) => {
            let mut cfg = PaperTrainConfig::clone(c);
            cfg.budget_s = Some(job.budget_s);
            run_train_paper(&job.data, &cfg, run, &opts)
        }
    }
    .with_context(|| format!("variant {} ({})", v.name, run.display()))?;
    Ok(())
}

/// A variant's evaluation, kept beside its run and reused while the run and the settings are
/// the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EvalCache {
    step: usize,
    data: String,
    limit: usize,
    grid: usize,
    rollout: RolloutParams,
    values: BTreeMap<String, Option<f64>>,
}

fn evaluate_variant(
    job: &StudyJob,
    v: &Variant,
    run: &Path,
) -> Result<BTreeMap<String, Option<f64>>> {
    let state = read_state(run)
        .ok_or_else(|| anyhow!("{}: no state.json after training", run.display()))?;
    let cache_path = run.join("study-eval.json");
    let key = |values| EvalCache {
        step: state.step,
        data: job.data.display().to_string(),
        limit: job.limit,
        grid: job.settings.grid,
        rollout: job.settings.rollout,
        values,
    };
    if let Some(c) = std::fs::read_to_string(&cache_path)
        .ok()
        .and_then(|t| serde_json::from_str::<EvalCache>(&t).ok())
        && c == key(c.values.clone())
    {
        return Ok(c.values);
    }
    let best = run.join("best");
    let checkpoint = if best.join("config.json").is_file() {
        best
    } else {
        run.to_path_buf()
    };
    let report = run_eval(
        &EvalJob {
            goal_hint: v.cfg.goal_hint(),
            ..val_eval_job(job, checkpoint.clone(), vec!["cofl".into()])?
        },
        job.progress,
    )
    .with_context(|| format!("evaluating variant {}", v.name))?;
    let (_, summary) = report
        .summaries
        .first()
        .ok_or_else(|| anyhow!("no evaluation of variant {}", v.name))?;
    let ckpt = Checkpoint::open(&checkpoint)?;
    let mut values = summary_values(summary, "");
    values.insert("params_m".into(), Some(ckpt.param_count() as f64 / 1e6));
    values.insert(
        "head_params_m".into(),
        Some(ckpt.head_param_count() as f64 / 1e6),
    );
    values.insert("samples".into(), Some(state.samples as f64));
    values.insert("train_s".into(), Some(state.elapsed_s));
    values.insert("val_loss".into(), state.best_val_loss);
    let cache = key(values.clone());
    write_atomic(
        &cache_path,
        serde_json::to_string_pretty(&cache)?.as_bytes(),
    )?;
    Ok(values)
}

fn run_family(job: &StudyJob, family: Family) -> Result<StudyTable> {
    let base = base_config(job)?;
    let variants = variants(family, &base)?;
    for v in &variants {
        v.cfg.validate(&format!("variant {}: ", v.name))?;
    }
    let runs: PathBuf = job.out.join("runs");
    // Every variant goes through `run_train`, which refuses a run directory of another
    // configuration or other data and returns at once from a run that has spent its budget.
    // The unfinished first, so that `--jobs` of them train together.
    let mut order: Vec<&Variant> = variants.iter().collect();
    order.sort_by_key(|v| finished(&runs.join(&v.dir), job.budget_s));
    for group in order.chunks(job.jobs) {
        std::thread::scope(|s| -> Result<()> {
            let handles: Vec<_> = group
                .iter()
                .map(|v| s.spawn(|| train_variant(job, v, &runs.join(&v.dir))))
                .collect();
            for h in handles {
                h.join()
                    .map_err(|_| anyhow!("a training thread panicked"))??;
            }
            Ok(())
        })?;
    }
    let rows = variants
        .iter()
        .map(|v| {
            Ok(StudyRow {
                variant: v.name.clone(),
                series: match job.preset {
                    StudyPreset::Tiny => "CoFL (tiny)",
                    StudyPreset::Paper => "CoFL (paper)",
                }
                .into(),
                x: v.x,
                values: evaluate_variant(job, v, &runs.join(&v.dir))?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let col = |key, header, digits| Column {
        key,
        header,
        digits,
    };
    let base_name = job.config.as_ref().map_or_else(
        || match job.preset {
            StudyPreset::Tiny => "the tiny recipe (models/cofl-tiny/train.toml)".to_string(),
            StudyPreset::Paper => "the paper preset (its default head and schedule)".to_string(),
        },
        |p| p.display().to_string(),
    );
    Ok(StudyTable {
        title: format!(
            "Every variant of {base_name} trained for {:.0} s of wall-clock on {} and evaluated on {} validation episodes (g̃ = {}, {} Euler steps).",
            job.budget_s,
            job.data.display(),
            rows.first()
                .and_then(|r| r.values.get("episodes").copied().flatten())
                .unwrap_or(0.0),
            job.settings.grid,
            job.settings.rollout.steps
        ),
        columns: vec![
            col("params_m", "params (M)", 3),
            col("head_params_m", "head params (M)", 3),
            col("samples", "samples", 0),
            col("val_loss", "val loss", 4),
            col("fge", "FGE", 3),
            col("success", "FGE ≤ 0.1", 2),
            col("cr", "CR", 3),
            col("curv", "Curv", 3),
            col("plr", "PLR", 2),
            col("ae", "AE (°)", 1),
            col("me", "ME", 3),
            col("latency_ms", "latency (ms)", 1),
        ],
        rows,
        paper: paper_rows(family).iter().map(|s| s.to_string()).collect(),
        notes: vec![
            "Each variant's run is in runs/VARIANT (its best/ checkpoint is evaluated); samples: training examples seen within the budget; val loss: the best end-of-epoch validation flow loss; latency: mean per episode on this machine (context, lazy grid, rollout).".into(),
        ],
        x_label: x_label(family).into(),
        panels: vec![
            Panel {
                key: "fge",
                title: "FGE",
            },
            Panel { key: "cr", title: "CR" },
            Panel {
                key: "ae",
                title: "AE (degrees)",
            },
            Panel {
                key: "val_loss",
                title: "validation loss",
            },
        ],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn widths(base: &RunConfig) -> Vec<usize> {
        variants(Family::Width, base)
            .unwrap()
            .iter()
            .map(|v| v.cfg.model().hidden_size)
            .collect()
    }

    /// The width study's rows: the tiny recipe's halves and halves again, the paper preset's own
    /// table (512 / 768 / 1024).
    #[test]
    fn the_width_rows_are_the_tiny_recipes_and_the_papers() {
        let tiny: TrainConfig = toml::from_str(TINY_RECIPE).unwrap();
        assert_eq!(widths(&RunConfig::Tiny(Box::new(tiny))), [64, 128, 192]);
        let paper = RunConfig::Paper(Box::default());
        assert_eq!(widths(&paper), [512, 768, 1024]);
        let heads: Vec<usize> = variants(Family::Width, &paper)
            .unwrap()
            .iter()
            .map(|v| v.cfg.model().num_attention_heads)
            .collect();
        assert_eq!(heads, [8, 12, 16]);
        // Every variant of the paper preset keeps its sampler but the coverage study's.
        let cov = variants(Family::Coverage, &paper).unwrap();
        assert_eq!(
            cov[1].cfg.sampler(),
            QuerySampler::Tube { half_width: 0.15 }
        );
        assert_eq!(cov[2].cfg.sampler(), QuerySampler::OnTrajectory);
    }
}
