//! Summaries and outputs through the real binary: a summary never replaces a report or another
//! report's summary, CSV merges keep CR LF, outputs through links, skipped inputs as error rows
//! (resume, shards and merge), and record errors folded by their reason.

use crate::common;

use common::{epicycle, epicycle_command, journal_of, rows_in, stderr};
use epicycle::fleet::archive::{write_archive, ArchiveContents};
use epicycle::simulate::synth::{write_records, FleetConfig, SynthRecord};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A small fleet: 8192-sample records (fast), the paper's gear set.
fn config() -> FleetConfig {
    let mut c = common::fleet_config(&[0.5], 1, 7);
    c.sensor.n_samples = 8192;
    c.baseline_records = 3;
    c.healthy_records = 2;
    c
}

/// Writes `baseline.h5` in `dir`; returns it and the test records.
fn baseline(dir: &Path) -> (PathBuf, FleetConfig, Vec<SynthRecord>) {
    let c = config();
    let fleet = c.generate().expect("fleet");
    let base = dir.join("baseline.h5");
    write_records(&base, &c, &fleet.baseline).expect("write baseline");
    (base, c, fleet.test)
}

/// An archive of `records`, with `labels` instead of theirs and a NaN at sample `k` of record
/// `k` when `nan`.
fn archive(path: &Path, c: &FleetConfig, records: &[SynthRecord], labels: &[String], nan: bool) {
    let mut signals: Vec<Vec<f64>> = records.iter().map(|r| r.signal.clone()).collect();
    if nan {
        for (k, s) in signals.iter_mut().enumerate() {
            s[k] = f64::NAN;
        }
    }
    let rpm: Vec<f64> = records.iter().map(|r| r.input_rpm).collect();
    let ids: Vec<String> = records.iter().map(|r| r.id.clone()).collect();
    write_archive(
        path,
        &ArchiveContents {
            gearbox: &c.gearbox,
            sample_rate_hz: c.sensor.sample_rate_hz,
            signals: &signals,
            input_rpm: &rpm,
            ids: Some(&ids),
            labels: Some(labels),
            attributes: &[],
        },
    )
    .expect("write archive");
}

fn plain(path: &Path, c: &FleetConfig, records: &[SynthRecord]) {
    let labels: Vec<String> = records.iter().map(|r| r.label.clone()).collect();
    archive(path, c, records, &labels, false);
}

fn diagnose(inputs: &[&Path], base: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["diagnose"];
    args.extend(inputs.iter().map(|p| p.to_str().unwrap()));
    args.extend(["--baseline", base.to_str().unwrap(), "--backend", "cpu"]);
    args.extend_from_slice(extra);
    epicycle(&args)
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&read(p)).unwrap()
}

/// `r.h5` and `r.json` share `r.summary.json`: the second run is refused before it starts,
/// naming the summary and what to do, and a report named `a.summary.json` is never replaced by
/// a summary. `merge` outputs likewise; summaries without `report` still merge.
#[test]
fn a_summary_replaces_only_a_summary_of_its_own_report() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (base, c, records) = baseline(d);
    let fleet = d.join("fleet.h5");
    plain(&fleet, &c, &records);
    let out = |name: &str| d.join(name);
    let o = diagnose(
        &[&fleet],
        &base,
        &["-q", "--output", out("r.h5").to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let summary = read(&out("r.summary.json"));
    assert_eq!(json(&out("r.summary.json"))["report"], "r.h5");
    // Another format's report of the same stem: refused, nothing written.
    let o = diagnose(
        &[&base],
        &base,
        &["-q", "--output", out("r.json").to_str().unwrap()],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("r.summary.json: is the summary of another report, r.h5")
            && err.contains("pass --summary PATH"),
        "{err}"
    );
    assert!(!out("r.json").exists());
    assert_eq!(read(&out("r.summary.json")), summary);
    // With its own summary path it runs; the same report again replaces its own summary.
    let elsewhere = out("r-json.summary.json");
    let o = diagnose(
        &[&base],
        &base,
        &[
            "-q",
            "--output",
            out("r.json").to_str().unwrap(),
            "--summary",
            elsewhere.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(json(&elsewhere)["report"], "r.json");
    let o = diagnose(
        &[&fleet],
        &base,
        &["-q", "--output", out("r.h5").to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));

    // A report named a.summary.json is not a summary: a run --output a.json leaves it.
    let o = diagnose(
        &[&fleet],
        &base,
        &["-q", "--output", out("a.summary.json").to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let report = read(&out("a.summary.json"));
    let o = diagnose(
        &[&base],
        &base,
        &["-q", "--output", out("a.json").to_str().unwrap()],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("a.summary.json: is not an epicycle summary"),
        "{err}"
    );
    assert_eq!(read(&out("a.summary.json")), report);
    // Nor is a summary replaced by a report.
    let o = diagnose(
        &[&base],
        &base,
        &["-q", "--output", out("r.summary.json").to_str().unwrap()],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("is a run's summary"), "{err}");
    assert_eq!(json(&out("r.summary.json"))["report"], "r.h5");

    // merge: shards of two files, each with its summary.
    let other = d.join("other.h5");
    plain(&other, &c, &records[..3]);
    let shards: Vec<PathBuf> = (1..=2)
        .map(|k| {
            let s = out(&format!("s{k}.json"));
            let shard = format!("{k}/2");
            let o = diagnose(
                &[&fleet, &other],
                &base,
                &["-q", "--shard", &shard, "--output", s.to_str().unwrap()],
            );
            assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
            s
        })
        .collect();
    let merge = |extra: &[&str]| {
        let mut args = vec![
            "merge",
            shards[0].to_str().unwrap(),
            shards[1].to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        epicycle(&args)
    };
    // r.summary.json is r.h5's: a merge into r.json may not replace it.
    let o = merge(&["--output", out("r.json").to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("is the summary of another report, r.h5"),
        "{err}"
    );
    assert_eq!(json(&out("r.summary.json"))["report"], "r.h5");
    let o = merge(&["--output", out("all.json").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let merged = json(&out("all.summary.json"));
    assert_eq!(merged["report"], "all.json");
    assert_eq!(merged["totals"]["files"], 2);
    // A shard's summary recording another report is refused.
    let s2 = out("s2.summary.json");
    let own = read(&s2);
    std::fs::write(&s2, own.replace("\"s2.json\"", "\"s9.json\"")).unwrap();
    let o = merge(&["--output", out("m.json").to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("it is the summary of s9.json"), "{err}");
    // Summaries of older versions (no `report`) still merge.
    for k in 1..=2 {
        let p = out(&format!("s{k}.summary.json"));
        let mut v = json(&p);
        v.as_object_mut().unwrap().remove("report");
        std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
    let o = merge(&[
        "--output",
        out("m.json").to_str().unwrap(),
        "--summary",
        out("m-sum.json").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(json(&out("m-sum.json"))["totals"], merged["totals"]);
    assert!(!out("m.summary.json").exists());
}

/// A CR before a LF in a quoted CSV field (a label, a file name) survives `merge`: the merged
/// report is the single run's, byte for byte.
#[test]
fn csv_merge_keeps_cr_lf_in_labels_and_file_names() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (base, c, records) = baseline(d);
    let inputs = d.join("in");
    std::fs::create_dir(&inputs).unwrap();
    let mut labels: Vec<String> = records[..2].iter().map(|r| r.label.clone()).collect();
    labels[0] = "line1\r\nline2".into();
    archive(&inputs.join("a.h5"), &c, &records[..2], &labels, false);
    plain(&inputs.join("b\r\nc.h5"), &c, &records[..2]);
    plain(&inputs.join("d.h5"), &c, &records[..2]);
    let whole = d.join("whole.csv");
    let o = diagnose(
        &[&inputs],
        &base,
        &["-q", "--output", whole.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = read(&whole);
    assert!(text.contains("\"line1\r\nline2\"") && text.contains("b\r\nc.h5"));
    let mut args = vec!["merge".to_string()];
    for k in 1..=2 {
        let s = d.join(format!("s{k}.csv"));
        let shard = format!("{k}/2");
        let o = diagnose(
            &[&inputs],
            &base,
            &["-q", "--shard", &shard, "--output", s.to_str().unwrap()],
        );
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        args.push(s.display().to_string());
    }
    let merged = d.join("merged.csv");
    args.extend(["--output".into(), merged.display().to_string()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = epicycle(&args);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(read(&merged), text);
}

/// `--output` and `--summary` through a link write its target and keep the link; a FIFO (or a
/// link to one) is refused before the run and left a FIFO.
#[test]
fn outputs_through_a_link_write_its_target_and_a_fifo_is_refused() {
    use std::os::unix::fs::{symlink, FileTypeExt};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (base, c, records) = baseline(d);
    let fleet = d.join("fleet.h5");
    plain(&fleet, &c, &records[..3]);
    std::fs::create_dir(d.join("runs")).unwrap();
    std::fs::write(d.join("runs/target.json"), "old\n").unwrap();
    symlink("runs/target.json", d.join("latest.json")).unwrap();
    symlink("runs/sum.json", d.join("sum.json")).unwrap();
    let o = diagnose(
        &[&fleet],
        &base,
        &[
            "-q",
            "--output",
            d.join("latest.json").to_str().unwrap(),
            "--summary",
            d.join("sum.json").to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    for link in ["latest.json", "sum.json"] {
        let m = std::fs::symlink_metadata(d.join(link)).unwrap();
        assert!(m.file_type().is_symlink(), "{link} was replaced");
    }
    assert_eq!(
        common::json_lines(&read(&d.join("runs/target.json"))).len(),
        3
    );
    assert_eq!(json(&d.join("runs/sum.json"))["totals"]["records_ok"], 3);

    let fifo = d.join("fifo.json");
    let made = Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("no mkfifo: the FIFO part is skipped");
        return;
    }
    symlink("fifo.json", d.join("to-fifo.json")).unwrap();
    for (flag, path) in [("--summary", &fifo), ("--output", &d.join("to-fifo.json"))] {
        let o = diagnose(&[&fleet], &base, &["-q", flag, path.to_str().unwrap()]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("is a FIFO, not a regular file"), "{err}");
        assert!(
            !err.contains("records diagnosed"),
            "refused before the run: {err}"
        );
    }
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
}

/// Inputs skipped while expanding (a FIFO named `.h5`, a pattern matching nothing) are
/// whole-file error rows of the report and summary, counted as unreadable files; a killed run
/// resumes over them; with shards they are rows of shard 1 only, so the merge is the single
/// run's.
#[test]
fn skipped_inputs_are_error_rows_once_with_resume_and_shards() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (base, c, records) = baseline(d);
    let inputs = d.join("in");
    std::fs::create_dir(&inputs).unwrap();
    plain(&inputs.join("b.h5"), &c, &records);
    plain(&inputs.join("c.h5"), &c, &records);
    // Sorts first: its row goes before the archives'; the pattern's after them.
    let fifo = inputs.join("a-pipe.h5");
    let made = Command::new("mkfifo").arg(&fifo).status();
    let fifo_made = made.is_ok_and(|s| s.success());
    if !fifo_made {
        eprintln!("no mkfifo: only the pattern is skipped");
    }
    let pattern = inputs.join("zz/*.h5");
    let pattern = pattern.to_str().unwrap();
    let skipped = 1 + usize::from(fifo_made);
    let args = |out: &Path, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = ["diagnose", inputs.to_str().unwrap(), pattern]
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend(["--baseline", base.to_str().unwrap(), "--backend", "cpu"].map(String::from));
        a.extend(["--output".to_string(), out.display().to_string()]);
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let run = |out: &Path, extra: &[&str]| {
        let a = args(out, extra);
        epicycle(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let whole = d.join("whole.json");
    let o = run(&whole, &[]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("{skipped} files unreadable")),
        "{err}"
    );
    let text = read(&whole);
    let rows = common::json_lines(&text);
    assert_eq!(rows.len(), 2 * records.len() + skipped);
    let errors: Vec<&serde_json::Value> = rows.iter().filter(|r| r["error"].is_string()).collect();
    assert_eq!(errors.len(), skipped);
    assert!(errors.iter().all(|r| r["record"].is_null()));
    assert_eq!(rows.last().unwrap()["file"], pattern);
    assert!(rows.last().unwrap()["error"]
        .as_str()
        .unwrap()
        .contains("pattern matches no file"));
    if fifo_made {
        assert_eq!(rows[0]["file"], fifo.to_str().unwrap());
        assert!(
            rows[0]["error"].as_str().unwrap().contains("a FIFO"),
            "{}",
            rows[0]
        );
    }
    let summary = json(&d.join("whole.summary.json"));
    assert_eq!(summary["totals"]["files"], 2 + skipped);
    assert_eq!(summary["totals"]["files_failed"], skipped);

    // Killed at several points (one record a chunk), then resumed: the uninterrupted report.
    let mut resumed = 0;
    for (i, kill_at) in [1, 2, records.len() + 1].into_iter().enumerate() {
        let out = d.join(format!("k{i}.json"));
        let a = args(&out, &["--quiet", "--chunk-records", "1"]);
        let mut child = epicycle_command()
            .args(&a)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while rows_in(&journal_of(&out)) < kill_at
            && child.try_wait().unwrap().is_none()
            && t0.elapsed() < Duration::from_secs(60)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        resumed += usize::from(journal_of(&out).exists() && !out.exists());
        let o = run(&out, &["--quiet", "--resume"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert_eq!(read(&out), text, "killed after {kill_at} rows");
        assert_eq!(
            json(&d.join(format!("k{i}.summary.json")))["totals"],
            summary["totals"]
        );
    }
    assert!(resumed >= 1, "no kill landed mid-run");

    // Shards: the skipped inputs are shard 1's rows only; the merge is the single run's.
    let mut merge = vec!["merge".to_string()];
    for k in 1..=2 {
        let s = d.join(format!("s{k}.json"));
        let shard = format!("{k}/2");
        let o = run(&s, &["--shard", &shard]);
        let err = stderr(&o);
        let errors = common::json_lines(&read(&s))
            .iter()
            .filter(|r| r["record"].is_null())
            .count();
        if k == 1 {
            assert_eq!(errors, skipped, "{err}");
            assert_eq!(o.status.code(), Some(2), "{err}");
        } else {
            assert_eq!(errors, 0, "{err}");
            assert!(
                err.contains("note:") && err.contains("shard 1's report"),
                "{err}"
            );
            assert_eq!(o.status.code(), Some(0), "{err}");
        }
        merge.push(s.display().to_string());
    }
    let merged = d.join("merged.json");
    merge.extend(["--output".into(), merged.display().to_string()]);
    let o = epicycle(&merge.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(read(&merged), text);
    assert_eq!(
        json(&d.join("merged.summary.json"))["totals"],
        summary["totals"]
    );
}

/// Records that fail for reasons differing only by a number (`sample k is NaN`) fold: five
/// lines, then one `… and N more records`.
#[test]
fn record_errors_differing_by_a_number_fold() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (base, c, records) = baseline(d);
    let many: Vec<SynthRecord> = records.iter().cycle().take(9).cloned().collect();
    let labels: Vec<String> = many.iter().map(|r| r.label.clone()).collect();
    let nan = d.join("nan.h5");
    archive(&nan, &c, &many, &labels, true);
    let o = diagnose(&[&nan], &base, &["--format", "json"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(common::json_lines(&common::stdout(&o)).len(), 9);
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("epicycle: error:"))
        .collect();
    assert_eq!(lines.len(), 6, "{lines:#?}");
    for (k, l) in lines[..5].iter().enumerate() {
        assert!(l.contains(&format!("record {k}: sample {k} is NaN")), "{l}");
    }
    assert!(
        lines[5].ends_with("nan.h5: … and 4 more records: sample # is NaN (non-finite samples)"),
        "{}",
        lines[5]
    );
}

/// The table has no file column: each file's rows open with a line naming it (escaped, one
/// line), on stdout and in a `.txt` report alike.
#[test]
fn table_rows_of_each_file_follow_a_line_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (base, c, records) = baseline(d);
    let inputs = d.join("in");
    std::fs::create_dir(&inputs).unwrap();
    plain(&inputs.join("a.h5"), &c, &records[..2]);
    plain(&inputs.join("b\nc.h5"), &c, &records[..3]);
    let o = diagnose(&[&inputs], &base, &["-q"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let txt = d.join("r.txt");
    let r = diagnose(
        &[&inputs],
        &base,
        &["-q", "--output", txt.to_str().unwrap()],
    );
    assert_eq!(r.status.code(), Some(0), "{}", stderr(&r));
    let a = format!("== {} ==", inputs.join("a.h5").display());
    let b = format!("== {}/b\\nc.h5 ==", inputs.display());
    for text in [common::stdout(&o), read(&txt)] {
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + 2 + 2 + 3, "{text}");
        assert!(lines[0].starts_with("record"), "{text}");
        assert_eq!(lines[1], a, "{text}");
        assert_eq!(lines[4], b, "{text}");
        for (i, want) in [(2, "0"), (3, "1"), (5, "0"), (6, "1"), (7, "2")] {
            assert_eq!(lines[i].split_whitespace().next(), Some(want), "{text}");
        }
    }
}
