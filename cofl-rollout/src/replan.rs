//! Closed-loop replanning: at every control tick, a fresh field and the current state in, the
//! planned trajectory and the next command out.

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::euler::{RolloutParams, rollout};
use crate::field::FlowField;

/// The output of one control tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The planned trajectory from the current state, `T + 1` normalized points.
    pub trajectory: Vec<[f64; 2]>,
    /// The next waypoint (the plan's first Euler step), normalized.
    pub next_waypoint: [f64; 2],
    /// The commanded velocity toward it, in normalized units per unit of rollout time
    /// (`(next_waypoint − state)·T`); multiply by the workspace size and divide by the tick period
    /// for a metric velocity.
    pub velocity: [f64; 2],
    /// Index of this tick (0-based).
    pub tick: usize,
}

/// Receding-horizon replanner: every tick rolls the newest field out from the current state over
/// the full horizon (the field's magnitude is the remaining distance to go, so each plan restarts
/// at `t = 0`) and commands its first step.
#[derive(Debug, Clone)]
pub struct Replanner {
    params: RolloutParams,
    tick: usize,
}

impl Replanner {
    /// A replanner with the given rollout parameters.
    pub fn new(params: RolloutParams) -> Self {
        Self { params, tick: 0 }
    }

    /// The rollout parameters.
    pub fn params(&self) -> &RolloutParams {
        &self.params
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> usize {
        self.tick
    }

    /// One control tick with the field of the newest observation and the robot's current state.
    pub fn tick<F: FlowField + ?Sized>(&mut self, field: &mut F, state: [f64; 2]) -> Result<Plan> {
        let plans = rollout(field, &[state], &self.params)?;
        let trajectory = plans.get(0).to_vec();
        let next = trajectory[1];
        let steps = self.params.steps as f64;
        let plan = Plan {
            velocity: [(next[0] - state[0]) * steps, (next[1] - state[1]) * steps],
            next_waypoint: next,
            trajectory,
            tick: self.tick,
        };
        self.tick += 1;
        Ok(plan)
    }
}
