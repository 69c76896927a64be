//! Preconditions a test may lack (a GPU adapter, h5py, a font, HDF5 filter plugins, the Python
//! package's tools) and what happens then.
//!
//! `EPICYCLE_REQUIRE` is a comma list of them (`gpu,h5py,fonts`); CI and `scripts/test` set it,
//! so there a missing one fails the test that needed it. Elsewhere the test skips, and says so
//! on the process's stderr, past the harness's capture, so the skip shows in every run's log.
//!
//! One file for both test targets: `tests/common` uses it, and the library's unit tests
//! include it by path (`src/fleet/archive/tests.rs`).
#![allow(dead_code)]

use std::io::Write;

/// The preconditions `EPICYCLE_REQUIRE` may name.
/// `python` is the Python package's (its tests read the same list: python/tests/conftest.py).
pub const PRECONDITIONS: [&str; 5] = ["gpu", "h5py", "fonts", "hdf5-plugins", "python"];

/// Whether the comma list `list` (the value of `EPICYCLE_REQUIRE`) names `need`; an entry
/// that names no known precondition is a mistake that would silently skip, so it is an error.
pub fn names(list: &str, need: &str) -> Result<bool, String> {
    let mut found = false;
    for entry in list.split(',').map(str::trim).filter(|e| !e.is_empty()) {
        if !PRECONDITIONS.contains(&entry) {
            return Err(format!(
                "EPICYCLE_REQUIRE names `{entry}`, which is none of {}",
                PRECONDITIONS.join(", ")
            ));
        }
        found |= entry == need;
    }
    Ok(found)
}

/// Reports that the running test cannot have `need` (one of [`PRECONDITIONS`]) because of
/// `why`: panics, naming it, where `EPICYCLE_REQUIRE` requires it; otherwise prints a
/// `SKIPPED:` line, and the caller returns.
pub fn missing(need: &str, why: &str) {
    assert!(PRECONDITIONS.contains(&need), "unknown precondition {need}");
    let test = std::thread::current()
        .name()
        .unwrap_or("a test")
        .to_string();
    let list = std::env::var("EPICYCLE_REQUIRE").unwrap_or_default();
    match names(&list, need) {
        Ok(true) => panic!(
            "{test}: required precondition `{need}` is missing: {why} \
             (EPICYCLE_REQUIRE={list})"
        ),
        Ok(false) => {
            // Straight to the stream: libtest captures `eprintln!` of a passing test.
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED: {test} (or its remaining checks): {why} \
                 (set EPICYCLE_REQUIRE={need} to make this fail)"
            );
        }
        Err(e) => panic!("{test}: {e}"),
    }
}
