//! The error type of the dataset pipeline.

use std::path::PathBuf;

/// Everything that can go wrong reading or writing datasets; each message is one line naming the
/// file where there is one.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// A file's content is malformed.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A configuration value is out of its domain.
    #[error("{0}")]
    Config(String),
    /// The annotator rejected a map.
    #[error(transparent)]
    Annotate(#[from] cofl_annotate::AnnotateError),
}

/// `Result` with [`DataError`].
pub type Result<T> = std::result::Result<T, DataError>;

/// Map an `std::io::Error` (or any error) on `path` to [`DataError::Io`].
pub(crate) fn io_err(path: &std::path::Path, e: impl std::fmt::Display) -> DataError {
    DataError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// A [`DataError::Format`] on `path`.
pub(crate) fn format_err(path: &std::path::Path, reason: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}
