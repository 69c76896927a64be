//! Archive ingest on arbitrary bytes: written to a temporary file, opened as `diagnose` opens
//! it (in this process), every attribute and record read. Must never panic. The HDF5 C library
//! itself crashes on some inputs (and allocates without bound on others); `diagnose` contains
//! those in a worker process, and `FUZZ_FORK=1 scripts/fuzz` goes on past them.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::io::Write;

fuzz_target!(|data: &[u8]| {
    let mut file = tempfile::NamedTempFile::new().expect("temporary file");
    file.write_all(data).expect("write");
    file.flush().expect("flush");
    let layout = epicycle::fleet::archive::Layout::default();
    let _ = epicycle::fleet::ingest::exercise(file.path(), &layout, None);
});
