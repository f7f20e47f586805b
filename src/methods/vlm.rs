//! `vlm`: the paper's Pure VLM baseline (appendix "Details of Baseline Implementations"). A
//! vision–language model behind an OpenAI-compatible endpoint sees the view with the start drawn
//! as a green dot, reads the instruction and the authoritative start in text, and returns `N`
//! waypoints as JSON; they are clamped to `[0, 1]`, rounded to 2 decimals and brought to exactly
//! `N` (no collision repair). A reply still malformed after two retries is a failed episode: the
//! robot stays at its start, and the episode is counted in the JSON's `"vlm"` entry.

use std::time::Instant;

use anyhow::{Context, Result};
use serde::Deserialize;

use super::{Episode, Method, MethodEntry, MethodOutput};
use crate::limits::{MAX_VLM_WAYPOINTS, check_range};
use crate::vlm::parse::{normalize_waypoints, waypoint_reply};
use crate::vlm::prompts::{png_data_url, pure_vlm_system, pure_vlm_user, with_start_dot};
use crate::vlm::{ChatRequest, ReplyCounts, VlmClient, VlmConfig, ask};

/// Distance within which the first and last waypoints should meet the start and the target
/// (the prompt's rule; reported, not enforced).
pub const END_TOLERANCE: f64 = 0.02;

/// Pure VLM's own settings (`--method-opt vlm.KEY=VALUE`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PureVlmSettings {
    /// Waypoints asked for and returned, `N`.
    pub waypoints: usize,
}

impl Default for PureVlmSettings {
    fn default() -> Self {
        Self { waypoints: 100 }
    }
}

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "vlm",
    help: "Pure VLM: an OpenAI-compatible VLM returns the waypoints (--vlm-base-url, --vlm-model)",
    options: "waypoints=100 (N waypoints asked for)",
    needs_checkpoint: false,
    default: false,
    build: |ctx| {
        let s: PureVlmSettings = ctx.options("vlm")?;
        check_range(
            "--method-opt vlm.waypoints",
            s.waypoints,
            2,
            MAX_VLM_WAYPOINTS,
        )?;
        let cfg = VlmConfig::from_env(ctx.vlm).context("method vlm")?;
        Ok(Box::new(PureVlm {
            client: VlmClient::new(cfg, "vlm").context("method vlm")?,
            settings: s,
            counts: ReplyCounts::default(),
        }))
    },
};

/// The Pure VLM baseline.
#[derive(Debug)]
pub struct PureVlm {
    client: VlmClient,
    settings: PureVlmSettings,
    counts: ReplyCounts,
}

impl PureVlm {
    /// The baseline over `client`.
    pub fn new(client: VlmClient, settings: PureVlmSettings) -> Self {
        Self {
            client,
            settings,
            counts: ReplyCounts::default(),
        }
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl Method for PureVlm {
    fn name(&self) -> &str {
        "vlm"
    }
    fn display_name(&self) -> &str {
        "Pure VLM"
    }
    fn is_rollout(&self) -> bool {
        false
    }
    fn reply_counts(&self) -> Option<ReplyCounts> {
        Some(self.counts.clone())
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let n = self.settings.waypoints;
        let req = ChatRequest {
            system: pure_vlm_system(n),
            user: pure_vlm_user(&ep.instruction, ep.start),
            image_url: png_data_url(&with_start_dot(&ep.image, ep.start))?,
        };
        let asked = ask(&mut self.client, &ep.id, &req, waypoint_reply)?;
        self.counts.record(&ep.id, &asked);
        let trajectory = match &asked.value {
            Some(r) => {
                let traj = normalize_waypoints(&r.trajectory, n);
                let (first, last) = (traj[0], traj[n - 1]);
                self.counts.add(
                    "start_off",
                    usize::from(dist(first, ep.start) > END_TOLERANCE),
                );
                let target = [r.target[0].clamp(0.0, 1.0), r.target[1].clamp(0.0, 1.0)];
                self.counts.add(
                    "target_off",
                    usize::from(dist(last, target) > END_TOLERANCE),
                );
                traj
            }
            None => vec![ep.start; n],
        };
        let latency_ms = self.client.finish_episode(
            &ep.id,
            t.elapsed(),
            asked.attempts,
            asked.value.is_some(),
        )?;
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms,
            evaluated_nodes: None,
        })
    }
}
