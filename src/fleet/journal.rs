//! The journal of a run that writes a report: every finished row, appended as a JSON line
//! beside the report and synced to disk after each chunk, so that a run killed at any point
//! (kill -9 included) can be resumed without losing or repeating a record.
//!
//! The first line is a header holding the job's description (inputs, baseline, settings,
//! shard); `--resume` refuses a journal of another job. A torn last line (the process died
//! mid-write) is dropped and cut off before appending.

use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::{HashMap, HashSet};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::fleet::record::{Diagnosis, RecordOutcome};

const MAGIC: &str = "epicycle_journal";

/// `DIR/.NAME.journal` for the report `DIR/NAME`.
pub fn journal_path(output: &Path) -> PathBuf {
    let name = output
        .file_name()
        .map_or("report".into(), |n| n.to_string_lossy().into_owned());
    output.with_file_name(format!(".{name}.journal"))
}

/// One row as journaled: everything the report formats need, at full precision.
#[derive(Serialize, Deserialize)]
struct Row {
    file: String,
    record: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    label: Option<String>,
    input_rpm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    diagnosis: Option<Diagnosis>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    error: Option<String>,
}

impl Row {
    fn of(o: &RecordOutcome) -> Row {
        Row {
            file: o.file.display().to_string(),
            record: o.record,
            id: o.id.clone(),
            label: o.label.clone(),
            input_rpm: o.input_rpm,
            diagnosis: o.result.as_ref().ok().cloned(),
            error: o.result.as_ref().err().map(|e| e.to_string()),
        }
    }

    fn into_outcome(self) -> std::result::Result<RecordOutcome, String> {
        let result = match (self.diagnosis, self.error) {
            (Some(d), None) => Ok(d),
            (None, Some(message)) => Err(Error::Journaled { message }),
            _ => return Err("a row needs exactly one of `diagnosis` and `error`".into()),
        };
        Ok(RecordOutcome {
            file: PathBuf::from(self.file),
            record: self.record,
            id: self.id,
            label: self.label,
            input_rpm: self.input_rpm,
            result,
        })
    }
}

/// The (file, record) pairs a journal already holds; `None` stands for a whole file. Each
/// with the journal line it is on, to name in an error.
#[derive(Default, Debug)]
pub struct Done {
    journal: PathBuf,
    files: HashMap<String, DoneFile>,
    len: usize,
}

#[derive(Default, Debug)]
struct DoneFile {
    /// The line of the file's whole-file row.
    whole: Option<usize>,
    /// Record index to line.
    records: HashMap<usize, usize>,
    /// The highest record index and its line: the one a record count can rule out.
    highest: Option<(usize, usize)>,
    first_line: usize,
}

impl Done {
    fn insert(&mut self, file: String, record: Option<usize>, line: usize) {
        let f = self.files.entry(file).or_insert_with(|| DoneFile {
            first_line: line,
            ..DoneFile::default()
        });
        let new = match record {
            None => f.whole.get_or_insert(line) == &line,
            Some(r) => {
                if f.highest.is_none_or(|(h, _)| r > h) {
                    f.highest = Some((r, line));
                }
                *f.records.entry(r).or_insert(line) == line
            }
        };
        self.len += usize::from(new);
    }

    pub fn contains(&self, file: &Path, record: Option<usize>) -> bool {
        self.files
            .get(&file.display().to_string())
            .is_some_and(|f| match record {
                None => f.whole.is_some(),
                Some(r) => f.records.contains_key(&r),
            })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn damaged(&self, line: usize, reason: String) -> Error {
        Error::archive(
            &self.journal,
            format!(
                "journal line {line}: {reason}: the journal does not belong to this run (it was \
                 edited or damaged); it is left as it is: delete that line, or delete the \
                 journal to start over"
            ),
        )
    }

    /// Err if a row is for a file that is not among the run's `inputs` (the journal's header
    /// matched, so the rows were edited).
    pub fn check_inputs(&self, inputs: &[PathBuf]) -> Result<()> {
        let known: HashSet<String> = inputs.iter().map(|p| p.display().to_string()).collect();
        let stray = self
            .files
            .iter()
            .filter(|(file, _)| !known.contains(*file))
            .min_by_key(|(_, f)| f.first_line);
        match stray {
            Some((file, f)) => Err(self.damaged(
                f.first_line,
                format!("{file} is not one of this run's inputs"),
            )),
            None => Ok(()),
        }
    }

    /// Err if a row is for a record of `file` past its `records` (known once it is opened).
    pub fn check_records(&self, file: &Path, records: usize) -> Result<()> {
        let name = file.display().to_string();
        match self.files.get(&name).and_then(|f| f.highest) {
            Some((r, line)) if r >= records => Err(self.damaged(
                line,
                format!("{name} has no record {r} (it holds {records})"),
            )),
            _ => Ok(()),
        }
    }
}

/// An open journal, appending.
pub struct Journal {
    path: PathBuf,
    out: BufWriter<File>,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        error: source,
    }
}

/// True when the journal at `path` holds no complete first line: it was created by a run
/// killed before its header was written (or on a full disk), and so holds no rows. Such a
/// journal stands for none: [`Journal::create`] replaces it and [`Journal::resume`] starts
/// over. False when there is no file, or it cannot be read (opening it says why).
pub fn is_headerless(path: &Path) -> bool {
    let Ok(file) = File::open(path) else {
        return false;
    };
    let mut first = Vec::new();
    match BufReader::new(file).read_until(b'\n', &mut first) {
        Ok(_) => !first.ends_with(b"\n"),
        Err(_) => false,
    }
}

/// Takes an exclusive advisory lock on the open journal `file`, held as long as the file is
/// open: a second run of the same report (a requeued task while the first still runs) is
/// refused instead of writing the same journal.
fn lock(path: &Path, file: &File) -> Result<()> {
    #[cfg(unix)]
    {
        use std::os::fd::AsRawFd;
        // SAFETY: flock on a descriptor this function borrows; no memory is passed.
        let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if r != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let who = lock_holder(file).map_or("another epicycle".to_string(), |pid| {
                    format!("another epicycle (pid {pid})")
                });
                return Err(Error::archive(
                    path,
                    format!(
                        "{who} is writing this report: its journal is locked; wait for that \
                         run to end (or stop it) before running this one again"
                    ),
                ));
            }
            // A filesystem without locks (some network mounts): run unlocked, as before.
            if !matches!(
                e.raw_os_error(),
                Some(libc::ENOLCK) | Some(libc::EOPNOTSUPP)
            ) {
                return Err(io(path)(e));
            }
        }
    }
    #[cfg(not(unix))]
    let _ = (path, file);
    Ok(())
}

/// The process holding a flock on `file`, from /proc/locks (Linux), when it can be told.
fn lock_holder(file: &File) -> Option<u32> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::MetadataExt;
        let ino = file.metadata().ok()?.ino();
        let locks = std::fs::read_to_string("/proc/locks").ok()?;
        let suffix = format!(":{ino}");
        locks.lines().find_map(|line| {
            let f: Vec<&str> = line.split_whitespace().collect();
            let at = f.iter().position(|w| *w == "FLOCK")?;
            let (pid, dev) = (f.get(at + 3)?, f.get(at + 4)?);
            dev.ends_with(&suffix).then(|| pid.parse().ok()).flatten()
        })
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = file;
        None
    }
}

impl Journal {
    /// Starts a journal for `job`; an existing one is an error (resume it or delete it),
    /// unless it holds no complete header line ([`is_headerless`]): that one is replaced,
    /// with a note on stderr. A journal whose header cannot be written is removed.
    pub fn create(path: &Path, job: &Value) -> Result<Journal> {
        let file = match OpenOptions::new().write(true).create_new(true).open(path) {
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && is_headerless(path) => {
                eprintln!(
                    "epicycle: note: {} holds no header line (a run killed as it started, or \
                     a full disk): it holds no rows, and is replaced",
                    path.display()
                );
                let file = OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(io(path))?;
                lock(path, &file)?;
                file.set_len(0).map_err(io(path))?;
                file
            }
            Err(e) => return Err(io(path)(e)),
            Ok(file) => {
                if let Err(e) = lock(path, &file) {
                    drop(file);
                    let _ = std::fs::remove_file(path);
                    return Err(e);
                }
                file
            }
        };
        let mut j = Journal {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
        };
        let header = serde_json::json!({ MAGIC: 1, "job": job });
        let written = writeln!(j.out, "{header}")
            .map_err(io(path))
            .and_then(|()| j.sync());
        if let Err(e) = written {
            // Nothing of the run is in it: left behind, it would stand in the way of the next.
            drop(j);
            let _ = std::fs::remove_file(path);
            return Err(e);
        }
        Ok(j)
    }

    /// Reopens the journal of an interrupted run of `job`: checks that it is the same job,
    /// drops a torn last line, and returns what is done.
    pub fn resume(path: &Path, job: &Value) -> Result<(Journal, Done)> {
        let bad = |reason: String| Error::Archive {
            file: path.to_path_buf(),
            reason,
        };
        let mut done = Done {
            journal: path.to_path_buf(),
            ..Done::default()
        };
        // Locked before anything is read or cut: another run may be appending to it.
        let mut file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io(path))?;
        lock(path, &file)?;
        if is_headerless(path) {
            eprintln!(
                "epicycle: note: {} holds no header line (a run killed as it started, or a \
                 full disk): it holds no rows, so the run starts from the beginning",
                path.display()
            );
            file.set_len(0).map_err(io(path))?;
            let mut j = Journal {
                path: path.to_path_buf(),
                out: BufWriter::new(file),
            };
            let header = serde_json::json!({ MAGIC: 1, "job": job });
            writeln!(j.out, "{header}").map_err(io(path))?;
            j.sync()?;
            return Ok((j, done));
        }
        let mut good_len = 0u64;
        let mut reader = BufReader::new(File::open(path).map_err(io(path))?);
        let mut line = String::new();
        let mut n = 0usize;
        loop {
            line.clear();
            let got = reader.read_line(&mut line).map_err(io(path))?;
            if got == 0 || !line.ends_with('\n') {
                break; // the end, or a torn last line
            }
            n += 1;
            let value: Value = match serde_json::from_str(&line) {
                Ok(v) => v,
                // The header is synced before any row: a whole first line that is not JSON
                // is not a torn one, and cutting it off would leave rows with no header.
                Err(e) if n == 1 => {
                    return Err(bad(format!(
                        "journal line 1 is not a journal header ({e}); delete the journal to \
                         start over"
                    )));
                }
                Err(e) => {
                    // Only the last line can be torn; look ahead.
                    let mut rest = String::new();
                    reader.read_line(&mut rest).map_err(io(path))?;
                    if rest.is_empty() {
                        break;
                    }
                    return Err(bad(format!("journal line {n} is not JSON: {e}")));
                }
            };
            if n == 1 {
                check_header(&value, job).map_err(bad)?;
            } else {
                let row: Row = serde_json::from_value(value)
                    .map_err(|e| bad(format!("journal line {n} is not a row: {e}")))?;
                let (file, record) = (row.file.clone(), row.record);
                // Refused now, not when the report is written after the whole run.
                row.into_outcome()
                    .map_err(|e| bad(format!("journal line {n} is not a row: {e}")))?;
                done.insert(file, record, n);
            }
            good_len += got as u64;
        }
        if n == 0 {
            return Err(bad(
                "the journal has no header line; delete it to start over".into(),
            ));
        }
        file.set_len(good_len).map_err(io(path))?;
        file.seek(std::io::SeekFrom::End(0)).map_err(io(path))?;
        Ok((
            Journal {
                path: path.to_path_buf(),
                out: BufWriter::new(file),
            },
            done,
        ))
    }

    pub fn append(&mut self, o: &RecordOutcome) -> Result<()> {
        let line = serde_json::to_string(&Row::of(o)).expect("a row serializes");
        writeln!(self.out, "{line}").map_err(io(&self.path))
    }

    /// Flushes and syncs: the rows so far survive a kill or a power cut.
    pub fn sync(&mut self) -> Result<()> {
        self.out.flush().map_err(io(&self.path))?;
        self.out.get_ref().sync_data().map_err(io(&self.path))
    }
}

fn check_header(value: &Value, job: &Value) -> std::result::Result<(), String> {
    if value.get(MAGIC).and_then(Value::as_u64) != Some(1) {
        return Err("not an epicycle journal (bad header line)".into());
    }
    let Some(old) = value.get("job") else {
        return Err("the journal header has no job".into());
    };
    if old == job {
        return Ok(());
    }
    let keys = |v: &Value| -> Vec<String> {
        v.as_object()
            .map(|m| m.keys().cloned().collect())
            .unwrap_or_default()
    };
    let mut differ: Vec<String> = Vec::new();
    for k in keys(old).into_iter().chain(keys(job)) {
        if old.get(&k) != job.get(&k) && !differ.contains(&k) {
            differ.push(k);
        }
    }
    let said: Vec<String> = differ
        .iter()
        .map(|k| describe_difference(k, old.get(k), job.get(k)))
        .collect();
    Err(format!(
        "the journal belongs to another job (differs in: {}); rerun with the same inputs and \
         options, or delete the journal to start over",
        said.join(", ")
    ))
}

/// `key`, with what differs in it where the job description says more than a value: a
/// file's path spelt another way, or its size or time.
fn describe_difference(key: &str, old: Option<&Value>, new: Option<&Value>) -> String {
    let path = |v: Option<&Value>| v?.get("path")?.as_str().map(str::to_string);
    if let (Some(was), Some(now)) = (path(old), path(new)) {
        if was != now {
            // `./x` and `x` name the same file.
            let plain = |p: &str| -> PathBuf {
                Path::new(p)
                    .components()
                    .filter(|c| !matches!(c, std::path::Component::CurDir))
                    .collect()
            };
            if plain(&was) == plain(&now) {
                return format!(
                    "{key} (the same path spelt another way: {now}, was {was}; spell it as \
                     before)"
                );
            }
            return format!("{key} ({now}, was {was})");
        }
        return format!("{key} ({now} changed: its size or modification time differs)");
    }
    let count = |v: Option<&Value>| v?.get("count")?.as_u64();
    if key == "inputs" {
        return match (count(old), count(new)) {
            (Some(was), Some(now)) if was != now => format!("{key} ({now} files, was {was})"),
            _ => format!(
                "{key} (as many files, but one or more changed: a size, a modification time \
                 or a path's spelling differs)"
            ),
        };
    }
    key.to_string()
}

/// The rows of a journal in the order written (a torn last line is dropped).
pub fn read_rows(path: &Path) -> Result<impl Iterator<Item = Result<RecordOutcome>>> {
    let reader = BufReader::new(File::open(path).map_err(io(path))?);
    let path = path.to_path_buf();
    let mut lines = reader.split(b'\n').enumerate().skip(1).peekable();
    Ok(std::iter::from_fn(move || {
        let (n, line) = lines.next()?;
        let last = lines.peek().is_none();
        let line = match line {
            Ok(l) => l,
            Err(source) => {
                return Some(Err(Error::Io {
                    path: path.clone(),
                    error: source,
                }))
            }
        };
        let parsed = serde_json::from_slice::<Row>(&line)
            .map_err(|e| e.to_string())
            .and_then(Row::into_outcome);
        match parsed {
            Ok(o) => Some(Ok(o)),
            // The last piece has no newline when torn, or is empty.
            Err(_) if last => None,
            Err(reason) => Some(Err(Error::Archive {
                file: path.clone(),
                reason: format!("journal line {}: {reason}", n + 1),
            })),
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(file: &str, record: usize) -> RecordOutcome {
        RecordOutcome {
            file: file.into(),
            record: Some(record),
            id: Some(format!("r{record}")),
            label: None,
            input_rpm: Some(913.0 + record as f64 / 3.0),
            result: Err(Error::record(file, record, "bad")),
        }
    }

    #[test]
    fn resume_drops_a_torn_line_and_checks_the_job() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".r.json.journal");
        let job = serde_json::json!({"inputs": ["a.h5"], "shard": null});
        let mut j = Journal::create(&path, &job).unwrap();
        assert!(
            Journal::create(&path, &job).is_err(),
            "an existing journal is kept"
        );
        j.append(&outcome("a.h5", 0)).unwrap();
        j.append(&outcome("a.h5", 1)).unwrap();
        j.sync().unwrap();
        drop(j);
        // A torn third row.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"file\":\"a.h5\",\"rec").unwrap();
        drop(f);
        let other = serde_json::json!({"inputs": ["b.h5"], "shard": null});
        let e = Journal::resume(&path, &other).err().unwrap().to_string();
        assert!(e.contains("inputs") && !e.contains("shard"), "{e}");
        let (mut j, done) = Journal::resume(&path, &job).unwrap();
        assert_eq!(done.len(), 2);
        assert!(done.contains(Path::new("a.h5"), Some(1)));
        assert!(!done.contains(Path::new("a.h5"), Some(2)));
        j.append(&outcome("a.h5", 2)).unwrap();
        j.sync().unwrap();
        let rows: Vec<RecordOutcome> = read_rows(&path).unwrap().map(|r| r.unwrap()).collect();
        assert_eq!(
            rows.iter().map(|r| r.record.unwrap()).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        let first = outcome("a.h5", 1);
        assert_eq!(rows[1].input_rpm, first.input_rpm, "full precision");
        assert_eq!(
            rows[1].result.as_ref().unwrap_err().to_string(),
            first.result.unwrap_err().to_string()
        );
    }

    /// A journal whose first line is whole but not a header is refused, and left as it was:
    /// taken for a torn line, it was cut off, and the report then lost its first row.
    #[test]
    fn resume_refuses_a_journal_without_a_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".r.json.journal");
        let job = serde_json::json!({"inputs": ["a.h5"]});
        for text in ["garbage\n", "garbage\n{\"file\":\"a.h5\"}\n"] {
            std::fs::write(&path, text).unwrap();
            let e = Journal::resume(&path, &job).err().unwrap().to_string();
            assert!(e.contains("delete"), "{text:?}: {e}");
            assert_eq!(
                std::fs::read_to_string(&path).unwrap(),
                text,
                "left as it was"
            );
        }
    }

    /// A journal with no complete first line (a run killed as it created it, or a full disk)
    /// holds no rows: resumed, it starts over; created again, it is replaced. It used to block
    /// every later run, `--resume` included.
    #[test]
    fn a_journal_with_no_complete_header_line_stands_for_none() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".r.json.journal");
        let job = serde_json::json!({"inputs": ["a.h5"]});
        for text in ["", "{\"epicycle_jour"] {
            std::fs::write(&path, text).unwrap();
            assert!(is_headerless(&path));
            let (mut j, done) = Journal::resume(&path, &job).unwrap();
            assert!(done.is_empty(), "{text:?}");
            j.append(&outcome("a.h5", 0)).unwrap();
            j.sync().unwrap();
            drop(j);
            assert!(!is_headerless(&path));
            let (_, done) = Journal::resume(&path, &job).unwrap();
            assert_eq!(done.len(), 1, "{text:?}: the new header and row are kept");
            std::fs::write(&path, text).unwrap();
            drop(Journal::create(&path, &job).unwrap());
            let (_, done) = Journal::resume(&path, &job).unwrap();
            assert!(done.is_empty(), "{text:?}");
        }
        assert!(!is_headerless(&dir.path().join("none")));
    }

    /// A second run of the same report while the first still writes its journal is refused,
    /// naming the journal, instead of appending to it.
    #[test]
    fn a_journal_in_use_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".r.json.journal");
        let job = serde_json::json!({"inputs": ["a.h5"]});
        let mut j = Journal::create(&path, &job).unwrap();
        j.append(&outcome("a.h5", 0)).unwrap();
        j.sync().unwrap();
        let before = std::fs::read(&path).unwrap();
        // flock locks belong to an open file: this second open is as another process's.
        let e = Journal::resume(&path, &job)
            .err()
            .expect("locked")
            .to_string();
        assert!(
            e.contains(".r.json.journal") && e.contains("is writing this report"),
            "{e}"
        );
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), before, "left as it was");
        drop(j);
        let (_, done) = Journal::resume(&path, &job).unwrap();
        assert_eq!(done.len(), 1);
    }

    /// What differs between two jobs is named once each, with what changed in a file's stamp.
    #[test]
    fn a_job_that_differs_is_named_once_with_what_changed() {
        let stamp = |p: &str, bytes: u64| serde_json::json!({"path": p, "bytes": bytes});
        let job = |b: serde_json::Value, n: u64| serde_json::json!({"baseline": b, "inputs": {"count": n, "fnv1a": "1"}});
        let header = |j: &Value| serde_json::json!({ MAGIC: 1, "job": j });
        let old = job(stamp("w/base.json", 10), 3);
        let e = check_header(&header(&old), &job(stamp("w/base.json", 11), 3)).unwrap_err();
        assert!(
            e.contains("differs in: baseline (w/base.json changed: its size"),
            "{e}"
        );
        assert_eq!(e.matches("baseline").count(), 1, "{e}");
        let e = check_header(&header(&old), &job(stamp("./w/base.json", 10), 4)).unwrap_err();
        assert!(
            e.contains("the same path spelt another way: ./w/base.json, was w/base.json"),
            "{e}"
        );
        assert!(e.contains("inputs (4 files, was 3)"), "{e}");
        assert_eq!(e.matches("inputs (").count(), 1, "{e}");
    }

    /// Rows for a file that is not an input, or a record the file does not hold, are refused
    /// with the journal's line: they were resumed and reported as if they were the run's.
    #[test]
    fn resume_refuses_rows_that_are_not_the_jobs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".r.json.journal");
        let job = serde_json::json!({"inputs": {"count": 2}});
        let mut j = Journal::create(&path, &job).unwrap();
        for r in [0, 1, 2] {
            j.append(&outcome("a.h5", r)).unwrap();
        }
        let mut whole = outcome("b.h5", 0);
        whole.record = None;
        j.append(&whole).unwrap();
        j.sync().unwrap();
        drop(j);
        let before = std::fs::read(&path).unwrap();
        let (_, done) = Journal::resume(&path, &job).unwrap();
        assert_eq!(done.len(), 4);
        assert!(done.contains(Path::new("b.h5"), None));
        assert!(!done.contains(Path::new("b.h5"), Some(0)));
        let inputs = [PathBuf::from("a.h5"), PathBuf::from("b.h5")];
        done.check_inputs(&inputs).unwrap();
        let e = done.check_inputs(&inputs[..1]).unwrap_err().to_string();
        assert!(
            e.contains(".r.json.journal: journal line 5: b.h5 is not one of this run's inputs")
                && e.contains("delete"),
            "{e}"
        );
        done.check_records(Path::new("a.h5"), 3).unwrap();
        done.check_records(Path::new("b.h5"), 0).unwrap();
        done.check_records(Path::new("c.h5"), 0).unwrap();
        let e = done
            .check_records(Path::new("a.h5"), 2)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("journal line 4: a.h5 has no record 2 (it holds 2)"),
            "{e}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), before, "left as it was");
    }

    /// A row with neither a diagnosis nor an error is refused at resume, not after the run.
    #[test]
    fn resume_refuses_a_row_without_content() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".r.json.journal");
        let job = serde_json::json!({"inputs": ["a.h5"]});
        let mut j = Journal::create(&path, &job).unwrap();
        j.append(&outcome("a.h5", 0)).unwrap();
        j.sync().unwrap();
        drop(j);
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(
            b"{\"file\":\"a.h5\",\"record\":1,\"input_rpm\":null}\n{\"file\":\"a.h5\",\"rec",
        )
        .unwrap();
        drop(f);
        let before = std::fs::read(&path).unwrap();
        let e = Journal::resume(&path, &job).err().unwrap().to_string();
        assert!(
            e.contains("journal line 3 is not a row: a row needs exactly one"),
            "{e}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), before, "left as it was");
    }
}
