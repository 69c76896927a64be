//! The library's error type. Every variant names what failed (file, record, parameter) and why,
//! so the binary can report it and carry on with the rest of the batch.

use std::path::{Path, PathBuf};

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

/// Reads a text file the user named (settings, a saved baseline, a map, a report) whole.
/// Anything but a regular file is refused before it is opened: reading a FIFO waits for a
/// writer, for good.
pub fn read_text_file(path: &Path) -> Result<String> {
    let io = |error| Error::Io {
        path: path.to_path_buf(),
        error,
    };
    if let Some(kind) = not_a_regular_file(path).map_err(io)? {
        return Err(Error::archive(
            path,
            format!("is {kind}, not a regular file"),
        ));
    }
    std::fs::read_to_string(path).map_err(io)
}

/// What [`not_a_regular_file`] calls a folder.
pub const A_DIRECTORY: &str = "a directory";

/// What `path` (links followed) is when it is not a regular file ("a directory", "a FIFO"...),
/// None when it is one; found without opening it.
pub fn not_a_regular_file(path: &Path) -> std::io::Result<Option<&'static str>> {
    let meta = std::fs::metadata(path)?;
    Ok(if meta.is_file() {
        None
    } else if meta.is_dir() {
        Some(A_DIRECTORY)
    } else {
        Some(special_kind(&meta.file_type()))
    })
}

/// What a file that is neither a regular file nor a folder is, in words.
pub fn special_kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_char_device() {
            return "a character device";
        }
    }
    #[cfg(not(unix))]
    let _ = t;
    "a special file"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_is_refused_without_being_opened() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("settings.toml");
        let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: `name` is a NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0);
        // Opening it would wait for a writer: the test would hang, not fail.
        let e = read_text_file(&fifo).unwrap_err().to_string();
        assert!(e.contains("is a FIFO, not a regular file"), "{e}");
        let e = read_text_file(dir.path()).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        let text = dir.path().join("a.toml");
        std::fs::write(&text, "x = 1\n").unwrap();
        assert_eq!(read_text_file(&text).unwrap(), "x = 1\n");
    }
}
