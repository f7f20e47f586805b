//! The flags of `cofl study` (the paper's ablations and sweeps, `cofl::study`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use cofl::limits::{MAX_GRID, MAX_STEPS, check_range};
use cofl::methods::MethodSettings;
use cofl::rollout::RolloutParams;
use cofl::study::{DEFAULT_LIMIT, StudyJob, StudyPreset, run_study};

#[derive(Debug, Args)]
pub(crate) struct StudyArgs {
    /// The study.
    #[arg(value_name = "NAME", long_help = cofl::study::studies_long_help())]
    name: String,
    /// Dataset directory: the training data of every variant and its validation episodes.
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// Output directory: table.md, study.json, plot.png (and runs/VARIANT of a training study).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Training budget of every variant (e.g. 90s, 30m, 2h), as `cofl train --budget`.
    #[arg(long, default_value = "30m", value_name = "TIME", value_parser = cofl::io::parse_duration)]
    budget: f64,
    /// Validation episodes, evenly spread over the split.
    #[arg(long, default_value_t = DEFAULT_LIMIT, value_name = "N")]
    limit: usize,
    /// The checkpoint of the studies that evaluate one: rollout-rule and grid-size (a CoFL
    /// checkpoint), dp-steps and rh-segments (a DP baseline's, e.g. models/dp-t-ddpm-tiny).
    #[arg(long, value_name = "RUN")]
    checkpoint: Option<PathBuf>,
    /// Base training configuration of a training study (TOML of TrainConfig; default: the tiny
    /// recipe, models/cofl-tiny/train.toml).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Variants trained at once (each at the same budget; 2 on a 2-core machine).
    #[arg(long, default_value_t = 1, value_name = "N")]
    jobs: usize,
    /// The preset a training study varies: tiny (the CPU recipe) or paper (the d = 768 head on
    /// frozen SigLIP 2 towers, --siglip; a GPU). --config is then a TOML of PaperTrainConfig.
    #[arg(long, value_enum, default_value_t = Preset::Tiny)]
    preset: Preset,
    /// SigLIP (2) checkpoint of --preset paper: a directory (config.json, model.safetensors,
    /// tokenizer.json) or a hub id such as google/siglip2-base-patch16-224 (HF cache, else
    /// download).
    #[arg(long, value_name = "DIR|ORG/NAME")]
    siglip: Option<PathBuf>,
    /// Query grid side g̃ of the evaluation (grid-size sweeps its own).
    #[arg(long, default_value_t = 100, value_name = "G")]
    grid: usize,
    /// Euler steps of the rollout.
    #[arg(long, default_value_t = 100, value_name = "T")]
    steps: usize,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

/// `--preset`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Preset {
    Tiny,
    Paper,
}

impl StudyArgs {
    /// Run `cofl study` and print its table.
    pub(crate) fn run(self) -> Result<()> {
        check_range("--grid", self.grid, 2, MAX_GRID)?;
        check_range("--steps", self.steps, 1, MAX_STEPS)?;
        let job = StudyJob {
            study: self.name,
            data: self.data,
            out: self.out,
            budget_s: self.budget,
            limit: self.limit,
            checkpoint: self.checkpoint,
            config: self.config,
            jobs: self.jobs,
            preset: match self.preset {
                Preset::Tiny => StudyPreset::Tiny,
                Preset::Paper => StudyPreset::Paper,
            },
            siglip: self.siglip,
            settings: MethodSettings {
                grid: self.grid,
                rollout: RolloutParams {
                    steps: self.steps,
                    ..RolloutParams::default()
                },
                ..MethodSettings::default()
            },
            progress: !self.quiet,
        };
        print!("{}", run_study(&job)?.summary_text());
        Ok(())
    }
}
