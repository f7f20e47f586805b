//! `cofl demo`: on a fresh machine, without downloads — synthesise a few scenes the shipped model
//! never saw, load the shipped tiny checkpoint (or, with `--train`, train one from scratch on a
//! freshly synthesised training set), evaluate every method, print the table and write the
//! gallery.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};

use cofl_data::dataset::{Shard, SynthConfig};
use cofl_data::loader::Split;
use cofl_rollout::RolloutParams;

use crate::checkpoint::{shipped_checkpoint_dir, tiny_checkpoint_dir};

/// Peak learning rate of `cofl demo --train` (the from-scratch recipe of
/// `models/cofl-tiny/train.toml`).
pub const SCRATCH_PEAK_LR: f64 = 1e-3;
use crate::data_job::run_synth;
use crate::eval_job::{EvalJob, EvalReport, run_eval};
use crate::methods::{MethodSettings, default_method_names};
use crate::train_job::{RunOptions, TrainConfig, run_train};

/// Seed of the demo's evaluation scenes (never used for training data).
pub const DEMO_SEED: u64 = 4_242_001;
/// Seed of the `--train` training scenes.
pub const DEMO_TRAIN_SEED: u64 = 4_242_002;

/// Settings of the demo.
#[derive(Debug, Clone)]
pub struct DemoJob {
    /// Output directory (data, run, table, gallery).
    pub out: PathBuf,
    /// Train from scratch instead of loading the shipped checkpoint.
    pub train: bool,
    /// Evaluation scenes.
    pub scenes: usize,
    /// Episodes evaluated.
    pub episodes: usize,
    /// Training scenes for `--train`.
    pub train_scenes: usize,
    /// Training epochs for `--train`.
    pub train_epochs: usize,
    /// Checkpoint to evaluate when not training (default: the shipped one).
    pub checkpoint: Option<PathBuf>,
    /// Progress bars.
    pub progress: bool,
}

impl Default for DemoJob {
    fn default() -> Self {
        Self {
            out: PathBuf::from("cofl-demo"),
            train: false,
            scenes: 8,
            episodes: 240,
            train_scenes: 40,
            train_epochs: 1,
            checkpoint: None,
            progress: true,
        }
    }
}

/// What the demo did.
pub struct DemoReport {
    /// The evaluation.
    pub eval: EvalReport,
    /// The checkpoint evaluated.
    pub checkpoint: PathBuf,
    /// Seconds per stage: synthesis, training (0 without `--train`), evaluation.
    pub seconds: [f64; 3],
}

impl DemoReport {
    /// What `cofl demo` prints after running `job`: the table, a line per method, the stage
    /// times and the files written (newline-terminated lines).
    pub fn summary_text(&self, job: &DemoJob) -> String {
        let mut text = self.eval.table.to_markdown();
        let mut line = |l: String| {
            text.push_str(&l);
            text.push('\n');
        };
        for (name, s) in &self.eval.summaries {
            line(format!(
                "{name}: FGE {:.3}, CR {:.3}, {:.0}% of episodes within 0.1 of the goal; {}",
                s.fge,
                s.cr,
                100.0 * s.success_01,
                s.outcome_line()
            ));
        }
        line(format!(
            "checkpoint {}; synthesis {:.0} s, training {:.0} s, evaluation {:.0} s",
            self.checkpoint.display(),
            self.seconds[0],
            self.seconds[1],
            self.seconds[2]
        ));
        if let Some(p) = &self.eval.gallery {
            line(format!(
                "wrote {} (rows: episodes; columns: ground truth, CoFL, ground-truth rollout, straight line, oracle planner; white = reference, orange = method)",
                p.display()
            ));
        }
        line(format!("wrote {}", job.out.join("table.md").display()));
        text
    }
}

fn synth_into(dir: &Path, scenes: usize, seed: u64, progress: bool) -> Result<()> {
    let cfg = SynthConfig {
        scenes,
        seed,
        val_fraction: 0.0,
        ..SynthConfig::default()
    };
    run_synth(dir, &cfg, Shard::ALL, progress)?;
    Ok(())
}

/// Run the demo.
pub fn run_demo(job: &DemoJob) -> Result<DemoReport> {
    // demo's own flags are checked before anything is synthesised or created.
    use crate::limits::{MAX_DEMO_EPISODES, MAX_DEMO_SCENES, check_range};
    check_range("--scenes", job.scenes, 1, MAX_DEMO_SCENES)?;
    check_range("--episodes", job.episodes, 1, MAX_DEMO_EPISODES)?;
    crate::io::check_output("--out", &job.out, true)?;
    // The checkpoint is checked before anything is synthesised or written.
    if !job.train {
        let dir = job
            .checkpoint
            .clone()
            .unwrap_or_else(shipped_checkpoint_dir);
        crate::checkpoint::Checkpoint::open(&dir)?;
    }
    std::fs::create_dir_all(&job.out)
        .with_context(|| format!("{}: cannot create (--out)", job.out.display()))?;
    let t0 = Instant::now();
    let data = job.out.join("unseen-scenes");
    synth_into(&data, job.scenes, DEMO_SEED, job.progress)?;
    let t1 = Instant::now();
    let checkpoint = if job.train {
        let train_data = job.out.join("train-scenes");
        let cfg = SynthConfig {
            scenes: job.train_scenes,
            seed: DEMO_TRAIN_SEED,
            val_fraction: 0.1,
            ..SynthConfig::default()
        };
        run_synth(&train_data, &cfg, Shard::ALL, job.progress)?;
        let shipped: TrainConfig = {
            let p = tiny_checkpoint_dir().join("config.json");
            std::fs::read_to_string(&p)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or_default()
        };
        // From scratch with the shipped architecture and the from-scratch recipe's peak rate: the
        // shipped weights were continued from an earlier run (warm start, lower rate, a
        // wall-clock budget), none of which applies here.
        let tc = TrainConfig {
            epochs: job.train_epochs,
            budget_s: None,
            init_from: None,
            optim: cofl_model::optim::AdamWConfig {
                lr: SCRATCH_PEAK_LR,
                ..shipped.optim
            },
            ..shipped
        };
        let run = job.out.join("run");
        run_train(&train_data, &tc, &run, &RunOptions::new(job.progress, None))?;
        run
    } else {
        job.checkpoint
            .clone()
            .unwrap_or_else(shipped_checkpoint_dir)
    };
    let t2 = Instant::now();
    let eval = run_eval(
        &EvalJob {
            data: data.clone(),
            split: Split::All,
            checkpoint: Some(checkpoint.clone()),
            methods: default_method_names()
                .iter()
                .map(|s| s.to_string())
                .collect(),
            // The checkpoint's own time rule, as `cofl eval` without rule flags.
            settings: MethodSettings {
                rollout: crate::checkpoint::rollout_for(
                    RolloutParams::default(),
                    false,
                    Some(&checkpoint),
                )?,
                ..MethodSettings::default()
            },
            method_options: Default::default(),
            limit: Some(job.episodes),
            json: Some(job.out.join("eval.json")),
            episodes: Some(job.out.join("episodes.jsonl")),
            out: Some(job.out.clone()),
            gallery_rows: 6,
            goal_hint: false,
        },
        job.progress,
    )?;
    let t3 = Instant::now();
    Ok(DemoReport {
        eval,
        checkpoint,
        seconds: [
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t3 - t2).as_secs_f64(),
        ],
    })
}
