//! `vlm-planner`: the paper's VLM+Planner baseline (appendix "Details of Baseline
//! Implementations"). A vision–language model behind an OpenAI-compatible endpoint returns the
//! target object (centre, box, the side asked for) and the obstacle boxes as JSON; the goal is
//! `δ` beyond the requested side of the target box (the box becomes an obstacle too), or its
//! centre when no side is asked for; the planner of `planner` (the same code: G = 128, inflation
//! `r`, A* with 8 neighbours, snapping, arc-length resampling) plans on those boxes. A reply
//! still malformed after two retries is a failed episode: the robot stays at its start.

use std::time::Instant;

use anyhow::{Context, Result};
use ndarray::Array2;
use serde::Deserialize;

use super::box_planner::{BoxPlanner, PlannerSettings};
use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};
use crate::limits::check_real;
use crate::vlm::parse::{Direction, box_reply, side_goal};
use crate::vlm::prompts::{PLANNER_VLM_SYSTEM, planner_vlm_user, png_data_url};
use crate::vlm::{ChatRequest, ReplyCounts, VlmClient, VlmConfig, ask};

/// VLM+Planner's own settings (`--method-opt vlm-planner.KEY=VALUE`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlmPlannerSettings {
    /// Occupancy grid side `G`.
    pub grid: usize,
    /// Obstacle inflation `r`, in image pixels.
    pub margin_px: f64,
    /// Offset `δ` of the goal from the requested side of the target box (normalized).
    pub delta: f64,
}

impl Default for VlmPlannerSettings {
    fn default() -> Self {
        let p = PlannerSettings::default();
        Self {
            grid: p.grid,
            margin_px: p.margin_px,
            delta: 0.02,
        }
    }
}

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "vlm-planner",
    help: "VLM+Planner: an OpenAI-compatible VLM returns target and obstacle boxes, the planner's A* plans (--vlm-base-url, --vlm-model)",
    options: "grid=128 (G), margin_px=10 (inflation r), delta=0.02 (goal offset from the target box's side)",
    needs_checkpoint: false,
    default: false,
    build: |ctx| {
        let s: VlmPlannerSettings = ctx.options("vlm-planner")?;
        PlannerSettings {
            grid: s.grid,
            margin_px: s.margin_px,
        }
        .validate("vlm-planner")?;
        check_real("--method-opt vlm-planner.delta", s.delta, 0.0, 0.5)?;
        let cfg = VlmConfig::from_env(ctx.vlm).context("method vlm-planner")?;
        Ok(Box::new(VlmPlanner {
            client: VlmClient::new(cfg, "vlm-planner").context("method vlm-planner")?,
            settings: ctx.settings,
            planner: s,
            counts: ReplyCounts::default(),
        }))
    },
};

/// The VLM+Planner baseline.
#[derive(Debug)]
pub struct VlmPlanner {
    client: VlmClient,
    settings: MethodSettings,
    planner: VlmPlannerSettings,
    counts: ReplyCounts,
}

impl VlmPlanner {
    /// The baseline over `client`.
    pub fn new(client: VlmClient, settings: MethodSettings, planner: VlmPlannerSettings) -> Self {
        Self {
            client,
            settings,
            planner,
            counts: ReplyCounts::default(),
        }
    }
}

impl Method for VlmPlanner {
    fn name(&self) -> &str {
        "vlm-planner"
    }
    fn display_name(&self) -> &str {
        "VLM+Planner"
    }
    fn is_rollout(&self) -> bool {
        false
    }
    fn reply_counts(&self) -> Option<ReplyCounts> {
        Some(self.counts.clone())
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let n = self.settings.rollout.steps.max(1) + 1;
        let req = ChatRequest {
            system: PLANNER_VLM_SYSTEM.to_string(),
            user: planner_vlm_user(&ep.instruction),
            image_url: png_data_url(&ep.image)?,
        };
        let asked = ask(&mut self.client, &ep.id, &req, box_reply)?;
        self.counts.record(&ep.id, &asked);
        let parsed = asked.value.is_some();
        let trajectory = match asked.value {
            Some(r) => {
                self.counts.add("boxes_dropped", r.dropped);
                let mut boxes = r.obstacles;
                if r.direction != Direction::None {
                    boxes.push(r.bbox);
                }
                let goal = side_goal(r.center, r.bbox, r.direction, self.planner.delta);
                let planner = BoxPlanner {
                    settings: PlannerSettings {
                        grid: self.planner.grid,
                        margin_px: self.planner.margin_px,
                    },
                };
                let g = self.planner.grid;
                let none = Array2::from_elem((g, g), false);
                let size = (ep.image.width() as usize, ep.image.height() as usize);
                let occ = planner.occupancy(&none, &boxes, size)?;
                planner.plan(&occ, &none, ep.start, goal, n)?
            }
            None => vec![ep.start; n],
        };
        let latency_ms = self
            .client
            .finish_episode(&ep.id, t.elapsed(), asked.attempts, parsed)?;
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms,
            evaluated_nodes: None,
        })
    }
}
