//! Fleet-scale runs through the real binary: kill -9 and --resume, shards and merge, the
//! per-file summary, progress and --quiet.

use crate::common;

use common::{epicycle, epicycle_command, journal_of, rows_in, stderr};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Four small archives (different seeds) and a file that is not HDF5; the baseline of the
/// first. Returns (inputs dir, baseline).
fn fleet(dir: &Path, records_per_case: &str) -> (PathBuf, PathBuf) {
    let inputs = dir.join("in");
    for seed in 1..=4 {
        let d = dir.join(format!("s{seed}"));
        let seed = seed.to_string();
        let o = epicycle(&[
            "synth",
            "--output-dir",
            d.to_str().unwrap(),
            "--samples",
            "16384",
            "--seed",
            &seed,
            "--records-per-case",
            records_per_case,
            "--baseline-records",
            "3",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let t = inputs.join(format!("turbine-{seed}"));
        std::fs::create_dir_all(&t).unwrap();
        std::fs::rename(d.join("fleet.h5"), t.join("fleet.h5")).unwrap();
    }
    std::fs::write(inputs.join("junk.h5"), b"not an HDF5 file at all").unwrap();
    (inputs, dir.join("s1/baseline.h5"))
}

fn diagnose_cmd(inputs: &Path, base: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = epicycle_command();
    c.args([
        "diagnose",
        inputs.to_str().unwrap(),
        "--baseline",
        base.to_str().unwrap(),
        "--backend",
        "cpu",
        "--output",
        out.to_str().unwrap(),
    ])
    .args(extra);
    c
}

fn stem(p: &Path) -> String {
    p.file_stem().unwrap().to_string_lossy().into_owned()
}

fn run(mut c: Command) -> std::process::Output {
    c.output().expect("run epicycle")
}

/// Runs a diagnosis one record a chunk and kills it (SIGKILL: no chance to clean up) once its
/// journal holds `rows` rows, or when it ends first.
fn kill_after_rows(inputs: &Path, base: &Path, out: &Path, rows: usize) {
    let journal = journal_of(out);
    let mut child = diagnose_cmd(inputs, base, out, &["--quiet", "--chunk-records", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while rows_in(&journal) < rows
        && child.try_wait().unwrap().is_none()
        && t0.elapsed() < Duration::from_secs(60)
    {
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn kill_and_resume_loses_and_repeats_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base) = fleet(dir.path(), "3");
    let whole = dir.path().join("whole.json");
    let o = run(diagnose_cmd(&inputs, &base, &whole, &["--quiet"]));
    assert_eq!(o.status.code(), Some(2), "junk.h5 fails: {}", stderr(&o));
    let expected = std::fs::read_to_string(&whole).unwrap();
    let total = expected.lines().count();
    assert_eq!(
        total,
        4 * 31 + 1,
        "4 archives of 31 records and one unreadable file"
    );
    assert!(
        !journal_of(&whole).exists(),
        "the journal is removed at the end"
    );

    let mut killed_mid_run = 0;
    for (i, kill_at) in [1, total / 3, 2 * total / 3, total - 2]
        .into_iter()
        .enumerate()
    {
        let out = dir.path().join(format!("r{i}.json"));
        let journal = journal_of(&out);
        kill_after_rows(&inputs, &base, &out, kill_at);
        let have = rows_in(&journal);
        if journal.exists() && have < total {
            killed_mid_run += 1;
            assert!(!out.exists(), "no report before the run ends");
        }
        // Without --resume the journal is refused.
        if journal.exists() {
            let o = run(diagnose_cmd(&inputs, &base, &out, &["--quiet"]));
            assert_eq!(o.status.code(), Some(2));
            assert!(stderr(&o).contains("--resume"), "{}", stderr(&o));
            // Another job's journal is refused too.
            let o = run(diagnose_cmd(
                &inputs,
                &base,
                &out,
                &["--quiet", "--resume", "--alarm", "0.3"],
            ));
            assert_eq!(o.status.code(), Some(2));
            assert!(stderr(&o).contains("config"), "{}", stderr(&o));
        }
        let o = run(diagnose_cmd(&inputs, &base, &out, &["--quiet", "--resume"]));
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        let got = std::fs::read_to_string(&out).unwrap();
        assert_eq!(
            got, expected,
            "kill after {have} rows: resumed report differs"
        );
        assert!(!journal.exists());
    }
    assert!(
        killed_mid_run >= 2,
        "only {killed_mid_run} kills landed mid-run"
    );
}

/// A journal row for a file the job does not read, or for a record its file does not hold, is
/// refused on `--resume`, naming the line; the journal is left as it was, and no report made.
#[test]
fn resume_refuses_journal_rows_that_are_not_the_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base) = fleet(dir.path(), "3");
    let out = dir.path().join("r.json");
    let journal = journal_of(&out);
    kill_after_rows(&inputs, &base, &out, 3);
    let original = std::fs::read_to_string(&journal).expect("killed mid-run");
    // A record's row of a readable archive (the unreadable one's row names no record).
    let lines: Vec<String> = original.lines().map(String::from).collect();
    let at = (1..lines.len())
        .find(|&i| lines[i].contains("turbine") && !lines[i].contains("\"record\":null"))
        .expect("a record's row");
    let with_row = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut lines = lines.clone();
        let mut row: serde_json::Value = serde_json::from_str(&lines[at]).unwrap();
        edit(&mut row);
        lines[at] = row.to_string();
        lines.join("\n") + "\n"
    };
    let line = format!("journal line {}", at + 1);
    let stray = inputs.join("zzz.h5").display().to_string();
    for (edited, says) in [
        (
            with_row(&|r| r["file"] = stray.clone().into()),
            "is not one of this run's inputs",
        ),
        (
            with_row(&|r| r["record"] = 99_999.into()),
            "has no record 99999",
        ),
    ] {
        std::fs::write(&journal, &edited).unwrap();
        let o = run(diagnose_cmd(&inputs, &base, &out, &["--quiet", "--resume"]));
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(says) && stderr(&o).contains(&line),
            "{}",
            stderr(&o)
        );
        assert!(!out.exists(), "no report from a refused journal");
        let kept = std::fs::read_to_string(&journal).unwrap();
        assert!(
            kept.starts_with(&edited[..edited.len() - 1]),
            "the journal's rows are kept"
        );
    }
}

#[test]
fn shards_merge_into_the_single_run_report() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base) = fleet(dir.path(), "1");
    // Each format's reports share their summaries' names (`whole.summary.json`), which a
    // run does not take from another report's: the last format's go first.
    let remove_summaries = || {
        for e in std::fs::read_dir(dir.path()).unwrap() {
            let p = e.unwrap().path();
            if p.to_string_lossy().ends_with(".summary.json") {
                std::fs::remove_file(p).unwrap();
            }
        }
    };
    for ext in ["json", "csv"] {
        remove_summaries();
        let whole = dir.path().join(format!("whole.{ext}"));
        run(diagnose_cmd(&inputs, &base, &whole, &["--quiet"]));
        let mut shards = Vec::new();
        for k in 1..=3 {
            let out = dir.path().join(format!("shard-{k}.{ext}"));
            let shard = format!("{k}/3");
            let o = run(diagnose_cmd(&inputs, &base, &out, &["--shard", &shard]));
            assert!(
                stderr(&o).contains(&format!("shard {k}/3: ")),
                "{}",
                stderr(&o)
            );
            shards.push(out);
        }
        // Each shard holds a part: neither empty nor everything (5 inputs over 3 shards).
        let whole_text = std::fs::read_to_string(&whole).unwrap();
        for s in &shards {
            let t = std::fs::read_to_string(s).unwrap();
            assert!(
                t.lines().count() > 1 && t.len() < whole_text.len(),
                "{}",
                s.display()
            );
        }
        let merged = dir.path().join(format!("merged.{ext}"));
        let mut args = vec!["merge".to_string()];
        // Out of order on purpose: merge sorts.
        for s in shards.iter().rev() {
            args.push(s.display().to_string());
        }
        args.extend(["--output".into(), merged.display().to_string()]);
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        let o = epicycle(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(
            std::fs::read_to_string(&merged).unwrap(),
            whole_text,
            "{ext}"
        );
        // The summaries merge into the single run's (but for the report each names).
        let read = |p: PathBuf| -> serde_json::Value {
            let mut v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
            assert!(v["report"].is_string(), "{v}");
            v.as_object_mut().unwrap().remove("report");
            v
        };
        assert_eq!(
            read(dir.path().join("merged.summary.json")),
            read(dir.path().join("whole.summary.json"))
        );
        // As docs/fleet.md's `merge out/shard-*` gives them: each shard's summary beside it
        // is left out with a note (it failed as a torn shard); a summary alone is refused.
        let summary = |s: &PathBuf| dir.path().join(format!("{}.summary.json", stem(s)));
        let mut globbed: Vec<String> = Vec::new();
        for s in &shards {
            globbed.push(s.display().to_string());
            globbed.push(summary(s).display().to_string());
        }
        let mut args: Vec<&str> = vec!["merge"];
        args.extend(globbed.iter().map(|s| s.as_str()));
        args.extend(["--output", merged.to_str().unwrap()]);
        let o = epicycle(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stderr(&o).contains("leaving out"), "{}", stderr(&o));
        assert_eq!(std::fs::read_to_string(&merged).unwrap(), whole_text);
        assert_eq!(
            read(dir.path().join("merged.summary.json")),
            read(dir.path().join("whole.summary.json"))
        );
        let o = epicycle(&[
            "merge",
            shards[0].to_str().unwrap(),
            summary(&shards[1]).to_str().unwrap(),
            "--output",
            merged.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        assert!(
            stderr(&o).contains("is a run's summary, not a shard report"),
            "{}",
            stderr(&o)
        );
        // A shard left out is named (the summaries carry K/N); the merge still succeeds.
        let o = epicycle(&[
            "merge",
            shards[0].to_str().unwrap(),
            shards[2].to_str().unwrap(),
            "--output",
            merged.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("warning: shard 2/3 of the run not given"),
            "{}",
            stderr(&o)
        );
        // A shard given twice overlaps.
        let o = epicycle(&[
            "merge",
            shards[0].to_str().unwrap(),
            shards[0].to_str().unwrap(),
            "--output",
            merged.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        assert!(stderr(&o).contains("overlap"), "{}", stderr(&o));
        // Shards of another format than the output's are refused, by the format's name.
        let (other, name) = if ext == "json" {
            ("csv", "CSV")
        } else {
            ("json", "JSON")
        };
        let wrong = dir.path().join(format!("merged-wrong.{other}"));
        let o = epicycle(&[
            "merge",
            shards[0].to_str().unwrap(),
            "--output",
            wrong.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        let want = format!("is not a {name} report like");
        assert!(stderr(&o).contains(&want), "{}", stderr(&o));
    }
    // HDF5 shards merge too (compared with h5py: required in CI, see `common::missing`).
    remove_summaries();
    let whole = dir.path().join("whole.h5");
    run(diagnose_cmd(&inputs, &base, &whole, &["--quiet"]));
    let mut args = vec!["merge".to_string()];
    for k in [2, 3, 1] {
        let out = dir.path().join(format!("shard-{k}.h5"));
        let shard = format!("{k}/3");
        run(diagnose_cmd(
            &inputs,
            &base,
            &out,
            &["--quiet", "--shard", &shard],
        ));
        args.push(out.display().to_string());
    }
    let merged = dir.path().join("merged.h5");
    args.extend(["--output".into(), merged.display().to_string()]);
    let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    let o = epicycle(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    if let Some(py) = common::h5py() {
        let script = format!(
            r#"
import h5py, numpy as np
a = h5py.File({a:?})["/report"]; b = h5py.File({b:?})["/report"]
assert sorted(a.keys()) == sorted(b.keys())
for k in a:
    x, y = a[k][()], b[k][()]
    assert len(x) == len(y) > 5, k
    assert np.array_equal(x, y, equal_nan=True) if x.dtype.kind == "f" else (x == y).all(), k
assert sorted(a.attrs) == sorted(b.attrs)
for k in a.attrs:
    assert np.all(a.attrs[k] == b.attrs[k]), k
print("equal")
"#,
            a = whole.display().to_string(),
            b = merged.display().to_string()
        );
        assert_eq!(common::run_python(py, &script).trim(), "equal");
    }
    for bad in ["0/3", "4/3", "1/0", "x"] {
        let o = run(diagnose_cmd(
            &inputs,
            &base,
            &dir.path().join("x.json"),
            &["--shard", bad],
        ));
        assert_eq!(o.status.code(), Some(2), "clap rejects --shard {bad}");
        assert!(stderr(&o).contains("shard"), "{}", stderr(&o));
    }
}

#[test]
fn summary_counts_each_file_and_quiet_is_quiet() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base) = fleet(dir.path(), "1");
    let out = dir.path().join("r.csv");
    let o = run(diagnose_cmd(
        &inputs,
        &base,
        &out,
        &["--progress-interval", "0", "--chunk-records", "2"],
    ));
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains("epicycle: progress: "), "{err}");
    assert!(err.contains("junk.h5"), "{err}");
    // The total grows as inputs are opened (none is opened twice to count); the last line
    // has every record of every input, the unreadable one counted as opened.
    let last = err
        .lines()
        .rfind(|l| l.starts_with("epicycle: progress: "))
        .unwrap();
    let records = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .skip(1)
        .filter(|l| !l.split(',').nth(1).unwrap_or("").is_empty())
        .count();
    assert!(
        last.contains(&format!(
            "{records}/{records} records (100 %), 5/5 files opened"
        )),
        "{last}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("r.summary.json")).unwrap())
            .unwrap();
    let files = summary["files"].as_array().unwrap();
    assert_eq!(files.len(), 5);
    let report = std::fs::read_to_string(&out).unwrap();
    for f in files {
        let name = f["file"].as_str().unwrap();
        let rows = report.lines().filter(|l| l.starts_with(name)).count();
        if name.ends_with("junk.h5") {
            assert!(f["error"].is_string(), "{f}");
            assert_eq!(rows, 1);
            continue;
        }
        let ok = f["records_ok"].as_u64().unwrap() as usize;
        assert_eq!(ok + f["records_failed"].as_u64().unwrap() as usize, rows);
        let per_location: u64 = f["locations"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v.as_u64().unwrap())
            .sum();
        assert_eq!(per_location as usize, ok);
        // The worst record is the one with the largest ALR among the most severe.
        let worst = &f["worst"];
        let line = report
            .lines()
            .find(|l| l.starts_with(&format!("{name},{},", worst["record"])))
            .unwrap();
        assert!(line.contains(worst["severity"].as_str().unwrap()), "{line}");
    }
    assert_eq!(summary["totals"]["files_failed"], 1);

    let o = run(diagnose_cmd(
        &inputs,
        &base,
        &dir.path().join("q.json"),
        &["--quiet", "--progress-interval", "0"],
    ));
    assert_eq!(o.status.code(), Some(2), "failures still give exit code 2");
    let err = stderr(&o);
    assert!(!err.contains("progress") && !err.contains("error"), "{err}");
    let q = std::fs::read_to_string(dir.path().join("q.json")).unwrap();
    assert!(
        q.contains("junk.h5") && q.contains("\"error\""),
        "errors stay in the report"
    );
}

#[test]
fn a_files_rows_do_not_depend_on_the_other_inputs() {
    // A coarser archive (8192 samples) beside one at the baseline's resolution: each file's
    // rows are the same alone as together (plans are made per resolution).
    let dir = tempfile::tempdir().unwrap();
    for (name, samples) in [("fine", "16384"), ("coarse", "8192")] {
        let o = epicycle(&[
            "synth",
            "--output-dir",
            dir.path().join(name).to_str().unwrap(),
            "--samples",
            samples,
            "--baseline-records",
            "3",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let base = dir.path().join("fine/baseline.h5");
    let fine = dir.path().join("fine/fleet.h5");
    let coarse = dir.path().join("coarse/fleet.h5");
    let rows = |inputs: &[&Path]| -> Vec<serde_json::Value> {
        let mut args = vec!["diagnose"];
        args.extend(inputs.iter().map(|p| p.to_str().unwrap()));
        args.extend(["--baseline", base.to_str().unwrap(), "--format", "json"]);
        args.extend(["--backend", "cpu", "--quiet"]);
        common::json_lines(&common::stdout(&epicycle(&args)))
    };
    let both = rows(&[&fine, &coarse]);
    let alone: Vec<serde_json::Value> = [rows(&[&coarse]), rows(&[&fine])].concat();
    assert!(both.len() > 20 && both.iter().all(|r| r["error"].is_null()));
    assert_eq!(both, alone);
}

/// A shard whose run was interrupted (its journal beside it) is refused by `merge`, naming the
/// journal: its report, if any, is an earlier run's. A shard's summary that does not describe
/// its report (an earlier run's, left by a kill between the two writes) is refused too,
/// naming both, before anything is written.
#[test]
fn merge_refuses_an_unfinished_shard_and_a_summary_of_another_report() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base) = fleet(dir.path(), "1");
    let shards: Vec<PathBuf> = (1..=2)
        .map(|k| {
            let out = dir.path().join(format!("s{k}.json"));
            run(diagnose_cmd(
                &inputs,
                &base,
                &out,
                &["--quiet", "--shard", &format!("{k}/2")],
            ));
            assert!(out.exists());
            out
        })
        .collect();
    let merged = dir.path().join("all.json");
    let merge = || {
        epicycle(&[
            "merge",
            shards[0].to_str().unwrap(),
            shards[1].to_str().unwrap(),
            "--output",
            merged.to_str().unwrap(),
        ])
    };
    let journal = journal_of(&shards[1]);
    std::fs::write(&journal, b"").unwrap();
    let o = merge();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("did not finish") && err.contains(journal.to_str().unwrap()),
        "{err}"
    );
    assert!(!merged.exists());
    std::fs::remove_file(&journal).unwrap();

    // Shard 2's summary replaced by shard 1's: it lists other files.
    let summary = |s: &Path| s.with_file_name(format!("{}.summary.json", stem(s)));
    std::fs::copy(summary(&shards[0]), summary(&shards[1])).unwrap();
    let o = merge();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(summary(&shards[1]).to_str().unwrap())
            && err.contains("does not describe the shard report"),
        "{err}"
    );
    assert!(!merged.exists() && !summary(&merged).exists());
    // Without that summary, the reports merge (and no merged summary is written).
    std::fs::remove_file(summary(&shards[1])).unwrap();
    let o = merge();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(merged.exists() && !summary(&merged).exists());
}

/// A journal with no header line (a run killed as it created it, or a full disk) holds no
/// rows: `--resume` starts over, saying so, instead of refusing for good.
#[test]
fn resume_starts_over_from_a_journal_with_no_header_line() {
    let dir = tempfile::tempdir().unwrap();
    let (inputs, base) = fleet(dir.path(), "1");
    let whole = dir.path().join("whole.json");
    run(diagnose_cmd(&inputs, &base, &whole, &["--quiet"]));
    let out = dir.path().join("r.json");
    for text in ["", "{\"epicycle_journal\":1,\"jo"] {
        std::fs::write(journal_of(&out), text).unwrap();
        let o = run(diagnose_cmd(&inputs, &base, &out, &["--quiet", "--resume"]));
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "junk.h5 fails: {err}");
        assert!(err.contains("holds no header line"), "{err}");
        assert_eq!(
            std::fs::read_to_string(&out).unwrap(),
            std::fs::read_to_string(&whole).unwrap()
        );
        assert!(!journal_of(&out).exists());
    }
}
