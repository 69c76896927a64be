//! Links the HDF5 C library statically where its archive sits beside the shared one, as
//! Debian's libhdf5-dev installs it.
//!
//! Debian's shared libhdf5 brings 36 more libraries (curl, TLS, Kerberos, LDAP) for a remote
//! driver epicycle never uses. Loading them costs every process about 9 ms on the project's
//! 2-core machines, and `diagnose` starts reading workers besides itself (one for the
//! baseline, one kept from archive to archive), the baseline's on the run's critical path.
//! The archive pulls in only the objects epicycle calls, so none of those libraries is loaded.
//!
//! The archive's own dependencies are read from the `libhdf5.settings` installed beside it;
//! without that file the shared library is kept, as it is with `EPICYCLE_HDF5_STATIC=0`. The
//! Python extension, a shared library, cannot hold Debian's archive (it is not
//! position-independent): python/build.rs puts the shared libhdf5 first on its link line.

use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=EPICYCLE_HDF5_STATIC");
    println!("cargo::rerun-if-env-changed=HDF5_DIR");
    if std::env::var("EPICYCLE_HDF5_STATIC").is_ok_and(|v| v == "0") {
        return;
    }
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("linux") {
        return;
    }
    let Some((dir, dependencies)) = static_hdf5() else {
        return;
    };
    println!("cargo::rustc-link-search=native={}", dir.display());
    println!("cargo::rustc-link-lib=static:-bundle=hdf5");
    for lib in dependencies {
        println!("cargo::rustc-link-lib=dylib={lib}");
    }
    // Filter plugins the library loads (lz4, bzip2, ...) call back into HDF5: they find the
    // binary's own copy, not a second one they would otherwise load.
    println!("cargo::rustc-link-arg-bins=-Wl,--export-dynamic-symbol=H5*");
}

/// The folder holding `libhdf5.a` and the libraries it needs, where they are known.
fn static_hdf5() -> Option<(PathBuf, Vec<String>)> {
    library_folders().into_iter().find_map(|dir| {
        if !dir.join("libhdf5.a").is_file() {
            return None;
        }
        let settings = std::fs::read_to_string(dir.join("libhdf5.settings")).ok()?;
        let dependencies = extra_libraries(&settings)?;
        Some((dir, dependencies))
    })
}

/// Where hdf5-metno-sys looks: `$HDF5_DIR/lib`, else pkg-config's `-L` folders.
fn library_folders() -> Vec<PathBuf> {
    if let Some(root) = std::env::var_os("HDF5_DIR") {
        return vec![Path::new(&root).join("lib")];
    }
    let mut folders = Vec::new();
    for package in ["hdf5", "hdf5-serial"] {
        let Ok(out) = Command::new("pkg-config")
            .args(["--libs-only-L", package])
            .output()
        else {
            continue;
        };
        if out.status.success() {
            let text = String::from_utf8_lossy(&out.stdout);
            folders.extend(
                text.split_whitespace()
                    .filter_map(|f| f.strip_prefix("-L"))
                    .map(PathBuf::from),
            );
        }
    }
    folders
}

/// The `-l` names of the settings file's "Extra libraries:" line, e.g. `crypto curl sz z m`.
/// The linker drops those the archive's pulled-in objects do not need.
fn extra_libraries(settings: &str) -> Option<Vec<String>> {
    let line = settings
        .lines()
        .find_map(|l| l.trim().strip_prefix("Extra libraries:"))?;
    let names: Vec<String> = line
        .split_whitespace()
        .filter_map(|w| w.strip_prefix("-l"))
        .map(str::to_owned)
        .collect();
    Some(names)
}
