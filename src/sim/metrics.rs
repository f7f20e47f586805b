//! The real-robot metrics of the paper (§"Tasks and Metrics"), per trial, per case and
//! aggregated:
//!
//! - **On-Target**: within the time limit (60 s) the robot reaches within 1.0 m of the target and
//!   stays stationary (speed < 0.01 m/s) for at least 3 s; with a direction command its final
//!   position must also lie in the commanded 180° sector around the target (the half-plane
//!   beyond the target's centre in that direction).
//! - **CR**: share of trials in which the robot's footprint intersected an obstacle's footprint
//!   (furniture, walls, added obstacles, the adversary; not the target, which the goal band lies
//!   against).
//! - **PN**: mean, over collided trials only, of each trial's deepest penetration (m).
//! - **CLR**: mean, over non-collided trials only, of each trial's minimum clearance (m).
//! - **TTS** (s) and **PL** (m): time to success (the instant the final stationary dwell began)
//!   and path length driven until then, over On-Target trials.
//! - **Latency** (ms): mean wall-clock time from the view to the method's trajectory.
//!
//! Aggregates pool the trials (PN and CLR over their own subsets, as the paper does for E2). A
//! metric with no trial to average is `None` (`null` in `results.json`, `--` in `table.md`).

use serde::{Deserialize, Serialize};

use cofl_annotate::Side;

use super::footprint::point_distance;

/// The On-Target radius, metres.
pub const TARGET_RADIUS_M: f64 = 1.0;
/// Below this speed the robot is stationary, m/s.
pub const STATIONARY_SPEED: f64 = 0.01;
/// The dwell that ends a trial, seconds.
pub const DWELL_S: f64 = 3.0;
/// The time limit of a trial, seconds.
pub const TIME_LIMIT_S: f64 = 60.0;

/// A completed stationary dwell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dwell {
    /// When the robot came to rest, seconds.
    pub since: f64,
    /// Where it rests, world metres.
    pub position: [f64; 2],
}

/// Tracks the stationary dwell: fed one sample per control step, it reports the first time the
/// robot has been stationary for [`DWELL_S`].
#[derive(Debug, Clone, Default)]
pub struct DwellTracker {
    since: Option<f64>,
}

impl DwellTracker {
    /// A sample at time `t`: the robot at `position` moving at `speed`. Returns the dwell when it
    /// has lasted `DWELL_S` by `t`.
    pub fn update(&mut self, t: f64, position: [f64; 2], speed: f64) -> Option<Dwell> {
        if speed.abs() < STATIONARY_SPEED {
            let since = *self.since.get_or_insert(t);
            (t - since >= DWELL_S - 1e-9).then_some(Dwell { since, position })
        } else {
            self.since = None;
            None
        }
    }

    /// Forget the current dwell (the world moved).
    pub fn reset(&mut self) {
        self.since = None;
    }
}

/// The unit direction of a side in the world frame of a top-down view (image axes = world axes:
/// left = −x, right = +x, front (top) = −y, back (bottom) = +y).
pub fn side_direction(side: Side) -> [f64; 2] {
    match side {
        Side::Left => [-1.0, 0.0],
        Side::Right => [1.0, 0.0],
        Side::Top => [0.0, -1.0],
        Side::Bottom => [0.0, 1.0],
    }
}

/// Whether a dwell at `p` counts as On-Target for the target footprint `target` (centre
/// `center`) and the commanded side: within [`TARGET_RADIUS_M`] of the footprint, and for a side,
/// in its 180° sector (`(p − center)·dir > 0`).
pub fn on_target(p: [f64; 2], target: &[[f64; 2]], center: [f64; 2], side: Option<Side>) -> bool {
    if point_distance(p, target) > TARGET_RADIUS_M {
        return false;
    }
    side.is_none_or(|s| {
        let d = side_direction(s);
        (p[0] - center[0]) * d[0] + (p[1] - center[1]) * d[1] > 0.0
    })
}

/// How one trial went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// Method name.
    pub method: String,
    /// Case id (`C1` … `C8`).
    pub case: String,
    /// Trial index within the case.
    pub trial: usize,
    /// The instruction.
    pub instruction: String,
    /// On-Target.
    pub on_target: bool,
    /// Whether the footprint ever intersected an obstacle's.
    pub collided: bool,
    /// Deepest penetration, metres (0 without collision).
    pub penetration_m: f64,
    /// Minimum clearance over the trial, metres (0 with a collision).
    pub min_clearance_m: f64,
    /// Time to success, seconds (On-Target trials).
    pub tts_s: Option<f64>,
    /// Path length driven until success (On-Target) or until the trial ended, metres.
    pub path_length_m: f64,
    /// How long the trial ran (simulated), seconds.
    pub duration_s: f64,
    /// Final position, world metres.
    pub final_position: [f64; 2],
    /// Distance from the final position to the target's footprint, metres.
    pub final_distance_m: f64,
    /// Mean latency of the method's calls, milliseconds.
    pub latency_ms: f64,
    /// Method calls (replans).
    pub replans: usize,
    /// Mean render time per observation, milliseconds.
    pub render_ms: f64,
}

/// The metrics of a set of trials; `None` where no trial qualifies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// On-Target rate.
    pub on_target: Option<f64>,
    /// Collision rate.
    pub cr: Option<f64>,
    /// Mean penetration over collided trials, metres.
    pub pn: Option<f64>,
    /// Mean minimum clearance over non-collided trials, metres.
    pub clr: Option<f64>,
    /// Mean time to success over On-Target trials, seconds.
    pub tts: Option<f64>,
    /// Mean path length over On-Target trials, metres.
    pub pl: Option<f64>,
    /// Mean latency, milliseconds.
    pub latency_ms: Option<f64>,
    /// Trials.
    pub trials: usize,
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// The metrics of `trials`.
pub fn summarize(trials: &[&TrialRecord]) -> Summary {
    let rate = |f: &dyn Fn(&TrialRecord) -> bool| {
        mean(trials.iter().map(|t| if f(t) { 1.0 } else { 0.0 }))
    };
    Summary {
        on_target: rate(&|t| t.on_target),
        cr: rate(&|t| t.collided),
        pn: mean(
            trials
                .iter()
                .filter(|t| t.collided)
                .map(|t| t.penetration_m),
        ),
        clr: mean(
            trials
                .iter()
                .filter(|t| !t.collided)
                .map(|t| t.min_clearance_m),
        ),
        tts: mean(trials.iter().filter_map(|t| t.tts_s)),
        pl: mean(
            trials
                .iter()
                .filter(|t| t.on_target)
                .map(|t| t.path_length_m),
        ),
        latency_ms: mean(trials.iter().map(|t| t.latency_ms)),
        trials: trials.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::footprint::rectangle;

    #[test]
    fn the_dwell_needs_three_stationary_seconds_in_a_row() {
        let mut d = DwellTracker::default();
        let dt = 0.5;
        // Moving for 1 s, still for 2.5 s, moving again, then still for 3 s.
        let speeds = [
            0.2, 0.2, 0.0, 0.005, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let mut done = None;
        for (k, &v) in speeds.iter().enumerate() {
            if let Some(x) = d.update(k as f64 * dt, [k as f64, 0.0], v) {
                done = Some((k, x));
                break;
            }
        }
        // Still from k = 9 (t = 4.5 s); 3 s later is k = 15.
        let (k, dwell) = done.expect("a dwell");
        assert_eq!(k, 15);
        assert_eq!(dwell.since, 4.5);
        assert_eq!(dwell.position, [15.0, 0.0]);
        // Exactly at the speed threshold is moving.
        let mut d = DwellTracker::default();
        assert!((0..10).all(|k| d.update(k as f64, [0.0; 2], STATIONARY_SPEED).is_none()));
    }

    #[test]
    fn on_target_needs_the_radius_and_the_sector() {
        // A 1 × 1 m table centred at (5, 5).
        let table = rectangle([5.0, 5.0], 0.0, 1.0, 1.0);
        let c = [5.0, 5.0];
        // 0.9 m left of its left edge: within 1 m; on the left.
        let p = [5.0 - 0.5 - 0.9, 5.0];
        assert!(on_target(p, &table, c, None));
        assert!(on_target(p, &table, c, Some(Side::Left)));
        assert!(!on_target(p, &table, c, Some(Side::Right)));
        assert!(!on_target(p, &table, c, Some(Side::Top)));
        // 1.1 m away: too far for any command.
        assert!(!on_target([5.0 - 0.5 - 1.1, 5.0], &table, c, None));
        // Above-left (front = −y): in the front sector and in the left sector.
        let q = [4.3, 4.2];
        assert!(
            on_target(q, &table, c, Some(Side::Top)) && on_target(q, &table, c, Some(Side::Left))
        );
        assert!(!on_target(q, &table, c, Some(Side::Bottom)));
        // Corner distance: (0.8, 0.8) beyond the corner is 1.13 m away.
        assert!(!on_target([6.3, 6.3], &table, c, None));
    }

    #[test]
    fn summaries_average_pn_and_clr_over_their_own_trials() {
        let base = TrialRecord {
            method: "m".into(),
            case: "C5".into(),
            trial: 0,
            instruction: String::new(),
            on_target: true,
            collided: false,
            penetration_m: 0.0,
            min_clearance_m: 0.1,
            tts_s: Some(10.0),
            path_length_m: 3.0,
            duration_s: 13.0,
            final_position: [0.0; 2],
            final_distance_m: 0.5,
            latency_ms: 20.0,
            replans: 1,
            render_ms: 1.0,
        };
        let hit = TrialRecord {
            on_target: false,
            collided: true,
            penetration_m: 0.04,
            min_clearance_m: 0.0,
            tts_s: None,
            latency_ms: 40.0,
            ..base.clone()
        };
        let s = summarize(&[&base, &hit, &base, &hit]);
        assert_eq!(s.on_target, Some(0.5));
        assert_eq!(s.cr, Some(0.5));
        assert_eq!(s.pn, Some(0.04));
        assert_eq!(s.clr, Some(0.1));
        assert_eq!(
            (s.tts, s.pl, s.latency_ms),
            (Some(10.0), Some(3.0), Some(30.0))
        );
        let none = summarize(&[&base]);
        assert_eq!(none.pn, None);
        assert_eq!(summarize(&[]).on_target, None);
    }
}
