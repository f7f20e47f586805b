//! The error type of the annotator.

use std::path::PathBuf;

/// Everything that can go wrong while annotating; each message is one line that names the
/// offending input.
#[derive(Debug, thiserror::Error)]
pub enum AnnotateError {
    /// A label table could not be read or parsed.
    #[error("{path}: {reason}")]
    LabelTable {
        /// The TSV file (or `<built-in>`).
        path: PathBuf,
        /// What is wrong, with the line number where there is one.
        reason: String,
    },
    /// The semantic map holds label values that the label table does not define.
    #[error("label value {value} ({count} pixels) is not in the label table{more}")]
    UnknownLabel {
        /// The first missing value.
        value: u32,
        /// How many pixels carry it.
        count: usize,
        /// A note on further missing values, or empty.
        more: String,
    },
    /// The target name is not a category of the map.
    #[error("target {name:?} is not in the map; categories present: {present}")]
    TargetNotPresent {
        /// The requested name.
        name: String,
        /// The targetable categories present in the map, comma-separated.
        present: String,
    },
    /// The target name is not in the label table at all, or not targetable.
    #[error("target {name:?}: {reason}")]
    BadTarget {
        /// The requested name.
        name: String,
        /// Why it cannot be a target.
        reason: String,
    },
    /// `--instance` names an instance that does not exist.
    #[error(
        "instance {index} of {name:?} does not exist: the map has {count} instance(s), numbered 0..{count}"
    )]
    InstanceOutOfRange {
        /// Category name.
        name: String,
        /// Requested index.
        index: usize,
        /// Number of instances in the map.
        count: usize,
    },
    /// The map has no free pixel.
    #[error("the map has no free space (no pixel has a label with role `free`)")]
    NoFreeSpace,
    /// A parameter is out of its domain.
    #[error("parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The rule it breaks.
        reason: &'static str,
    },
    /// No start satisfies the sampling constraints.
    #[error(
        "no reachable free pixel satisfies the start constraints (D_pix >= {min_goal_px} px, clearance >= {min_clearance_px} px)"
    )]
    NoStart {
        /// Minimum distance to go.
        min_goal_px: f64,
        /// Minimum clearance.
        min_clearance_px: f64,
    },
    /// A start point is not a finite point of [0, 1]².
    #[error("start ({x}, {y}) is outside [0, 1]²")]
    StartOutOfRange {
        /// x.
        x: f64,
        /// y.
        y: f64,
    },
    /// The parameters file could not be parsed.
    #[error("{path}: {reason}")]
    Params {
        /// The TOML file.
        path: PathBuf,
        /// The parse error.
        reason: String,
    },
    /// An instruction could not be parsed or a vocabulary not built.
    #[error("instruction: {0}")]
    Instruction(#[from] crate::instruction::InstructionError),
    /// A grid kernel rejected its input.
    #[error(transparent)]
    Geom(#[from] cofl_geom::GeomError),
}

/// `Result` with [`AnnotateError`].
pub type Result<T> = std::result::Result<T, AnnotateError>;
