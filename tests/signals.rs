//! Signals a run meets from its surroundings: a file size limit (`ulimit -f`).

use crate::common;

use common::*;
use std::os::unix::process::{CommandExt, ExitStatusExt};

/// A run under a file size limit too small for its journal fails with an error naming the
/// file (EFBIG), not silently of SIGXFSZ, and keeps its journal for `--resume`.
#[test]
fn a_file_size_limit_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (base, test, _) = write_fleet(dir.path(), &fleet_config(&[0.6], 1, 7));
    let out = dir.path().join("r.json");
    let mut c = epicycle_command();
    c.args(["diagnose", test.to_str().unwrap(), "--baseline"])
        .arg(&base)
        .args(["--quiet", "--chunk-records", "1", "--output"])
        .arg(&out);
    // SAFETY: setrlimit between fork and exec touches only the child's limits.
    unsafe {
        c.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: 3000,
                rlim_max: 3000,
            };
            libc::setrlimit(libc::RLIMIT_FSIZE, &lim);
            Ok(())
        });
    }
    let o = c.output().unwrap();
    let err = stderr(&o);
    assert_eq!(
        o.status.signal(),
        None,
        "killed by a signal: {:?}: {err}",
        o.status
    );
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(".r.json.journal") && err.contains("File too large"),
        "{err}"
    );
    assert!(!out.exists());
    // The limit lifted, the run resumes to the end.
    let o = epicycle_command()
        .args(["diagnose", test.to_str().unwrap(), "--baseline"])
        .arg(&base)
        .args(["--quiet", "--resume", "--output"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(out.exists());
}
