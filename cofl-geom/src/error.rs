//! The error type of `cofl-geom`.

/// Why a grid kernel refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeomError {
    /// A raster with zero rows or zero columns.
    #[error("{what} is an empty raster ({rows}x{cols})")]
    EmptyRaster {
        /// Which argument.
        what: &'static str,
        /// Its number of rows.
        rows: usize,
        /// Its number of columns.
        cols: usize,
    },
    /// Two rasters that must share a shape do not.
    #[error("{what} has shape {got:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Which argument.
        what: &'static str,
        /// The shape it must have, `(rows, cols)`.
        expected: (usize, usize),
        /// The shape it has.
        got: (usize, usize),
    },
    /// A kernel that needs at least one source pixel was given none.
    #[error("{what} holds no source pixel")]
    EmptySources {
        /// Which argument.
        what: &'static str,
    },
    /// A source pixel that is not a free cell.
    #[error("source pixel (row {row}, col {col}) is not a free cell")]
    SourceNotFree {
        /// Row of the offending pixel.
        row: usize,
        /// Column of the offending pixel.
        col: usize,
    },
    /// A traversal cost that is NaN, infinite or negative on a free cell.
    #[error("cost {value} at (row {row}, col {col}) is not a finite non-negative number")]
    InvalidCost {
        /// Row of the offending pixel.
        row: usize,
        /// Column of the offending pixel.
        col: usize,
        /// The value found.
        value: f32,
    },
    /// A scalar parameter outside its domain.
    #[error("{name} = {value} is invalid: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must satisfy.
        reason: &'static str,
    },
    /// A cell index outside the raster.
    #[error("{what} (row {row}, col {col}) lies outside the {rows}x{cols} raster")]
    OutOfBounds {
        /// Which argument.
        what: &'static str,
        /// Row given.
        row: usize,
        /// Column given.
        col: usize,
        /// Raster rows.
        rows: usize,
        /// Raster columns.
        cols: usize,
    },
    /// A grid with no traversable cell where one is needed.
    #[error("{what} has no free cell")]
    NoFreeCell {
        /// Which argument.
        what: &'static str,
    },
    /// A geometric argument that is not usable (too few vertices, NaN coordinates, ...).
    #[error("invalid shape: {0}")]
    InvalidShape(String),
}

/// `Result` with [`GeomError`].
pub type Result<T> = std::result::Result<T, GeomError>;

/// `Err(EmptyRaster)` when `shape` has a zero dimension.
pub(crate) fn check_nonempty(what: &'static str, shape: (usize, usize)) -> Result<()> {
    if shape.0 == 0 || shape.1 == 0 {
        return Err(GeomError::EmptyRaster {
            what,
            rows: shape.0,
            cols: shape.1,
        });
    }
    Ok(())
}

/// `Err(ShapeMismatch)` when `got != expected`.
pub(crate) fn check_shape(
    what: &'static str,
    expected: (usize, usize),
    got: (usize, usize),
) -> Result<()> {
    if expected != got {
        return Err(GeomError::ShapeMismatch {
            what,
            expected,
            got,
        });
    }
    Ok(())
}
