//! `rollout-rule`: the time rule of the Euler rollout (the paper's "Rollout Parameterization"
//! ablation) — the stabilized inverse-time rule over an (α, β) grid, plain inverse time and unit
//! speed — on one trained checkpoint's field and on the ground-truth field of the same episodes.
//! No training: each episode's field is decoded once on the `g̃ × g̃` grid (the trajectories are
//! those of the lazy grid, which interpolates the same nodes) and rolled out with every rule.

use std::collections::BTreeMap;

use anyhow::{Context, Result};

use cofl_rollout::{
    DEFAULT_ALPHA, DEFAULT_BETA, DenseGrid, RasterField, RolloutParams, TimeRule, rollout,
};

use super::inference::{Scores, for_each_val_episode, summary_values};
use super::{Column, Panel, StudyEntry, StudyJob, StudyRow, StudyTable};
use crate::checkpoint::Checkpoint;

/// The registry line.
pub(super) const ENTRY: StudyEntry = StudyEntry {
    name: "rollout-rule",
    help: "stabilized inverse-time rule over an (alpha, beta) grid vs plain inverse time vs unit speed, on the checkpoint's field and the ground-truth field",
    trains: false,
    needs_checkpoint: true,
    run,
};

/// α of the stabilized rule's grid.
pub const ALPHAS: [f64; 4] = [0.5, 1.0, 2.0, 4.0];
/// β of the stabilized rule's grid.
pub const BETAS: [f64; 5] = [0.005, 0.01, 0.02, 0.05, 0.1];

/// A rule, its row name, its plot series and x.
struct Rule {
    rule: TimeRule,
    name: String,
    series: String,
    x: f64,
}

fn rules() -> Vec<Rule> {
    let mut v = Vec::new();
    for alpha in ALPHAS {
        for beta in BETAS {
            let default = alpha == DEFAULT_ALPHA && beta == DEFAULT_BETA;
            v.push(Rule {
                rule: TimeRule::Stabilized { alpha, beta },
                name: format!(
                    "stabilized α={alpha}, β={beta}{}",
                    if default { " (default)" } else { "" }
                ),
                series: format!("α = {alpha}"),
                x: beta,
            });
        }
    }
    for (rule, name) in [
        (TimeRule::InverseTime, "no stabilizer v/(1−t)"),
        (TimeRule::UnitSpeed, "unit speed v/‖v‖"),
    ] {
        v.push(Rule {
            rule,
            name: name.into(),
            series: name.into(),
            x: f64::NAN,
        });
    }
    v
}

/// The paper's Table "Ablation of rollout parameterization" (its trained model, g̃ = 100,
/// 100 steps).
const PAPER: &[&str] = &[
    "| variant (paper) | FGE | CR | Curv | PLR |",
    "|---|---:|---:|---:|---:|",
    "| stabilized v/((1−t)+β·t^α) | 0.13 | 0.22 | 0.11 | 0.87 |",
    "| no stabilizer v/(1−t) | 0.75 | 1.00 | 0.18 | 4.57 |",
    "| unit speed v/‖v‖ | 0.12 | 0.57 | 1.68 | 3.70 |",
];

fn run(job: &StudyJob) -> Result<StudyTable> {
    let dir = job.checkpoint.as_deref().context("needs --checkpoint")?;
    let checkpoint = Checkpoint::open(dir)?;
    let rules = rules();
    let g = job.settings.grid;
    let mut scores = Scores::default();
    let episodes = for_each_val_episode(&job.data, job.limit, job.progress, |ep| {
        let mut field = checkpoint.field(&ep.image, &ep.instruction)?;
        let mut learned = DenseGrid::new(&mut field, g)?;
        let mut truth = RasterField::new(ep.annotation.flow.view())?;
        for (i, r) in rules.iter().enumerate() {
            let params = RolloutParams {
                steps: job.settings.rollout.steps,
                rule: r.rule,
            };
            let t = rollout(&mut learned, &[ep.start], &params)?;
            scores.add(&format!("cofl/{i}"), ep, t.get(0), None)?;
            let t = rollout(&mut truth, &[ep.start], &params)?;
            scores.add(&format!("gt/{i}"), ep, t.get(0), None)?;
        }
        Ok(())
    })?;
    let rows = rules
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut values: BTreeMap<String, Option<f64>> =
                summary_values(&scores.summary(&format!("cofl/{i}")), "");
            values.extend(summary_values(&scores.summary(&format!("gt/{i}")), "gt_"));
            StudyRow {
                variant: r.name.clone(),
                series: r.series.clone(),
                x: r.x,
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
            "The rollout's time rule on the field of {} and on the ground-truth field, {episodes} validation episodes of {}, g̃ = {g}, {} Euler steps.",
            dir.display(),
            job.data.display(),
            job.settings.rollout.steps
        ),
        columns: vec![
            col("fge", "FGE", 3),
            col("success", "FGE ≤ 0.1", 2),
            col("cr", "CR", 3),
            col("curv", "Curv", 3),
            col("plr", "PLR", 2),
            col("gt_fge", "GT field FGE", 3),
            col("gt_success", "GT FGE ≤ 0.1", 2),
            col("gt_cr", "GT CR", 3),
            col("gt_curv", "GT Curv", 3),
            col("gt_plr", "GT PLR", 2),
        ],
        rows,
        paper: PAPER.iter().map(|s| s.to_string()).collect(),
        notes: vec![
            "FGE, CR, Curv and PLR as Appendix B defines them (means over the episodes; PLR over those where it is defined); the first five columns roll out the checkpoint's field, the GT columns the annotated field of the same episodes.".into(),
        ],
        x_label: "β of the stabilized rule (one line per α)".into(),
        panels: vec![
            Panel {
                key: "fge",
                title: "FGE, checkpoint's field",
            },
            Panel {
                key: "cr",
                title: "CR, checkpoint's field",
            },
            Panel {
                key: "gt_fge",
                title: "FGE, ground-truth field",
            },
            Panel {
                key: "gt_cr",
                title: "CR, ground-truth field",
            },
        ],
    })
}
