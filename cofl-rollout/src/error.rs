//! The error type of the rollout.

/// Everything that can go wrong in a rollout; each message is one line.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    /// The field raster is malformed.
    #[error("invalid flow field: {0}")]
    InvalidField(String),
    /// A start is not a finite point of `[0, 1]²`.
    #[error("start {index} ({x}, {y}) is outside [0, 1]²")]
    StartOutOfRange {
        /// Which start.
        index: usize,
        /// x.
        x: f64,
        /// y.
        y: f64,
    },
    /// A parameter is out of its domain.
    #[error("{0}")]
    InvalidParameter(String),
    /// A field implementation failed (e.g. a model's forward pass).
    #[error("flow field query failed: {0}")]
    Field(Box<dyn std::error::Error + Send + Sync>),
}

/// `Result` with [`RolloutError`].
pub type Result<T> = std::result::Result<T, RolloutError>;
