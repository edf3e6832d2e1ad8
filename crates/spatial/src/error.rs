//! The spatial crate's error type.

use std::path::PathBuf;

/// What can go wrong tiling and spilling.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Reading or writing scratch space failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The scratch file or directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A spill file does not hold what was written to it.
    #[error("{}: corrupt spill at byte {offset}: {message}", .path.display())]
    Corrupt {
        /// The spill file.
        path: PathBuf,
        /// Where.
        offset: u64,
        /// What is wrong.
        message: String,
    },
    /// A tiling request that cannot be met (non-finite bounds, a non-positive tile size...).
    #[error("invalid tiling: {0}")]
    Tiling(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
