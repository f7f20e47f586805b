//! The differential-drive base: pose, velocity and acceleration limits, and exact integration of
//! the unicycle model over one control period.
//!
//! World frame (as `cofl_data::scene`): metres, `x` right, `y` down in the top-down view. The
//! heading `theta` is the angle of the robot's forward axis from `+x` toward `+y`, so the robot
//! moves along `(cos θ, sin θ)`.

use serde::{Deserialize, Serialize};

use super::footprint::{Polygon, rectangle};

/// The paper's base: length 0.37 m (along the heading) × width 0.54 m.
pub const ROBOT_LENGTH_M: f64 = 0.37;
/// See [`ROBOT_LENGTH_M`].
pub const ROBOT_WIDTH_M: f64 = 0.54;

/// A planar pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Centre `x`, metres.
    pub x: f64,
    /// Centre `y`, metres.
    pub y: f64,
    /// Heading, radians from `+x` toward `+y`.
    pub theta: f64,
}

impl Pose {
    /// The centre `(x, y)`.
    pub fn position(&self) -> [f64; 2] {
        [self.x, self.y]
    }
}

/// Velocity and acceleration limits of the base.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Largest forward speed, m/s (the base does not drive backwards).
    pub v_max: f64,
    /// Largest turn rate, rad/s.
    pub w_max: f64,
    /// Largest linear acceleration (and deceleration), m/s².
    pub a_max: f64,
    /// Largest angular acceleration, rad/s².
    pub alpha_max: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            v_max: 0.5,
            w_max: 1.5,
            a_max: 0.6,
            alpha_max: 4.0,
        }
    }
}

/// The base's state: pose and the velocities it currently runs at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiffDrive {
    /// Pose.
    pub pose: Pose,
    /// Forward speed, m/s.
    pub v: f64,
    /// Turn rate, rad/s.
    pub w: f64,
    /// Limits.
    pub limits: Limits,
}

fn approach(current: f64, target: f64, max_step: f64) -> f64 {
    current + (target - current).clamp(-max_step, max_step)
}

impl DiffDrive {
    /// A base at rest at `pose`.
    pub fn new(pose: Pose, limits: Limits) -> Self {
        Self {
            pose,
            v: 0.0,
            w: 0.0,
            limits,
        }
    }

    /// The footprint at the current pose.
    pub fn footprint(&self) -> Polygon {
        rectangle(
            self.pose.position(),
            self.pose.theta,
            ROBOT_LENGTH_M,
            ROBOT_WIDTH_M,
        )
    }

    /// One control period of `dt` seconds with the commanded `(v, w)`: the velocities move toward
    /// the command by at most `a_max·dt` and `alpha_max·dt`, are clamped to `[0, v_max]` and
    /// `[−w_max, w_max]`, and the pose follows the arc of constant `(v, w)` exactly.
    pub fn step(&mut self, v_cmd: f64, w_cmd: f64, dt: f64) {
        let l = self.limits;
        let v_cmd = if v_cmd.is_finite() { v_cmd } else { 0.0 };
        let w_cmd = if w_cmd.is_finite() { w_cmd } else { 0.0 };
        self.v = approach(self.v, v_cmd.clamp(0.0, l.v_max), l.a_max * dt).clamp(0.0, l.v_max);
        self.w = approach(self.w, w_cmd.clamp(-l.w_max, l.w_max), l.alpha_max * dt)
            .clamp(-l.w_max, l.w_max);
        self.pose = integrate(self.pose, self.v, self.w, dt);
    }
}

/// The pose after `dt` seconds at constant `(v, w)` from `p` (exact unicycle arc).
pub fn integrate(p: Pose, v: f64, w: f64, dt: f64) -> Pose {
    let th1 = p.theta + w * dt;
    let (x, y) = if w.abs() < 1e-9 {
        let (s, c) = p.theta.sin_cos();
        (p.x + v * dt * c, p.y + v * dt * s)
    } else {
        let r = v / w;
        (
            p.x + r * (th1.sin() - p.theta.sin()),
            p.y - r * (th1.cos() - p.theta.cos()),
        )
    };
    Pose {
        x,
        y,
        theta: wrap_angle(th1),
    }
}

/// `a` wrapped into `(−π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut r = a.rem_euclid(t);
    if r > std::f64::consts::PI {
        r -= t;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    const DT: f64 = 1.0 / 30.0;

    #[test]
    fn a_straight_run_and_a_quarter_circle_are_exact() {
        let p = Pose {
            x: 1.0,
            y: 2.0,
            theta: FRAC_PI_2,
        };
        // 2 s at 0.5 m/s heading +y.
        let q = integrate(p, 0.5, 0.0, 2.0);
        assert!((q.x - 1.0).abs() < 1e-12 && (q.y - 3.0).abs() < 1e-12);
        // A quarter circle of radius 1 heading +x, turning toward +y: ends at (+1, +1), heading +y.
        let p = Pose {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        };
        let q = integrate(p, FRAC_PI_2, FRAC_PI_2, 1.0);
        assert!((q.x - 1.0).abs() < 1e-12 && (q.y - 1.0).abs() < 1e-12);
        assert!((q.theta - FRAC_PI_2).abs() < 1e-12);
        // A full circle in 120 control periods comes back to the start.
        let mut r = DiffDrive::new(p, Limits::default());
        (r.v, r.w) = (0.3, 2.0 * PI / 4.0);
        r.limits.w_max = 2.0;
        for _ in 0..120 {
            r.step(0.3, 2.0 * PI / 4.0, DT);
        }
        assert!(r.pose.x.abs() < 1e-9 && r.pose.y.abs() < 1e-9 && r.pose.theta.abs() < 1e-9);
    }

    #[test]
    fn acceleration_and_velocity_limits_hold() {
        let limits = Limits {
            v_max: 0.5,
            w_max: 1.0,
            a_max: 0.6,
            alpha_max: 3.0,
        };
        let mut r = DiffDrive::new(
            Pose {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
            },
            limits,
        );
        // 15 periods (0.5 s) of full command from rest: v rises by 0.02 per period to 0.3.
        for _ in 0..15 {
            r.step(10.0, 10.0, DT);
        }
        assert!((r.v - 0.3).abs() < 1e-12);
        assert!((r.w - 1.0).abs() < 1e-12, "turn rate capped by w_max");
        // Distance along the arc: Σ 0.02·k·DT for k = 1..15 = 0.02·120·DT = 0.08 m.
        let mut s = 0.0;
        let mut q = DiffDrive::new(r.pose, limits);
        q.pose = Pose {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        };
        for _ in 0..15 {
            let before = q.pose;
            q.step(10.0, 0.0, DT);
            s += (q.pose.x - before.x).hypot(q.pose.y - before.y);
        }
        assert!((s - 0.08).abs() < 1e-12);
        // Never backwards, never above v_max.
        for _ in 0..100 {
            q.step(10.0, 0.0, DT);
        }
        assert!((q.v - 0.5).abs() < 1e-12);
        q.step(-5.0, 0.0, DT);
        assert!((q.v - 0.48).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12 && wrap_angle(-PI) == PI);
    }
}
