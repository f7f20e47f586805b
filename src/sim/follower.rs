//! The path follower: pure pursuit of a planned trajectory (world metres) with turning in place
//! when the carrot lies far off the heading, and a stop at the trajectory's end with hysteresis:
//! once arrived, the base stays put until a new trajectory ends farther than `resume_m` away (a
//! replanned trajectory's end wobbles by a few centimetres from view to view).

use serde::{Deserialize, Serialize};

use cofl_geom::polyline::project_on_segment;

use super::robot::{DiffDrive, wrap_angle};

/// Pure-pursuit settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FollowerSettings {
    /// Look-ahead distance along the path, metres.
    pub lookahead_m: f64,
    /// The base stops when the trajectory's end is closer than this, metres.
    pub goal_tolerance_m: f64,
    /// Above this heading error to the carrot the base turns in place, radians.
    pub turn_in_place_rad: f64,
    /// Gain of the turn rate when turning in place, 1/s.
    pub turn_gain: f64,
    /// Once arrived, the base moves again only for a trajectory ending farther than this, metres.
    pub resume_m: f64,
}

impl Default for FollowerSettings {
    fn default() -> Self {
        Self {
            lookahead_m: 0.4,
            goal_tolerance_m: 0.08,
            turn_in_place_rad: 1.0,
            turn_gain: 2.0,
            resume_m: 0.3,
        }
    }
}

/// The point of `path` (a polyline) at arc length `s` from its point nearest `p` onward.
fn carrot(path: &[[f64; 2]], p: [f64; 2], lookahead: f64) -> [f64; 2] {
    let mut best = (f64::INFINITY, 0usize, 0.0f64);
    for i in 0..path.len().saturating_sub(1) {
        let (t, d) = project_on_segment(p, path[i], path[i + 1]);
        if d < best.0 {
            best = (d, i, t);
        }
    }
    let (_, mut i, t) = best;
    if path.len() < 2 {
        return path.first().copied().unwrap_or(p);
    }
    // Walk `lookahead` metres along the path from the nearest point.
    let mut q = [
        path[i][0] + t * (path[i + 1][0] - path[i][0]),
        path[i][1] + t * (path[i + 1][1] - path[i][1]),
    ];
    let mut left = lookahead;
    while i + 1 < path.len() {
        let b = path[i + 1];
        let seg = (b[0] - q[0]).hypot(b[1] - q[1]);
        if seg >= left {
            let f = left / seg.max(1e-12);
            return [q[0] + f * (b[0] - q[0]), q[1] + f * (b[1] - q[1])];
        }
        left -= seg;
        q = b;
        i += 1;
    }
    q
}

/// The follower with its arrival state.
#[derive(Debug, Clone, Default)]
pub struct Follower {
    /// Settings.
    pub settings: FollowerSettings,
    arrived: bool,
}

impl Follower {
    /// A follower that has not arrived.
    pub fn new(settings: FollowerSettings) -> Self {
        Self {
            settings,
            arrived: false,
        }
    }

    /// Whether the base stopped at a trajectory's end and waits.
    pub fn arrived(&self) -> bool {
        self.arrived
    }

    /// The command for the newest trajectory `path` (see the module docs).
    pub fn command(&mut self, robot: &DiffDrive, path: &[[f64; 2]]) -> (f64, f64) {
        let Some(&end) = path.last() else {
            return (0.0, 0.0);
        };
        let p = robot.pose.position();
        let to_end = (end[0] - p[0]).hypot(end[1] - p[1]);
        if self.arrived {
            if to_end <= self.settings.resume_m {
                return (0.0, 0.0);
            }
            self.arrived = false;
        }
        if to_end < self.settings.goal_tolerance_m {
            self.arrived = true;
            return (0.0, 0.0);
        }
        pure_pursuit(robot, path, &self.settings)
    }
}

/// The command `(v, w)` that tracks `path` (world metres; its last point is where to stop) from
/// the base's current state.
pub fn pure_pursuit(robot: &DiffDrive, path: &[[f64; 2]], s: &FollowerSettings) -> (f64, f64) {
    let Some(&end) = path.last() else {
        return (0.0, 0.0);
    };
    let p = robot.pose.position();
    let to_end = (end[0] - p[0]).hypot(end[1] - p[1]);
    if to_end < s.goal_tolerance_m {
        return (0.0, 0.0);
    }
    let c = carrot(path, p, s.lookahead_m);
    let (dx, dy) = (c[0] - p[0], c[1] - p[1]);
    let dist = dx.hypot(dy);
    if dist < 1e-9 {
        return (0.0, 0.0);
    }
    let alpha = wrap_angle(dy.atan2(dx) - robot.pose.theta);
    let l = robot.limits;
    if alpha.abs() > s.turn_in_place_rad {
        return (0.0, (s.turn_gain * alpha).clamp(-l.w_max, l.w_max));
    }
    // Pure pursuit: curvature 2 sin α / d; the speed falls to what can stop before the end.
    let kappa = 2.0 * alpha.sin() / dist;
    let v_stop = (2.0 * l.a_max * (to_end - s.goal_tolerance_m).max(0.0)).sqrt();
    let mut v = l.v_max.min(v_stop).min(1.5 * to_end);
    let mut w = kappa * v;
    if w.abs() > l.w_max {
        v *= l.w_max / w.abs();
        w = w.signum() * l.w_max;
    }
    (v, w)
}

#[cfg(test)]
mod tests {
    use super::super::robot::{Limits, Pose};
    use super::*;

    fn robot(x: f64, y: f64, theta: f64) -> DiffDrive {
        DiffDrive::new(Pose { x, y, theta }, Limits::default())
    }

    #[test]
    fn the_carrot_is_the_lookahead_along_the_path() {
        let path = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
        let c = carrot(&path, [0.5, 0.1], 0.4);
        assert!((c[0] - 0.9).abs() < 1e-12 && c[1].abs() < 1e-12);
        let c = carrot(&path, [0.9, 0.0], 0.4);
        assert!((c[0] - 1.0).abs() < 1e-12 && (c[1] - 0.3).abs() < 1e-12);
        assert_eq!(carrot(&path, [1.0, 0.9], 0.4), [1.0, 1.0]);
    }

    #[test]
    fn pursuit_drives_straight_turns_in_place_and_stops_at_the_end() {
        let s = FollowerSettings::default();
        let path = [[0.0, 0.0], [3.0, 0.0]];
        let (v, w) = pure_pursuit(&robot(0.0, 0.0, 0.0), &path, &s);
        assert!((v - 0.5).abs() < 1e-12 && w.abs() < 1e-12);
        // Facing away: turn in place.
        let (v, w) = pure_pursuit(&robot(0.0, 0.0, 3.0), &path, &s);
        assert_eq!(v, 0.0);
        assert!(w.abs() > 0.0);
        // Carrot to the left of the heading (toward −y): negative turn rate.
        let (_, w) = pure_pursuit(&robot(0.0, 0.2, 0.0), &path, &s);
        assert!(w < 0.0);
        assert_eq!(pure_pursuit(&robot(2.95, 0.0, 0.0), &path, &s), (0.0, 0.0));
        // Following the command closes in on the end and comes to rest.
        let mut r = robot(0.0, 0.3, 0.3);
        for _ in 0..600 {
            let (v, w) = pure_pursuit(&r, &path, &s);
            r.step(v, w, 1.0 / 30.0);
        }
        assert!((r.pose.x - 3.0).hypot(r.pose.y) < 0.1 && r.v < 1e-9);
    }

    #[test]
    fn an_arrived_follower_waits_until_the_goal_moves_beyond_resume() {
        let mut f = Follower::new(FollowerSettings::default());
        let r = robot(1.0, 0.0, 0.0);
        assert_eq!(f.command(&r, &[[0.0, 0.0], [1.05, 0.0]]), (0.0, 0.0));
        assert!(f.arrived());
        // The end wobbles to 0.2 m away: still waiting.
        assert_eq!(f.command(&r, &[[1.0, 0.0], [1.2, 0.0]]), (0.0, 0.0));
        // 0.5 m away: drives again.
        let (v, _) = f.command(&r, &[[1.0, 0.0], [1.5, 0.0]]);
        assert!(v > 0.0 && !f.arrived());
    }
}
