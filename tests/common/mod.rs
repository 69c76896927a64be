//! Fixtures shared by the integration tests: small synthetic archives and the real binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use epicycle::fleet::archive::{write_archive, ArchiveContents};
use epicycle::method::geometry::{Fault, GearboxSpec};
use epicycle::simulate::synth::{write_records, FleetConfig, SensorConfig};

mod require;
pub use require::missing;

/// The paper's gear set as command-line flags.
pub const PAPER_GEAR: [&str; 8] = [
    "--ring",
    "100",
    "--sun",
    "28",
    "--planet",
    "36",
    "--planets",
    "4",
];

/// The binary, as a command that inherits none of this process's files ([`isolated_command`]).
pub fn epicycle_command() -> Command {
    isolated_command(env!("CARGO_BIN_EXE_epicycle"))
}

/// A command whose child inherits no file descriptor past stdin, stdout and stderr. The tests
/// run side by side, and the HDF5 library opens files without `O_CLOEXEC`: a child started
/// while another test has an archive open would keep that descriptor, and the file's lock with
/// it, for its whole life, and that test could then not open its archive for writing ("unable
/// to lock file"). The binary's own reader workers are started without this: `pre_exec` makes
/// the standard library fork instead of `posix_spawn`, and copying the page tables of a large
/// process cost a worker's start twice its time.
pub fn isolated_command(program: impl AsRef<std::ffi::OsStr>) -> Command {
    let mut command = Command::new(program);
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        const CLOSE_RANGE_CLOEXEC: libc::c_uint = 1 << 2;
        // SAFETY: between fork and exec the closure makes one system call, which is
        // async-signal-safe, and touches no memory of the parent. Its failure (a kernel older
        // than 5.11) leaves the descriptors as they were.
        unsafe {
            command.pre_exec(|| {
                libc::syscall(
                    libc::SYS_close_range,
                    3 as libc::c_uint,
                    libc::c_uint::MAX,
                    CLOSE_RANGE_CLOEXEC,
                );
                Ok(())
            });
        }
    }
    command
}

/// The journal `diagnose --output OUT` keeps beside its output while it runs.
pub fn journal_of(out: &Path) -> PathBuf {
    out.with_file_name(format!(
        ".{}.journal",
        out.file_name().unwrap().to_string_lossy()
    ))
}

/// Rows a journal holds so far (its first line is the job's description); 0 without one.
pub fn rows_in(journal: &Path) -> usize {
    std::fs::read_to_string(journal)
        .map(|t| t.matches('\n').count().saturating_sub(1))
        .unwrap_or(0)
}

pub fn epicycle(args: &[&str]) -> Output {
    epicycle_command()
        .args(args)
        .output()
        .expect("run epicycle")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A small labelled fleet of the paper's gear set: 2^16 samples at 12 kHz (5.5 s), 10 dB SNR,
/// speed known to ±1 %.
pub fn fleet_config(depths: &[f64], per_case: usize, seed: u64) -> FleetConfig {
    FleetConfig {
        sensor: SensorConfig {
            n_samples: 1 << 16,
            ..SensorConfig::default()
        },
        baseline_records: 4,
        healthy_records: 4,
        cases: Fault::ALL
            .iter()
            .flat_map(|&f| depths.iter().map(move |&d| (f, d)))
            .collect(),
        records_per_case: per_case,
        seed,
        ..FleetConfig::default()
    }
}

/// Writes `baseline.h5` and `fleet.h5` in `dir`; returns their paths and the truth.
pub fn write_fleet(
    dir: &Path,
    config: &FleetConfig,
) -> (
    PathBuf,
    PathBuf,
    Vec<epicycle::simulate::synth::SynthRecord>,
) {
    let fleet = config.generate().expect("fleet");
    let base = dir.join("baseline.h5");
    let test = dir.join("fleet.h5");
    write_records(&base, config, &fleet.baseline).expect("write baseline");
    write_records(&test, config, &fleet.test).expect("write fleet");
    (base, test, fleet.test)
}

/// Writes an archive from raw signals (all the same length) with the paper's gearbox.
pub fn write_signals(path: &Path, gearbox: &GearboxSpec, fs: f64, signals: &[Vec<f64>], rpm: f64) {
    let rpms = vec![rpm; signals.len()];
    write_archive(
        path,
        &ArchiveContents {
            gearbox,
            sample_rate_hz: fs,
            signals,
            input_rpm: &rpms,
            ids: None,
            labels: None,
            attributes: &[],
        },
    )
    .expect("write archive");
}

/// Debian's h5py (the pyenv python3 on PATH may lack it); when it is not installed, the
/// test fails or skips as `EPICYCLE_REQUIRE` says (see [`missing`]) and gets None.
pub fn h5py() -> Option<&'static str> {
    let py = "/usr/bin/python3";
    let ok = Command::new(py)
        .args(["-c", "import h5py"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        missing(
            "h5py",
            "no /usr/bin/python3 that imports h5py (install python3-h5py)",
        );
    }
    ok.then_some(py)
}

pub fn json_lines(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad JSON line {l:?}: {e}")))
        .collect()
}

/// `epicycle diagnose TEST --baseline BASE --format json [extra...]`.
pub fn diagnose_paths(test: &Path, base: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "diagnose",
        test.to_str().unwrap(),
        "--baseline",
        base.to_str().unwrap(),
        "--format",
        "json",
    ];
    args.extend_from_slice(extra);
    epicycle(&args)
}

/// Runs a Python script with the interpreter `h5py()` found and returns its stdout; panics
/// with its stderr on failure.
pub fn run_python(py: &str, script: &str) -> String {
    let o = Command::new(py)
        .args(["-c", script])
        .output()
        .expect("run python");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The bundled dataset `datasets/paper-box`: (fleet.h5, baseline.h5).
pub fn paper_box() -> (PathBuf, PathBuf) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-box");
    (dir.join("fleet.h5"), dir.join("baseline.h5"))
}

/// The rows of the input file named `name`.
pub fn rows_of_file<'a>(rows: &'a [serde_json::Value], name: &str) -> Vec<&'a serde_json::Value> {
    rows.iter()
        .filter(|r| r["file"].as_str().unwrap().ends_with(&format!("/{name}")))
        .collect()
}

/// `diagnose_paths` of a run in which some rows fail (exit code 2): its stderr and rows, read
/// by the worker process and then in-process.
pub fn failing_runs_with_both_readers(
    inputs: &Path,
    base: &Path,
) -> [(String, Vec<serde_json::Value>); 2] {
    [&[][..], &["--in-process"][..]].map(|extra| {
        let out = diagnose_paths(inputs, base, extra);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{extra:?}\n{err}");
        (err, json_lines(&stdout(&out)))
    })
}
