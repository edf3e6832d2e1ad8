//! The pipeline's errors: what failed, on which file.

use std::path::PathBuf;

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing a point file.
    #[error(transparent)]
    Io(#[from] pointclean_io::Error),
    /// Tiling, spilling or loading tiles.
    #[error(transparent)]
    Spatial(#[from] pointclean_spatial::Error),
    /// Loading or running a network.
    #[error(transparent)]
    Model(#[from] pointclean_model::Error),
    /// A candle tensor operation.
    #[error("network: {0}")]
    Tensor(#[from] candle_core::Error),
    /// Scratch files.
    #[error("{}: {source}", path.display())]
    Scratch {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Reading or writing one of the run's own files (a manifest, a job's record, an input's digest).
    #[error("{}: {source}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A catalogue's manifest does not fit what is on disk (an input changed, another model, no such job).
    #[error("{0}")]
    Plan(String),
    /// The options do not make a run.
    #[error("{0}")]
    Options(String),
    /// The run was interrupted (Ctrl-C); nothing was written.
    #[error("interrupted; no output was written")]
    Cancelled,
    /// A check of the pipeline's own bookkeeping failed (a bug).
    #[error("internal error: {0}")]
    Internal(String),
}

/// An error as one line, as the CLI prints it after `pointclean: ` (and the Python package raises it): its message
/// and each cause it does not already say.
pub fn one_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut msg = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let s = c.to_string();
        if !msg.contains(&s) {
            msg.push_str(": ");
            msg.push_str(&s);
        }
        cause = c.source();
    }
    msg.replace('\n', " ")
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, Error>;
