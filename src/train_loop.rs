//! The training loop the presets share (`cofl train` for tiny, paper and the DP baselines): the
//! loader feeding a preset's step, the cosine schedule over the steps or the wall-clock budget,
//! per-epoch validation, the JSONL log and its plot, and the checkpoints that make a run resume
//! exactly — at the end of every epoch and, inside long epochs, every
//! [`RunOptions::checkpoint_every_s`] seconds of training (a kill then loses at most that much).

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use cofl_data::loader::{Dataset, Example, LoaderConfig, Split};
use cofl_data::sampler::QuerySampler;
use cofl_model::optim::CosineSchedule;
use cofl_model::tiny_trainer::StepStats;

use crate::io::{write_atomic, write_png};
use crate::train_job::{TrainReport, TrainState, data_fingerprint};

/// One line of `log.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LogLine {
    step: usize,
    epoch: usize,
    loss: f64,
    loss_dir: f64,
    loss_mag: f64,
    lr: f64,
    grad_norm: f64,
    samples_per_s: f64,
    #[serde(default)]
    loss_goal: f64,
    #[serde(default)]
    loss_dense_goal: f64,
    #[serde(default)]
    loss_semantic: f64,
    #[serde(default)]
    loss_target: f64,
    #[serde(default)]
    elapsed_s: f64,
}

/// The parts of a run the shared loop needs from a preset.
pub(crate) trait Preset {
    /// One optimiser step on `examples`.
    fn step(&mut self, examples: &[Example], lr: f64, clip: f64) -> Result<StepStats>;
    /// Losses of `examples` without an update.
    fn eval(&mut self, examples: &[Example]) -> Result<StepStats>;
    /// Weights (and optimiser state) plus the files that make `dir` a checkpoint.
    fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()>;
    /// Trainable parameters.
    fn param_count(&self) -> usize;
}

/// Loop settings shared by the presets.
pub(crate) struct LoopSettings {
    pub(crate) epochs: usize,
    pub(crate) batch_size: usize,
    pub(crate) lr: f64,
    pub(crate) warmup_steps: usize,
    pub(crate) min_lr_ratio: f64,
    pub(crate) clip: f64,
    pub(crate) loader: LoaderConfig,
    /// Wall-clock budget in seconds (see [`TrainConfig::budget_s`]).
    pub(crate) budget_s: Option<f64>,
    /// Validation queries, when they differ from the training ones (see
    /// [`TrainConfig::val_sampler`]).
    pub(crate) val_queries: Option<(QuerySampler, usize)>,
}

/// Seconds of training between two checkpoints inside an epoch, unless `--checkpoint-every` says
/// otherwise.
pub const DEFAULT_CHECKPOINT_EVERY_S: f64 = 600.0;

/// How one invocation of a training run behaves (none of it changes what the run computes).
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Draw a progress bar.
    pub progress: bool,
    /// End this invocation after that many epochs (for job schedulers with time limits);
    /// rerunning continues exactly where it stopped.
    pub stop_after: Option<usize>,
    /// Seconds of training (the run's `elapsed_s` clock) after which a checkpoint is also written
    /// inside an epoch, so a kill loses at most that much; resuming from one continues the epoch
    /// with the examples it had left, exactly as if nothing had stopped it.
    pub checkpoint_every_s: f64,
}

impl RunOptions {
    /// `progress` and `stop_after` with checkpoints every [`DEFAULT_CHECKPOINT_EVERY_S`].
    pub fn new(progress: bool, stop_after: Option<usize>) -> Self {
        Self {
            progress,
            stop_after,
            checkpoint_every_s: DEFAULT_CHECKPOINT_EVERY_S,
        }
    }
}

impl Default for RunOptions {
    fn default() -> Self {
        Self::new(false, None)
    }
}

/// Keep only the lines of `out/log.jsonl` up to step `step` (those a killed invocation logged
/// after its last checkpoint are trained again on resume, and would be logged twice); a torn last
/// line goes too. Rewritten atomically, and only when something is dropped.
fn trim_log(out: &Path, step: usize) -> Result<()> {
    let path = out.join("log.jsonl");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let mut kept = String::with_capacity(text.len());
    let mut dropped = false;
    for line in text.lines() {
        match serde_json::from_str::<LogLine>(line) {
            Ok(l) if l.step <= step => {
                kept.push_str(line);
                kept.push('\n');
            }
            _ => dropped = true,
        }
    }
    if dropped {
        write_atomic(&path, kept.as_bytes())?;
    }
    Ok(())
}

/// Write a whole checkpoint of `preset` at `state.step` and commit it with `state.json` (see
/// [`crate::run_dir`]); `best` also replaces `best/`.
fn checkpoint(
    out: &Path,
    ds: &Dataset,
    preset: &dyn Preset,
    state: &mut TrainState,
    best: bool,
) -> Result<()> {
    let name = crate::run_dir::checkpoint_name(state.step);
    crate::run_dir::stage_checkpoint(out, &name, |d| preset.save(d, true))?;
    if best {
        crate::run_dir::save_best(out, |d| preset.save(d, false))?;
    }
    state.checkpoint = Some(name.clone());
    state.data = Some(data_fingerprint(ds));
    write_atomic(
        &out.join("state.json"),
        serde_json::to_string_pretty(&state)?.as_bytes(),
    )?;
    crate::run_dir::publish_checkpoint(out, &name)
}

pub(crate) fn train_loop(
    ds: &Arc<Dataset>,
    s: &LoopSettings,
    preset: &mut dyn Preset,
    out: &Path,
    mut state: TrainState,
    opts: &RunOptions,
) -> Result<TrainReport> {
    let (progress, stop_after) = (opts.progress, opts.stop_after);
    let n_train = ds.split(Split::Train).len();
    let steps_per_epoch = n_train.div_ceil(s.batch_size);
    let schedule = CosineSchedule {
        warmup_steps: s.warmup_steps,
        total_steps: steps_per_epoch * s.epochs,
        min_ratio: s.min_lr_ratio,
    };
    let pb = indicatif::ProgressBar::new((steps_per_epoch * s.epochs) as u64);
    if !progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    pb.set_position(state.step as u64);
    trim_log(out, state.step)?;
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(out.join("log.jsonl"))
        .with_context(|| format!("{}: cannot open the log", out.display()))?;
    let (t0, mut seen) = (Instant::now(), 0usize);
    let last = match s.budget_s {
        // A budget run goes over as many epochs as its time allows.
        Some(_) => stop_after.map_or(usize::MAX, |k| state.epoch.saturating_add(k)),
        None => stop_after.map_or(s.epochs, |k| (state.epoch + k).min(s.epochs)),
    };
    // Warm-up by steps, then the cosine by the share of the budget spent (or of the steps).
    let lr_factor = |step: usize, elapsed: f64| match s.budget_s {
        Some(budget) if step >= s.warmup_steps => {
            let p = (elapsed / budget).clamp(0.0, 1.0);
            s.min_lr_ratio + (1.0 - s.min_lr_ratio) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
        }
        _ => schedule.factor(step),
    };
    let out_of_time = |st: &TrainState| s.budget_s.is_some_and(|b| st.elapsed_s >= b);
    for epoch in state.epoch..last {
        if out_of_time(&state) {
            break;
        }
        // A run resumed from a checkpoint inside this epoch continues with what it had left.
        let skip = if epoch == state.epoch {
            state.epoch_examples
        } else {
            0
        };
        state.epoch_examples = skip;
        let mut it = ds.loader_from(Split::Train, &s.loader, epoch as u64, skip);
        let mut last_checkpoint = state.elapsed_s;
        let mut waited = Instant::now();
        loop {
            let chunk: Vec<Example> = it
                .by_ref()
                .take(s.batch_size)
                .collect::<cofl_data::Result<_>>()?;
            if chunk.is_empty() {
                break;
            }
            let t = Instant::now();
            let lr = s.lr * lr_factor(state.step, state.elapsed_s);
            let st = preset.step(&chunk, lr, s.clip)?;
            state.step += 1;
            seen += chunk.len();
            state.samples += chunk.len();
            // Training time includes waiting for the loader (it is part of the step's cost).
            state.elapsed_s += waited.elapsed().as_secs_f64();
            waited = Instant::now();
            let line = LogLine {
                step: state.step,
                epoch,
                loss: st.loss,
                loss_dir: st.loss_dir,
                loss_mag: st.loss_mag,
                lr,
                grad_norm: st.grad_norm,
                samples_per_s: chunk.len() as f64 / t.elapsed().as_secs_f64().max(1e-9),
                loss_goal: st.loss_goal,
                loss_dense_goal: st.loss_dense_goal,
                loss_semantic: st.loss_semantic,
                loss_target: st.loss_target,
                elapsed_s: state.elapsed_s,
            };
            use std::io::Write;
            writeln!(log, "{}", serde_json::to_string(&line)?)?;
            pb.set_message(format!("loss {:.4}", line.loss));
            pb.inc(1);
            state.epoch_examples += chunk.len();
            if out_of_time(&state) {
                break;
            }
            // Inside the epoch only: its end checkpoints anyway (after validation).
            if state.elapsed_s - last_checkpoint >= opts.checkpoint_every_s
                && state.epoch_examples < n_train
            {
                checkpoint(out, ds, &*preset, &mut state, false)?;
                last_checkpoint = state.elapsed_s;
            }
        }
        // Validation (the whole val split, fixed queries).
        let mut val_cfg = LoaderConfig {
            shuffle: false,
            mirror: false,
            shift: 0.0,
            hint_jitter: 0.0,
            hint_table: None,
            ..s.loader.clone()
        };
        if let Some((sampler, queries)) = s.val_queries {
            val_cfg.sampler = sampler;
            val_cfg.queries = queries;
        }
        let mut vit = ds.loader(Split::Val, &val_cfg, 0);
        let (mut sum, mut n) = (0.0, 0usize);
        loop {
            let chunk: Vec<Example> = vit
                .by_ref()
                .take(s.batch_size)
                .collect::<cofl_data::Result<_>>()?;
            if chunk.is_empty() {
                break;
            }
            sum += preset.eval(&chunk)?.loss * chunk.len() as f64;
            n += chunk.len();
        }
        let val = if n > 0 { sum / n as f64 } else { f64::NAN };
        state.val_losses.push((n > 0).then_some(val));
        state.epoch = epoch + 1;
        state.epoch_examples = 0;
        let best = n > 0 && state.best_val_loss.is_none_or(|b| val < b);
        if best {
            state.best_val_loss = Some(val);
        }
        checkpoint(out, ds, &*preset, &mut state, best)?;
        plot_curves(out)?;
    }
    pb.finish_and_clear();
    // Also at the end, so rerunning a finished run redraws its curves.
    plot_curves(out)?;
    Ok(TrainReport {
        out: out.to_path_buf(),
        state,
        samples_per_s: seen as f64 / t0.elapsed().as_secs_f64().max(1e-9),
        parameters: preset.param_count(),
    })
}

/// Draw the training loss (per step, grey; running mean, blue) and the validation loss (at the
/// end of each epoch, orange) against the step, on a log scale, into `out/curves.png`.
pub fn plot_curves(out: &Path) -> Result<()> {
    use crate::plot::{Chart, Series, draw};
    let text = std::fs::read_to_string(out.join("log.jsonl")).unwrap_or_default();
    let lines: Vec<LogLine> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<LogLine>(l).ok())
        .collect();
    let state: TrainState = std::fs::read_to_string(out.join("state.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let train: Vec<(f64, f64)> = lines.iter().map(|l| (l.step as f64, l.loss)).collect();
    let k = (train.len() / 40).max(1);
    let smooth: Vec<(f64, f64)> = (0..train.len())
        .step_by(k)
        .chain(train.len().checked_sub(1))
        .map(|i| {
            let a = i.saturating_sub(k);
            let m = train[a..=i].iter().map(|p| p.1).sum::<f64>() / (i - a + 1) as f64;
            (train[i].0, m)
        })
        .collect();
    // Validation runs at the end of each epoch: at the epoch's last logged step.
    let val: Vec<(f64, f64)> = state
        .val_losses
        .iter()
        .enumerate()
        .filter_map(|(e, v)| {
            let step = lines
                .iter()
                .filter(|l| l.epoch == e)
                .map(|l| l.step)
                .max()?;
            v.map(|v| (step as f64, v))
        })
        .collect();
    let series = |name: &str, color, width, markers, points| Series {
        name: name.into(),
        color,
        width,
        markers,
        points,
    };
    let img = draw(&Chart {
        title: format!(
            "training run {}",
            out.file_name().map_or(out.display().to_string(), |n| n
                .to_string_lossy()
                .into_owned())
        ),
        x_label: "step".into(),
        y_label: "flow loss".into(),
        log_y: true,
        size: (720, 420),
        series: vec![
            series("training loss", [200, 200, 200], 1, false, train),
            series("running mean", [31, 119, 180], 2, false, smooth),
            series("validation loss", [255, 127, 14], 2, true, val),
        ],
    })?;
    write_png(&out.join("curves.png"), &img)
}
