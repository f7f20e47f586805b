//! `grid-size`: the query grid g̃ ∈ {50, 75, …, 200} of one checkpoint — accuracy (FGE, CR,
//! Curv, PLR) and latency of (I, ℓ, x₀) → τ, the paper's Fig. 5 / Fig. 6 for CoFL. No training:
//! every episode is navigated once per grid, the grids interleaved episode by episode so that
//! they share the machine's load alike; the latency is `cofl eval`'s (context, lazy grid, 100
//! Euler steps).

use std::time::Instant;

use anyhow::{Context, Result};

use cofl_rollout::{RolloutParams, lazy_rollout};

use super::inference::{Scores, for_each_val_episode, summary_values};
use super::{Column, Panel, StudyEntry, StudyJob, StudyRow, StudyTable};
use crate::checkpoint::Checkpoint;

/// The registry line.
pub(super) const ENTRY: StudyEntry = StudyEntry {
    name: "grid-size",
    help: "the query grid g̃ in {50, 75, ..., 200} of the checkpoint: accuracy and latency (the paper's Fig. 5)",
    trains: false,
    needs_checkpoint: true,
    run,
};

/// The paper's grid sides.
pub const GRIDS: [usize; 7] = [50, 75, 100, 125, 150, 175, 200];

fn run(job: &StudyJob) -> Result<StudyTable> {
    let dir = job.checkpoint.as_deref().context("needs --checkpoint")?;
    let checkpoint = Checkpoint::open(dir)?;
    // The checkpoint's own time rule when it names one, as `cofl eval` uses it.
    let params: RolloutParams =
        crate::checkpoint::rollout_for(job.settings.rollout, false, Some(dir))?;
    let mut scores = Scores::default();
    let mut nodes = [0usize; GRIDS.len()];
    let episodes = for_each_val_episode(&job.data, job.limit, job.progress, |ep| {
        for (i, &g) in GRIDS.iter().enumerate() {
            let t = Instant::now();
            let field = checkpoint.field(&ep.image, &ep.instruction)?;
            let r = lazy_rollout(field, &[ep.start], g, job.settings.halo, &params)?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            nodes[i] += r.evaluated_nodes;
            scores.add(&format!("g{g}"), ep, r.trajectories.get(0), Some(ms))?;
        }
        Ok(())
    })?;
    let rows = GRIDS
        .iter()
        .zip(nodes)
        .map(|(&g, n)| {
            let mut values = summary_values(&scores.summary(&format!("g{g}")), "");
            values.insert("nodes".into(), Some(n as f64 / episodes.max(1) as f64));
            StudyRow {
                variant: format!("g̃ = {g}"),
                series: "CoFL (lazy grid)".into(),
                x: g as f64,
                values,
            }
        })
        .collect();
    let col = |key, header, digits| Column {
        key,
        header,
        digits,
    };
    Ok(StudyTable {
        title: format!(
            "The query grid g̃ of {}, {episodes} validation episodes of {}, {} Euler steps ({}).",
            dir.display(),
            job.data.display(),
            params.steps,
            params.rule
        ),
        columns: vec![
            col("fge", "FGE", 3),
            col("success", "FGE ≤ 0.1", 2),
            col("cr", "CR", 3),
            col("curv", "Curv", 3),
            col("plr", "PLR", 2),
            col("latency_ms", "latency (ms)", 1),
            col("nodes", "nodes decoded", 0),
        ],
        rows,
        paper: vec![
            "The paper gives this sweep as a figure (Fig. 5, no numbers): latency grows with g̃ while FGE and CR change only marginally; finer grids raise Curv and PLR and may raise CR slightly (thinner effective clearance).".into(),
        ],
        notes: vec![
            "Latency: mean wall-clock per episode from the view and instruction to the trajectory (context, lazy query grid, rollout) on this machine, measured with the grids interleaved episode by episode; nodes decoded: mean lazy-grid nodes per episode.".into(),
        ],
        x_label: "query grid side g̃".into(),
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
