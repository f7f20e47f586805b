//! `cofl data hints`: record the cells a grounded pipeline's grounder paints for every sample of
//! a dataset split (`cofl_data::hint_table`), so that its field can be trained on the hints it
//! will be given (`hint_file` of a training configuration).
//!
//! Each sample's view is read at the dataset's resolution and grounded exactly as `cofl eval`
//! grounds it (the pipeline's grounder or ensemble, gate and painting rule). With `score`, each
//! sample is also annotated and the recorded hints are scored against the true goal
//! ([`crate::eval_grounding::score`]): how often the grounder's top cell is a goal cell on the
//! split it may have been trained on.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use rayon::prelude::*;

use cofl_data::hint_table::HintTable;
use cofl_data::loader::{Dataset, Split};

use crate::checkpoint::Checkpoint;
use crate::checkpoint::grounded::{GroundedModel, PredictedGoal};

/// Most samples one run records (the table's own limit).
pub const MAX_SAMPLES: usize = cofl_data::hint_table::MAX_ENTRIES;

/// What to record.
#[derive(Debug, Clone)]
pub struct HintsJob {
    /// Dataset directory.
    pub data: PathBuf,
    /// A grounded pipeline (`models/cofl-grounded`).
    pub checkpoint: PathBuf,
    /// Which samples.
    pub split: Split,
    /// Record at most this many samples, evenly spread over the split (`None`: all).
    pub limit: Option<usize>,
    /// The table to write (atomically).
    pub out: PathBuf,
    /// Score every recorded hint against the annotated goal (annotates each sample).
    pub score: bool,
    /// Show a progress bar.
    pub progress: bool,
}

/// What a run recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct HintsReport {
    /// Samples recorded.
    pub samples: usize,
    /// Mean painted cells per sample.
    pub mean_painted: f64,
    /// With `score`: the share of samples whose top cell is a goal cell, and the mean precision
    /// and recall of the painted cells.
    pub scored: Option<(f64, f64, f64)>,
    /// Wall-clock seconds.
    pub seconds: f64,
}

impl HintsReport {
    /// The one-line summary `cofl data hints` prints.
    pub fn summary_line(&self, out: &Path) -> String {
        let mut line = format!(
            "wrote {}: {} hints, {:.1} cells painted on average, {:.0} s",
            out.display(),
            self.samples,
            self.mean_painted,
            self.seconds
        );
        if let Some((hit, p, r)) = self.scored {
            line.push_str(&format!(
                "; top cell on the goal {:.1} %, painted precision {p:.3}, recall {r:.3}",
                100.0 * hit
            ));
        }
        line
    }
}

/// Record the hints of `job` and write the table.
pub fn run_hints(job: &HintsJob) -> Result<HintsReport> {
    let started = std::time::Instant::now();
    let ds = Dataset::open(&job.data).with_context(|| format!("--data {}", job.data.display()))?;
    let ck = Checkpoint::open(&job.checkpoint)
        .with_context(|| format!("--checkpoint {}", job.checkpoint.display()))?;
    let Some(pipeline) = ck.model::<GroundedModel>() else {
        bail!(
            "--checkpoint {}: a {} checkpoint, not a grounded pipeline",
            job.checkpoint.display(),
            ck.preset()
        );
    };
    let all = ds.split(job.split);
    if all.is_empty() {
        bail!(
            "--data {}: no samples in the {:?} split",
            job.data.display(),
            job.split
        );
    }
    let n = job.limit.unwrap_or(all.len()).min(all.len());
    if n == 0 || n > MAX_SAMPLES {
        bail!("--limit: 1 to {MAX_SAMPLES} samples, not {n}");
    }
    // Evenly spread, as `cofl eval --limit` picks episodes.
    let chosen: Vec<_> = (0..n).map(|i| all[i * all.len() / n]).collect();
    let pb = if job.progress {
        indicatif::ProgressBar::new(n as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let done = AtomicUsize::new(0);
    let results: Vec<(
        String,
        PredictedGoal,
        Option<crate::eval_grounding::GroundingScore>,
    )> = chosen
        .par_iter()
        .map(|rec| {
            let image = ds.image(rec)?;
            let goal = pipeline
                .predict(&image, &rec.instruction)
                .with_context(|| format!("{}: grounding", rec.id))?;
            let score = if job.score {
                let semantic = ds.semantic(rec)?;
                let a = cofl_annotate::annotate(
                    &semantic.view(),
                    ds.labels(),
                    &rec.target,
                    ds.annotate_params(),
                )
                .with_context(|| format!("{}: annotating", rec.id))?;
                Some(crate::eval_grounding::score(&goal, &a.goal))
            } else {
                None
            };
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if d % 64 == 0 || d == n {
                pb.set_position(d as u64);
            }
            Ok((rec.id.clone(), goal, score))
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let side = results[0].1.side;
    let rule = pipeline.rule();
    let mut table = HintTable::new(
        side,
        format!(
            "{} (threshold {}, cells {:?}, gate {}, mirror {})",
            job.checkpoint.display(),
            rule.threshold,
            rule.cells,
            rule.gate,
            rule.mirror
        ),
    )?;
    let mut painted = 0usize;
    let (mut hits, mut precision, mut recall) = (0usize, 0.0f64, 0.0f64);
    for (id, goal, score) in &results {
        let top = goal
            .probs
            .iter()
            .enumerate()
            .fold(0, |b, (k, &v)| if v > goal.probs[b] { k } else { b });
        table.insert(id, top, &goal.painted)?;
        painted += goal.painted.iter().filter(|&&p| p).count();
        if let Some(s) = score {
            hits += usize::from(s.top1_hit);
            precision += s.precision.unwrap_or(0.0);
            recall += s.recall.unwrap_or(0.0);
        }
    }
    table
        .write(&job.out)
        .with_context(|| format!("--out {}", job.out.display()))?;
    let m = results.len() as f64;
    Ok(HintsReport {
        samples: results.len(),
        mean_painted: painted as f64 / m,
        scored: job
            .score
            .then(|| (hits as f64 / m, precision / m, recall / m)),
        seconds: started.elapsed().as_secs_f64(),
    })
}
