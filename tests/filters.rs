//! Archives compressed by an HDF5 filter plugin (Debian's hdf5-filter-plugin: lz4, bzip2).
//!
//! The binary links HDF5 statically (build.rs) and exports its symbols, so a plugin the library
//! loads calls back into that copy. These tests hold it to reading such an archive exactly as
//! its uncompressed twin, through the worker and in-process, and to a clear per-record error
//! when the plugin cannot be found.

use crate::common;

use common::*;
use std::path::{Path, PathBuf};

/// HDF5's registered id of the lz4 filter.
const LZ4: u32 = 32004;

/// Writes `dir/fleet-lz4.h5`, a copy of the bundled fleet whose `/records/signal` is
/// lz4-compressed, with h5py; None (after saying why) where h5py or the lz4 plugin is missing.
fn lz4_fleet(dir: &Path) -> Option<PathBuf> {
    let (src, dst) = (paper_box().0, dir.join("fleet-lz4.h5"));
    let py = h5py()?;
    let available = run_python(
        py,
        &format!("import h5py; print(h5py.h5z.filter_avail({LZ4}))"),
    );
    if available.trim() != "True" {
        missing(
            "hdf5-plugins",
            "HDF5 has no lz4 filter plugin (install hdf5-filter-plugin)",
        );
        return None;
    }
    let filters = run_python(
        py,
        &format!(
            r#"
import h5py
with h5py.File({src:?}, "r") as s, h5py.File({dst:?}, "w") as d:
    s.copy("gearbox", d)
    g = d.create_group("records")
    for name in s["records"]:
        if name != "signal":
            s.copy("records/" + name, g)
    x = s["records/signal"]
    y = g.create_dataset("signal", data=x[...], chunks=x.chunks, compression={LZ4})
    for k, v in x.attrs.items():
        y.attrs[k] = v
    print(list(y._filters))
"#
        ),
    );
    assert!(
        filters.contains(&LZ4.to_string()),
        "not compressed: {filters}"
    );
    Some(dst)
}

/// The report's rows without the file name, which is all that may differ between twins.
fn rows_without_file(out: &std::process::Output) -> Vec<serde_json::Value> {
    assert!(out.status.success(), "{}", stderr(out));
    json_lines(&stdout(out))
        .into_iter()
        .map(|mut r| {
            r.as_object_mut().unwrap().remove("file");
            r
        })
        .collect()
}

#[test]
fn plugin_compressed_archives_diagnose_as_their_uncompressed_twins() {
    let dir = tempfile::tempdir().unwrap();
    let (fleet, baseline) = paper_box();
    let Some(compressed) = lz4_fleet(dir.path()) else {
        return;
    };
    let plain = rows_without_file(&diagnose_paths(&fleet, &baseline, &[]));
    assert!(plain.len() >= 9, "{} rows", plain.len());
    for reader in [&[][..], &["--in-process"][..]] {
        let rows = rows_without_file(&diagnose_paths(&compressed, &baseline, reader));
        assert_eq!(rows, plain, "reader {reader:?}");
    }
}

#[test]
fn a_missing_filter_plugin_fails_the_file_once_with_the_filters_name() {
    let dir = tempfile::tempdir().unwrap();
    let baseline = paper_box().1;
    let Some(compressed) = lz4_fleet(dir.path()) else {
        return;
    };
    let no_plugins = dir.path().join("no-plugins");
    std::fs::create_dir(&no_plugins).unwrap();
    let out = epicycle_command()
        .args(["diagnose", compressed.to_str().unwrap(), "--baseline"])
        .arg(&baseline)
        .args(["--format", "json", "--quiet"])
        .env("HDF5_PLUGIN_PATH", &no_plugins)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    // Refused at open, once for the file, not record by record with the library's words.
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert!(rows[0]["record"].is_null(), "{}", rows[0]);
    let error = rows[0]["error"].as_str().unwrap_or_default();
    for want in [
        "is compressed with HDF5 filter",
        "lz4",
        &format!("HDF5_PLUGIN_PATH is {}", no_plugins.display()),
    ] {
        assert!(error.contains(want), "missing {want:?} in {error}");
    }
}

/// Where libhdf5-dev installs the static archive beside its settings (Debian's layout, as
/// build.rs looks for it), the binary carries HDF5 and does not load the shared library and
/// the 36 libraries behind it (about 9 ms at every process start).
#[test]
#[cfg(target_os = "linux")]
fn the_binary_links_hdf5_statically_where_the_archive_is_installed() {
    let dir = Path::new("/usr/lib/x86_64-linux-gnu/hdf5/serial");
    let wanted = option_env!("EPICYCLE_HDF5_STATIC") != Some("0")
        && option_env!("HDF5_DIR").is_none()
        && dir.join("libhdf5.a").is_file()
        && dir.join("libhdf5.settings").is_file();
    if !wanted {
        let _ = std::io::Write::write_all(
            &mut std::io::stderr(),
            b"SKIPPED: the_binary_links_hdf5_statically_where_the_archive_is_installed: \
              no Debian libhdf5.a, or the shared library was asked for\n",
        );
        return;
    }
    let out = std::process::Command::new("ldd")
        .arg(env!("CARGO_BIN_EXE_epicycle"))
        .output()
        .expect("run ldd");
    let libraries = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{libraries}");
    assert!(!libraries.contains("libhdf5"), "{libraries}");
    assert!(!libraries.contains("libcurl"), "{libraries}");
}
