//! `cofl train --preset dp-c-ddpm|dp-t-ddpm|dp-c-flow`: the Diffusion-Policy baselines trained by
//! the shared loop of [`crate::train_job`] (same loader, run directory, resume, `best/`, log and
//! curves as the CoFL trainer). The targets are each sample's reference trajectory resampled by
//! arc length to `T + 1` points (x0 first) and differenced, divided by `s_Δ`, the median step
//! length over the whole training split, computed once when the run starts and stored in the
//! run's `config.json`.

use std::path::Path;

use anyhow::{Context, Result};

use cofl_data::loader::{Dataset, Example, LoaderConfig, Split};
use cofl_model::dp::schedule::{median_step, normalized_displacements};
use cofl_model::dp::trainer::{DpBatch, DpTrainer};
use cofl_model::tiny_trainer::StepStats;
use cofl_model::tokenizer::encode;

use crate::io::write_atomic;
use crate::presets::DpTrainConfig;
use crate::train_job::{LoopSettings, Preset, RunOptions, TrainReport, resume_state, train_loop};

/// The target waypoints of a sample: `start` followed by its reference trajectory, resampled
/// by arc length to `n` points (the start first).
pub fn target_waypoints(
    start: [f64; 2],
    trajectory: &[[f32; 2]],
    n: usize,
) -> Result<Vec<[f64; 2]>> {
    let p: Vec<[f64; 2]> = std::iter::once(start)
        .chain(
            trajectory
                .iter()
                .map(|q| [f64::from(q[0]), f64::from(q[1])]),
        )
        .collect();
    Ok(cofl_geom::polyline::resample_by_arc_length(&p, n)?)
}

/// `s_Δ` of `ds`'s training split: the median step length of every reference trajectory
/// resampled to `horizon + 1` points.
pub fn dataset_s_delta(ds: &Dataset, horizon: usize) -> Result<f64> {
    let mut steps = Vec::new();
    for rec in ds.split(Split::Train) {
        let w = target_waypoints(rec.start, &rec.trajectory, horizon + 1)
            .with_context(|| format!("sample {}: trajectory", rec.id))?;
        steps.extend(
            w.windows(2)
                .map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1])),
        );
    }
    median_step(&mut steps).ok_or_else(|| {
        anyhow::anyhow!("the training split has no trajectory steps of positive length (s_Δ)")
    })
}

/// The host batch of `examples`: pixels, tokens, starts and normalised displacements.
pub fn dp_batch(
    examples: &[Example],
    tok: &tokenizers::Tokenizer,
    horizon: usize,
    s_delta: f64,
) -> Result<DpBatch> {
    let b = examples.len();
    let s = examples[0].image.width() as usize;
    let mut pixels = Vec::with_capacity(b * 3 * s * s);
    let (mut ids, mut mask) = (Vec::new(), Vec::new());
    let (mut starts, mut displacements) = (Vec::new(), Vec::new());
    for e in examples {
        let raw = e.image.as_raw();
        for c in 0..3 {
            pixels.extend((0..s * s).map(|i| (f32::from(raw[3 * i + c]) / 255.0 - 0.5) / 0.5));
        }
        let (i, m) = encode(tok, &e.instruction).map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
        ids.extend(i);
        mask.extend(m.into_iter().map(|v| v as f32));
        starts.extend([e.start[0] as f32, e.start[1] as f32]);
        let w = target_waypoints(e.start, &e.trajectory, horizon + 1)
            .with_context(|| format!("sample {}: trajectory", e.id))?;
        displacements.extend(
            normalized_displacements(&w, s_delta)
                .into_iter()
                .flat_map(|d| [d[0] as f32, d[1] as f32]),
        );
    }
    Ok(DpBatch {
        batch: b,
        size: s,
        pixels,
        text_len: ids.len() / b,
        ids,
        mask,
        starts,
        displacements,
    })
}

struct DpPreset {
    cfg: DpTrainConfig,
    s_delta: f64,
    tok: tokenizers::Tokenizer,
    trainer: DpTrainer,
    val_draw: u64,
}

impl Preset for DpPreset {
    fn step(&mut self, examples: &[Example], lr: f64, clip: f64) -> Result<StepStats> {
        self.val_draw = 0;
        let b = dp_batch(examples, &self.tok, self.cfg.dp.horizon, self.s_delta)?;
        let (loss, grad_norm) = self.trainer.train_step(&b, lr, clip)?;
        Ok(stats(loss, grad_norm))
    }
    fn eval(&mut self, examples: &[Example]) -> Result<StepStats> {
        // The validation batches of every epoch draw the same noise, in order.
        let b = dp_batch(examples, &self.tok, self.cfg.dp.horizon, self.s_delta)?;
        let loss = self.trainer.eval(&b, self.val_draw)?;
        self.val_draw += 1;
        Ok(stats(loss, 0.0))
    }
    fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        write_atomic(
            &dir.join("config.json"),
            serde_json::to_string_pretty(&self.cfg)?.as_bytes(),
        )?;
        let tok_json = self
            .tok
            .to_string(true)
            .map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
        write_atomic(&dir.join("tokenizer.json"), tok_json.as_bytes())?;
        Ok(self.trainer.save(dir, with_optimizer)?)
    }
    fn param_count(&self) -> usize {
        self.trainer.param_count()
    }
}

/// The loss in the `loss` column of the log (the DP loss has no direction or magnitude parts).
fn stats(loss: f64, grad_norm: f64) -> StepStats {
    StepStats {
        loss,
        loss_dir: 0.0,
        loss_mag: 0.0,
        grad_norm,
        loss_goal: 0.0,
        loss_dense_goal: 0.0,
        loss_semantic: 0.0,
        loss_target: 0.0,
    }
}

/// Train (or resume) a DP baseline on `data` into the run directory `out`.
pub fn run_train_dp(
    data: &Path,
    cfg: &DpTrainConfig,
    out: &Path,
    opts: &RunOptions,
) -> Result<TrainReport> {
    let (ds, tok, vocab_size) =
        crate::train_job::open_training_set(data, cfg.encoders.max_text_len)?;
    let mut cfg = cfg.clone();
    cfg.encoders.vocab_size = vocab_size;
    let s_delta =
        dataset_s_delta(&ds, cfg.dp.horizon).with_context(|| format!("{}: s_Δ", data.display()))?;
    cfg.s_delta = Some(s_delta);
    cfg.validate("")?;
    let created = !out.exists();
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let lock = crate::run_dir::RunLock::take(out)?;
    let r = (|| {
        let mut trainer = DpTrainer::new(&cfg.dp, &cfg.model, &cfg.encoders, cfg.optim, cfg.seed)?;
        let resumed = resume_state(
            out,
            &cfg,
            |a: &DpTrainConfig, b| {
                *a == DpTrainConfig {
                    epochs: a.epochs,
                    budget_s: a.budget_s,
                    ..b.clone()
                }
            },
            &ds,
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
        trainer.freeze_encoders(cfg.freeze_encoders);
        let state = resumed.map(|r| r.state).unwrap_or_default();
        let settings = LoopSettings {
            epochs: cfg.epochs,
            batch_size: cfg.batch_size,
            lr: cfg.optim.lr,
            warmup_steps: cfg.warmup_steps,
            min_lr_ratio: cfg.min_lr_ratio,
            clip: cfg.clip,
            budget_s: cfg.budget_s,
            val_queries: None,
            loader: LoaderConfig {
                image_size: cfg.image_size,
                queries: 0,
                seed: cfg.seed,
                shuffle: true,
                prefetch: cfg.batch_size * 2,
                ..LoaderConfig::default()
            },
        };
        let mut preset = DpPreset {
            cfg: cfg.clone(),
            s_delta,
            tok,
            trainer,
            val_draw: 0,
        };
        train_loop(&ds, &settings, &mut preset, out, state, opts)
    })();
    drop(lock);
    if r.is_err() && created && !out.join("state.json").exists() {
        let _ = std::fs::remove_dir_all(out);
    }
    r
}
