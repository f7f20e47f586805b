//! The reactive adversary of case C8: a moving obstacle (a box the size of a small robot) that
//! waits beside the robot's route and, once the robot comes within its trigger distance, drives
//! toward the point a fixed distance ahead of the robot on the robot's current plan — stepping
//! into its path — until it has covered its travel budget; then it stands still.

use serde::{Deserialize, Serialize};

use super::footprint::{Polygon, rectangle};

/// The adversary's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdversarySettings {
    /// Side of its square footprint, metres.
    pub side_m: f64,
    /// Its speed while moving, m/s.
    pub speed: f64,
    /// It starts moving when the robot's centre comes this close to its centre, metres.
    pub trigger_m: f64,
    /// It aims at the point this far ahead of the robot along the robot's plan, metres.
    pub ahead_m: f64,
    /// It stops after travelling this far, metres.
    pub budget_m: f64,
}

impl Default for AdversarySettings {
    fn default() -> Self {
        Self {
            side_m: 0.4,
            speed: 0.4,
            trigger_m: 1.8,
            ahead_m: 0.8,
            budget_m: 1.2,
        }
    }
}

/// What the adversary is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdversaryPhase {
    /// Waiting for the robot to come close.
    Waiting,
    /// Moving into the robot's path.
    Moving,
    /// Done (its travel budget is spent).
    Stopped,
}

/// The adversary's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adversary {
    /// Centre, world metres.
    pub position: [f64; 2],
    /// Settings.
    pub settings: AdversarySettings,
    /// Phase.
    pub phase: AdversaryPhase,
    /// Distance travelled so far, metres.
    pub travelled_m: f64,
}

/// The point `ahead` metres along `path` (world metres) from its first point (its last point when
/// the path is shorter).
pub fn point_along(path: &[[f64; 2]], ahead: f64) -> Option<[f64; 2]> {
    let mut q = *path.first()?;
    let mut left = ahead;
    for &b in &path[1..] {
        let seg = (b[0] - q[0]).hypot(b[1] - q[1]);
        if seg >= left {
            let f = left / seg.max(1e-12);
            return Some([q[0] + f * (b[0] - q[0]), q[1] + f * (b[1] - q[1])]);
        }
        left -= seg;
        q = b;
    }
    Some(q)
}

impl Adversary {
    /// A waiting adversary at `position`.
    pub fn new(position: [f64; 2], settings: AdversarySettings) -> Self {
        Self {
            position,
            settings,
            phase: AdversaryPhase::Waiting,
            travelled_m: 0.0,
        }
    }

    /// Its footprint (axis-aligned square).
    pub fn footprint(&self) -> Polygon {
        rectangle(
            self.position,
            0.0,
            self.settings.side_m,
            self.settings.side_m,
        )
    }

    /// Whether it moves (the world is not static).
    pub fn is_moving(&self) -> bool {
        self.phase == AdversaryPhase::Moving
    }

    /// One period of `dt` seconds, seeing the robot at `robot` with plan `plan` (world metres,
    /// from the robot onward; empty when it has none): returns whether it moved.
    pub fn step(&mut self, robot: [f64; 2], plan: &[[f64; 2]], dt: f64) -> bool {
        let s = self.settings;
        if self.phase == AdversaryPhase::Waiting {
            let d = (robot[0] - self.position[0]).hypot(robot[1] - self.position[1]);
            if d <= s.trigger_m {
                self.phase = AdversaryPhase::Moving;
            }
        }
        if self.phase != AdversaryPhase::Moving {
            return false;
        }
        let aim = if plan.len() >= 2 {
            point_along(plan, s.ahead_m).unwrap_or(robot)
        } else {
            robot
        };
        let (dx, dy) = (aim[0] - self.position[0], aim[1] - self.position[1]);
        let d = dx.hypot(dy);
        let step = (s.speed * dt).min(s.budget_m - self.travelled_m).min(d);
        if step > 0.0 && d > 1e-9 {
            self.position = [
                self.position[0] + dx / d * step,
                self.position[1] + dy / d * step,
            ];
            self.travelled_m += step;
        }
        if self.travelled_m >= s.budget_m - 1e-12 {
            self.phase = AdversaryPhase::Stopped;
        }
        step > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_adversary_waits_then_steps_into_the_path_then_stops() {
        let s = AdversarySettings {
            side_m: 0.4,
            speed: 0.3,
            trigger_m: 1.2,
            ahead_m: 0.5,
            budget_m: 0.6,
        };
        let mut a = Adversary::new([2.0, 1.0], s);
        let dt = 0.1;
        // Robot far away: nothing happens.
        let plan = [[0.0, 0.0], [3.0, 0.0]];
        assert!(!a.step([0.0, 0.0], &plan, dt));
        assert_eq!((a.phase, a.position), (AdversaryPhase::Waiting, [2.0, 1.0]));
        // Robot at (1.5, 0): 1.118 m away, triggered; it aims at 0.5 m ahead on the plan.
        let plan = [[1.5, 0.0], [3.0, 0.0]];
        assert!(a.step([1.5, 0.0], &plan, dt));
        assert_eq!(a.phase, AdversaryPhase::Moving);
        // From (2, 1) toward (2, 0): straight up by speed·dt = 0.03.
        assert!((a.position[0] - 2.0).abs() < 1e-12 && (a.position[1] - 0.97).abs() < 1e-12);
        // It keeps moving at its speed until the budget (0.6 m) is spent: 19 more periods.
        for _ in 0..19 {
            a.step([1.5, 0.0], &plan, dt);
        }
        assert_eq!(a.phase, AdversaryPhase::Stopped);
        assert!((a.travelled_m - 0.6).abs() < 1e-9);
        assert!((a.position[1] - 0.4).abs() < 1e-9);
        let before = a.position;
        assert!(!a.step([1.5, 0.0], &plan, dt));
        assert_eq!(a.position, before);
        assert_eq!(point_along(&plan, 10.0), Some([3.0, 0.0]));
    }
}
