//! The error type of `cofl-metrics`.

use cofl_geom::GeomError;

/// Why a metric refused its input; each message is one line that names the offending argument.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// A trajectory with no point.
    #[error("{what} trajectory is empty")]
    EmptyTrajectory {
        /// Which trajectory (`"predicted"`, `"reference"`).
        what: &'static str,
    },
    /// A trajectory point with a NaN or infinite coordinate.
    #[error("{what} trajectory point {index} = {point:?} is not finite")]
    NonFiniteCoordinate {
        /// Which trajectory.
        what: &'static str,
        /// Index of the offending point.
        index: usize,
        /// The point.
        point: [f64; 2],
    },
    /// A reference-trajectory point outside the unit square `[0,1]²` (the annotated trajectory is
    /// stored in normalized coordinates; a point outside almost always means pixel coordinates).
    #[error("{what} trajectory point {index} = {point:?} lies outside [0,1]^2")]
    OutsideUnitSquare {
        /// Which trajectory.
        what: &'static str,
        /// Index of the offending point.
        index: usize,
        /// The point.
        point: [f64; 2],
    },
    /// A resampling count below 2.
    #[error("k = {k} is invalid: at least two resampled points are needed")]
    InvalidK {
        /// The count given.
        k: usize,
    },
    /// An obstacle mask with zero rows or zero columns.
    #[error("obstacle mask is empty ({rows}x{cols})")]
    EmptyMask {
        /// Its number of rows.
        rows: usize,
        /// Its number of columns.
        cols: usize,
    },
    /// A flow field that is not `[H, W, 2]` with `H, W ≥ 1`.
    #[error("{what} field has shape {shape:?}, expected [H, W, 2] with H, W >= 1")]
    FieldShape {
        /// Which field (`"predicted"`, `"reference"`).
        what: &'static str,
        /// The shape it has.
        shape: [usize; 3],
    },
    /// Predicted and reference fields of different shapes.
    #[error("predicted field has shape {pred:?} but the reference field has shape {reference:?}")]
    FieldShapeMismatch {
        /// Shape of the predicted field.
        pred: [usize; 3],
        /// Shape of the reference field.
        reference: [usize; 3],
    },
    /// A flow-field vector with a NaN or infinite component.
    #[error("{what} field vector at (row {row}, col {col}) = {value:?} is not finite")]
    NonFiniteField {
        /// Which field.
        what: &'static str,
        /// Row of the offending cell.
        row: usize,
        /// Column of the offending cell.
        col: usize,
        /// The vector found.
        value: [f32; 2],
    },
    /// A `cofl-geom` kernel refused its input (not expected after this crate's own checks).
    #[error(transparent)]
    Geom(#[from] GeomError),
    /// A table could not be serialised to JSON.
    #[error("JSON serialisation failed: {0}")]
    Json(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, MetricsError>;
