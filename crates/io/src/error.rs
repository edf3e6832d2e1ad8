//! The io crate's one error type.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a file an error was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Location {
    /// A 1-based line number in a text file or header.
    Line(u64),
    /// A byte offset from the start of the file.
    Byte(u64),
    /// The 0-based index of a point (LAS/LAZ records, where the byte offset is hidden by compression).
    Point(u64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(n) => write!(f, "line {n}"),
            Location::Byte(n) => write!(f, "byte {n}"),
            Location::Point(n) => write!(f, "point {n}"),
        }
    }
}

/// Everything that can go wrong reading or writing point clouds and meshes.
///
/// Every variant names the file (`<stdin>`/`<stdout>` for streams) so that a caller can print it as one line.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The operating system refused a read, write, rename or open.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The content does not follow its format.
    #[error("{}: {location}: {message}", .path.display())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// Where.
        location: Location,
        /// What is wrong.
        message: String,
    },
    /// The file ends before the data its header promises.
    #[error("{}: truncated at {location}: {message}", .path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Where the data ran out.
        location: Location,
        /// What was expected there.
        message: String,
    },
    /// A coordinate is NaN or infinite.
    #[error("{}: {location}: non-finite coordinate {value} (point {index})", .path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Where.
        location: Location,
        /// Index of the point in the file.
        index: u64,
        /// The offending value.
        value: f64,
    },
    /// A PLY property type outside the PLY specification.
    #[error("{}: {location}: unknown PLY property type '{ty}'", .path.display())]
    UnknownPlyType {
        /// The file.
        path: PathBuf,
        /// Header line.
        location: Location,
        /// The type as written.
        ty: String,
    },
    /// The `las` crate rejected the file.
    #[error("{}: {location}: {source}", .path.display())]
    Las {
        /// The file.
        path: PathBuf,
        /// Where (point index, or byte 0 for the header).
        location: Location,
        /// The cause.
        #[source]
        source: las::Error,
    },
    /// Neither the extension nor the content tell which format this is.
    #[error("{}: unrecognised format: {reason}", .path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// Why detection failed.
        reason: String,
    },
    /// A well-formed request this format cannot serve (LAS to stdout, a list property on vertices, ...).
    #[error("{}: {what}", .path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What is not supported.
        what: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn malformed(path: &Path, location: Location, message: impl Into<String>) -> Error {
        Error::Malformed {
            path: path.to_path_buf(),
            location,
            message: message.into(),
        }
    }

    pub(crate) fn truncated(path: &Path, location: Location, message: impl Into<String>) -> Error {
        Error::Truncated {
            path: path.to_path_buf(),
            location,
            message: message.into(),
        }
    }

    pub(crate) fn unsupported(path: &Path, what: impl Into<String>) -> Error {
        Error::Unsupported {
            path: path.to_path_buf(),
            what: what.into(),
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Error::Io { path, .. }
            | Error::Malformed { path, .. }
            | Error::Truncated { path, .. }
            | Error::NonFinite { path, .. }
            | Error::UnknownPlyType { path, .. }
            | Error::Las { path, .. }
            | Error::UnknownFormat { path, .. }
            | Error::Unsupported { path, .. } => path,
        }
    }
}
