//! The library's error type. Every variant names what failed (file, record, parameter) and why,
//! so the binary can report it and carry on with the rest of the batch.

use std::path::PathBuf;

/// Result alias used across the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Tooth counts or planet angles that cannot describe a planetary gear set.
    #[error("invalid gearbox geometry: {reason}")]
    Geometry { reason: String },

    /// A model, comb or indicator parameter out of range.
    #[error("invalid parameter `{name}`: {reason}")]
    Parameter { name: &'static str, reason: String },

    /// A file that cannot be opened or does not hold what the layout asks for.
    #[error("{}: {reason}", file.display())]
    Archive { file: PathBuf, reason: String },

    /// One record of an archive that cannot be diagnosed; the others still can.
    #[error("{}: record {record}: {reason}", file.display())]
    Record {
        file: PathBuf,
        record: usize,
        reason: String,
    },

    /// A baseline that does not belong to the gearbox or record layout under test.
    #[error("baseline {}: {reason}", file.display())]
    Baseline { file: PathBuf, reason: String },

    /// A compute backend that is unavailable or failed.
    #[error("backend {backend}: {reason}")]
    Backend { backend: String, reason: String },

    /// A figure that could not be drawn (no font, an unwritable file, a record too short).
    #[error("figure {}: {reason}", path.display())]
    Figure { path: PathBuf, reason: String },

    /// A dynamic simulation that cannot run or did not converge.
    #[error("simulation: {reason}")]
    Simulation { reason: String },

    /// A failure recorded earlier (read back from a run's journal), as it was reported.
    #[error("{message}")]
    Journaled { message: String },

    /// A file or folder that cannot be read or written. The reason is in the message, not in
    /// `source()` as well: `{:#}` would print it twice.
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
}

impl Error {
    pub fn geometry(reason: impl Into<String>) -> Self {
        Error::Geometry {
            reason: reason.into(),
        }
    }

    pub fn parameter(name: &'static str, reason: impl Into<String>) -> Self {
        Error::Parameter {
            name,
            reason: reason.into(),
        }
    }

    pub fn archive(file: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Archive {
            file: file.into(),
            reason: reason.into(),
        }
    }

    pub fn record(file: impl Into<PathBuf>, record: usize, reason: impl Into<String>) -> Self {
        Error::Record {
            file: file.into(),
            record,
            reason: reason.into(),
        }
    }
}
