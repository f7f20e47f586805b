//! `naive`: a straight line from the start to the true goal (ignores the image).

use std::time::Instant;

use anyhow::Result;

use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "naive",
    help: "a straight line from the start to the true goal (ignores the image)",
    options: "",
    needs_checkpoint: false,
    default: true,
    build: |ctx| {
        Ok(Box::new(StraightLine {
            settings: ctx.settings,
        }))
    },
};

/// A straight line to the true goal.
pub struct StraightLine {
    /// Shared settings (`T`, the number of steps).
    pub settings: MethodSettings,
}

impl Method for StraightLine {
    fn name(&self) -> &str {
        "naive"
    }
    fn display_name(&self) -> &str {
        "Straight line (naive)"
    }
    fn is_rollout(&self) -> bool {
        false
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let (a, b) = (ep.start, ep.goal());
        let n = self.settings.rollout.steps.max(1);
        let trajectory = (0..=n)
            .map(|k| {
                let s = k as f64 / n as f64;
                [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]
            })
            .collect();
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}
