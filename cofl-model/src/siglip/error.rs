//! The errors of the SigLIP loader and runner; every message is one line naming the file.

use std::path::{Path, PathBuf};

/// Collapses a multi-line message (candle errors can carry backtraces) onto one line.
pub(crate) fn one_line(message: impl std::fmt::Display) -> String {
    let text = message.to_string();
    let mut parts = text.lines().map(str::trim).filter(|l| !l.is_empty());
    let mut out = parts.next().unwrap_or_default().to_string();
    for part in parts {
        out.push_str("; ");
        out.push_str(part);
    }
    out
}

/// Everything that can go wrong loading or running the SigLIP towers.
#[derive(Debug, thiserror::Error)]
pub enum SiglipError {
    /// A file could not be read, written or renamed.
    #[error("{}: {message}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        message: String,
    },
    /// `config.json` is not a valid SigLIP config.
    #[error("{}: invalid SigLIP config: {message}", path.display())]
    Config {
        /// The config file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A safetensors file could not be parsed, or its tensors do not fit the config.
    #[error("{}: {message}", path.display())]
    Weights {
        /// The safetensors file (or the directory of a sharded checkpoint).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A tensor the runner needs is missing from an inputs file.
    #[error("{}: no tensor named `{name}`", path.display())]
    MissingTensor {
        /// The safetensors file.
        path: PathBuf,
        /// The missing name.
        name: String,
    },
    /// An input tensor has the wrong rank, dtype or size.
    #[error("{}: tensor `{name}`: {message}", path.display())]
    BadInput {
        /// The safetensors file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// `tokenizer.json` could not be loaded or used.
    #[error("{}: tokenizer: {message}", path.display())]
    Tokenizer {
        /// The tokenizer file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An image could not be decoded.
    #[error("{}: cannot decode image: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What the decoder said.
        message: String,
    },
    /// The model is not in the local Hugging Face cache and the hub may not be asked
    /// (`HF_HUB_OFFLINE`).
    #[error(
        "{repo}@{revision}: not in the Hugging Face cache (looked for {}) and HF_HUB_OFFLINE is \
         set; download it elsewhere (config.json, model.safetensors, tokenizer.json) and pass \
         that directory instead (e.g. `--model DIR`)",
        cache.display()
    )]
    NotCached {
        /// The repository id, `org/name`.
        repo: String,
        /// The pinned revision.
        revision: String,
        /// The snapshot directory that was looked for.
        cache: PathBuf,
    },
    /// Downloading a hub model failed.
    #[error("{repo}: download from the Hugging Face hub failed: {message}")]
    Download {
        /// The repository id, `org/name`.
        repo: String,
        /// What hf-hub said.
        message: String,
    },
    /// Neither an existing directory nor a hub id (`ORG/NAME[@REVISION]`).
    #[error(
        "{}: not a model directory, nor a Hugging Face hub id (ORG/NAME or ORG/NAME@REVISION)",
        path.display()
    )]
    NotAModel {
        /// What was given.
        path: PathBuf,
    },
    /// A tensor operation failed while running the towers.
    #[error("{}: {message}", path.display())]
    Compute {
        /// The model directory or input file being processed.
        path: PathBuf,
        /// What candle said.
        message: String,
    },
}

impl SiglipError {
    pub(crate) fn io(path: &Path, err: &std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            message: one_line(err),
        }
    }

    pub(crate) fn weights(path: &Path, err: impl std::fmt::Display) -> Self {
        Self::Weights {
            path: path.to_path_buf(),
            message: one_line(err),
        }
    }

    pub(crate) fn compute(path: &Path, err: impl std::fmt::Display) -> Self {
        Self::Compute {
            path: path.to_path_buf(),
            message: one_line(err),
        }
    }
}
