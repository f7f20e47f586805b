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
//! {"preset": "grounded", "grounder": "grounder", "hinted": "hinted", "threshold": 0.3, "cells": "all"}
//! ```
//!
//! `cells` chooses among the cells at or above the threshold ([`GoalCells`]): `all` of them (the
//! default), or only the 8-connected group of them that holds the most probability (`mass`), so
//! that a grounder torn between two instances paints one. `"mirror": true` averages the
//! grounder's distribution with the one it predicts on the view flipped left to right under the
//! mirrored instruction ([`cofl_annotate::instruction::mirror_text`]), flipped back: one more
//! grounder pass, and a prediction that is exactly mirror-equivariant. `"ensemble": ["g2", …]`
//! names more grounders whose goal distributions are averaged with the grounder's (one more
//! grounder pass each, mirrored too where `mirror` says so). `"fields": ["h2", …]` names more
//! hinted models whose fields are averaged with the hinted model's on the same painted view, and
//! `"field_mirror": true` averages every field with its field of the painted view flipped left to
//! right under the mirrored instruction, read back mirrored ([`ContextField::mirrored`]): one more
//! encoder pass and decoder call per field each ([`hinted_field`]). `"rollout"` names the
//! Euler time rule the pipeline was tuned with (`{"mode": "stabilized", "alpha": 1.0, "beta":
//! 0.1}`); `cofl eval`, `navigate`, `bench` and `demo` use it unless `--mode`, `--alpha` or
//! `--beta` say otherwise ([`super::rollout_for`]).

use std::any::Any;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;
use serde::Deserialize;

use cofl_geom::connected_components::{Connectivity, connected_components};
use cofl_model::cofl::ContextField;
use cofl_model::predictor::GoalOutputs;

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
    /// More grounders' directories (relative or absolute), whose goal distributions are
    /// averaged with the grounder's ([`predict_goal_ensemble`]).
    #[serde(default)]
    ensemble: Vec<PathBuf>,
    /// More hinted models' directories (relative or absolute), whose fields are averaged with
    /// the hinted model's ([`hinted_field`]).
    #[serde(default)]
    fields: Vec<PathBuf>,
    /// Average every field with its field of the mirrored painted view and instruction.
    #[serde(default)]
    field_mirror: bool,
    /// Cells whose probability is at least this fraction of the largest are painted.
    #[serde(default = "default_threshold")]
    threshold: f64,
    /// Which of the cells at or above the threshold are painted.
    #[serde(default)]
    cells: GoalCells,
    /// Average with the prediction on the mirrored view and instruction.
    #[serde(default)]
    mirror: bool,
    /// Weigh each cell by the probability that it shows open floor or the instructed category
    /// ([`gate_other_objects`]).
    #[serde(default)]
    gate: bool,
    /// The Euler time rule this pipeline was tuned with (read by
    /// [`super::configured_rule`]; the commands use it unless told another).
    #[serde(default)]
    #[allow(dead_code)]
    rollout: Option<cofl_rollout::TimeRule>,
}

/// Which of the cells at or above the painting threshold are painted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalCells {
    /// Every one.
    #[default]
    All,
    /// The 8-connected group of them with the largest summed probability (ties: the first in
    /// raster order).
    Mass,
}

/// How a predicted goal distribution becomes painted cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaintRule {
    /// Cells whose probability is at least this fraction of the largest are candidates.
    pub threshold: f64,
    /// Which candidates are painted.
    pub cells: GoalCells,
    /// Average the distribution with the grounder's on the view flipped left to right under the
    /// mirrored instruction, flipped back (see the module docs).
    pub mirror: bool,
    /// Weigh each cell's goal probability by the probability that it shows open floor or the
    /// instructed category, so that a grounder paints no other object ([`gate_other_objects`];
    /// needs a grounder with the target mask).
    pub gate: bool,
}

/// The default painting threshold (a fraction of the most likely cell's probability).
pub const DEFAULT_THRESHOLD: f64 = 0.3;

fn default_threshold() -> f64 {
    DEFAULT_THRESHOLD
}

/// The two stages, loaded.
pub struct GroundedModel {
    /// The grounder, then the ensemble's other members.
    grounders: Vec<Checkpoint>,
    /// The hinted model, then the other hinted models whose fields are averaged with its.
    hinted: Vec<Checkpoint>,
    /// Average every field with its mirror ([`hinted_field`]).
    field_mirror: bool,
    cells: usize,
    rule: PaintRule,
}

/// The cells to paint of a `side × side` goal distribution `p` (row-major): those whose
/// probability is at least `rule.threshold` times the largest, all of them or the most probable
/// 8-connected group of them (`rule.cells`).
pub fn painted_cells(p: &[f32], side: usize, rule: PaintRule) -> Vec<bool> {
    let max = p.iter().copied().fold(0.0f32, f32::max);
    let above: Vec<bool> = p
        .iter()
        .map(|&v| max > 0.0 && f64::from(v) >= rule.threshold * f64::from(max))
        .collect();
    if rule.cells == GoalCells::All || side == 0 || side * side != p.len() {
        return above;
    }
    let mask = ndarray::ArrayView2::from_shape((side, side), &above).expect("side² cells");
    let Ok(groups) = connected_components(&mask, Connectivity::Eight) else {
        return above;
    };
    let mut mass = vec![0.0f64; groups.components.len() + 1];
    for (l, &v) in groups.labels.iter().zip(p) {
        mass[*l as usize] += f64::from(v);
    }
    let best = (1..mass.len()).fold(
        0usize,
        |b, l| if b == 0 || mass[l] > mass[b] { l } else { b },
    );
    groups
        .labels
        .iter()
        .map(|&l| best != 0 && l as usize == best)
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

/// A goal the grounder predicted: its distribution over a `side × side` grid of cells
/// (row-major) and the cells the painting rule chose.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedGoal {
    /// Cells per side.
    pub side: usize,
    /// The goal distribution, `side²` probabilities.
    pub probs: Vec<f32>,
    /// The painted cells, `side²` flags.
    pub painted: Vec<bool>,
    /// The target mask the grounder read (`side²` values in [0, 1]: the probability that a cell
    /// shows the instructed category), for a grounder with one; a diagnostic of `cofl eval`.
    pub target: Option<Vec<f32>>,
    /// The instruction's category distribution over the semantic classes that made the mask
    /// (of the plain view's pass), for a grounder with a target mask; a diagnostic.
    pub category: Option<Vec<f32>>,
}

/// The goal the grounder of `grounder` predicts for `instruction` on `image`, on a `cells × cells`
/// grid (the hinted model's), with the cells `rule` paints.
pub fn predict_goal(
    grounder: &Checkpoint,
    image: &RgbImage,
    instruction: &str,
    cells: usize,
    rule: PaintRule,
) -> Result<PredictedGoal> {
    predict_goal_ensemble(
        std::slice::from_ref(grounder),
        image,
        instruction,
        cells,
        rule,
    )
}

/// The goal an ensemble of grounders predicts: the mean of their goal distributions (each
/// mirror-averaged first where `rule.mirror` says so) and of their target masks, with the cells
/// `rule` paints from the mean. The instruction's category is the first grounder's. One
/// grounder is [`predict_goal`].
pub fn predict_goal_ensemble(
    grounders: &[Checkpoint],
    image: &RgbImage,
    instruction: &str,
    cells: usize,
    rule: PaintRule,
) -> Result<PredictedGoal> {
    let Some((first, rest)) = grounders.split_first() else {
        bail!("a grounded pipeline needs at least one grounder");
    };
    let mut goal = grounder_goal(first, image, instruction, cells, rule)?;
    for g in rest {
        let other = grounder_goal(g, image, instruction, cells, rule)?;
        add_into(&mut goal.probs, &other.probs);
        // A mean of masks only where every grounder has one.
        goal.target = match (goal.target.take(), other.target) {
            (Some(mut t), Some(u)) => {
                add_into(&mut t, &u);
                Some(t)
            }
            _ => None,
        };
    }
    if !rest.is_empty() {
        let n = grounders.len() as f32;
        goal.probs.iter_mut().for_each(|v| *v /= n);
        if let Some(t) = goal.target.as_mut() {
            t.iter_mut().for_each(|v| *v /= n);
        }
    }
    goal.painted = painted_cells(&goal.probs, cells, rule);
    Ok(goal)
}

/// `a += b`, element by element.
fn add_into(a: &mut [f32], b: &[f32]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += *y;
    }
}

/// One grounder's goal distribution (gated if `rule.gate`, mirror-averaged if `rule.mirror`),
/// target mask and category on a `cells × cells` grid; `painted` is left empty for the caller.
fn grounder_goal(
    grounder: &Checkpoint,
    image: &RgbImage,
    instruction: &str,
    cells: usize,
    rule: PaintRule,
) -> Result<PredictedGoal> {
    let tiny = grounder.model::<TinyModel>().with_context(|| {
        format!(
            "{}: the grounder must be a tiny checkpoint",
            grounder.dir().display()
        )
    })?;
    let pass = |image: &RgbImage, text: &str| -> Result<Option<GoalOutputs>> {
        let Some(mut out) = tiny.goal_outputs(image, text)? else {
            return Ok(None);
        };
        if rule.gate {
            let (Some(target), Some((semantic, classes))) = (&out.target, &out.semantic) else {
                bail!(
                    "{}: the gate needs a grounder with the target mask",
                    grounder.dir().display()
                );
            };
            gate_other_objects(&mut out.probs, target, semantic, *classes, FLOOR_CLASS);
        }
        Ok(Some(out))
    };
    let Some(out) = pass(image, instruction)? else {
        bail!(
            "{}: the grounder has no pixel path (no dense goal logits)",
            grounder.dir().display()
        );
    };
    let (mut p, side, mut target, category) = (out.probs, out.side, out.target, out.category);
    if rule.mirror {
        let flipped = image::imageops::flip_horizontal(image);
        let text = cofl_annotate::instruction::mirror_text(instruction);
        if let Some(q) = pass(&flipped, &text)? {
            average_mirrored(&mut p, &q.probs, side);
            if let (Some(t), Some(u)) = (target.as_mut(), q.target.as_ref()) {
                average_mirrored(t, u, side);
            }
        }
    }
    if side != cells {
        bail!(
            "{}: predicts a {side}×{side} goal grid; the hinted model was trained with \
             goal_hint_cells = {cells}",
            grounder.dir().display()
        );
    }
    Ok(PredictedGoal {
        side,
        probs: p,
        painted: Vec::new(),
        target,
        category,
    })
}

/// The most hinted models a pipeline adds to the first (`fields`).
pub const MAX_FIELDS: usize = 7;

/// Open the other hinted models of a pipeline (`fields`): each a hinted tiny model on the same
/// `cells × cells` hint grid as the first, at most [`MAX_FIELDS`], or an error naming it.
pub fn open_fields<P: AsRef<Path>>(
    dirs: &[P],
    cells: usize,
    what: &str,
) -> Result<Vec<Checkpoint>> {
    if dirs.len() > MAX_FIELDS {
        bail!(
            "{what}: at most {MAX_FIELDS} more hinted models, not {}",
            dirs.len()
        );
    }
    dirs.iter()
        .map(|d| {
            let c = Checkpoint::open(d.as_ref()).with_context(|| what.to_string())?;
            let other = hint_cells(&c).with_context(|| what.to_string())?;
            if other != cells {
                bail!(
                    "{what}: {} paints a {other}×{other} hint grid, the first hinted model a \
                     {cells}×{cells} one",
                    c.dir().display()
                );
            }
            Ok(c)
        })
        .collect()
}

/// The field of the hinted models `hinted` on the `painted` view: the first's, or the mean of
/// all of theirs ([`ContextField::mean`]); with `mirror`, each also on the painted view flipped
/// left to right under the mirrored instruction, read back mirrored ([`ContextField::mirrored`]).
pub fn hinted_field<'c>(
    hinted: impl IntoIterator<Item = &'c Checkpoint>,
    painted: &RgbImage,
    instruction: &str,
    mirror: bool,
) -> Result<ContextField> {
    let flipped = mirror.then(|| {
        (
            image::imageops::flip_horizontal(painted),
            cofl_annotate::instruction::mirror_text(instruction),
        )
    });
    let mut fields = Vec::new();
    for h in hinted {
        fields.push(h.field(painted, instruction)?);
        if let Some((view, text)) = &flipped {
            fields.push(h.field(view, text)?.mirrored());
        }
    }
    if fields.len() == 1 {
        return Ok(fields.remove(0));
    }
    Ok(ContextField::mean(fields)?)
}

/// The semantic class of open floor in the grounders' label set (mpcat40's `floor`).
pub const FLOOR_CLASS: usize = cofl_data::render::LABEL_FLOOR as usize;

/// The gate: every cell's goal probability `p` times the probability that it shows open floor
/// (`semantic`'s column `floor`, cells × `classes` row-major) or the instructed category
/// (`target`, the target mask), at most 1, then renormalised (left as it is where every cell
/// weighs 0). A grounder whose distribution peaks on another object paints the floor or the
/// instructed object next to it instead, never that object.
pub fn gate_other_objects(
    p: &mut [f32],
    target: &[f32],
    semantic: &[f32],
    classes: usize,
    floor: usize,
) {
    if classes == 0 || floor >= classes || semantic.len() != p.len() * classes {
        return;
    }
    let gated: Vec<f32> = p
        .iter()
        .zip(target)
        .zip(semantic.chunks_exact(classes))
        .map(|((&v, &t), row)| v * (row[floor] + t).clamp(0.0, 1.0))
        .collect();
    let total: f32 = gated.iter().sum();
    if total > 0.0 && gated.len() == p.len() {
        for (v, g) in p.iter_mut().zip(gated) {
            *v = g / total;
        }
    }
}

/// `p = (p + q mirrored left to right) / 2` for two row-major `side × side` grids.
fn average_mirrored(p: &mut [f32], q: &[f32], side: usize) {
    for (k, v) in p.iter_mut().enumerate() {
        let (r, c) = (k / side, k % side);
        *v = (*v + q[r * side + (side - 1 - c)]) * 0.5;
    }
}

/// `image` with the painted cells of `goal` painted in.
pub fn paint_goal(image: &RgbImage, goal: &PredictedGoal) -> RgbImage {
    let mut painted = image.clone();
    cofl_data::hint::paint_cell_hint(&mut painted, &goal.painted, goal.side);
    painted
}

/// Check a painting threshold.
pub fn check_threshold(what: &str, t: f64) -> Result<()> {
    crate::limits::check_real(what, t, 1e-6, 1.0)
}

/// The most grounders an ensemble adds to the first.
pub const MAX_ENSEMBLE: usize = 7;

/// Open a grounder's checkpoint: a tiny one, or an error naming it.
pub fn open_grounder(dir: &Path) -> Result<Checkpoint> {
    let grounder = Checkpoint::open(dir)?;
    if grounder.model::<TinyModel>().is_none() {
        bail!(
            "{}: the grounder must be a tiny checkpoint",
            grounder.dir().display()
        );
    }
    Ok(grounder)
}

fn open_grounded(
    dir: &Path,
    cfg_path: &Path,
    value: serde_json::Value,
) -> Result<Box<dyn CheckpointModel>> {
    let cfg: GroundedConfig = serde_json::from_value(value)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    check_threshold(&format!("{}: threshold", cfg_path.display()), cfg.threshold)?;
    if cfg.ensemble.len() > MAX_ENSEMBLE {
        bail!(
            "{}: ensemble: at most {MAX_ENSEMBLE} more grounders, not {}",
            cfg_path.display(),
            cfg.ensemble.len()
        );
    }
    let first = Checkpoint::open(&dir.join(&cfg.hinted))?;
    let cells = hint_cells(&first)?;
    let more: Vec<PathBuf> = cfg.fields.iter().map(|f| dir.join(f)).collect();
    let mut hinted = vec![first];
    hinted.extend(open_fields(
        &more,
        cells,
        &format!("{}: fields", cfg_path.display()),
    )?);
    let grounders = std::iter::once(&cfg.grounder)
        .chain(&cfg.ensemble)
        .map(|g| open_grounder(&dir.join(g)))
        .collect::<Result<Vec<_>>>()?;
    Ok(Box::new(GroundedModel {
        grounders,
        hinted,
        field_mirror: cfg.field_mirror,
        cells,
        rule: PaintRule {
            threshold: cfg.threshold,
            cells: cfg.cells,
            mirror: cfg.mirror,
            gate: cfg.gate,
        },
    }))
}

impl GroundedModel {
    /// The goal the pipeline's grounder (or ensemble) predicts and paints for `instruction` on
    /// `image`, on the hinted model's cell grid, by the pipeline's painting rule.
    pub fn predict(&self, image: &RgbImage, instruction: &str) -> Result<PredictedGoal> {
        predict_goal_ensemble(&self.grounders, image, instruction, self.cells, self.rule)
    }

    /// The painting rule.
    pub fn rule(&self) -> PaintRule {
        self.rule
    }

    /// The field, and the goal the grounder predicted and painted for it.
    pub fn field_and_goal(
        &self,
        image: &RgbImage,
        instruction: &str,
    ) -> Result<(ContextField, PredictedGoal)> {
        let goal = self.predict(image, instruction)?;
        let field = hinted_field(
            &self.hinted,
            &paint_goal(image, &goal),
            instruction,
            self.field_mirror,
        )?;
        Ok((field, goal))
    }
}

impl CheckpointModel for GroundedModel {
    fn kind(&self) -> &'static str {
        KIND.name
    }
    fn param_count(&self) -> usize {
        self.grounders
            .iter()
            .map(Checkpoint::param_count)
            .sum::<usize>()
            + self
                .hinted
                .iter()
                .map(Checkpoint::param_count)
                .sum::<usize>()
    }
    fn head_param_count(&self) -> usize {
        self.grounders
            .iter()
            .map(Checkpoint::head_param_count)
            .sum::<usize>()
            + self
                .hinted
                .iter()
                .map(Checkpoint::head_param_count)
                .sum::<usize>()
    }
    fn field(&self, image: &RgbImage, instruction: &str) -> Result<ContextField> {
        Ok(self.field_and_goal(image, instruction)?.0)
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::{GoalCells, PaintRule, average_mirrored, gate_other_objects, painted_cells};

    fn rule(threshold: f64, cells: GoalCells) -> PaintRule {
        PaintRule {
            threshold,
            cells,
            mirror: false,
            gate: false,
        }
    }

    #[test]
    fn the_gate_weighs_cells_by_floor_or_target_and_renormalises() {
        // Three cells, two classes (0: an object, 1: floor): cell 0 is an object the target
        // mask does not mark, cell 1 floor, cell 2 the instructed object.
        let mut p = vec![0.5f32, 0.25, 0.25];
        let semantic = [1.0f32, 0.0, 0.0, 1.0, 0.5, 0.5];
        let target = [0.0f32, 0.0, 0.5];
        gate_other_objects(&mut p, &target, &semantic, 2, 1);
        // Weights 0, 1, min(0.5 + 0.5, 1) = 1.
        assert_eq!(p, vec![0.0, 0.5, 0.5]);
        // Every weight 0: left as it was.
        let mut q = vec![0.6f32, 0.4];
        gate_other_objects(&mut q, &[0.0, 0.0], &[1.0, 0.0, 1.0, 0.0], 2, 1);
        assert_eq!(q, vec![0.6, 0.4]);
        // A floor class outside the classes: nothing to gate by.
        gate_other_objects(&mut q, &[0.0, 0.0], &[1.0, 0.0, 1.0, 0.0], 2, 5);
        assert_eq!(q, vec![0.6, 0.4]);
    }

    #[test]
    fn the_mirrored_prediction_is_flipped_back_before_averaging() {
        // 2 × 3: the mirrored grid's column c is the view's column 2 − c.
        let mut p = vec![0.6f32, 0.0, 0.0, 0.0, 0.4, 0.0];
        let q = [0.0f32, 0.0, 0.2, 0.0, 0.8, 0.0];
        average_mirrored(&mut p, &q, 3);
        assert_eq!(p, vec![0.4, 0.0, 0.0, 0.0, 0.6, 0.0]);
    }

    #[test]
    fn cells_at_or_above_the_threshold_of_the_largest_are_painted() {
        let p = [0.1f32, 0.4, 0.2, 0.3];
        let all = |t| painted_cells(&p, 2, rule(t, GoalCells::All));
        assert_eq!(all(0.5), vec![false, true, true, true]);
        assert_eq!(all(1.0), vec![false, true, false, false]);
        assert_eq!(
            painted_cells(&[0.0; 4], 2, rule(0.3, GoalCells::All)),
            vec![false; 4]
        );
        assert_eq!(
            painted_cells(&[0.0; 4], 2, rule(0.3, GoalCells::Mass)),
            vec![false; 4]
        );
    }

    #[test]
    fn the_group_with_the_most_probability_is_kept_not_the_peak() {
        // 3 × 3: a single peak in the top-left corner (0.30) against a group of two cells on the
        // right (0.25 + 0.25 = 0.50), the middle column empty.
        let p = [0.30f32, 0.0, 0.25, 0.0, 0.0, 0.25, 0.05, 0.0, 0.0];
        let want = [false, false, true, false, false, true, false, false, false];
        assert_eq!(painted_cells(&p, 3, rule(0.5, GoalCells::Mass)), want);
        // Diagonal neighbours join a group (8-connectivity): the 0.05 cell is below threshold.
        let all = painted_cells(&p, 3, rule(0.5, GoalCells::All));
        assert_eq!(
            all,
            [true, false, true, false, false, true, false, false, false]
        );
        let q = [0.3f32, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.5];
        assert_eq!(
            painted_cells(&q, 3, rule(0.5, GoalCells::Mass)),
            [true, false, false, false, true, false, false, false, true]
        );
    }
}
