//! The summary of a run per input file: records diagnosed and failed, counts per location and
//! severity, and the worst record. Built row by row (memory grows with the files, not the
//! records); shard summaries combine by concatenation.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::fleet::record::RecordOutcome;

/// The worst record of a file: the highest severity, then the largest ALR.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Worst {
    pub record: usize,
    pub id: Option<String>,
    pub location: String,
    pub severity: String,
    /// The largest ALR of the record, over the hypotheses.
    pub alr: f64,
    #[serde(skip)]
    rank: (u8, f64),
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FileSummary {
    pub file: String,
    pub records_ok: usize,
    pub records_failed: usize,
    /// Why the whole file could not be read, when it could not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Diagnosed records per location (`healthy`, `ring`, `sun`, `planet`).
    pub locations: BTreeMap<String, usize>,
    /// Diagnosed records per severity.
    pub severities: BTreeMap<String, usize>,
    pub worst: Option<Worst>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    pub files: usize,
    pub files_failed: usize,
    pub records_ok: usize,
    pub records_failed: usize,
    pub locations: BTreeMap<String, usize>,
    pub severities: BTreeMap<String, usize>,
}

/// The whole summary, as written to `REPORT.summary.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The shard `K/N` of a `diagnose --shard` run, so that `merge` can tell a shard missing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<String>,
    /// The report this summary describes: its file name when beside it, else its absolute
    /// path (see [`report_reference`]); none for a report on stdout, and in summaries
    /// written before it was recorded. A run refuses to replace the summary of another
    /// report.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
    pub files: Vec<FileSummary>,
    pub totals: Totals,
}

/// Accumulates rows into per-file summaries.
#[derive(Default)]
pub struct SummaryBuilder {
    files: BTreeMap<String, FileSummary>,
}

impl SummaryBuilder {
    pub fn add(&mut self, o: &RecordOutcome) {
        let name = o.file.display().to_string();
        let f = self
            .files
            .entry(name.clone())
            .or_insert_with(|| FileSummary {
                file: name,
                ..FileSummary::default()
            });
        match (&o.result, o.record) {
            (Err(e), None) => f.error = Some(e.to_string()),
            (Err(_), Some(_)) => f.records_failed += 1,
            (Ok(d), record) => {
                f.records_ok += 1;
                *f.locations.entry(d.location.name().into()).or_default() += 1;
                *f.severities.entry(d.severity.name().into()).or_default() += 1;
                let alr = d.alr.iter().map(|a| a.value).fold(0.0, f64::max);
                let rank = (d.severity as u8, alr);
                if f.worst.as_ref().is_none_or(|w| rank > w.rank) {
                    f.worst = Some(Worst {
                        record: record.unwrap_or(0),
                        id: o.id.clone(),
                        location: d.location.name().into(),
                        severity: d.severity.name().into(),
                        alr,
                        rank,
                    });
                }
            }
        }
    }

    pub fn finish(self) -> Summary {
        Summary::of(self.files.into_values().collect())
    }
}

impl Summary {
    /// A summary of these files (sorted by name), with totals.
    pub fn of(mut files: Vec<FileSummary>) -> Summary {
        files.sort_by(|a, b| a.file.cmp(&b.file));
        let mut t = Totals {
            files: files.len(),
            ..Totals::default()
        };
        for f in &files {
            t.files_failed += f.error.is_some() as usize;
            t.records_ok += f.records_ok;
            t.records_failed += f.records_failed;
            for (k, v) in &f.locations {
                *t.locations.entry(k.clone()).or_default() += v;
            }
            for (k, v) in &f.severities {
                *t.severities.entry(k.clone()).or_default() += v;
            }
        }
        Summary {
            shard: None,
            report: None,
            files,
            totals: t,
        }
    }

    pub fn any_failed(&self) -> bool {
        self.totals.files_failed > 0 || self.totals.records_failed > 0
    }

    /// One line per file, for stderr (control characters of a name escaped: a newline in it
    /// split the line).
    pub fn lines(&self) -> Vec<String> {
        let one_line = |t: &str| -> String {
            t.chars()
                .map(|c| match c.is_control() {
                    true => c.escape_default().to_string(),
                    false => c.to_string(),
                })
                .collect()
        };
        self.files
            .iter()
            .map(|f| {
                let file = one_line(&f.file);
                if let Some(e) = &f.error {
                    // The error names the file itself, mostly: said once.
                    let e = e.strip_prefix(&format!("{}: ", f.file)).unwrap_or(e);
                    return format!("{file}: unreadable: {}", one_line(e));
                }
                let mut s = format!("{file}: {} ok, {} failed", f.records_ok, f.records_failed);
                let counts: Vec<String> = f
                    .locations
                    .iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect();
                if !counts.is_empty() {
                    s += &format!("; {}", counts.join(", "));
                }
                if let Some(w) = &f.worst {
                    s += &format!(
                        "; worst record {}{} {} {} (ALR {:.3})",
                        w.record,
                        w.id.as_ref().map_or(String::new(), |id| format!(" ({id})")),
                        w.location,
                        w.severity,
                        w.alr
                    );
                }
                s
            })
            .collect()
    }

    /// Ok when this summary describes the report whose rows per file are `rows` (the same
    /// files, and each with as many rows: records diagnosed and failed, and its whole-file
    /// row); else what differs, in words. A run stopped between writing its report and its
    /// summary leaves one run's report beside another's summary.
    pub fn check_describes(
        &self,
        rows: &BTreeMap<String, usize>,
    ) -> std::result::Result<(), String> {
        let counted: BTreeMap<&str, usize> = self
            .files
            .iter()
            .map(|f| {
                let n = f.records_ok + f.records_failed + usize::from(f.error.is_some());
                (f.file.as_str(), n)
            })
            .collect();
        let first = counted
            .iter()
            .find_map(|(file, &n)| match rows.get(*file) {
                None => Some(format!("it lists {file}, of which the report has no row")),
                Some(&m) if m != n => Some(format!(
                    "it counts {n} rows of {file}, the report holds {m}"
                )),
                _ => None,
            })
            .or_else(|| {
                rows.keys()
                    .find(|f| !counted.contains_key(f.as_str()))
                    .map(|f| format!("the report has rows of {f}, which it does not list"))
            });
        match first {
            None => Ok(()),
            Some(what) => Err(format!(
                "{what} ({} rows of {} files, against the report's {} rows of {} files)",
                counted.values().sum::<usize>(),
                counted.len(),
                rows.values().sum::<usize>(),
                rows.len()
            )),
        }
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let mut text = serde_json::to_string_pretty(self).expect("a summary serializes");
        text.push('\n');
        crate::fleet::atomic::write_atomically(path, text.as_bytes())
    }

    pub fn read(path: &Path) -> Result<Summary> {
        let text = crate::error::read_text_file(path)?;
        serde_json::from_str(&text).map_err(|e| Error::archive(path, format!("not a summary: {e}")))
    }
}

/// The file a path names, links and `.`/`..` resolved, also for a file not written yet.
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = std::fs::canonicalize(path) {
        return Some(p);
    }
    let name = path.file_name()?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(std::fs::canonicalize(dir).ok()?.join(name))
}

/// How a summary at `summary` records its report `report`: the report's file name when
/// both are in one folder (so a folder of shards and summaries can be moved), else the
/// report's absolute path.
pub fn report_reference(summary: &Path, report: &Path) -> String {
    let (s, r) = (resolved(summary), resolved(report));
    match (&s, &r) {
        (Some(s), Some(r)) if s.parent() == r.parent() => r
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        (_, Some(r)) => r.display().to_string(),
        _ => std::path::absolute(report)
            .unwrap_or_else(|_| report.to_path_buf())
            .display()
            .to_string(),
    }
}

/// Whether `recorded`, the `report` of the summary at `summary`, names the file `report`.
pub fn names_report(summary: &Path, recorded: &str, report: &Path) -> bool {
    let recorded = Path::new(recorded);
    let at = if recorded.is_absolute() {
        recorded.to_path_buf()
    } else {
        summary.parent().unwrap_or(Path::new("")).join(recorded)
    };
    match (resolved(&at), resolved(report)) {
        (Some(a), Some(b)) => a == b,
        _ => false,
    }
}

/// Ok when a summary of `report` (None: a report on stdout) may be written at `path`: nothing
/// is there, an empty file, or a summary of the same report (or of one not recorded). A file
/// that is not a summary (another run's report) or the summary of another report is
/// refused, naming it, with what to do: the default `STEM.summary.json` of `STEM.h5` and
/// `STEM.json` is the same file. `option` names the flag that chooses the path.
pub fn check_replaceable(path: &Path, report: Option<&Path>, option: &str) -> Result<()> {
    // Neither a device nor a FIFO is opened here (a FIFO waits for a writer).
    crate::fleet::atomic::output_target(path)?;
    let Ok(file) = std::fs::File::open(path) else {
        return Ok(()); // nothing there, or the write says why it cannot be
    };
    if file.metadata().is_ok_and(|m| m.len() == 0) {
        return Ok(());
    }
    let what = match report {
        Some(r) => format!("the summary of {}", r.display()),
        None => "this run's summary".to_string(),
    };
    let todo = format!("pass {option} PATH to write the summary elsewhere, or delete it");
    // Only as far as the first value: a report in JSON lines fails at its first row.
    let parsed: std::result::Result<Summary, _> =
        serde_json::from_reader(std::io::BufReader::new(file));
    let old = match parsed {
        Ok(s) => s,
        Err(e) if e.is_io() => {
            return Err(Error::archive(path, format!("cannot be read: {e}")));
        }
        Err(_) => {
            return Err(Error::archive(
                path,
                format!(
                    "is not an epicycle summary (another run's report?), so {what} does not \
                     replace it: {todo}"
                ),
            ));
        }
    };
    match (&old.report, report) {
        (Some(r), Some(mine)) if names_report(path, r, mine) => Ok(()),
        (None, _) => Ok(()),
        (Some(r), _) => Err(Error::archive(
            path,
            format!("is the summary of another report, {r}, so {what} does not replace it: {todo}"),
        )),
    }
}

/// Refuses a report output `report` that holds a run's summary (named `*.summary.json`, and
/// read as one): the report would replace it.
pub fn check_not_a_summary(report: &Path) -> Result<()> {
    let named = report
        .file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.ends_with(".summary.json"));
    if !named || !std::fs::metadata(report).is_ok_and(|m| m.is_file()) {
        return Ok(());
    }
    let Ok(file) = std::fs::File::open(report) else {
        return Ok(());
    };
    let parsed: std::result::Result<Summary, _> =
        serde_json::from_reader(std::io::BufReader::new(file));
    match parsed {
        Ok(_) => Err(Error::archive(
            report,
            "is a run's summary, which the report would replace: choose another report path, \
             or delete it",
        )),
        Err(_) => Ok(()),
    }
}

/// `DIR/STEM.summary.json` beside the report `DIR/STEM.EXT`.
pub fn summary_path(report: &Path) -> std::path::PathBuf {
    let stem = report
        .file_stem()
        .map_or("report".into(), |s| s.to_string_lossy().into_owned());
    report.with_file_name(format!("{stem}.summary.json"))
}

/// The shards of a run that `summaries` (of `diagnose --shard K/N` runs) leave out, as `K/N`;
/// none when any summary lacks its shard or they count different N.
pub fn missing_shards(summaries: &[Summary]) -> Vec<String> {
    let parse = |s: &Summary| -> Option<(usize, usize)> {
        let (k, n) = s.shard.as_deref()?.split_once('/')?;
        Some((k.parse().ok()?, n.parse().ok()?))
    };
    let Some(shards) = summaries.iter().map(parse).collect::<Option<Vec<_>>>() else {
        return Vec::new();
    };
    let Some(&(_, n)) = shards.first() else {
        return Vec::new();
    };
    if shards.iter().any(|&(_, m)| m != n) {
        return Vec::new();
    }
    (1..=n)
        .filter(|k| !shards.iter().any(|&(j, _)| j == *k))
        .map(|k| format!("{k}/{n}"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A summary describes a report when it lists the same files with as many rows each; an
    /// earlier run's summary beside a newer report is told by what differs.
    #[test]
    fn a_summary_is_checked_against_its_reports_rows() {
        let file = |name: &str, ok: usize, failed: usize, error: bool| FileSummary {
            file: name.into(),
            records_ok: ok,
            records_failed: failed,
            error: error.then(|| "unreadable".to_string()),
            ..FileSummary::default()
        };
        let s = Summary::of(vec![file("a.h5", 3, 1, false), file("b.h5", 0, 0, true)]);
        let rows = |pairs: &[(&str, usize)]| -> BTreeMap<String, usize> {
            pairs.iter().map(|(f, n)| (f.to_string(), *n)).collect()
        };
        s.check_describes(&rows(&[("a.h5", 4), ("b.h5", 1)]))
            .unwrap();
        let e = s
            .check_describes(&rows(&[("a.h5", 100), ("b.h5", 1)]))
            .unwrap_err();
        assert!(
            e.starts_with("it counts 4 rows of a.h5, the report holds 100"),
            "{e}"
        );
        assert!(
            e.contains("5 rows of 2 files, against the report's 101 rows of 2"),
            "{e}"
        );
        let e = s.check_describes(&rows(&[("a.h5", 4)])).unwrap_err();
        assert!(
            e.contains("it lists b.h5, of which the report has no row"),
            "{e}"
        );
        let e = s
            .check_describes(&rows(&[("a.h5", 4), ("b.h5", 1), ("c.h5", 2)]))
            .unwrap_err();
        assert!(e.contains("rows of c.h5, which it does not list"), "{e}");
    }

    /// A file name with a newline stays on its line.
    #[test]
    fn summary_lines_escape_control_characters() {
        let s = Summary::of(vec![FileSummary {
            file: "a\nb.h5".into(),
            records_ok: 1,
            ..FileSummary::default()
        }]);
        assert_eq!(s.lines(), ["a\\nb.h5: 1 ok, 0 failed"]);
    }

    /// An unreadable file is named once, though its error names it too.
    #[test]
    fn an_unreadable_file_is_named_once() {
        let unreadable = |error: &str| {
            Summary::of(vec![FileSummary {
                file: "in/f.h5".into(),
                error: Some(error.to_string()),
                ..FileSummary::default()
            }])
            .lines()
        };
        assert_eq!(
            unreadable("in/f.h5: is not a regular file (a FIFO): skipped"),
            ["in/f.h5: unreadable: is not a regular file (a FIFO): skipped"]
        );
        assert_eq!(
            unreadable("no such file"),
            ["in/f.h5: unreadable: no such file"]
        );
    }

    #[test]
    fn missing_shards_are_those_of_n_not_given() {
        let of = |shards: &[Option<&str>]| -> Vec<String> {
            let s: Vec<Summary> = shards
                .iter()
                .map(|k| Summary {
                    shard: k.map(str::to_string),
                    ..Summary::default()
                })
                .collect();
            missing_shards(&s)
        };
        assert_eq!(of(&[Some("1/3"), Some("3/3")]), ["2/3"]);
        assert_eq!(of(&[Some("2/4")]), ["1/4", "3/4", "4/4"]);
        assert!(of(&[Some("1/2"), Some("2/2")]).is_empty());
        // Not shards of one run: nothing can be said.
        assert!(of(&[Some("1/2"), None]).is_empty());
        assert!(of(&[Some("1/2"), Some("1/3")]).is_empty());
        assert!(of(&[]).is_empty());
    }
}
