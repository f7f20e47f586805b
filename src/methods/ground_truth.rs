//! `gt`: the annotated field `V*` rolled out with the same rule (the upper bound of any learned
//! field).

use std::time::Instant;

use anyhow::Result;
use cofl_rollout::{RasterField, rollout};

use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "gt",
    help: "the ground-truth field rolled out with the same rule (upper bound)",
    options: "",
    needs_checkpoint: false,
    default: true,
    build: |ctx| {
        Ok(Box::new(GroundTruth {
            settings: ctx.settings,
        }))
    },
};

/// The annotated field rolled out (upper bound).
pub struct GroundTruth {
    /// Shared settings (the rollout rule).
    pub settings: MethodSettings,
}

impl Method for GroundTruth {
    fn name(&self) -> &str {
        "gt"
    }
    fn display_name(&self) -> &str {
        "Ground-truth field"
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let mut field = RasterField::new(ep.annotation.flow.view())?;
        let traj = rollout(&mut field, &[ep.start], &self.settings.rollout)?;
        Ok(MethodOutput {
            trajectory: traj.get(0).to_vec(),
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}
