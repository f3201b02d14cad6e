//! Typed errors. Every error that comes from a file names that file, and the line
//! or key where one applies.

use std::path::{Path, PathBuf};

/// Result alias used throughout `rgbd`.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong while reading, validating or writing RGB-D data.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system error on a named file or folder. The system's error is part
    /// of the message, not a `source()`, so that error chains (`anyhow`'s `{:#}`) do not
    /// print it twice.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// A file that exists but cannot be decoded as an image.
    #[error("{}: cannot decode image: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What the decoder said.
        message: String,
    },
    /// A text file with a malformed line.
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The text file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with the line.
        message: String,
    },
    /// A registry (`datasets.toml`) error at a known line, column and key.
    #[error("{}:{line}:{column}: {key}: {message}", path.display())]
    Registry {
        /// The registry file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The dotted key, e.g. `datasets.tum_desk.depth_scale`.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// Data that decodes but violates an invariant (sizes, finiteness, ranges).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file or folder the data came from.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A request that does not fit the data (unknown dataset, frame out of range).
    #[error("{0}")]
    Lookup(String),
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl AsRef<Path>, error: std::io::Error) -> Self {
        Self::Io {
            path: path.as_ref().to_path_buf(),
            error,
        }
    }

    /// An [`Error::Parse`] for line `line` (1-based) of `path`.
    pub fn parse(path: impl AsRef<Path>, line: usize, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.as_ref().to_path_buf(),
            line,
            message: message.into(),
        }
    }

    /// An [`Error::Invalid`] for `path`.
    pub fn invalid(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }

    /// An [`Error::Image`] for `path`.
    pub fn image(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Self::Image {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }
}

/// Reads a whole text file, naming it on failure.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// The message of an error a test expects (without printing a large `Ok` value).
#[cfg(test)]
pub(crate) fn expect_err<T>(r: Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_io_error_names_its_file_and_says_its_reason_once() {
        let e = Error::io("/data/x.png", std::io::Error::other("disk on fire"));
        assert_eq!(e.to_string(), "/data/x.png: disk on fire");
        // The reason is in the message, not repeated as a source by error chains.
        assert!(std::error::Error::source(&e).is_none());
    }
}
