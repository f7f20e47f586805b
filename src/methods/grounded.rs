//! `cofl-grounded`: the two-stage grounded pipeline. A goal grounder (a tiny checkpoint with a
//! goal grounder, `cofl_model::cofl::ground`) predicts the goal's cells from the view and the
//! instruction; they are painted into the view as a cell hint (`cofl_data::hint::paint_cell_hint`)
//! and the hinted model of `--checkpoint` (trained with `goal_hint = true`, `goal_hint_cells` =
//! the grounder's grid) turns the painted view into the field. Unlike `cofl --goal-hint`, nothing
//! here reads the annotation: it is a method, not a diagnostic. It takes any two checkpoints (a
//! study row); a shipped pipeline is one checkpoint of kind `grounded`
//! ([`crate::checkpoint::grounded`]), which the plain `cofl` method runs.

use std::path::PathBuf;
use std::time::Instant;

use cofl_model::predictor::on_pool;

use anyhow::{Context, Result};
use serde::Deserialize;

use super::cofl::roll_out_field;
use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};
use crate::checkpoint::Checkpoint;
use crate::checkpoint::grounded::{
    DEFAULT_THRESHOLD, GoalCells, MAX_ENSEMBLE, PaintRule, PredictedGoal, check_threshold,
    hint_cells, hinted_field, open_fields, open_grounder, paint_goal, predict_goal_ensemble,
};

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "cofl-grounded",
    help: "two stages: the goal grounder of grounder=DIR predicts the goal cells, painted into \
           the view of the hinted model of --checkpoint",
    options: "grounder=DIR (a tiny checkpoint with a goal grounder; required), threshold=0.3 \
              (cells whose probability is at least this fraction of the largest are painted), cells=all \
              (all of those, or mass: only their 8-connected group of largest probability), mirror=false \
              (true: also ground the view flipped left to right under the mirrored instruction and \
              average), gate=false (true: weigh each cell by the probability that it shows open \
              floor or the instructed category, so that no other object is painted), ensemble= (more grounders' directories, separated by `;`, whose goal \
              distributions are averaged with grounder's), fields= (more hinted models' directories, separated \
              by `;`, whose fields on the same painted view are averaged with --checkpoint's), \
              field_mirror=false (true: average every field with its field of the mirrored painted \
              view and instruction)",
    needs_checkpoint: true,
    default: false,
    build: |ctx| {
        let hinted = ctx
            .checkpoint
            .ok_or_else(|| anyhow::anyhow!("method cofl-grounded needs --checkpoint"))?;
        let opts: GroundedOptions = ctx.options("cofl-grounded")?;
        Ok(Box::new(Grounded::new(hinted, ctx.settings, &opts)?))
    },
};

/// Options of `cofl-grounded`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundedOptions {
    /// The goal grounder's checkpoint directory.
    pub grounder: PathBuf,
    /// Cells whose probability is at least this fraction of the most likely cell's are painted.
    #[serde(default = "default_threshold")]
    pub threshold: f64,
    /// Which of the cells at or above the threshold are painted.
    #[serde(default)]
    pub cells: GoalCells,
    /// Average the grounder's prediction with its prediction on the mirrored view and
    /// instruction (one more grounder pass).
    #[serde(default)]
    pub mirror: bool,
    /// Weigh each cell's goal probability by the probability that it shows open floor or the
    /// instructed category (needs a grounder with the target mask).
    #[serde(default)]
    pub gate: bool,
    /// More grounders' directories, separated by `;`, whose goal distributions are averaged with
    /// the grounder's (empty: none).
    #[serde(default)]
    pub ensemble: String,
    /// More hinted models' directories, separated by `;`, whose fields are averaged with the
    /// hinted model's (empty: none).
    #[serde(default)]
    pub fields: String,
    /// Average every field with its field of the mirrored painted view and instruction.
    #[serde(default)]
    pub field_mirror: bool,
}

fn default_threshold() -> f64 {
    DEFAULT_THRESHOLD
}

/// The pipeline: the grounder's checkpoint and the hinted model.
pub struct Grounded<'a> {
    hinted: &'a Checkpoint,
    /// The other hinted models whose fields are averaged with `hinted`'s.
    more_fields: Vec<Checkpoint>,
    field_mirror: bool,
    /// The grounder, then the ensemble's other members.
    grounders: Vec<Checkpoint>,
    cells: usize,
    rule: PaintRule,
    settings: MethodSettings,
    last_goal: Option<PredictedGoal>,
}

impl<'a> Grounded<'a> {
    /// The pipeline of the hinted model `hinted` and the grounder named in `opts`.
    pub fn new(
        hinted: &'a Checkpoint,
        settings: MethodSettings,
        opts: &GroundedOptions,
    ) -> Result<Self> {
        check_threshold("--method-opt cofl-grounded.threshold", opts.threshold)?;
        let cells = hint_cells(hinted)?;
        let mut grounders = vec![open_grounder(&opts.grounder).with_context(|| {
            format!(
                "--method-opt cofl-grounded.grounder={}",
                opts.grounder.display()
            )
        })?];
        let more: Vec<&str> = opts.ensemble.split(';').filter(|d| !d.is_empty()).collect();
        if more.len() > MAX_ENSEMBLE {
            anyhow::bail!(
                "--method-opt cofl-grounded.ensemble: at most {MAX_ENSEMBLE} more grounders, not {}",
                more.len()
            );
        }
        for dir in more {
            grounders.push(
                open_grounder(std::path::Path::new(dir))
                    .context("--method-opt cofl-grounded.ensemble")?,
            );
        }
        let dirs: Vec<&str> = opts.fields.split(';').filter(|d| !d.is_empty()).collect();
        let more_fields = open_fields(&dirs, cells, "--method-opt cofl-grounded.fields")?;
        Ok(Self {
            hinted,
            more_fields,
            field_mirror: opts.field_mirror,
            grounders,
            cells,
            rule: PaintRule {
                threshold: opts.threshold,
                cells: opts.cells,
                mirror: opts.mirror,
                gate: opts.gate,
            },
            settings,
            last_goal: None,
        })
    }
}

impl Method for Grounded<'_> {
    fn name(&self) -> &str {
        "cofl-grounded"
    }
    fn display_name(&self) -> &str {
        "CoFL, grounded (two stages)"
    }
    fn head_params(&self) -> Option<usize> {
        let grounders: usize = self
            .grounders
            .iter()
            .map(Checkpoint::head_param_count)
            .sum();
        let fields: usize = self
            .more_fields
            .iter()
            .map(Checkpoint::head_param_count)
            .sum();
        Some(self.hinted.head_param_count() + fields + grounders)
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        self.last_goal = None;
        // One hand-over to rayon's pool for the whole trajectory (see `on_pool`).
        let (goal, out) = on_pool(|| -> Result<_> {
            let goal = predict_goal_ensemble(
                &self.grounders,
                &ep.image,
                &ep.instruction,
                self.cells,
                self.rule,
            )?;
            let field = hinted_field(
                std::iter::once(self.hinted).chain(&self.more_fields),
                &paint_goal(&ep.image, &goal),
                &ep.instruction,
                self.field_mirror,
            )?;
            let out = roll_out_field(field, ep, &self.settings, t)?;
            Ok((goal, out))
        })?;
        self.last_goal = Some(goal);
        Ok(out)
    }
    fn predicted_goal(&self) -> Option<&PredictedGoal> {
        self.last_goal.as_ref()
    }
}
