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
