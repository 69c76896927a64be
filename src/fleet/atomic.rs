//! Files written whole or not at all: a temporary file beside the target, synced, then renamed
//! over it, so that an interrupted run never leaves a half-written report or baseline.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes bytes to a temporary file beside `path`, syncs it, and renames it over `path`.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically_with(path, |w| w.write_all(bytes))
}

/// Writes through `fill` to a temporary file beside `path`, syncs it, and renames it over
/// `path`: a reader sees the old file or the whole new one, never a part.
pub fn write_atomically_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        error: source,
    };
    // Through a link, its target is replaced and the link kept.
    let target = output_target(path)?;
    let path = target.as_path();
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| Error::archive(path, "output path has no file name"))?;
    remove_stale_temporaries(path);
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        fill(&mut f)?;
        let f = f.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

/// The file that writing `path` replaces: `path` itself, or the end of the symlinks at it
/// (the target is replaced and the links stay; a dangling link's target is created). An
/// existing path that is not a regular file (a folder, a device such as `/dev/stdout`, a
/// FIFO, a socket) is refused: the rename would replace it, and a FIFO may wait for good.
pub fn output_target(path: &Path) -> Result<PathBuf> {
    let refuse = |kind: &str| {
        Error::archive(
            path,
            format!(
                "is {kind}, not a regular file: outputs are written to a temporary file and \
                 renamed over their path, which would replace it; give the path of a file \
                 (a symlink to a file is followed)"
            ),
        )
    };
    match std::fs::metadata(path) {
        // The kernel follows the links (also /proc's, which name no path).
        Ok(m) if m.is_file() => {
            let linked = std::fs::symlink_metadata(path).is_ok_and(|l| l.file_type().is_symlink());
            if !linked {
                return Ok(path.to_path_buf());
            }
            // `/dev/stdout` redirected to a file (`>> log`): replacing that file would lose
            // what it held.
            if follow_links(path)?.starts_with("/proc") {
                return Err(refuse("a descriptor of this process (such as /dev/stdout)"));
            }
            std::fs::canonicalize(path).map_err(|error| Error::Io {
                path: path.to_path_buf(),
                error,
            })
        }
        Ok(m) if m.is_dir() => Err(refuse("a folder")),
        Ok(m) => Err(refuse(crate::error::special_kind(&m.file_type()))),
        // Nothing there, or a dangling link: its target is created.
        Err(_) => follow_links(path),
    }
}

/// Where the symlinks at `path` lead, followed by hand (40 at most, as the kernel does).
fn follow_links(path: &Path) -> Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::read_link(&p) {
            Ok(t) if t.is_absolute() => p = t,
            Ok(t) => {
                let dir = p.parent().map(Path::to_path_buf).unwrap_or_default();
                p = dir.join(t);
            }
            Err(_) => return Ok(p),
        }
    }
    Err(Error::archive(path, "too many levels of symbolic links"))
}

/// Removes the temporary files that runs killed while writing `path` left beside it
/// (`.NAME.PID.tmp`, and `.NAME.PID.N.tmp` of the HDF5 writer), each as big as the file,
/// when their process is gone: a PID that names no live process on this machine. A file of
/// a live process (another run writing the same path) is left alone, as is anything that
/// cannot be removed.
pub fn remove_stale_temporaries(path: &Path) {
    for stale in stale_temporaries(path) {
        let _ = std::fs::remove_file(stale);
    }
}

/// The temporary files beside `path` whose writer is no longer alive (see
/// [`remove_stale_temporaries`]).
fn stale_temporaries(path: &Path) -> Vec<std::path::PathBuf> {
    let (Some(name), dir) = (
        path.file_name().and_then(|n| n.to_str()),
        path.parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new(".")),
    ) else {
        return Vec::new();
    };
    let prefix = format!(".{name}.");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| {
            let e = e.ok()?;
            let file = e.file_name();
            let middle = file.to_str()?.strip_prefix(&prefix)?.strip_suffix(".tmp")?;
            // PID, or PID.N: digits only.
            let (pid, n) = middle.split_once('.').unwrap_or((middle, "0"));
            let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
            if !(digits(pid) && digits(n)) {
                return None;
            }
            let pid: u32 = pid.parse().ok()?;
            let is_file = e.file_type().ok()?.is_file();
            (is_file && pid != std::process::id() && !process_alive(pid)).then(|| e.path())
        })
        .collect()
}

/// Whether a process `pid` lives on this machine (kill(pid, 0): only ESRCH says it does not).
pub fn process_alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else {
            return false;
        };
        if pid <= 0 {
            return true;
        }
        // SAFETY: signal 0 only checks that the process exists; nothing is sent.
        let r = unsafe { libc::kill(pid, 0) };
        r == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Through a link (also a dangling one), the target is written and the link stays; a
    /// FIFO and a folder are refused, and left as they are.
    #[test]
    fn outputs_through_links_write_the_target_and_special_files_are_refused() {
        use std::os::unix::fs::{symlink, FileTypeExt};
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("runs")).unwrap();
        std::fs::write(d.join("runs/target.json"), b"old\n").unwrap();
        symlink("runs/target.json", d.join("latest.json")).unwrap();
        symlink("latest.json", d.join("twice.json")).unwrap();
        write_atomically(&d.join("twice.json"), b"new\n").unwrap();
        assert_eq!(std::fs::read(d.join("runs/target.json")).unwrap(), b"new\n");
        for link in ["latest.json", "twice.json"] {
            let m = std::fs::symlink_metadata(d.join(link)).unwrap();
            assert!(m.file_type().is_symlink(), "{link} replaced");
        }
        symlink("runs/fresh.json", d.join("dangling.json")).unwrap();
        write_atomically(&d.join("dangling.json"), b"made\n").unwrap();
        assert_eq!(std::fs::read(d.join("runs/fresh.json")).unwrap(), b"made\n");
        assert!(std::fs::symlink_metadata(d.join("dangling.json"))
            .unwrap()
            .file_type()
            .is_symlink());

        let fifo = d.join("pipe.json");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a path string that outlives the call.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        symlink("pipe.json", d.join("to-pipe.json")).unwrap();
        for p in [&fifo, &d.join("to-pipe.json")] {
            let e = write_atomically(p, b"x").unwrap_err().to_string();
            assert!(e.contains("is a FIFO, not a regular file"), "{e}");
        }
        assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
        let e = write_atomically(&d.join("runs"), b"x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a folder, not a regular file"), "{e}");
        // A link into /proc (as /dev/stdout is) names a descriptor, not a file to replace.
        symlink("/proc/self/fd/0", d.join("stdin.json")).unwrap();
        if std::fs::metadata(d.join("stdin.json")).is_ok_and(|m| m.is_file()) {
            let e = output_target(&d.join("stdin.json"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("a descriptor of this process"), "{e}");
        }
    }

    /// A PID that no process holds: one above the kernel's largest.
    fn dead_pid() -> u32 {
        let max: u32 = std::fs::read_to_string("/proc/sys/kernel/pid_max")
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(4_194_304);
        assert!(!process_alive(max + 1));
        max + 1
    }

    /// The temporary files of killed runs writing the same file are removed when it is next
    /// written; those of live processes, of other files, and anything else stay.
    #[test]
    fn stale_temporaries_of_dead_writers_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let dead = dead_pid();
        let live = std::process::id();
        let parent = std::os::unix::process::parent_id();
        let keep = [
            format!(".r.json.{parent}.tmp"),
            format!(".other.json.{dead}.tmp"),
            format!(".r.json.{dead}.x.tmp"),
            "r.json.1.tmp".to_string(),
            format!(".r.json.{live}.tmp.bak"),
        ];
        let gone = [
            format!(".r.json.{dead}.tmp"),
            format!(".r.json.{dead}.0.tmp"),
        ];
        for n in keep.iter().chain(&gone) {
            std::fs::write(d.join(n), b"partial").unwrap();
        }
        write_atomically(&d.join("r.json"), b"whole\n").unwrap();
        assert_eq!(std::fs::read(d.join("r.json")).unwrap(), b"whole\n");
        for n in &gone {
            assert!(!d.join(n).exists(), "{n} left");
        }
        for n in &keep {
            assert!(d.join(n).exists(), "{n} removed");
        }
    }
}
