//! A closed-loop simulator of the paper's real-robot protocol (E1/E2, §"Zero-Shot Transfer to
//! Real-World Navigation"), for every method of the registry.
//!
//! The world is one room of a `cofl-data` scene seen by its calibrated top-down camera
//! ([`world`]); a differential-drive base with the paper's 0.37 × 0.54 m footprint and velocity
//! and acceleration limits ([`robot`]) tracks the newest trajectory with pure pursuit
//! ([`follower`]); the method replans from a fresh render at 30 Hz of simulated time, its latency
//! measured and, optionally, charged as a delay before its trajectory takes effect ([`trial`]).
//! [`protocol`] builds the cases C1–C8 (E2's reactive adversary in [`adversary`]); [`metrics`]
//! holds the paper's On-Target, CR, PN, CLR, TTS, PL and latency; [`footprint`] the polygon
//! geometry; [`render`] the picture of a trial. `cofl sim` is [`crate::sim_job`].
//!
//! The simulation is kinematic: a collision is recorded (footprint against footprint) but does
//! not stop the robot.

pub mod adversary;
pub mod follower;
pub mod footprint;
pub mod metrics;
pub mod protocol;
pub mod render;
pub mod robot;
pub mod trial;
pub mod world;

use serde::{Deserialize, Serialize};

pub use adversary::{Adversary, AdversarySettings};
pub use follower::FollowerSettings;
pub use metrics::{Summary, TrialRecord};
pub use protocol::Protocol;
pub use robot::{DiffDrive, Limits, Pose};
pub use world::{BodyMode, ViewMode, World};

/// The paper's control rate, Hz.
pub const CONTROL_HZ: f64 = 30.0;

/// Settings of the closed loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSettings {
    /// Control (and integration) rate, Hz.
    pub control_hz: f64,
    /// Replanning rate, Hz (a method call every `round(control_hz / replan_hz)` control steps).
    pub replan_hz: f64,
    /// Whether a trajectory takes effect only after the measured latency (rounded up to control
    /// steps) instead of at once.
    pub charge_latency: bool,
    /// Whether the robot's body shows in the view.
    pub body: BodyMode,
    /// How views are rendered.
    pub view: ViewMode,
    /// The base's limits.
    pub limits: Limits,
    /// The follower.
    pub follower: FollowerSettings,
    /// The trial's time limit, seconds.
    pub time_limit_s: f64,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            control_hz: CONTROL_HZ,
            replan_hz: CONTROL_HZ,
            charge_latency: false,
            body: BodyMode::default(),
            view: ViewMode::default(),
            limits: Limits::default(),
            follower: FollowerSettings::default(),
            time_limit_s: metrics::TIME_LIMIT_S,
        }
    }
}
