//! `cofl study NAME`: the paper's ablations and sweeps as one command. Every variant of a study
//! is trained (when the study trains) at the same wall-clock budget on the same data and
//! evaluated on the same validation episodes; the study writes `table.md`, `study.json` and
//! `plot.png` into `--out`, each atomically.
//!
//! Studies are registered in [`REGISTRY`], one family per file:
//!
//! | file | studies | trains |
//! |---|---|---|
//! | `training` | `fusion-depth`, `decoder-depth`, `width`, `query-self-attention`, `coverage` | yes: one tiny run per variant in `OUT/runs/VARIANT`, resumable |
//! | `rollout_rule` | `rollout-rule`: the time rule on a checkpoint's field and on the ground-truth field | no |
//! | `grid_size` | `grid-size`: the query grid g̃, accuracy and latency | no |
//! | `dp` | `dp-steps`, `rh-segments`: a DP checkpoint's sampler steps and pseudo receding horizon | no |
//!
//! A new study is a [`StudyEntry`] (name, help, whether it trains or needs `--checkpoint`, and
//! its `run` function returning a [`StudyTable`]) and one line of [`REGISTRY`]; the table,
//! JSON and plot are written by [`run_study`] for all of them.

mod dp;
mod grid_size;
mod inference;
mod plot;
mod rollout_rule;
mod training;

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::io::write_atomic;
use crate::methods::MethodSettings;

/// Default training budget per variant (`--budget`), seconds.
pub const DEFAULT_BUDGET_S: f64 = 30.0 * 60.0;
/// Default number of validation episodes (`--limit`).
pub const DEFAULT_LIMIT: usize = 300;

/// Everything `cofl study` needs.
#[derive(Debug, Clone)]
pub struct StudyJob {
    /// The study's name (see [`REGISTRY`]).
    pub study: String,
    /// Dataset directory (training and the validation episodes).
    pub data: PathBuf,
    /// Output directory: `table.md`, `study.json`, `plot.png` (and `runs/` for training studies).
    pub out: PathBuf,
    /// Training budget per variant, seconds (training studies).
    pub budget_s: f64,
    /// Validation episodes, evenly spaced over the split.
    pub limit: usize,
    /// The checkpoint of the studies that evaluate one (`rollout-rule`, `grid-size`).
    pub checkpoint: Option<PathBuf>,
    /// Base training configuration of the training studies (TOML of `TrainConfig`; default: the
    /// tiny recipe, `models/cofl-tiny/train.toml`).
    pub config: Option<PathBuf>,
    /// Variants trained at once.
    pub jobs: usize,
    /// The preset the training studies vary: the tiny CoFL (default) or the paper's head on
    /// frozen SigLIP 2 towers (`siglip`, a GPU).
    pub preset: StudyPreset,
    /// The SigLIP (2) checkpoint of `StudyPreset::Paper`: a directory or a hub id.
    pub siglip: Option<PathBuf>,
    /// Query grid and rollout of the evaluation (the paper's ablations: g̃ = 100, 100 steps).
    pub settings: MethodSettings,
    /// Draw progress bars.
    pub progress: bool,
}

/// The preset a training study trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum StudyPreset {
    /// The tiny CoFL (`models/cofl-tiny/train.toml`, a CPU).
    #[default]
    Tiny,
    /// The paper's head on frozen SigLIP 2 towers (`PaperTrainConfig`, a GPU).
    Paper,
}

/// One column of a study's table.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Column {
    /// Key in each row's `values` (and in `study.json`).
    pub key: &'static str,
    /// Header in `table.md`.
    pub header: &'static str,
    /// Decimals printed.
    pub digits: usize,
}

/// One variant's row.
#[derive(Debug, Clone, Serialize)]
pub struct StudyRow {
    /// The variant's name.
    pub variant: String,
    /// The line it belongs to in the plot.
    pub series: String,
    /// Its position on the plot's x axis (non-finite: not plotted).
    pub x: f64,
    /// Its numbers by column key (`None`: does not apply).
    pub values: BTreeMap<String, Option<f64>>,
}

/// One panel of the plot: a metric against the rows' x.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Panel {
    /// The column key.
    pub key: &'static str,
    /// Panel title.
    pub title: &'static str,
}

/// What a study produced.
#[derive(Debug, Clone, Serialize)]
pub struct StudyTable {
    /// One line saying what was compared.
    pub title: String,
    /// Table columns, in order.
    pub columns: Vec<Column>,
    /// One row per variant.
    pub rows: Vec<StudyRow>,
    /// The paper's rows for the same settings (Markdown lines of a table), if it has numbers.
    pub paper: Vec<String>,
    /// Notes printed under the table (what the numbers mean, how they were made).
    pub notes: Vec<String>,
    /// The x axis label of the plot.
    pub x_label: String,
    /// Plot panels.
    pub panels: Vec<Panel>,
}

/// A registered study.
#[derive(Debug, Clone, Copy)]
pub struct StudyEntry {
    /// `cofl study NAME`.
    pub name: &'static str,
    /// One line of help.
    pub help: &'static str,
    /// Whether it trains (uses `--budget`, `--config`, `--jobs`).
    pub trains: bool,
    /// Whether it needs `--checkpoint`.
    pub needs_checkpoint: bool,
    /// Runs the study (training, evaluation) and returns its table.
    pub run: fn(&StudyJob) -> Result<StudyTable>,
}

/// Every study, in `--help` order.
pub const REGISTRY: &[StudyEntry] = &[
    training::FUSION_DEPTH,
    training::DECODER_DEPTH,
    training::WIDTH,
    training::QUERY_SELF_ATTENTION,
    training::COVERAGE,
    rollout_rule::ENTRY,
    grid_size::ENTRY,
    dp::STEPS,
    dp::SEGMENTS,
];

/// `cofl study --help`'s list of studies.
pub fn studies_long_help() -> String {
    let mut text = String::from("The study to run. Registered:");
    for e in REGISTRY {
        let what = match (e.trains, e.needs_checkpoint) {
            (true, _) => " (trains every variant for --budget)",
            (false, true) => " (no training; needs --checkpoint)",
            (false, false) => " (no training)",
        };
        text.push_str(&format!("\n  {:<21} {}{what}", e.name, e.help));
    }
    text
}

/// What [`run_study`] reports.
#[derive(Debug, Clone)]
pub struct StudyReport {
    /// The table.
    pub table: StudyTable,
    /// `table.md`'s text.
    pub markdown: String,
    /// The files written.
    pub files: Vec<PathBuf>,
}

impl StudyReport {
    /// What `cofl study` prints: the table and the files written.
    pub fn summary_text(&self) -> String {
        let mut text = self.markdown.clone();
        for f in &self.files {
            text.push_str(&format!("wrote {}\n", f.display()));
        }
        text
    }
}

/// Run the study of `job` and write its files.
pub fn run_study(job: &StudyJob) -> Result<StudyReport> {
    let Some(entry) = REGISTRY.iter().find(|e| e.name == job.study) else {
        let names: Vec<&str> = REGISTRY.iter().map(|e| e.name).collect();
        bail!(
            "unknown study {:?} (expected one of {})",
            job.study,
            names.join(", ")
        );
    };
    crate::limits::check_range("--limit", job.limit, 1, usize::MAX)?;
    crate::limits::check_range("--jobs", job.jobs, 1, crate::limits::MAX_STUDY_JOBS)?;
    crate::eval_job::check_grid(job.settings.grid)?;
    anyhow::ensure!(
        job.budget_s.is_finite() && job.budget_s > 0.0,
        "--budget must be positive"
    );
    if entry.needs_checkpoint && job.checkpoint.is_none() {
        bail!("study {} needs --checkpoint RUN", entry.name);
    }
    if !entry.trains {
        for (flag, given) in [
            ("--config", job.config.is_some()),
            ("--jobs", job.jobs > 1),
            ("--preset", job.preset != StudyPreset::Tiny),
            ("--siglip", job.siglip.is_some()),
        ] {
            anyhow::ensure!(
                !given,
                "{flag} applies only to the training studies, not {}",
                entry.name
            );
        }
    } else {
        match job.preset {
            StudyPreset::Tiny => anyhow::ensure!(
                job.siglip.is_none(),
                "--siglip applies only to --preset paper"
            ),
            StudyPreset::Paper => anyhow::ensure!(
                job.siglip.is_some(),
                "--preset paper needs --siglip DIR|ORG/NAME (a Hugging Face SigLIP 2 checkpoint directory or hub id)"
            ),
        }
        anyhow::ensure!(
            job.checkpoint.is_none(),
            "--checkpoint applies only to the studies that evaluate one (rollout-rule, grid-size, dp-steps, rh-segments), not {} (it trains its own)",
            entry.name
        );
    }
    crate::io::check_output("--out", &job.out, true)?;
    // The checkpoint is opened (and its config.json checked) before --out is created.
    if let Some(ck) = &job.checkpoint {
        crate::checkpoint::Checkpoint::open(ck)?;
    }
    let created = !job.out.exists();
    std::fs::create_dir_all(&job.out)
        .with_context(|| format!("{}: cannot create (--out)", job.out.display()))?;
    let table = match (entry.run)(job).with_context(|| format!("study {}", entry.name)) {
        Ok(t) => t,
        Err(e) => {
            // What this invocation created and left empty goes (a training study's runs that
            // hold checkpoints stay, to be resumed).
            if created {
                remove_empty_dirs(&job.out);
            }
            return Err(e);
        }
    };
    let markdown = to_markdown(entry.name, &table);
    let doc = serde_json::json!({
        "study": entry.name,
        "data": job.data.display().to_string(),
        "checkpoint": job.checkpoint.as_ref().map(|p| p.display().to_string()),
        "budget_s": entry.trains.then_some(job.budget_s),
        "limit": job.limit,
        "grid": job.settings.grid,
        "steps": job.settings.rollout.steps,
        "table": table,
    });
    let files = [
        job.out.join("table.md"),
        job.out.join("study.json"),
        job.out.join("plot.png"),
    ];
    write_atomic(&files[0], markdown.as_bytes())?;
    write_atomic(&files[1], serde_json::to_string_pretty(&doc)?.as_bytes())?;
    crate::io::write_png(&files[2], &plot::draw_study(entry.name, &table)?)?;
    Ok(StudyReport {
        table,
        markdown,
        files: files.to_vec(),
    })
}

/// Remove `dir` and every directory under it that holds nothing but empty directories.
fn remove_empty_dirs(dir: &std::path::Path) {
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                remove_empty_dirs(&e.path());
            }
        }
    }
    let _ = std::fs::remove_dir(dir);
}

/// A number with `digits` decimals, `--` for none or non-finite.
fn cell(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        _ => "--".into(),
    }
}

/// `table.md`: the title, the table of rows, the paper's rows and the notes.
pub fn to_markdown(name: &str, t: &StudyTable) -> String {
    let mut s = format!("## Study `{name}`\n\n{}\n\n| variant |", t.title);
    for c in &t.columns {
        s.push_str(&format!(" {} |", c.header));
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|".repeat(t.columns.len()));
    s.push('\n');
    for r in &t.rows {
        s.push_str(&format!("| {} |", r.variant));
        for c in &t.columns {
            let v = r.values.get(c.key).copied().flatten();
            s.push_str(&format!(" {} |", cell(v, c.digits)));
        }
        s.push('\n');
    }
    if !t.paper.is_empty() {
        s.push_str("\nThe paper, same settings (its d = 768 model on SigLIP 2 features):\n\n");
        for l in &t.paper {
            s.push_str(l);
            s.push('\n');
        }
    }
    if !t.notes.is_empty() {
        s.push('\n');
        for n in &t.notes {
            s.push_str(&format!("- {n}\n"));
        }
    }
    s
}
