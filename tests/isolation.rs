//! Crash isolation: the HDF5 library crashing inside a worker costs that file (or its records
//! not yet read), never the run. The crash is provoked by the worker's test hook.

use crate::common;

use common::*;
use std::process::Command;

/// A small synthetic fleet written once and copied into `dir/inputs` under each name: the
/// inputs folder, the baseline and the records per copy.
fn copies_of_a_fleet(
    dir: &std::path::Path,
    names: &[&str],
) -> (std::path::PathBuf, std::path::PathBuf, usize) {
    let inputs = dir.join("inputs");
    std::fs::create_dir(&inputs).unwrap();
    let (base, test, truth) = write_fleet(dir, &fleet_config(&[0.6], 1, 5));
    for name in names {
        std::fs::copy(&test, inputs.join(name)).unwrap();
    }
    (inputs, base, truth.len())
}

/// The rows of the input whose path ends with `name`.
fn rows_of<'a>(rows: &'a [serde_json::Value], name: &str) -> Vec<&'a serde_json::Value> {
    rows.iter()
        .filter(|r| r["file"].as_str().unwrap().ends_with(name))
        .collect()
}

/// `epicycle diagnose INPUTS --baseline BASE --format json --chunk-records 2`, to be run.
fn diagnose_dir(inputs: &std::path::Path, base: &std::path::Path) -> Command {
    let mut c = epicycle_command();
    c.args(["diagnose", inputs.to_str().unwrap(), "--baseline"])
        .arg(base)
        .args(["--format", "json", "--chunk-records", "2"]);
    c
}

#[test]
fn a_worker_crash_costs_only_its_file_or_its_remaining_records() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base, n) =
        copies_of_a_fleet(dir.path(), &["a_good.h5", "crash_open.h5", "crash_mid.h5"]);
    let out = diagnose_dir(&inputs, &base)
        .env(
            epicycle::fleet::ingest::CRASH_HOOK_ENV,
            "crash_open.h5,crash_mid.h5@3",
        )
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let rows = json_lines(&stdout(&out));
    let of = |name: &str| rows_of(&rows, name);
    let good = of("a_good.h5");
    assert_eq!(good.len(), n);
    assert!(good.iter().all(|r| r["error"].is_null()));

    let crashed = "the HDF5 library crashed reading this file (signal 11 SIGSEGV)";
    let open = of("crash_open.h5");
    assert_eq!(open.len(), 1, "{open:?}");
    assert!(open[0]["record"].is_null());
    assert!(
        open[0]["error"].as_str().unwrap().contains(crashed),
        "{}",
        open[0]
    );

    // Chunks of 2: the chunk holding record 3 crashes its worker; it is read again record by
    // record by fresh workers, so only record 3 (which crashes every time) is lost, and the
    // chunks after it are read as usual.
    assert!(n > 5, "the fleet needs records after the crash");
    let mid = of("crash_mid.h5");
    assert_eq!(mid.len(), n);
    for (k, r) in mid.iter().enumerate() {
        assert_eq!(r["record"], k);
        if k != 3 {
            assert_eq!(r["alr"], good[k]["alr"], "record {k}");
        } else {
            let e = r["error"].as_str().unwrap();
            assert!(
                e.contains(&format!("record {k}")) && e.contains(crashed),
                "{e}"
            );
        }
    }
    assert!(
        err.contains("crash_open.h5: the HDF5 library crashed"),
        "{err}"
    );
    assert_eq!(rows.len(), 2 * n + 1);
}

/// A worker that hangs (as the HDF5 library can on a malformed file) is stopped after the read
/// timeout: its file, or its records not yet received, get an error row saying so, and the
/// other files are diagnosed as usual.
#[test]
fn a_hung_worker_is_stopped_and_costs_only_its_file_or_its_remaining_records() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base, n) =
        copies_of_a_fleet(dir.path(), &["a_good.h5", "hang_open.h5", "hang_mid.h5"]);
    let child = diagnose_dir(&inputs, &base)
        .env(
            epicycle::fleet::ingest::HANG_HOOK_ENV,
            "hang_open.h5,hang_mid.h5@3",
        )
        .env(epicycle::fleet::ingest::READ_TIMEOUT_ENV, "1")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Without the watchdog the run would wait on the hook's hour of sleep: fail, not hang.
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    let out = match rx.recv_timeout(std::time::Duration::from_secs(120)) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            // SAFETY: kill(2) on the child this test started.
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
            panic!("diagnose did not stop the hung workers within 120 s");
        }
    };
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let rows = json_lines(&stdout(&out));
    let of = |name: &str| rows_of(&rows, name);
    let good = of("a_good.h5");
    assert_eq!(good.len(), n);
    assert!(good.iter().all(|r| r["error"].is_null()));
    let hung = "gave no answer for 1 s and was stopped";
    let open = of("hang_open.h5");
    assert_eq!(open.len(), 1, "{open:?}");
    assert!(
        open[0]["error"].as_str().unwrap().contains(hung),
        "{}",
        open[0]
    );
    // The chunk holding record 3 hangs; its records are tried again one by one by fresh
    // workers: record 2 is read, record 3 hangs a second time and the rest is given up.
    let mid = of("hang_mid.h5");
    assert_eq!(mid.len(), n);
    for (k, r) in mid.iter().enumerate() {
        if k < 3 {
            assert_eq!(r["alr"], good[k]["alr"], "record {k}");
        } else {
            let e = r["error"].as_str().unwrap();
            assert!(
                e.contains(&format!("record {k}")) && e.contains(hung),
                "{e}"
            );
        }
    }
}

/// `diagnose` of `inputs` with `hook` set to `spec` and `--chunk-records chunk`, its rows
/// compared with those of the same records read without the hook.
fn rows_with_hook(
    name: &str,
    hook: &str,
    spec: &str,
    chunk: &str,
) -> (
    std::process::Output,
    Vec<serde_json::Value>,
    Vec<serde_json::Value>,
) {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base, n) = copies_of_a_fleet(dir.path(), &[name]);
    assert!(n > 4, "the fleet needs records after the kill");
    let run = |with: bool| {
        let mut c = epicycle_command();
        c.args(["diagnose", inputs.to_str().unwrap(), "--baseline"])
            .arg(&base)
            .args(["--format", "json", "--chunk-records", chunk]);
        if with {
            c.env(hook, spec);
        }
        c.output().unwrap()
    };
    let clean = run(false);
    assert!(clean.status.success(), "{}", stderr(&clean));
    let out = run(true);
    let rows = json_lines(&stdout(&out));
    (out, rows, json_lines(&stdout(&clean)))
}

/// A worker killed from outside between two requests (the OOM killer, an admin): the next
/// request finds its pipe broken. That is the worker's death, not the run's (no SIGPIPE), and
/// the chunk is read again by a fresh worker.
#[test]
fn a_worker_killed_between_requests_costs_no_record_and_not_the_run() {
    use std::os::unix::process::ExitStatusExt;
    let (out, rows, clean) = rows_with_hook(
        "killed.h5",
        epicycle::fleet::ingest::DIE_HOOK_ENV,
        "killed.h5@1",
        "2",
    );
    assert_eq!(
        out.status.signal(),
        None,
        "killed by a signal: {:?}",
        out.status
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(rows, clean);
}

/// With one record a chunk, a worker killed from outside costs no record either: the record
/// whose read found the worker dead is read once more by a fresh worker.
#[test]
fn one_record_a_chunk_a_killed_worker_costs_no_record() {
    let (out, rows, clean) = rows_with_hook(
        "killed1.h5",
        epicycle::fleet::ingest::DIE_HOOK_ENV,
        "killed1.h5@1",
        "1",
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(rows, clean);
}

/// A record that crashes its worker every time is still blamed with one record a chunk: it is
/// tried once more, crashes again, and the records after it are read.
#[test]
fn one_record_a_chunk_a_record_that_always_crashes_is_blamed() {
    let (out, rows, clean) = rows_with_hook(
        "crash1.h5",
        epicycle::fleet::ingest::CRASH_HOOK_ENV,
        "crash1.h5@2",
        "1",
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_eq!(rows.len(), clean.len());
    for (k, (r, c)) in rows.iter().zip(&clean).enumerate() {
        if k == 2 {
            let e = r["error"].as_str().unwrap();
            assert!(e.contains("record 2") && e.contains("SIGSEGV"), "{e}");
            assert!(!e.contains("given up"), "{e}");
        } else {
            assert_eq!(r, c, "record {k}");
        }
    }
}

/// The state letter of process `pid` (`T` when stopped), from /proc.
fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat[stat.rfind(')')? + 1..].trim_start().chars().next()
}

/// A run stopped (SIGSTOP, a suspended job) for longer than the read timeout while it waits on
/// its worker: the time stopped is not the worker's, so no read times out.
#[test]
fn a_run_suspended_longer_than_the_read_timeout_loses_no_record() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base, _) = copies_of_a_fleet(dir.path(), &["stopped.h5"]);
    let clean = diagnose_dir(&inputs, &base).output().unwrap();
    assert!(clean.status.success(), "{}", stderr(&clean));
    let child = diagnose_dir(&inputs, &base)
        .env(epicycle::fleet::ingest::STOP_HOOK_ENV, "stopped.h5@2")
        .env(epicycle::fleet::ingest::READ_TIMEOUT_ENV, "2")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let signal = |pid: u32, sig| {
        // SAFETY: kill(2) on processes this test started.
        unsafe { libc::kill(pid as libc::pid_t, sig) };
    };
    // The worker stops diagnose, then itself.
    let t0 = std::time::Instant::now();
    let stopped = loop {
        let worker = worker_pids_of(pid);
        if process_state(pid) == Some('T') && worker.iter().any(|&w| process_state(w) == Some('T'))
        {
            break worker;
        }
        if t0.elapsed() > std::time::Duration::from_secs(60) {
            signal(pid, libc::SIGKILL);
            panic!("diagnose was not stopped by its worker");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    // Longer than the timeout; then diagnose goes on first (its watchdog wakes to a deadline
    // long past) and its worker a moment later.
    std::thread::sleep(std::time::Duration::from_secs(3));
    signal(pid, libc::SIGCONT);
    std::thread::sleep(std::time::Duration::from_millis(300));
    for w in stopped {
        signal(w, libc::SIGCONT);
    }
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    let out = match rx.recv_timeout(std::time::Duration::from_secs(30)) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            // Stopped again: the read timed out and a fresh worker met the hook once more.
            for w in worker_pids_of(pid) {
                signal(w, libc::SIGKILL);
            }
            signal(pid, libc::SIGKILL);
            signal(pid, libc::SIGCONT);
            panic!("the suspended read timed out (diagnose was stopped again by its retry)");
        }
    };
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(json_lines(&stdout(&out)), json_lines(&stdout(&clean)));
}

/// The child processes of `parent`.
fn worker_pids_of(parent: u32) -> Vec<u32> {
    let parent = parent.to_string();
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| {
            let dir = e.ok()?.path();
            let pid: u32 = dir.file_name()?.to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(dir.join("stat")).ok()?;
            let rest = &stat[stat.rfind(')')? + 1..];
            (rest.split_whitespace().nth(1) == Some(parent.as_str())).then_some(pid)
        })
        .collect()
}

/// A file whose every read crashes is given up after three crashes in a row: its records
/// all get the crash, and the run does not start a worker per record.
#[test]
fn a_file_that_crashes_on_every_read_is_given_up() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base, n) = copies_of_a_fleet(dir.path(), &["always.h5"]);
    let hook: Vec<String> = (0..n).map(|k| format!("always.h5@{k}")).collect();
    let out = diagnose_dir(&inputs, &base)
        .env(epicycle::fleet::ingest::CRASH_HOOK_ENV, hook.join(","))
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), n);
    for (k, r) in rows.iter().enumerate() {
        let e = r["error"]
            .as_str()
            .unwrap_or_else(|| panic!("record {k}: {r}"));
        assert!(e.contains("crashed"), "{e}");
    }
    // The chunk, then records 0 and 1 alone: three crashes, and the rest is not tried.
    let last = rows[n - 1]["error"].as_str().unwrap();
    assert!(
        last.contains("given up after 3 reader crashes in a row"),
        "{last}"
    );
    assert!(!rows[1]["error"].as_str().unwrap().contains("given up"));
}

#[test]
fn in_process_reading_gives_the_same_rows() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.6], 1, 6);
    let (base, test, _) = write_fleet(dir.path(), &config);
    let worker = diagnose_paths(&test, &base, &["--chunk-records", "3"]);
    let local = diagnose_paths(&test, &base, &["--chunk-records", "3", "--in-process"]);
    assert!(worker.status.success() && local.status.success());
    let rows = json_lines(&stdout(&worker));
    assert!(!rows.is_empty());
    assert_eq!(rows, json_lines(&stdout(&local)));
    // The worker's records come through a scratch file by default; through its pipe alike.
    let piped = epicycle_command()
        .args(["diagnose", test.to_str().unwrap(), "--baseline"])
        .arg(&base)
        .args(["--format", "json", "--chunk-records", "3"])
        .env(epicycle::fleet::ingest::PIPE_ONLY_ENV, "1")
        .output()
        .unwrap();
    assert!(piped.status.success(), "{}", stderr(&piped));
    assert_eq!(rows, json_lines(&stdout(&piped)));
    // The records lie in the file as plain bytes, which this process maps where the worker
    // places them; read into buffers from there, or through the library (in the worker), they
    // give the same rows.
    for extra in [&[][..], &["--in-process"][..]] {
        for off in [
            epicycle::fleet::archive::MAPPED_READS_ENV,
            epicycle::fleet::archive::RAW_READS_ENV,
        ] {
            let other = epicycle_command()
                .args(["diagnose", test.to_str().unwrap(), "--baseline"])
                .arg(&base)
                .args(["--format", "json", "--chunk-records", "3"])
                .args(extra)
                .env(off, "0")
                .output()
                .unwrap();
            assert!(other.status.success(), "{}", stderr(&other));
            assert_eq!(rows, json_lines(&stdout(&other)), "{extra:?} {off}=0");
        }
    }
}

/// Live child processes of this test process whose command line mentions `file`.
fn children(file: &std::path::Path) -> usize {
    worker_pids(file).len()
}

/// Their process ids, ascending.
fn worker_pids(file: &std::path::Path) -> Vec<u32> {
    let me = std::process::id().to_string();
    let file = file.to_str().unwrap();
    let mut pids: Vec<u32> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| {
            let dir = e.ok()?.path();
            let pid = dir.file_name()?.to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(dir.join("stat")).ok()?;
            let cmdline = std::fs::read(dir.join("cmdline")).ok()?;
            Some((pid, stat, String::from_utf8_lossy(&cmdline).into_owned()))
        })
        .filter(|(_, stat, cmdline)| {
            // pid (comm) state ppid ...: comm may hold spaces, so split after the last ')'.
            let rest = &stat[stat.rfind(')').map_or(0, |i| i + 1)..];
            rest.split_whitespace().nth(1) == Some(me.as_str()) && cmdline.contains(file)
        })
        .map(|(pid, ..)| pid)
        .collect();
    pids.sort_unstable();
    pids
}

/// Five records of 32 constant samples (record r holds r + `offset`) in `dir/name`, read
/// through worker processes two records a chunk; the samples as f32.
fn five_records(
    dir: &std::path::Path,
    name: &str,
    offset: f64,
) -> (
    std::path::PathBuf,
    epicycle::fleet::source::SourceOptions,
    Vec<Vec<f32>>,
) {
    let path = dir.join(name);
    let signals: Vec<Vec<f64>> = (0..5).map(|r| vec![r as f64 + offset; 32]).collect();
    write_signals(
        &path,
        &epicycle::method::geometry::GearboxSpec::paper_simulation(),
        1000.0,
        &signals,
        900.0,
    );
    let options = epicycle::fleet::source::SourceOptions {
        isolation: Some(env!("CARGO_BIN_EXE_epicycle").into()),
        chunk_records: 2,
        ..Default::default()
    };
    let signals = signals
        .iter()
        .map(|r| r.iter().map(|&v| v as f32).collect())
        .collect();
    (path, options, signals)
}

/// [`five_records`] in each of the files `names` (file k's records offset by k), read through
/// workers of `pool`.
fn pooled(
    dir: &std::path::Path,
    pool: &std::sync::Arc<epicycle::fleet::ingest::WorkerPool>,
    names: &[&str],
) -> Vec<(
    std::path::PathBuf,
    epicycle::fleet::source::SourceOptions,
    Vec<Vec<f32>>,
)> {
    names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let (path, mut options, signals) = five_records(dir, name, k as f64);
            options.workers = Some(pool.clone());
            (path, options, signals)
        })
        .collect()
}

#[test]
fn workers_run_only_while_records_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let (path, options, signals) = five_records(dir.path(), "small.h5", 0.0);
    let sources: Vec<_> = (0..20)
        .map(|_| epicycle::fleet::source::Source::open(&path, &options).unwrap())
        .collect();
    assert_eq!(children(&path), 0, "no worker stays up after the metadata");
    let s = &sources[0];
    assert_eq!(s.reader.read_records(0, 2).unwrap(), signals[..2]);
    assert_eq!(children(&path), 1, "one worker while records are read");
    assert_eq!(s.reader.read_records(2, 3).unwrap(), signals[2..]);
    assert_eq!(children(&path), 0, "the worker ends after the last record");
    // A later read (out of order) starts a fresh one.
    assert_eq!(s.reader.read_records(1, 1).unwrap(), signals[1..2]);
    assert_eq!(s.reader.meta(3).input_rpm, Some(900.0));
}

/// A pool that keeps two workers (two files read at once) ends both when it goes: it tells
/// every worker to end before it waits for any.
#[test]
fn a_pool_ends_every_worker_it_keeps() {
    use epicycle::fleet::source::Source;
    let dir = tempfile::tempdir().unwrap();
    let pool = epicycle::fleet::ingest::WorkerPool::new();
    let files = pooled(dir.path(), &pool, &["a.h5", "b.h5"]);
    // Both open at once: the second cannot take the first's worker.
    let sources: Vec<Source> = files
        .iter()
        .map(|(path, options, _)| Source::open_to_read(path, options).unwrap())
        .collect();
    for (s, (_, _, signals)) in sources.iter().zip(&files) {
        assert_eq!(s.reader.read_records(0, 5).unwrap(), *signals);
    }
    assert_eq!(pool.workers_started(), 2);
    assert_eq!(
        children(&files[0].0) + children(&files[1].0),
        2,
        "both kept"
    );
    drop((sources, files, pool));
    assert_eq!(children(&dir.path().join("a.h5")), 0);
    assert_eq!(children(&dir.path().join("b.h5")), 0);
}

/// Files opened through one pool share their workers: a worker done with a file opens the
/// next (request `O`), so a run over many files starts few processes, and each file reads as it
/// would with a worker of its own. A file the worker cannot open costs only that file, and the
/// worker goes on to the next. (A worker that crashes or hangs is not kept: the crash and hang
/// tests above run `diagnose`, whose files share a pool.)
#[test]
fn files_opened_through_one_pool_share_their_workers() {
    use epicycle::fleet::source::Source;
    let dir = tempfile::tempdir().unwrap();
    let pool = epicycle::fleet::ingest::WorkerPool::new();
    let files = pooled(dir.path(), &pool, &["a.h5", "b.h5", "c.h5"]);
    for (path, options, signals) in &files {
        let s = Source::open_to_read(path, options).unwrap();
        assert_eq!(s.reader.read_records(0, 2).unwrap(), signals[..2]);
        assert_eq!(s.reader.read_records(2, 3).unwrap(), signals[2..]);
    }
    assert_eq!(pool.workers_started(), 1, "one worker read the three files");
    // Started for a.h5 (its command line names it), it is kept for the next file.
    assert_eq!(children(&files[0].0), 1);
    assert_eq!(children(&files[1].0) + children(&files[2].0), 0);
    // A layout the file does not have: that file's error, from the same worker.
    let mut wrong = files[1].1.clone();
    wrong.layout.signal = "/no/such/signal".into();
    let e = Source::open_to_read(&files[1].0, &wrong)
        .err()
        .expect("no such signal")
        .to_string();
    assert!(e.contains("b.h5") && e.contains("/no/such/signal"), "{e}");
    let (path, options, signals) = &files[2];
    let s = Source::open_to_read(path, options).unwrap();
    assert_eq!(s.reader.read_records(0, 5).unwrap(), *signals);
    assert_eq!(pool.workers_started(), 1);
    drop(s);
    // Without a pool, each file has its own.
    let mut alone = files[0].1.clone();
    alone.workers = None;
    let s = Source::open_to_read(&files[1].0, &alone).unwrap();
    assert_eq!(children(&files[1].0), 1);
    assert_eq!(s.reader.read_records(0, 5).unwrap(), files[1].2);
    assert_eq!(children(&files[1].0), 0);
    drop((s, pool, files, wrong));
    assert_eq!(
        children(&dir.path().join("a.h5")),
        0,
        "the pool's workers end with it"
    );
}

/// An archive opened to be read keeps the worker that read its metadata for the records (one
/// process start, not two), and lets it go after the last chunk or when released.
#[test]
fn a_file_opened_to_read_keeps_its_metadata_worker_until_the_last_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (path, options, signals) = five_records(dir.path(), "kept.h5", 0.5);
    let s = epicycle::fleet::source::Source::open_to_read(&path, &options).unwrap();
    assert_eq!(children(&path), 1, "the metadata worker stays");
    let pid_before = worker_pids(&path);
    assert_eq!(s.reader.read_records(0, 2).unwrap(), signals[..2]);
    assert_eq!(
        worker_pids(&path),
        pid_before,
        "the same worker reads the records"
    );
    assert_eq!(s.reader.read_records(2, 3).unwrap(), signals[2..]);
    assert_eq!(children(&path), 0, "the worker ends after the last record");
    // Opened to read but never read: released, it goes.
    let idle = epicycle::fleet::source::Source::open_to_read(&path, &options).unwrap();
    assert_eq!(children(&path), 1);
    idle.release_worker();
    assert_eq!(children(&path), 0, "a released worker goes");
    assert_eq!(idle.reader.read_records(4, 1).unwrap(), signals[4..]);
}

/// A descriptor opened without `O_CLOEXEC`, as the HDF5 library opens archives, reaches a
/// plain child but not one the tests start (`common::isolated_command`).
#[cfg(target_os = "linux")]
#[test]
fn children_the_tests_start_inherit_no_descriptor() {
    let path = std::ffi::CString::new("/proc/self/exe").unwrap();
    // SAFETY: a NUL-terminated path; the descriptor is closed below.
    let fd = unsafe { libc::open(path.as_ptr(), libc::O_RDONLY) };
    assert!(fd > 2);
    let has_it = |mut c: Command| {
        c.args(["-c", &format!("test -e /proc/self/fd/{fd}")])
            .status()
            .unwrap()
            .success()
    };
    assert!(has_it(Command::new("sh")), "a plain child inherits it");
    assert!(
        !has_it(isolated_command("sh")),
        "an isolated child does not"
    );
    // SAFETY: `fd` was opened above and is closed once.
    unsafe { libc::close(fd) };
}

/// The files a process has open.
#[cfg(target_os = "linux")]
fn open_files(pid: u32) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| {
            d.filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                .collect()
        })
        .unwrap_or_default()
}

/// A reader worker holds none of the descriptors its parent left open to children (as the
/// HDF5 library leaves its archives, with their locks): `diagnose` is started holding a
/// marker file open without close-on-exec, and its worker, seen while it has its own archive
/// open, must not hold the marker.
#[cfg(target_os = "linux")]
#[test]
fn reader_workers_close_what_their_parent_left_open() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base, _) = copies_of_a_fleet(dir.path(), &["hang_mid.h5"]);
    let marker = dir.path().join("marker");
    std::fs::write(&marker, b"held open").unwrap();
    let marker = marker.canonicalize().unwrap();
    let archive = inputs.join("hang_mid.h5").canonicalize().unwrap();
    // The shell's redirection leaves descriptor 7 open across its exec of diagnose.
    let mut child = isolated_command("sh")
        .arg("-c")
        .arg("exec 7<\"$0\"; exec \"$@\"")
        .arg(&marker)
        .arg(env!("CARGO_BIN_EXE_epicycle"))
        .args(["diagnose", inputs.to_str().unwrap(), "--baseline"])
        .arg(&base)
        .args(["--format", "json", "--chunk-records", "2"])
        .env(epicycle::fleet::ingest::HANG_HOOK_ENV, "hang_mid.h5@3")
        .env(epicycle::fleet::ingest::READ_TIMEOUT_ENV, "60")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(50);
    let worker = loop {
        let serving = worker_pids_of(pid)
            .into_iter()
            .find(|&w| open_files(w).contains(&archive));
        if let Some(w) = serving {
            break Some(w);
        }
        if std::time::Instant::now() > deadline {
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let parent_files = open_files(pid);
    let worker_files = worker.map(open_files);
    child.kill().unwrap();
    child.wait().unwrap();
    let worker_files = worker_files.expect("no worker had the archive open within 50 s");
    assert!(
        parent_files.contains(&marker),
        "diagnose itself holds the marker: {parent_files:?}"
    );
    assert!(
        !worker_files.contains(&marker),
        "the worker inherited the marker: {worker_files:?}"
    );
}
