//! The CoFL dataset pipeline: procedural indoor scenes rendered as top-down and oblique BEV views
//! with semantic maps, the on-disk dataset format with scene-wise splits, importers, and training
//! loaders with the paper's query samplers.
//!
//! The layout of a dataset directory, what each sample holds and how to read it from Python are
//! in the crate README.

pub mod dataset;
mod error;
pub mod f16npy;
pub mod hint;
pub mod hint_jitter;
pub mod hint_table;
pub mod import;
pub mod loader;
pub mod mirror;
pub mod outdir;
pub mod render;
pub mod sampler;
pub mod samples;
pub mod scene;
pub mod scene_gen;
pub mod shift;

pub use error::{DataError, Result};
