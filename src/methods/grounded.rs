//! `cofl-grounded`: the two-stage grounded pipeline. A goal grounder (a tiny checkpoint with a
//! goal grounder, `cofl_model::cofl::ground`) predicts the goal's cells from the view and the
//! instruction; they are painted into the view as a cell hint (`cofl_data::hint::paint_cell_hint`)
//! and the hinted model of `--checkpoint` (trained with `goal_hint = true`, `goal_hint_cells` =
//! the grounder's grid) turns the painted view into the field. Unlike `cofl --goal-hint`, nothing
//! here reads the annotation: it is a method, not a diagnostic.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use super::cofl::roll_out_field;
use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};
use crate::checkpoint::Checkpoint;
use crate::checkpoint::tiny::TinyModel;

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "cofl-grounded",
    help: "two stages: the goal grounder of grounder=DIR predicts the goal cells, painted into \
           the view of the hinted model of --checkpoint",
    options: "grounder=DIR (a tiny checkpoint with a goal grounder; required), threshold=0.3 \
              (cells whose probability is at least this fraction of the largest are painted)",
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
}

fn default_threshold() -> f64 {
    0.3
}

/// The pipeline: the grounder's checkpoint and the hinted model.
pub struct Grounded<'a> {
    hinted: &'a Checkpoint,
    grounder: Checkpoint,
    cells: usize,
    threshold: f64,
    settings: MethodSettings,
}

impl<'a> Grounded<'a> {
    /// The pipeline of the hinted model `hinted` and the grounder named in `opts`.
    pub fn new(
        hinted: &'a Checkpoint,
        settings: MethodSettings,
        opts: &GroundedOptions,
    ) -> Result<Self> {
        if !(opts.threshold.is_finite() && opts.threshold > 0.0 && opts.threshold <= 1.0) {
            bail!(
                "--method-opt cofl-grounded.threshold={}: expected a number in (0, 1]",
                opts.threshold
            );
        }
        let cells = match hinted.tiny_config() {
            Some(c) if c.goal_hint && c.goal_hint_cells > 0 => c.goal_hint_cells,
            _ => bail!(
                "{}: method cofl-grounded needs a model trained with goal_hint = true and \
                 goal_hint_cells > 0",
                hinted.dir().display()
            ),
        };
        let grounder = Checkpoint::open(&opts.grounder).with_context(|| {
            format!(
                "--method-opt cofl-grounded.grounder={}",
                opts.grounder.display()
            )
        })?;
        if grounder.model::<TinyModel>().is_none() {
            bail!(
                "{}: the grounder must be a tiny checkpoint",
                opts.grounder.display()
            );
        }
        Ok(Self {
            hinted,
            grounder,
            cells,
            threshold: opts.threshold,
            settings,
        })
    }
}

/// The cells to paint: those whose probability is at least `threshold` times the largest.
pub fn painted_cells(p: &[f32], threshold: f64) -> Vec<bool> {
    let max = p.iter().copied().fold(0.0f32, f32::max);
    p.iter()
        .map(|&v| max > 0.0 && f64::from(v) >= threshold * f64::from(max))
        .collect()
}

impl Method for Grounded<'_> {
    fn name(&self) -> &str {
        "cofl-grounded"
    }
    fn display_name(&self) -> &str {
        "CoFL, grounded (two stages)"
    }
    fn head_params(&self) -> Option<usize> {
        Some(self.hinted.head_param_count())
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let tiny = self
            .grounder
            .model::<TinyModel>()
            .context("the grounder is a tiny checkpoint")?;
        let Some((p, side)) = tiny.goal_distribution(&ep.image, &ep.instruction)? else {
            bail!(
                "{}: the grounder has no pixel path (no dense goal logits)",
                self.grounder.dir().display()
            );
        };
        if side != self.cells {
            bail!(
                "the grounder predicts a {side}×{side} goal grid; {} was trained with \
                 goal_hint_cells = {}",
                self.hinted.dir().display(),
                self.cells
            );
        }
        let mut image = ep.image.clone();
        cofl_data::hint::paint_cell_hint(&mut image, &painted_cells(&p, self.threshold), side);
        let field = self.hinted.field(&image, &ep.instruction)?;
        roll_out_field(field, ep, &self.settings, t)
    }
}

#[cfg(test)]
mod tests {
    use super::painted_cells;

    #[test]
    fn cells_at_or_above_the_threshold_of_the_largest_are_painted() {
        let p = [0.1f32, 0.4, 0.2, 0.3];
        assert_eq!(painted_cells(&p, 0.5), vec![false, true, true, true]);
        assert_eq!(painted_cells(&p, 1.0), vec![false, true, false, false]);
        assert_eq!(painted_cells(&[0.0; 3], 0.3), vec![false; 3]);
    }
}
