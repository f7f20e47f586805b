//! Trajectory and flow-field metrics of CoFL (FGE, CR, Curv, PLR, AE, ME) exactly as the paper's Appendix B defines them, arc-length resampling, and aggregation into results tables.
//!
//! Trajectories are slices of normalized points `[u, v]` (x right, y down, `[0,1]²`); obstacle
//! masks are `[H, W]` `bool` (`true` = obstacle, indexed `mask[py, px]`); flow fields are
//! `[H, W, 2]` `f32` (component 0 = x, 1 = y).
//!
//! - [`resample`]: arc-length resampling to `K` points ([`DEFAULT_K`] = 100).
//! - [`fge`], [`collision`] (with [`cell_index`]), [`curvature`] (with [`wrap_to_pi`]),
//!   [`path_length`], [`plr`]: the trajectory metrics, on resampled trajectories.
//! - [`angular_error_deg`], [`magnitude_error`]: the field metrics over the full grid.
//! - [`episode_metrics`]: all of them for one episode, as an [`EpisodeMetrics`].
//! - [`classify`]: why a rollout missed its goal ([`Outcome`]: short of it on the route, at rest
//!   elsewhere, or still moving), to report what limits FGE.
//! - [`Table::from_records`]: aggregation of [`EpisodeRecord`]s into the layout of the paper's
//!   Table I, rendered by [`Table::to_markdown`] and [`Table::to_json`].
//!
//! ```
//! use cofl_metrics::{DEFAULT_K, episode_metrics};
//! use ndarray::Array2;
//!
//! let mut obstacles = Array2::from_elem((4, 4), false);
//! obstacles[[3, 3]] = true; // the bottom-right cell
//! let pred = [[0.1, 0.1], [0.5, 0.1], [0.5, 0.5]];
//! let reference = [[0.1, 0.1], [0.5, 0.5]];
//! let m = episode_metrics(&pred, &reference, obstacles.view(), None, DEFAULT_K)?;
//! assert!(m.fge < 1e-12 && m.cr == 0);
//! // K = 100 samples cut the corner by one chord of s = 0.8/99: L = 0.8 − s·(1 − 1/√2).
//! let s = 0.8 / 99.0;
//! let want = (0.8 - s * (1.0 - 0.5f64.sqrt())) / (0.4 * 2f64.sqrt());
//! assert!((m.plr.unwrap() - want).abs() < 1e-12);
//! # Ok::<(), cofl_metrics::MetricsError>(())
//! ```
//!
//! # Choices the paper leaves open
//!
//! - `ε` of Curv is [`SEGMENT_EPS`] = 1e-8 (a segment with `‖Δ_j‖ ≤ ε` is dropped; the segments
//!   left on either side of it become consecutive); `ε` of AE is [`FIELD_EPS`] = 1e-8.
//! - Curv is 0 when fewer than two valid segments remain (`M < 2`: zero-length trajectories,
//!   straight two-point paths with one valid segment).
//! - `WrapToPi` maps into the half-open `[−π, π)`.
//! - FGE's `x_end` is the last point of the reference trajectory as given (resampling keeps the
//!   endpoints, so resampling it first would change nothing but rounding).
//! - PLR divides `L` of the resampled prediction by `L` of the reference resampled to the same
//!   `K`: the appendix defines `L` on resampled trajectories, and resampling cuts corners, so
//!   both sides must be treated alike. PLR is `None` (JSON `null`) when the reference has length
//!   0; the aggregate PLR is the mean over episodes where it is defined.
//! - Predicted points outside `[0,1]²` are accepted: CR clamps them as the paper says, FGE, Curv
//!   and PLR use them unclamped. Reference points must lie in `[0,1]²` (a point outside is an
//!   error: it usually means pixel coordinates). A NaN or infinite coordinate or field value is
//!   an error, never a silent NaN metric.
//! - CR tests only the `K` resampled points, not the segments between them (as eq. CR).
//! - AE and ME include every cell of the annotated grid, obstacle cells too; with the `ε`, a zero
//!   vector gives 90°, and identical unit vectors give 0.0115°, not exactly 0°.
//! - Aggregation keeps first-seen order of datasets, sections and methods; standard deviations
//!   are sample ones (`n − 1`, `None` for `n < 2`); a section's episode count in the header is
//!   the largest per-method count; AE, ME and latency are per (dataset, method) over all its
//!   episodes; Markdown cells are means with two decimals.

#![forbid(unsafe_code)]

mod episode;
mod error;
mod field;
mod outcome;
mod stats;
mod table;
mod trajectory;

pub use episode::{EpisodeMetrics, episode_metrics};
pub use error::{MetricsError, Result};
pub use field::{FIELD_EPS, angular_error_deg, angular_error_masked_deg, magnitude_error};
pub use outcome::{Outcome, OutcomeThresholds, classify, classify_path, distance_to_polyline};
pub use stats::{mean, median};
pub use table::{DatasetBlock, EpisodeRecord, MethodRow, SectionInfo, SectionStats, Stats, Table};
pub use trajectory::{
    DEFAULT_K, SEGMENT_EPS, cell_index, collision, curvature, fge, path_length, plr, resample,
    wrap_to_pi,
};
