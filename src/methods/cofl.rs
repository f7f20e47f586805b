//! `cofl`: the trained CoFL model — context once, a lazy `g̃ × g̃` query grid, Euler rollout.

use std::time::Instant;

use cofl_model::predictor::on_pool;

use anyhow::Result;
use cofl_rollout::{DenseGrid, FlowField, lazy_rollout};

use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};
use crate::checkpoint::Checkpoint;
use crate::checkpoint::grounded::{GroundedModel, PredictedGoal};

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "cofl",
    help: "the trained CoFL model of --checkpoint (lazy query grid, Euler rollout)",
    options: "",
    needs_checkpoint: true,
    default: true,
    build: |ctx| {
        let checkpoint = ctx
            .checkpoint
            .ok_or_else(|| anyhow::anyhow!("method cofl needs --checkpoint"))?;
        Ok(Box::new(CoflMethod::new(checkpoint, ctx.settings)))
    },
};

/// The trained model.
pub struct CoflMethod<'a> {
    checkpoint: &'a Checkpoint,
    settings: MethodSettings,
    /// The goal a grounded checkpoint predicted in the last episode.
    last_goal: Option<PredictedGoal>,
}

impl<'a> CoflMethod<'a> {
    /// CoFL from `checkpoint`.
    pub fn new(checkpoint: &'a Checkpoint, settings: MethodSettings) -> Self {
        Self {
            checkpoint,
            settings,
            last_goal: None,
        }
    }
}

impl Method for CoflMethod<'_> {
    fn name(&self) -> &str {
        "cofl"
    }
    fn display_name(&self) -> &str {
        "CoFL (ours)"
    }
    fn head_params(&self) -> Option<usize> {
        Some(self.checkpoint.head_param_count())
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        self.last_goal = None;
        let (checkpoint, settings) = (&self.checkpoint, &self.settings);
        // One hand-over to rayon's pool for the whole trajectory (see `on_pool`).
        let (out, goal) = on_pool(|| -> Result<_> {
            if let Some(grounded) = checkpoint.model::<GroundedModel>() {
                let (field, goal) = grounded.field_and_goal(&ep.image, &ep.instruction)?;
                return Ok((roll_out_field(field, ep, settings, t)?, Some(goal)));
            }
            let field = checkpoint.field(&ep.image, &ep.instruction)?;
            Ok((roll_out_field(field, ep, settings, t)?, None))
        })?;
        self.last_goal = goal;
        Ok(out)
    }
    fn predicted_goal(&self) -> Option<&PredictedGoal> {
        self.last_goal.as_ref()
    }
}

/// Roll a learned `field` out from the episode's start through the lazy query grid, then sample
/// it densely for AE and ME; the latency counts from `started` to the trajectory (the dense
/// sampling is metrics, not navigation).
pub(super) fn roll_out_field<F: FlowField>(
    field: F,
    ep: &Episode,
    settings: &MethodSettings,
    started: Instant,
) -> Result<MethodOutput> {
    let mut r = lazy_rollout(
        field,
        &[ep.start],
        settings.grid,
        settings.halo,
        &settings.rollout,
    )?;
    let latency_ms = started.elapsed().as_secs_f64() * 1e3;
    let dense = DenseGrid::new(&mut r.field, settings.grid)?;
    Ok(MethodOutput {
        trajectory: r.trajectories.get(0).to_vec(),
        field: Some(dense.to_raster()),
        latency_ms,
        evaluated_nodes: Some(r.evaluated_nodes),
    })
}
