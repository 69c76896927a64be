//! Archives whose names are not UTF-8: the HDF5 library opens files by UTF-8 names only, so
//! such a file is refused as what it is (its name), each one with its own message, rather
//! than as "not an HDF5 file".

use crate::common;

use common::*;
use std::ffi::OsStr;
use std::os::unix::ffi::OsStrExt;
use std::path::PathBuf;

/// Two copies of the bundled fleet named `x\xFF.h5` and `x\xFE.h5`, and one named `ok.h5`.
fn named_copies(dir: &std::path::Path) -> [PathBuf; 2] {
    let (fleet, _) = paper_box();
    std::fs::copy(&fleet, dir.join("ok.h5")).unwrap();
    [b"x\xFF.h5", b"x\xFE.h5"].map(|name| {
        let path = dir.join(OsStr::from_bytes(name));
        std::fs::copy(&fleet, &path).unwrap();
        path
    })
}

#[test]
fn archives_named_in_other_encodings_are_refused_by_their_names() {
    let dir = tempfile::tempdir().unwrap();
    named_copies(dir.path());
    let (_, baseline) = paper_box();
    for reader in [None, Some("--in-process")] {
        let mut cmd = epicycle_command();
        cmd.arg("diagnose")
            .arg(dir.path())
            .arg("--baseline")
            .arg(&baseline)
            .args(["--format", "json"]);
        cmd.args(reader);
        let o = cmd.output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{reader:?}: {err}");
        assert!(!err.contains("not an HDF5 file"), "{reader:?}: {err}");
        for byte in ["FF", "FE"] {
            let want = format!(
                "its name ({}/x\\x{byte}.h5) is not valid UTF-8, and the HDF5 library opens \
                 files by UTF-8 names only: rename it",
                dir.path().display()
            );
            assert!(err.contains(&want), "{reader:?}: no `{want}` in\n{err}");
        }
        // The good file beside them is diagnosed; each refused file has its own error row.
        let rows = json_lines(&stdout(&o));
        assert_eq!(rows_of_file(&rows, "ok.h5").len(), 11, "{reader:?}");
        let refused: Vec<&str> = rows
            .iter()
            .filter_map(|r| r["error"].as_str())
            .filter(|e| e.contains("is not valid UTF-8"))
            .collect();
        assert_eq!(refused.len(), 2, "{reader:?}: {refused:?}");
        assert_ne!(refused[0], refused[1], "{reader:?}");
    }
}

#[test]
fn inspect_names_the_encoding_of_the_name() {
    let dir = tempfile::tempdir().unwrap();
    let [ff, _] = named_copies(dir.path());
    let o = epicycle_command().arg("inspect").arg(&ff).output().unwrap();
    let text = format!("{}{}", stdout(&o), stderr(&o));
    assert!(!o.status.success(), "{text}");
    assert!(
        text.contains("x\\xFF.h5) is not valid UTF-8") && !text.contains("not an HDF5 file"),
        "{text}"
    );
}
