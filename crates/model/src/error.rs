//! The model crate's error type.

use std::path::PathBuf;

/// What can go wrong building, loading or training a network.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A tensor operation failed (shapes, devices, safetensors contents).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// Reading or writing a weights, config or checkpoint file failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A model JSON or training state that does not parse.
    #[error("{}: {message}", .path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
