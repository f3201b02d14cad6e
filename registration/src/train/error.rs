//! Why training cannot go on: the trainer's typed error.
//!
//! Messages name the file, the checkpoint or the setting at fault, as the toolkit's
//! bad-input rule asks; a binary prints them as they are.

use std::path::{Path, PathBuf};

/// Why a training run, a checkpoint read or a subsequence stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file or folder could not be read, written, moved or removed.
    #[error("{action} {}: {error}", path.display())]
    Io {
        /// What was being done ("reading", "writing", "moving", ...).
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// A file holds something else than it should (JSON, weights), or the library
    /// that reads or writes it failed.
    #[error("{action} {}: {why}", path.display())]
    File {
        /// What was being done ("parsing", "loading", "writing").
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// What went wrong.
        why: String,
    },
    /// The configuration, the data or the model cannot give a run (or a subsequence):
    /// the message says which and why.
    #[error("{0}")]
    Invalid(String),
    /// The dataset could not be read.
    #[error(transparent)]
    Data(#[from] rgbd::Error),
    /// The field (frame-to-model) could not run.
    #[error(transparent)]
    Field(#[from] field::OptimizeError),
}

impl TrainError {
    /// `action` on `path` failed with `error`.
    pub fn io(action: &'static str, path: &Path, error: std::io::Error) -> Self {
        TrainError::Io {
            action,
            path: path.to_path_buf(),
            error,
        }
    }

    /// `action` on file `path` failed: `why`.
    pub fn file(action: &'static str, path: &Path, why: impl std::fmt::Display) -> Self {
        TrainError::File {
            action,
            path: path.to_path_buf(),
            why: why.to_string(),
        }
    }

    /// The run cannot go on: `why`.
    pub fn invalid(why: impl std::fmt::Display) -> Self {
        TrainError::Invalid(why.to_string())
    }
}

/// A result of the trainer.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;

/// Fails with [`TrainError::Invalid`] and the formatted message unless `cond` holds.
macro_rules! ensure {
    ($cond:expr, $($why:tt)+) => {
        if !$cond {
            return Err($crate::train::TrainError::Invalid(format!($($why)+)));
        }
    };
}

/// Fails with [`TrainError::Invalid`] and the formatted message.
macro_rules! bail {
    ($($why:tt)+) => {
        return Err($crate::train::TrainError::Invalid(format!($($why)+)))
    };
}

pub(crate) use {bail, ensure};
