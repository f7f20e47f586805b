//! The procedural annotator of CoFL: semantic BEV map and target in, goal sources, cost-weighted
//! geodesic, potential, ground-truth flow field and reference trajectory out, plus instruction
//! synthesis and parsing.
//!
//! [`annotate`] runs the paper's Algorithm 1 on a semantic map (`u16` label raster) with a
//! [`LabelMap`] and a [`TargetSpec`]; the crate README states every stage exactly, including the
//! choices the paper leaves open. [`instruction`] synthesises instructions with their structured
//! meaning and parses them back.

mod annotate;
pub mod demo;
mod error;
pub mod goal;
pub mod instruction;
pub mod labels;
mod params;
pub mod side;
mod target;

pub use annotate::{Annotation, MAX_PIXELS, StageTimings, Trajectory, annotate, mask_u8};
pub use error::{AnnotateError, Result};
pub use goal::{Goal, Instance, TargetSpec};
pub use instruction::{Descriptor, Instruction, InstructionError, Meaning, Region, Vocabulary};
pub use labels::{LabelEntry, LabelMap, Role};
pub use params::{AnnotateParams, MAX_BAND_PX, MAX_POINTS, MAX_SIGMA};
pub use side::Side;
pub use target::{target_from_instruction, vocabulary_for};
