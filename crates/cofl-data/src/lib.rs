//! The CoFL dataset pipeline: procedural indoor scenes rendered as top-down and oblique BEV views
//! with semantic maps, the on-disk dataset format with scene-wise splits, importers, and training
//! loaders with the paper's query samplers.

pub mod render;
pub mod scene;
pub mod scene_gen;
