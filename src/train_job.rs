//! The `cofl train` job for the tiny preset: the cofl-data loader feeding the cofl-model network,
//! AdamW with a cosine schedule and warmup, gradient clipping, per-epoch validation, checkpoints
//! (weights, config, tokenizer, optimiser state) that resume exactly, a JSONL log and a PNG plot
//! of the curves.
//!
//! A run directory holds `config.json`, `tokenizer.json`, `model.safetensors`,
//! `optimizer.safetensors`, `state.json` (step, epoch, best validation loss), `log.jsonl`,
//! `curves.png`, and `best/` (the checkpoint with the lowest validation loss).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use cofl_data::loader::{Dataset, Example, LoaderConfig, Split};
use cofl_model::tiny_trainer::{HostBatch, StepStats, TinyTrainer};
use cofl_model::tokenizer::{build_word_tokenizer, encode, instruction_words};

use crate::io::{read_toml_or_default, write_atomic};
use crate::presets::{DpTrainConfig, PaperTrainConfig};
use cofl_model::dp::{DpMethod, DpSize};

/// Instructions synthesised per (category, layout, instance, side) to collect the tiny
/// tokenizer's words (see [`instruction_words`]).
pub const TOKENIZER_SAMPLES: usize = 6;

pub use crate::presets::TrainConfig;
pub use crate::train_loop::{DEFAULT_CHECKPOINT_EVERY_S, RunOptions, plot_curves};
pub(crate) use crate::train_loop::{LoopSettings, Preset, train_loop};

/// The resumable part of a run (`state.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps done.
    pub step: usize,
    /// Epochs completed.
    pub epoch: usize,
    /// Lowest validation loss so far.
    pub best_val_loss: Option<f64>,
    /// Validation loss per completed epoch (`null` when the val split is empty).
    pub val_losses: Vec<Option<f64>>,
    /// Training wall-clock so far, seconds, summed over invocations (validation excluded).
    #[serde(default)]
    pub elapsed_s: f64,
    /// Examples trained on so far.
    #[serde(default)]
    pub samples: usize,
    /// The checkpoint directory (`ckpt-STEP`, see [`crate::run_dir`]) this state belongs to;
    /// `None` in runs written before checkpoints had directories.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// What the run trains on ([`data_fingerprint`]); a resume with other data is refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<String>,
    /// Examples of epoch `epoch` already trained on: non-zero in a checkpoint written inside an
    /// epoch ([`RunOptions::checkpoint_every_s`]), whose resume continues that epoch.
    #[serde(default)]
    pub epoch_examples: usize,
}

/// A short description of a dataset that changes when its samples do: counts per split, the
/// first and last sample ids, and a 64-bit FNV-1a hash of its content (the manifest's generator
/// record, label table and image size, and every sample record), so that a dataset of the same
/// size and ids made by another generator (another `--difficulty`, seed, …) differs.
pub fn data_fingerprint(ds: &Dataset) -> String {
    format!(
        "{}; content {:016x}",
        legacy_fingerprint(ds),
        content_hash(ds)
    )
}

/// The fingerprint of runs written before it held a content hash (counts and first/last ids).
fn legacy_fingerprint(ds: &Dataset) -> String {
    let s = ds.samples();
    format!(
        "{} samples ({} train, {} val), {} .. {}",
        s.len(),
        ds.split(Split::Train).len(),
        ds.split(Split::Val).len(),
        s.first().map_or("-", |r| r.id.as_str()),
        s.last().map_or("-", |r| r.id.as_str())
    )
}

fn content_hash(ds: &Dataset) -> u64 {
    struct Fnv(u64);
    impl std::io::Write for Fnv {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            for &b in buf {
                self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    let m = ds.manifest();
    // Serialising into a hasher cannot fail (the writer never does, the types are plain data).
    let _ = serde_json::to_writer(&mut h, &(&m.generator, &m.labels, m.image_size));
    for r in ds.samples() {
        let _ = serde_json::to_writer(&mut h, r);
    }
    h.0
}

/// A run to resume: its state and the directory holding its weights and optimiser state.
pub(crate) struct Resume {
    pub(crate) state: TrainState,
    pub(crate) dir: PathBuf,
}

/// What a run reports.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// The run directory.
    pub out: PathBuf,
    /// Final state.
    pub state: TrainState,
    /// Mean training throughput of this invocation, examples per second.
    pub samples_per_s: f64,
    /// Trainable parameters.
    pub parameters: usize,
}

/// Sums a row-major `g4 × g4` grid into `g × g` cells (`g4` a multiple of `g`).
fn pool_grid(fine: &[f32], g4: usize, g: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; g * g];
    for (i, v) in fine.iter().enumerate() {
        let (r, c) = (i / g4, i % g4);
        out[(r * g / g4) * g + c * g / g4] += v;
    }
    out
}

/// Host batch of `examples`. With `cfg.dense_goal_weight > 0` the examples carry stride-4 goal
/// grids, which also give the token grid of the goal head by summing.
fn to_batch(
    examples: &[Example],
    tok: &tokenizers::Tokenizer,
    cfg: &TrainConfig,
) -> Result<HostBatch> {
    let goal_weight = cfg.goal_weight;
    let b = examples.len();
    let s = examples[0].image.width() as usize;
    let mut pixels = Vec::with_capacity(b * 3 * s * s);
    for e in examples {
        let raw = e.image.as_raw();
        for c in 0..3 {
            pixels.extend((0..s * s).map(|i| (f32::from(raw[3 * i + c]) / 255.0 - 0.5) / 0.5));
        }
    }
    let (mut ids, mut mask) = (Vec::new(), Vec::new());
    for e in examples {
        let (i, m) = encode(tok, &e.instruction).map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
        ids.extend(i);
        mask.extend(m.into_iter().map(|v| v as f32));
    }
    let flat = |f: &dyn Fn(&Example) -> &Vec<[f32; 2]>| -> Vec<f32> {
        examples
            .iter()
            .flat_map(|e| f(e).iter().flat_map(|p| *p))
            .collect()
    };
    Ok(HostBatch {
        batch: b,
        size: s,
        pixels,
        text_len: ids.len() / b,
        ids,
        mask,
        num_queries: examples[0].queries.len(),
        queries: flat(&|e| &e.queries),
        targets: flat(&|e| &e.targets),
        goal_grid: if cfg.dense_goal_weight > 0.0 && goal_weight > 0.0 {
            let g4 = cfg.cell_grid();
            examples
                .iter()
                .flat_map(|e| pool_grid(&e.goal_grid, g4, cfg.encoders.grid_size))
                .collect()
        } else if goal_weight > 0.0 {
            examples
                .iter()
                .flat_map(|e| e.goal_grid.iter().copied())
                .collect()
        } else {
            Vec::new()
        },
        goal_weight,
        dense_goal: if cfg.dense_goal_weight > 0.0 {
            examples
                .iter()
                .flat_map(|e| e.goal_grid.iter().copied())
                .collect()
        } else {
            Vec::new()
        },
        dense_goal_weight: cfg.dense_goal_weight,
        semantic: if cfg.semantic_weight > 0.0 {
            examples
                .iter()
                .flat_map(|e| e.semantic.iter().map(|&c| u32::from(c)))
                .collect()
        } else {
            Vec::new()
        },
        semantic_weight: cfg.semantic_weight,
        target_class: if cfg.target_weight > 0.0 {
            let k = cfg.encoders.semantic_classes;
            let mut p = vec![0f32; b * k];
            for (row, e) in p.chunks_exact_mut(k.max(1)).zip(examples) {
                let idx: Vec<usize> = e
                    .target_labels
                    .iter()
                    .map(|&c| usize::from(c))
                    .filter(|&c| c < k)
                    .collect();
                if idx.is_empty() {
                    bail!("{}: the target's category has no label below {k}", e.id);
                }
                for c in &idx {
                    row[*c] = 1.0 / idx.len() as f32;
                }
            }
            p
        } else {
            Vec::new()
        },
        target_weight: cfg.target_weight,
        semantic_balance: cfg.semantic_balance,
    })
}

fn save_run_files(dir: &Path, cfg: &TrainConfig, tok: &tokenizers::Tokenizer) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    write_atomic(
        &dir.join("config.json"),
        serde_json::to_string_pretty(cfg)?.as_bytes(),
    )?;
    let tok_json = tok
        .to_string(true)
        .map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
    write_atomic(&dir.join("tokenizer.json"), tok_json.as_bytes())
}

/// Read `out/state.json` when `out` holds a run whose `config.json` equals `cfg` up to the
/// epoch count (which may change between invocations: the cosine schedule is stretched) and that
/// trained on `ds`; repair what a kill inside a save left (see [`crate::run_dir`]).
pub(crate) fn resume_state<C>(
    out: &Path,
    cfg: &C,
    same: impl Fn(&C, &C) -> bool,
    ds: &Dataset,
) -> Result<Option<Resume>>
where
    C: serde::de::DeserializeOwned,
{
    crate::run_dir::repair_best(out)?;
    let state_path = out.join("state.json");
    if !state_path.exists() {
        if let Some(f) = crate::run_dir::orphan_checkpoint(out) {
            bail!(
                "{}: missing, but {} holds a checkpoint ({}) without its state; the run cannot resume (restore state.json or use a new --out)",
                state_path.display(),
                out.display(),
                f
            );
        }
        return Ok(None);
    }
    let state: TrainState = serde_json::from_str(&std::fs::read_to_string(&state_path)?)
        .with_context(|| format!("{}: unreadable", state_path.display()))?;
    let dir = crate::run_dir::resume_dir(out, state.checkpoint.as_deref())?;
    let cfg_path = dir.join("config.json");
    let saved: C = serde_json::from_str(
        &std::fs::read_to_string(&cfg_path)
            .with_context(|| format!("{}: cannot read", cfg_path.display()))?,
    )
    .with_context(|| format!("{}: unreadable config", cfg_path.display()))?;
    if !same(&saved, cfg) {
        bail!(
            "{}: holds a run with a different configuration; use a new --out",
            out.display()
        );
    }
    let now = data_fingerprint(ds);
    // A run recorded before fingerprints held a content hash is checked on what it recorded.
    if let Some(was) = &state.data
        && *was != now
        && *was != legacy_fingerprint(ds)
    {
        bail!(
            "--data {}: {} holds a run trained on other data ({was}; this --data has {now}); use a new --out",
            ds.root().display(),
            out.display()
        );
    }
    Ok(Some(Resume { state, dir }))
}

struct TinyPreset {
    cfg: TrainConfig,
    tok: tokenizers::Tokenizer,
    trainer: TinyTrainer,
}

impl Preset for TinyPreset {
    fn step(&mut self, examples: &[Example], lr: f64, clip: f64) -> Result<StepStats> {
        let batch = to_batch(examples, &self.tok, &self.cfg)?;
        Ok(self
            .trainer
            .train_step_parts(&batch, lr, clip, self.cfg.gradient_slices())?)
    }
    fn eval(&mut self, examples: &[Example]) -> Result<StepStats> {
        Ok(self
            .trainer
            .eval(&to_batch(examples, &self.tok, &self.cfg)?)?)
    }
    fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()> {
        save_run_files(dir, &self.cfg, &self.tok)?;
        Ok(self.trainer.save(dir, with_optimizer)?)
    }
    fn param_count(&self) -> usize {
        self.trainer.param_count()
    }
}

/// Which model `cofl train` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainPreset {
    /// The tiny preset ([`TrainConfig`], [`run_train`]).
    Tiny,
    /// The paper preset ([`PaperTrainConfig`], [`crate::paper_train::run_train_paper`]).
    Paper,
    /// A Diffusion-Policy baseline ([`DpTrainConfig`], [`crate::dp_train::run_train_dp`]).
    Dp(DpMethod),
}

/// Flags that override a training configuration file.
#[derive(Debug, Clone, Default)]
pub struct TrainOverrides {
    /// Epochs.
    pub epochs: Option<usize>,
    /// Examples per step.
    pub batch_size: Option<usize>,
    /// Seed.
    pub seed: Option<u64>,
    /// Wall-clock budget in seconds (every preset).
    pub budget: Option<f64>,
    /// SigLIP checkpoint directory (paper preset only).
    pub siglip: Option<PathBuf>,
    /// Denoiser sizes of a DP baseline (DP presets only, without a configuration file).
    pub size: Option<DpSize>,
}

impl TrainOverrides {
    /// The flags that override either preset's configuration file.
    fn apply_loop(&self, epochs: &mut usize, batch_size: &mut usize, seed: &mut u64) {
        if let Some(e) = self.epochs {
            *epochs = e;
        }
        if let Some(b) = self.batch_size {
            *batch_size = b;
        }
        if let Some(s) = self.seed {
            *seed = s;
        }
    }
}

/// A preset's configuration.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // one per command, never in a collection
pub enum PresetConfig {
    /// The tiny preset.
    Tiny(TrainConfig),
    /// The paper preset.
    Paper(PaperTrainConfig),
    /// A DP baseline.
    Dp(DpTrainConfig),
}

/// Everything `cofl train` needs.
#[derive(Debug, Clone)]
pub struct TrainJob {
    /// Dataset directory.
    pub data: PathBuf,
    /// The preset and its configuration.
    pub config: PresetConfig,
    /// Run directory.
    pub out: PathBuf,
    /// The progress bar, `--stop-after`, `--checkpoint-every`.
    pub options: RunOptions,
}

impl TrainJob {
    /// The configuration of `preset`: the TOML file `config` (the defaults without one) with the
    /// flags of `overrides` applied over it and checked.
    pub fn config_from_file_and_overrides(
        preset: TrainPreset,
        config: Option<&Path>,
        overrides: &TrainOverrides,
    ) -> Result<PresetConfig> {
        if let Some(b) = overrides.batch_size {
            crate::limits::check_range("--batch-size", b, 1, crate::limits::MAX_BATCH)?;
        }
        if let Some(e) = overrides.epochs {
            crate::limits::check_range("--epochs", e, 1, crate::limits::MAX_EPOCHS)?;
        }
        if let TrainPreset::Dp(method) = preset {
            anyhow::ensure!(
                overrides.siglip.is_none(),
                "--siglip applies only to --preset paper"
            );
            let prefix = config.map_or_else(String::new, |p| format!("{}: ", p.display()));
            let mut cfg = match config {
                None => DpTrainConfig::recipe(method, overrides.size.unwrap_or(DpSize::Tiny)),
                Some(_) => {
                    anyhow::ensure!(
                        overrides.size.is_none(),
                        "--size: set dp sizes in the --config file instead"
                    );
                    let cfg: DpTrainConfig = read_toml_or_default(config)?;
                    if cfg.method != method {
                        bail!(
                            "{prefix}method {} differs from --preset {}",
                            cfg.method.name(),
                            method.name()
                        );
                    }
                    cfg
                }
            };
            overrides.apply_loop(&mut cfg.epochs, &mut cfg.batch_size, &mut cfg.seed);
            if overrides.budget.is_some() {
                cfg.budget_s = overrides.budget;
            }
            cfg.validate(&prefix)?;
            return Ok(PresetConfig::Dp(cfg));
        }
        anyhow::ensure!(
            overrides.size.is_none(),
            "--size applies only to the DP presets (dp-c-ddpm, dp-t-ddpm, dp-c-flow)"
        );
        if preset == TrainPreset::Paper {
            let mut cfg: PaperTrainConfig = read_toml_or_default(config)?;
            if let Some(d) = overrides.siglip.clone() {
                cfg.siglip = d;
            }
            overrides.apply_loop(&mut cfg.epochs, &mut cfg.batch_size, &mut cfg.seed);
            if overrides.budget.is_some() {
                cfg.budget_s = overrides.budget;
            }
            let prefix = config.map_or_else(String::new, |p| format!("{}: ", p.display()));
            cfg.validate(&prefix)?;
            return Ok(PresetConfig::Paper(cfg));
        }
        anyhow::ensure!(
            overrides.siglip.is_none(),
            "--siglip applies only to --preset paper"
        );
        let mut cfg: TrainConfig = read_toml_or_default(config)?;
        overrides.apply_loop(&mut cfg.epochs, &mut cfg.batch_size, &mut cfg.seed);
        if overrides.budget.is_some() {
            cfg.budget_s = overrides.budget;
        }
        let prefix = config.map_or_else(String::new, |p| format!("{}: ", p.display()));
        cfg.validate(&prefix)?;
        Ok(PresetConfig::Tiny(cfg))
    }

    /// Train (or resume) the run.
    pub fn run(&self) -> Result<TrainReport> {
        if let Some(k) = self.options.stop_after {
            crate::limits::check_range("--stop-after", k, 1, crate::limits::MAX_EPOCHS)?;
        }
        let every = self.options.checkpoint_every_s;
        anyhow::ensure!(
            every.is_finite() && every >= 0.0,
            "--checkpoint-every must be a duration of zero or more"
        );
        let opts = &self.options;
        match &self.config {
            PresetConfig::Tiny(cfg) => run_train(&self.data, cfg, &self.out, opts),
            PresetConfig::Paper(cfg) => {
                crate::paper_train::run_train_paper(&self.data, cfg, &self.out, opts)
            }
            PresetConfig::Dp(cfg) => {
                crate::dp_train::run_train_dp(&self.data, cfg, &self.out, opts)
            }
        }
    }
}

impl TrainReport {
    /// The one-line summary `cofl train` prints.
    pub fn summary_line(&self) -> String {
        format!(
            "trained {} parameters to step {} (epoch {}): best validation loss {}, {:.1} samples/s; run in {}",
            self.parameters,
            self.state.step,
            self.state.epoch,
            self.state
                .best_val_loss
                .map_or("n/a".into(), |v| format!("{v:.4}")),
            self.samples_per_s,
            self.out.display()
        )
    }
}

/// The dataset of a training run (its train split must not be empty), the word tokenizer of its
/// label vocabulary and that tokenizer's vocabulary size (words + padding + unknown).
pub(crate) fn open_training_set(
    data: &Path,
    max_text_len: usize,
) -> Result<(Arc<Dataset>, tokenizers::Tokenizer, usize)> {
    let ds = Arc::new(Dataset::open(data)?);
    if ds.split(Split::Train).is_empty() {
        bail!("{}: the train split is empty", data.display());
    }
    let vocab = cofl_annotate::vocabulary_for(ds.labels())?;
    let words = instruction_words(&vocab, TOKENIZER_SAMPLES);
    let tok = build_word_tokenizer(&words, max_text_len)
        .map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
    Ok((ds, tok, words.len() + 2))
}

/// Train the tiny preset on `data` into the run directory `out`, resuming when `out` holds a run
/// with the same configuration (see [`RunOptions`] for the progress bar, stopping after some
/// epochs and checkpoints inside epochs).
pub fn run_train(
    data: &Path,
    cfg: &TrainConfig,
    out: &Path,
    opts: &RunOptions,
) -> Result<TrainReport> {
    let (ds, tok, vocab_size) = open_training_set(data, cfg.encoders.max_text_len)?;
    let mut cfg = cfg.clone();
    cfg.encoders.vocab_size = vocab_size;
    cfg.validate("")?;
    let created = !out.exists();
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let lock = crate::run_dir::RunLock::take(out)?;
    let r = train_in(&ds, data, cfg, tok, out, opts);
    drop(lock);
    // A run that failed before its first checkpoint leaves no directory it created behind.
    if r.is_err() && created && !out.join("state.json").exists() {
        let _ = std::fs::remove_dir_all(out);
    }
    r
}

/// [`run_train`] once the configuration is checked and the run directory locked.
fn train_in(
    ds: &Arc<Dataset>,
    data: &Path,
    cfg: TrainConfig,
    tok: tokenizers::Tokenizer,
    out: &Path,
    opts: &RunOptions,
) -> Result<TrainReport> {
    if cfg.semantic_weight > 0.0 {
        let labels = ds
            .labels()
            .entries()
            .iter()
            .map(|e| e.index + 1)
            .max()
            .unwrap_or(0) as usize;
        if cfg.encoders.pixel_channels == 0 || cfg.encoders.semantic_classes < labels {
            bail!(
                "semantic_weight > 0 needs encoders.pixel_channels > 0 and encoders.semantic_classes >= {labels} (the label indices of {})",
                data.display()
            );
        }
    }
    let mut trainer = TinyTrainer::new(&cfg.model, &cfg.encoders, cfg.optim, cfg.seed)?;
    trainer.set_segmenter_only(cfg.segmenter_only)?;
    let resumed = resume_state(
        out,
        &cfg,
        |a, b| {
            *a == TrainConfig {
                epochs: a.epochs,
                budget_s: a.budget_s,
                ..b.clone()
            }
        },
        ds,
    )?;
    if let Some(r) = &resumed {
        trainer.load(&r.dir)?;
    } else if let Some(init) = &cfg.init_from {
        let file = if init.is_dir() {
            init.join("model.safetensors")
        } else {
            init.clone()
        };
        let (copied, total) = trainer
            .init_from(&file)
            .with_context(|| format!("init_from {}", file.display()))?;
        eprintln!(
            "warm start from {}: {copied} of {total} tensors copied",
            file.display()
        );
    }
    let hint_table = cfg
        .hint_file
        .as_deref()
        .map(|p| read_hint_table(p, cfg.goal_hint_cells))
        .transpose()?;
    let state = resumed.map(|r| r.state).unwrap_or_default();
    let settings = LoopSettings {
        epochs: cfg.epochs,
        batch_size: cfg.batch_size,
        lr: cfg.optim.lr,
        warmup_steps: cfg.warmup_steps,
        min_lr_ratio: cfg.min_lr_ratio,
        clip: cfg.clip,
        budget_s: cfg.budget_s,
        val_queries: (cfg.val_sampler.is_some() || cfg.val_queries.is_some()).then(|| {
            (
                cfg.val_sampler.unwrap_or(cfg.sampler),
                cfg.val_queries.unwrap_or(cfg.queries),
            )
        }),
        loader: LoaderConfig {
            image_size: cfg.image_size,
            queries: cfg.queries,
            sampler: cfg.sampler,
            seed: cfg.seed,
            shuffle: true,
            prefetch: cfg.batch_size * 2,
            workers: 1,
            goal_grid: if cfg.dense_goal_weight > 0.0 {
                cfg.cell_grid()
            } else if cfg.goal_weight > 0.0 {
                cfg.encoders.grid_size
            } else {
                0
            },
            goal_hint: cfg.goal_hint,
            goal_hint_cells: cfg.goal_hint_cells,
            hint_jitter: cfg.hint_jitter,
            hint_table,
            hint_table_share: cfg.hint_file_share,
            hint_table_hits_only: cfg.hint_file_hits_only,
            mirror: cfg.mirror,
            shift: cfg.shift,
            shift_rule: cfg.shift_rule,
            semantic_grid: if cfg.semantic_weight > 0.0 {
                cfg.cell_grid()
            } else {
                0
            },
        },
    };
    let mut preset = TinyPreset { cfg, tok, trainer };
    train_loop(ds, &settings, &mut preset, out, state, opts)
}

/// The hint table of `hint_file`, checked against the field's `goal_hint_cells` grid.
fn read_hint_table(path: &Path, cells: usize) -> Result<Arc<cofl_data::hint_table::HintTable>> {
    let table = cofl_data::hint_table::HintTable::read(path).context("hint_file")?;
    if table.side() != cells {
        bail!(
            "hint_file: {}: a {side}×{side} grid, but goal_hint_cells = {cells}",
            path.display(),
            side = table.side()
        );
    }
    eprintln!(
        "hint_file {}: {} recorded hints ({})",
        path.display(),
        table.len(),
        table.header().source
    );
    Ok(Arc::new(table))
}
