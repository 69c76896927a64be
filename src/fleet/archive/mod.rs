//! HDF5 archives of vibration records: reading the user's layout and writing archives and
//! report tables.
//!
//! The HDF5 C library's error-stack printing is silenced by `hdf5-metno` itself on first use,
//! so failures surface only as [`Error`] values.

//! [`read`] opens the user's archives and checks their layout; [`write`] writes archives and
//! report tables, atomically.

pub(crate) mod mapped;
mod raw;
mod read;
mod storage;
mod write;

pub use mapped::MAPPED_READS_ENV;
pub(crate) use raw::read_records_at;
pub use read::*;
pub use write::*;

use std::path::Path;

use hdf5::File;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Where the datasets live inside an archive (absolute HDF5 paths).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Layout {
    /// 2-D numeric signal, `[n_records, n_samples]`, with attribute `sample_rate_hz`.
    pub signal: String,
    /// Optional 1-D input (carrier) speed per record, rpm.
    pub input_rpm: String,
    /// Optional 1-D record ids: strings, or integers (read as their decimal text).
    pub id: String,
    /// Optional 1-D record labels: strings, integers, or enum values (read as their names).
    pub label: String,
    /// Optional group whose attributes hold the tooth counts.
    pub gearbox: String,
    /// The signal is stored `[n_samples, n_records]`, as MATLAB v7.3 stores an
    /// n_records × n_samples matrix; 1-D datasets may then be `[n, 1]` or `[1, n]`.
    pub transposed: bool,
    /// Optional scalar dataset holding the sample rate in Hz (a MATLAB variable such as `fs`),
    /// read when the signal has no `sample_rate_hz` attribute. Empty: none.
    pub sample_rate: String,
}

impl Layout {
    /// The layout of a MATLAB v7.3 `.mat` file: the records are variable `signal` (an
    /// n_records × n_samples matrix), the speeds and the sample rate optional variables.
    pub fn mat(signal: &str, input_rpm: Option<&str>, sample_rate: Option<&str>) -> Self {
        let var = |v: &str| format!("/{}", v.trim_start_matches('/'));
        Layout {
            signal: var(signal),
            input_rpm: input_rpm.map(var).unwrap_or_default(),
            id: String::new(),
            label: String::new(),
            gearbox: "/gearbox".into(),
            transposed: true,
            sample_rate: sample_rate.map(var).unwrap_or_default(),
        }
    }
}

impl Default for Layout {
    fn default() -> Self {
        Layout {
            signal: "/records/signal".into(),
            input_rpm: "/records/input_rpm".into(),
            id: "/records/id".into(),
            label: "/records/label".into(),
            gearbox: "/gearbox".into(),
            transposed: false,
            sample_rate: String::new(),
        }
    }
}

/// A file builder with HDF5's `flock` locking off. Reads then work on file systems without
/// locks (NFS, Lustre) and on files whose lock a child process inherited: HDF5 opens files
/// without `O_CLOEXEC`, so any process spawned while a file is open keeps its lock alive.
/// Writes go to a private temporary file, where a lock protects nothing.
fn unlocked() -> hdf5::file::FileBuilder {
    let mut b = File::with_options();
    b.with_fapl(|p| p.file_locking(false));
    b
}

/// Opens `path` for reading; a file that is missing or unreadable, a folder, or no regular
/// file, is said to be so rather than "not an HDF5 file".
fn open_unlocked(path: &Path) -> Result<File> {
    check_regular_file(path)?;
    // The hdf5 crate opens by `&str`: such a file was refused as "not an HDF5 file".
    if path.to_str().is_none() {
        return Err(Error::archive(path, not_utf8_reason(path)));
    }
    unlocked().open(path).map_err(|e| {
        let e = e.to_string();
        // HDF5 refuses a second open of a file this process holds with other locking flags
        // (h5py's default is on): the file is fine.
        let reason = if e.contains("file locking flag values don't match") {
            format!(
                "is already open in this process with HDF5 file locking on (h5py's default): \
                 close it there, open it with h5py.File(path, 'r', locking=False), or read \
                 through the worker (not in-process) ({e})"
            )
        } else {
            format!("cannot be opened as HDF5 (not an HDF5 file, or truncated or corrupt): {e}")
        };
        Error::archive(path, reason)
    })
}

/// Why an archive whose name is not UTF-8 is not read, naming it with [`path_text`] so that
/// two such names stay apart.
pub fn not_utf8_reason(path: &Path) -> String {
    format!(
        "its name ({}) is not valid UTF-8, and the HDF5 library opens files by UTF-8 names \
         only: rename it",
        path_text(path)
    )
}

/// A path as text for messages and keys: as given when it is UTF-8; otherwise each byte that
/// is not UTF-8 is written `\xNN`, so that two such names stay apart (`display()` makes both
/// `x\xff.h5` and `x\xfe.h5` into `x\u{FFFD}.h5`).
pub fn path_text(path: &Path) -> std::borrow::Cow<'_, str> {
    if let Some(text) = path.to_str() {
        return std::borrow::Cow::Borrowed(text);
    }
    #[cfg(unix)]
    {
        use std::fmt::Write;
        use std::os::unix::ffi::OsStrExt;
        let mut out = String::new();
        for chunk in path.as_os_str().as_bytes().utf8_chunks() {
            out.push_str(chunk.valid());
            for b in chunk.invalid() {
                let _ = write!(out, "\\x{b:02X}");
            }
        }
        std::borrow::Cow::Owned(out)
    }
    #[cfg(not(unix))]
    {
        path.to_string_lossy()
    }
}

/// An error unless `path` (links followed) is a regular file: checked before anything opens
/// it, as opening a FIFO waits for a writer, for good, and a device is no archive.
pub(crate) fn check_regular_file(path: &Path) -> Result<()> {
    match crate::error::not_a_regular_file(path) {
        Ok(None) => Ok(()),
        Ok(Some(crate::error::A_DIRECTORY)) => {
            Err(Error::archive(path, "is a directory, not an HDF5 file"))
        }
        Ok(Some(kind)) => Err(Error::archive(
            path,
            format!("is not a regular file ({kind}), so not an HDF5 archive"),
        )),
        Err(error) => Err(Error::Io {
            path: path.to_path_buf(),
            error,
        }),
    }
}

#[cfg(test)]
pub(crate) mod tests;
