//! Continuous flow fields for language-conditioned navigation: the facade over the cofl crates and
//! the pipelines that join them.
//!
//! Each layer of the workspace is re-exported under a short name (`cofl::geom`,
//! `cofl::annotate`, `cofl::rollout`, `cofl::metrics`, `cofl::data`, `cofl::model`); see
//! `ARCHITECTURE.md` for the crate table. The jobs behind the `cofl` commands live here, so that
//! the binary (`cofl-cli`) only parses arguments: [`annotate_job::run_annotate`],
//! [`render_job::run_render`], [`rollout_job::run_rollout`], [`metrics_job::run_metrics`], the
//! data, train, eval, navigate, bench, demo and siglip jobs (each with its report's summary
//! text). Navigation methods are registered in [`methods::REGISTRY`] and checkpoint kinds in
//! [`checkpoint::CHECKPOINT_KINDS`].

pub use cofl_annotate as annotate;
pub use cofl_data as data;
pub use cofl_geom as geom;
pub use cofl_metrics as metrics;
pub use cofl_model as model;
pub use cofl_rollout as rollout;

pub mod annotate_job;
pub mod bench_job;
pub mod checkpoint;
pub mod data_job;
pub mod demo_job;
pub mod dp_train;
pub mod eval_grounding;
pub mod eval_job;
pub mod eval_regions;
pub mod gt_eval;
pub mod hints_job;
pub mod io;
pub mod limits;
pub mod methods;
pub mod metrics_job;
pub mod navigate_job;
pub mod paper_train;
pub mod plot;
pub mod presets;
pub mod render;
pub mod render_job;
pub mod rollout_job;
pub mod run_dir;
pub mod siglip_job;
pub mod sim;
pub mod sim_job;
pub mod study;
pub mod train_job;
pub mod train_loop;
pub mod vlm;
