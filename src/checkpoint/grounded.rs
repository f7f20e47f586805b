//! Checkpoints of the grounded pipeline (`"preset": "grounded"`): two tiny checkpoints in one
//! directory. The goal grounder (`grounder/`, a tiny checkpoint with a goal grounder,
//! `cofl_model::cofl::ground`) predicts the distribution of the goal over its stride-4 cells from
//! the view and the instruction; the cells whose probability is at least `threshold` times the
//! largest are painted into the view (`cofl_data::hint::paint_cell_hint`); the hinted model
//! (`hinted/`, trained with `goal_hint = true` and `goal_hint_cells` equal to the grounder's grid)
//! turns the painted view into the field. To every user of a checkpoint (`cofl navigate`, `cofl
//! eval --methods cofl`, `cofl demo`, `cofl bench`) it is one model: `field(image, instruction)`.
//!
//! ```json
//! {"preset": "grounded", "grounder": "grounder", "hinted": "hinted", "threshold": 0.3}
//! ```

use std::any::Any;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;
use serde::Deserialize;

use cofl_model::cofl::ContextField;

use super::tiny::TinyModel;
use super::{Checkpoint, CheckpointKind, CheckpointModel};

/// The registry line.
pub(super) const KIND: CheckpointKind = CheckpointKind {
    name: "grounded",
    weights: false,
    open: open_grounded,
};

/// `config.json` of a grounded checkpoint.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct GroundedConfig {
    /// Always `"grounded"`.
    #[allow(dead_code)]
    preset: String,
    /// The grounder's directory, relative to the checkpoint (or absolute).
    grounder: PathBuf,
    /// The hinted model's directory, relative to the checkpoint (or absolute).
    hinted: PathBuf,
    /// Cells whose probability is at least this fraction of the largest are painted.
    #[serde(default = "default_threshold")]
    threshold: f64,
}

/// The default painting threshold (a fraction of the most likely cell's probability).
pub const DEFAULT_THRESHOLD: f64 = 0.3;

fn default_threshold() -> f64 {
    DEFAULT_THRESHOLD
}

/// The two stages, loaded.
pub struct GroundedModel {
    grounder: Checkpoint,
    hinted: Checkpoint,
    cells: usize,
    threshold: f64,
}

/// The cells to paint: those whose probability is at least `threshold` times the largest.
pub fn painted_cells(p: &[f32], threshold: f64) -> Vec<bool> {
    let max = p.iter().copied().fold(0.0f32, f32::max);
    p.iter()
        .map(|&v| max > 0.0 && f64::from(v) >= threshold * f64::from(max))
        .collect()
}

/// The grid of the hinted model's cell hints (`goal_hint_cells`), or an error naming it.
pub fn hint_cells(hinted: &Checkpoint) -> Result<usize> {
    match hinted.tiny_config() {
        Some(c) if c.goal_hint && c.goal_hint_cells > 0 => Ok(c.goal_hint_cells),
        _ => bail!(
            "{}: the second stage must be a tiny model trained with goal_hint = true and \
             goal_hint_cells > 0",
            hinted.dir().display()
        ),
    }
}

/// `image` with the goal the grounder of `grounder` predicts for `instruction` painted in, as a
/// cell hint of a `cells × cells` grid (the hinted model's).
pub fn paint_predicted_goal(
    grounder: &Checkpoint,
    image: &RgbImage,
    instruction: &str,
    cells: usize,
    threshold: f64,
) -> Result<RgbImage> {
    let tiny = grounder.model::<TinyModel>().with_context(|| {
        format!(
            "{}: the grounder must be a tiny checkpoint",
            grounder.dir().display()
        )
    })?;
    let Some((p, side)) = tiny.goal_distribution(image, instruction)? else {
        bail!(
            "{}: the grounder has no pixel path (no dense goal logits)",
            grounder.dir().display()
        );
    };
    if side != cells {
        bail!(
            "{}: predicts a {side}×{side} goal grid; the hinted model was trained with \
             goal_hint_cells = {cells}",
            grounder.dir().display()
        );
    }
    let mut painted = image.clone();
    cofl_data::hint::paint_cell_hint(&mut painted, &painted_cells(&p, threshold), side);
    Ok(painted)
}

/// Check a painting threshold.
pub fn check_threshold(what: &str, t: f64) -> Result<()> {
    crate::limits::check_real(what, t, 1e-6, 1.0)
}

fn open_grounded(
    dir: &Path,
    cfg_path: &Path,
    value: serde_json::Value,
) -> Result<Box<dyn CheckpointModel>> {
    let cfg: GroundedConfig = serde_json::from_value(value)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    check_threshold(&format!("{}: threshold", cfg_path.display()), cfg.threshold)?;
    let grounder = Checkpoint::open(&dir.join(&cfg.grounder))?;
    let hinted = Checkpoint::open(&dir.join(&cfg.hinted))?;
    let cells = hint_cells(&hinted)?;
    if grounder.model::<TinyModel>().is_none() {
        bail!(
            "{}: the grounder must be a tiny checkpoint",
            grounder.dir().display()
        );
    }
    Ok(Box::new(GroundedModel {
        grounder,
        hinted,
        cells,
        threshold: cfg.threshold,
    }))
}

impl CheckpointModel for GroundedModel {
    fn kind(&self) -> &'static str {
        KIND.name
    }
    fn param_count(&self) -> usize {
        self.grounder.param_count() + self.hinted.param_count()
    }
    fn head_param_count(&self) -> usize {
        self.grounder.head_param_count() + self.hinted.head_param_count()
    }
    fn field(&self, image: &RgbImage, instruction: &str) -> Result<ContextField> {
        let painted = paint_predicted_goal(
            &self.grounder,
            image,
            instruction,
            self.cells,
            self.threshold,
        )?;
        self.hinted.field(&painted, instruction)
    }
    fn as_any(&self) -> &dyn Any {
        self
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
