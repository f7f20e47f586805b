//! Rollout of CoFL flow fields: the FlowField trait, raster fields, dense and lazily evaluated query
//! grids, Euler integration with the stabilized inverse-time rule and its ablation variants, and
//! closed-loop replanning.
//!
//! ```
//! use cofl_rollout::{FnField, RolloutParams, rollout};
//! // A field that points at (0.8, 0.5) with magnitude = distance to go.
//! let mut field = FnField(|p: [f64; 2]| [0.8 - p[0], 0.5 - p[1]]);
//! let trajs = rollout(&mut field, &[[0.1, 0.1], [0.9, 0.9]], &RolloutParams::default()).unwrap();
//! let end = trajs.get(0).last().copied().unwrap();
//! assert!((end[0] - 0.8).abs() < 0.01 && (end[1] - 0.5).abs() < 0.01);
//! ```

mod error;
mod euler;
mod field;
mod lazy;
mod replan;

pub use error::{Result, RolloutError};
pub use euler::{
    DEFAULT_ALPHA, DEFAULT_BETA, DEFAULT_STEPS, MAX_STEPS, MAX_TRAJECTORY_POINTS, RolloutParams,
    TimeRule, Trajectories, check_starts, rollout,
};
pub use field::{DenseGrid, FlowField, FnField, LazyGrid, RasterField, grid_node_point};
pub use lazy::{DEFAULT_HALO, LazyRollout, lazy_rollout};
pub use replan::{Plan, Replanner};
