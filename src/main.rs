//! The `epicycle` command: parses arguments, builds library configuration, and reports.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`epicycle model ... | head`), as Unix tools do.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // A file size limit (`ulimit -f`, a batch system's) would end the run with SIGXFSZ and no
    // word; ignored, the write that passes it fails with EFBIG, reported naming the file
    // (the journal is kept for --resume). The reader workers inherit it.
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to ignored before any thread starts.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    // A record's large buffers (its transform and magnitudes, 4 MB each at 2^20 samples) are
    // freed and allocated again for every record. glibc's defaults hand the heap's top back
    // to the kernel each time and fault it in again: 2 800 of a 64-record run's 16 900
    // faults, and about 3 % of its time (BENCHMARKS, seventeenth pass). Kept in the heap,
    // the peak is the same.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
    // Probing for GPU adapters loads Vulkan drivers whose window-system code prints "error:
    // XDG_RUNTIME_DIR is invalid" when it is unset (cron, CI, containers); give it a harmless one.
    #[cfg(unix)]
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    let args = cli::parse();
    match cli::run(args) {
        Ok(cli::Outcome::Clean) => ExitCode::SUCCESS,
        Ok(cli::Outcome::SomeFailed) => ExitCode::from(2),
        Err(e) => {
            eprintln!("epicycle: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
