//! The run over archives: every input opened, read and diagnosed against its baseline,
//! streamed to a sink in order.
//!
//! Every per-record failure becomes an [`Error::Record`] in the output stream; the rest of the
//! batch goes on.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use std::sync::Arc;

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fleet::baseline::{Reference, References};
use crate::fleet::record::RecordOutcome;
use crate::fleet::source::{diagnose_measured, ReadRecord, Source, SourceOptions};

/// Whether a (file, record) row is already done; `None` stands for the whole file.
pub type Skip<'a> = &'a (dyn Fn(&Path, Option<usize>) -> bool + Sync);

/// A whole `diagnose` run: a baseline (or a map from input files to baselines), any number of
/// archives to diagnose.
pub struct Job<'a> {
    /// The baseline for files the map does not name: a healthy archive or a saved baseline.
    pub baseline: Option<&'a Path>,
    pub baseline_map: Option<crate::fleet::baseline::BaselineMap>,
    pub inputs: &'a [PathBuf],
    pub options: SourceOptions,
    pub config: crate::method::plan::DiagnosisConfig,
    /// Rows already done (a resumed run): `(file, None)` for a whole file, `(file, Some(r))`
    /// for a record. Those are neither read nor emitted.
    pub skip: Option<Skip<'a>>,
}

/// What a run did besides the per-record rows.
pub struct JobSummary {
    /// The default baseline's plan at its own resolution, when there is a default baseline:
    /// the same in every shard of a run, so its parameters go into reports.
    pub reference: Option<Arc<Reference>>,
    /// The first [`REFERENCES_KEPT`] plans and baselines used, in the order first used (one
    /// per baseline and bin spacing). Not all: each holds 100-250 KB; `baselines` describes
    /// every one.
    pub references: Vec<Arc<Reference>>,
    /// Every baseline used, in the order first used, one per baseline and bin spacing.
    pub baselines: Vec<UsedBaseline>,
    /// The warnings of the plans used, each once, in the order first used.
    pub plan_warnings: Vec<String>,
    /// Baseline records that could not be used.
    pub baseline_failures: Vec<Error>,
    /// What the user should know about how files and baselines were paired.
    pub notes: Vec<String>,
    pub records_ok: usize,
    pub records_failed: usize,
    pub files_failed: usize,
}

impl JobSummary {
    pub fn any_failed(&self) -> bool {
        self.records_failed > 0 || self.files_failed > 0 || !self.baseline_failures.is_empty()
    }

    /// The default baseline's reference, or else the first used.
    pub fn primary(&self) -> Option<&Reference> {
        self.reference
            .as_deref()
            .or_else(|| self.references.first().map(|r| r.as_ref()))
    }

    /// Warnings of every plan used (and of the default's), each once.
    pub fn warnings(&self) -> Vec<String> {
        let default = self.reference.iter().flat_map(|r| r.plan.warnings());
        let mut seen = std::collections::HashSet::new();
        default
            .chain(self.plan_warnings.iter().cloned())
            .filter(|w| seen.insert(w.clone()))
            .collect()
    }
}

/// How many full references [`JobSummary::references`] keeps.
pub const REFERENCES_KEPT: usize = 16;

/// What the end of a run says of one baseline used, kept instead of its plan and lines.
#[derive(Clone, Debug, PartialEq)]
pub struct UsedBaseline {
    /// The baseline's file (an archive or a saved baseline).
    pub source: PathBuf,
    /// Healthy records it combines.
    pub records: usize,
    /// The coarsest bin spacing (Hz) its plan serves.
    pub resolution_hz: f64,
    /// How the mesh harmonics were chosen from it, when they were.
    pub harmonic_choice: Option<crate::method::plan::HarmonicChoice>,
}

/// Keeps what the end of a run needs of each reference used: a description, its plan's
/// warnings, and the first few references whole (memory would grow with the baselines).
#[derive(Default)]
struct Used {
    seen: std::collections::HashSet<(PathBuf, u64)>,
    warned: std::collections::HashSet<String>,
    references: Vec<Arc<Reference>>,
    baselines: Vec<UsedBaseline>,
    warnings: Vec<String>,
}

impl Used {
    fn add(&mut self, r: &Arc<Reference>) {
        let key = (r.baseline.source.clone(), r.plan.resolution_hz.to_bits());
        // A reference dropped and built again is the same one: listed once.
        if !self.seen.insert(key) {
            return;
        }
        if self.references.len() < REFERENCES_KEPT {
            self.references.push(r.clone());
        }
        self.baselines.push(UsedBaseline {
            source: r.baseline.source.clone(),
            records: r.baseline.records,
            resolution_hz: r.plan.resolution_hz,
            harmonic_choice: r.plan.harmonic_choice.clone(),
        });
        for w in r.plan.warnings() {
            if self.warned.insert(w.clone()) {
                self.warnings.push(w);
            }
        }
    }
}

/// Where `run_job` sends its rows, in input order then record order. `chunk_done` follows the
/// rows of each chunk: a point to flush at.
pub trait Sink: Send {
    fn row(&mut self, outcome: RecordOutcome) -> Result<()>;
    fn chunk_done(&mut self) -> Result<()> {
        Ok(())
    }
    /// An input was opened and will be diagnosed: it holds `records` records (some perhaps
    /// skipped as done). Called before its rows; for progress.
    fn file_opened(&mut self, _path: &Path, _records: usize) -> Result<()> {
        Ok(())
    }
}

/// What the compute stage hands the writer.
enum ToSink {
    Opened(PathBuf, usize),
    Rows(Vec<RecordOutcome>),
}

impl<F: FnMut(RecordOutcome) + Send> Sink for F {
    fn row(&mut self, outcome: RecordOutcome) -> Result<()> {
        self(outcome);
        Ok(())
    }
}

/// What the reader thread hands the compute stage.
enum Read {
    Failed(PathBuf, Error),
    Opened(std::sync::Arc<Source>),
    Chunk {
        source: std::sync::Arc<Source>,
        records: Vec<ReadRecord>,
    },
}

impl RecordOutcome {
    /// The row of a whole file that failed: no record, the file's error.
    pub fn file_failed(file: PathBuf, e: Error) -> RecordOutcome {
        RecordOutcome {
            file,
            record: None,
            id: None,
            label: None,
            input_rpm: None,
            result: Err(e),
        }
    }
}

/// Chunks being measured and diagnosed as tasks on the pool, oldest first: each task hands
/// back its chunk's rows.
#[derive(Default)]
struct InFlight(VecDeque<Receiver<Result<Vec<RecordOutcome>>>>);

impl InFlight {
    /// Waits for the oldest chunks until at most `keep` are left, handing each one's rows to
    /// `deliver` in order. False when the run must stop: `deliver` said the writer is gone,
    /// or a task panicked (it sends nothing; the scope raises its panic again once the
    /// others end). A chunk's backend failure is the `Err`.
    fn drain_to(
        &mut self,
        keep: usize,
        deliver: &mut impl FnMut(Vec<RecordOutcome>) -> bool,
    ) -> Result<bool> {
        while self.0.len() > keep {
            let Some(rx) = self.0.pop_front() else { break };
            let Ok(rows) = rx.recv() else {
                return Ok(false);
            };
            if !deliver(rows?) {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

/// Opens the inputs one at a time and reads their chunks (the records not skipped), so at
/// most a few archives are open at once and memory is bounded by the chunk size.
fn read_inputs(job: &Job, tx: std::sync::mpsc::SyncSender<Read>) {
    let skip = |p: &Path, r: Option<usize>| job.skip.is_some_and(|f| f(p, r));
    for path in job.inputs {
        if skip(path, None) {
            continue;
        }
        let source = match Source::open_to_read(path, &job.options) {
            Ok(s) => std::sync::Arc::new(s),
            Err(e) => {
                if tx.send(Read::Failed(path.clone(), e)).is_err() {
                    return;
                }
                continue;
            }
        };
        // The archive is announced once its first chunk is in hand: the announcement waits
        // for the computation (the baseline's plan, the previous archive's last chunk), and
        // the first chunk (a worker's start and its read) is read meanwhile.
        let mut opened = Some(Read::Opened(source.clone()));
        let n = source.reader.n_records();
        let mut start = 0;
        while start < n {
            let count = source.chunk_records.min(n - start);
            let todo: Vec<usize> = (start..start + count)
                .filter(|&r| !skip(path, Some(r)))
                .collect();
            if !todo.is_empty() {
                let chunk = Read::Chunk {
                    records: source.read_chunk(start, count, &todo),
                    source: source.clone(),
                };
                if let Some(o) = opened.take() {
                    if tx.send(o).is_err() {
                        return;
                    }
                }
                if tx.send(chunk).is_err() {
                    return;
                }
            }
            start += count;
        }
        // A worker ends after the last chunk; with none read (all done before a resume),
        // it goes now.
        source.release_worker();
        if let Some(o) = opened {
            if tx.send(o).is_err() {
                return;
            }
        }
    }
}

/// Runs a job as a pipeline: a reader thread opens the archives one at a time and reads
/// chunks of records, the calling thread computes each chunk (raw records to line measures
/// and ALRs on the backend, then the decision), and a writer thread hands the rows to `sink`, so reading, computing and
/// writing overlap and memory is bounded by a few chunks. One outcome per record, and one per
/// archive that cannot be read at all. Only a baseline that cannot be used, or a sink that
/// fails, stops the run.
pub fn run_job(job: &Job, backend: &dyn Backend, mut sink: impl Sink) -> Result<JobSummary> {
    use std::sync::mpsc::sync_channel;
    let mut references = References::new(
        job.options.clone(),
        job.config.clone(),
        backend,
        job.baseline_map.clone(),
        job.baseline.map(Path::to_path_buf),
    );
    let mut default_reference = None;
    let mut used = Used::default();
    let (mut records_ok, mut records_failed, mut files_failed) = (0, 0, 0);
    std::thread::scope(|scope| -> Result<()> {
        // A rendezvous: the reader reads the next chunk while the backend's chunks in flight
        // compute, no more, so `chunks_in_flight` + 1 chunks are in memory at most.
        let (read_tx, read_rx) = sync_channel::<Read>(0);
        let (row_tx, row_rx) = sync_channel::<ToSink>(4);
        // The reader starts first, so that the first chunk is read while the default
        // baseline's plan is built (a plan is mostly one thread's work).
        scope.spawn(move || read_inputs(job, read_tx));
        if job.baseline.is_some() {
            // On an error the receiver is dropped with this closure, which stops the reader.
            default_reference = Some(references.check_default()?);
        }
        let writer = scope.spawn(move || -> Result<()> {
            for msg in row_rx {
                match msg {
                    ToSink::Opened(path, records) => sink.file_opened(&path, records)?,
                    ToSink::Rows(rows) => {
                        for o in rows {
                            sink.row(o)?;
                        }
                        sink.chunk_done()?;
                    }
                }
            }
            Ok(())
        });
        // The archive being diagnosed: its reference, or None when it has none.
        let mut current: Option<Arc<Reference>> = None;
        // Called from a pool thread (a caller's own parallel loop), a task spawned here could
        // wait in that thread's queue while it waits for the task: each chunk runs in place.
        let on_pool = rayon::current_thread_index().is_some();
        let depth = if on_pool {
            1
        } else {
            backend.chunks_in_flight().max(1)
        };
        let mut compute = || -> Result<()> {
            // Chunks are measured and diagnosed as tasks on the pool, up to `depth` at once,
            // so the next chunk's records fill the threads while the last of one finish; the
            // rows still reach the writer in order, each chunk's when it is the oldest.
            rayon::in_place_scope(|scope| -> Result<()> {
                let mut in_flight = InFlight::default();
                // Hands rows to the writer; false once the writer is gone, whose error is
                // returned below.
                let mut deliver = |rows: Vec<RecordOutcome>| -> bool {
                    for o in &rows {
                        match (&o.result, o.record) {
                            (Ok(_), _) => records_ok += 1,
                            (Err(_), Some(_)) => records_failed += 1,
                            (Err(_), None) => files_failed += 1,
                        }
                    }
                    row_tx.send(ToSink::Rows(rows)).is_ok()
                };
                for msg in read_rx.iter() {
                    let rows = match msg {
                        Read::Failed(path, e) => vec![RecordOutcome::file_failed(path, e)],
                        Read::Opened(source) => {
                            if let Some(note) = source.gearbox_note() {
                                references.note(note);
                            }
                            // A backend that takes chunks side by side takes a baseline's
                            // records beside them too: the archive is planned while the last
                            // one's chunks finish. Either way it is announced after their rows.
                            let early = (depth > 1).then(|| references.for_source(&source));
                            if !in_flight.drain_to(0, &mut deliver)? {
                                return Ok(());
                            }
                            match early.unwrap_or_else(|| references.for_source(&source)) {
                                Ok(reference) => {
                                    used.add(&reference);
                                    current = Some(reference);
                                    let opened = ToSink::Opened(
                                        source.path().to_path_buf(),
                                        source.reader.n_records(),
                                    );
                                    if row_tx.send(opened).is_err() {
                                        return Ok(());
                                    }
                                    continue;
                                }
                                Err(e) => {
                                    current = None;
                                    vec![RecordOutcome::file_failed(source.path().to_path_buf(), e)]
                                }
                            }
                        }
                        Read::Chunk { source, records } => {
                            let Some(pb) = current.clone() else {
                                continue;
                            };
                            let measure = move || {
                                let baseline = Some(pb.baseline.lines.as_slice());
                                source
                                    .measure_chunk(&pb.plan, backend, baseline, records)
                                    .map(|m| diagnose_measured(&pb.plan, &pb.baseline, &source, m))
                            };
                            let (tx, rx) = std::sync::mpsc::sync_channel(1);
                            if on_pool {
                                let _ = tx.send(measure());
                            } else {
                                scope.spawn(move |_| {
                                    let _ = tx.send(measure());
                                });
                            }
                            in_flight.0.push_back(rx);
                            if !in_flight.drain_to(depth - 1, &mut deliver)? {
                                return Ok(());
                            }
                            continue;
                        }
                    };
                    if !in_flight.drain_to(0, &mut deliver)? || !deliver(rows) {
                        return Ok(());
                    }
                }
                in_flight.drain_to(0, &mut deliver).map(drop)
            })
        };
        let computed = compute();
        drop(row_tx);
        // Unblock the reader if compute stopped early.
        drop(read_rx);
        let written = writer.join().expect("writer thread panicked");
        computed.and(written)
    })?;
    Ok(JobSummary {
        reference: default_reference,
        references: used.references,
        baselines: used.baselines,
        plan_warnings: used.warnings,
        baseline_failures: std::mem::take(&mut references.skipped),
        notes: std::mem::take(&mut references.notes),
        records_ok,
        records_failed,
        files_failed,
    })
}

/// Sorts inputs into the canonical order of reports: by path, as text (byte order). Shards
/// and merges rely on it.
pub fn canonical_order(inputs: &mut [PathBuf]) {
    inputs.sort_by(|a, b| a.to_string_lossy().cmp(&b.to_string_lossy()));
}

/// The inputs of shard `k` of `n` (1-based): those whose index in the canonical order is
/// `k - 1` modulo `n`. Every shard of a run must be given the same inputs.
pub fn shard(inputs: &[PathBuf], k: usize, n: usize) -> Vec<PathBuf> {
    inputs
        .iter()
        .enumerate()
        .filter(|(i, _)| n > 0 && i % n == k.wrapping_sub(1))
        .map(|(_, p)| p.clone())
        .collect()
}

/// Expands `diagnose`'s inputs: files as given, directories recursively (files ending in
/// `.h5`, `.hdf5`, `.he5` or `.mat`), and glob patterns. Sorted within each argument and
/// without duplicates, so runs are reproducible. An argument that matches nothing is an error
/// for that argument only.
pub fn expand_inputs(args: &[PathBuf]) -> (Vec<PathBuf>, Vec<Error>) {
    fn is_archive(p: &Path) -> bool {
        matches!(
            p.extension()
                .and_then(|e| e.to_str())
                .map(|e| e.to_ascii_lowercase())
                .as_deref(),
            Some("h5" | "hdf5" | "he5" | "mat")
        )
    }
    // Links are followed (a fleet's folders may link to other disks), each folder once: a
    // link back up the tree, or a second link to one folder, is not walked again.
    // FIFOs, sockets and devices are skipped, each with an error: opening a FIFO waits for a
    // writer, for good.
    fn walk(
        dir: &Path,
        visited: &mut std::collections::HashSet<PathBuf>,
        out: &mut Vec<PathBuf>,
        skipped: &mut Vec<Error>,
    ) -> std::io::Result<()> {
        if !visited.insert(std::fs::canonicalize(dir)?) {
            return Ok(());
        }
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            // A broken link is listed, for its reader to say so.
            let meta = std::fs::metadata(&p).ok();
            if meta.as_ref().is_some_and(|m| m.is_dir()) {
                // A folder that cannot be listed is named itself, not its parent, and the
                // rest of the tree is still walked.
                if let Err(source) = walk(&p, visited, out, skipped) {
                    skipped.push(Error::Io {
                        path: p.clone(),
                        error: source,
                    });
                }
            } else if is_archive(&p) {
                match meta.filter(|m| !m.is_file()) {
                    Some(m) => {
                        let kind = crate::error::special_kind(&m.file_type());
                        let reason = format!("is not a regular file ({kind}): skipped");
                        skipped.push(Error::archive(&p, reason));
                    }
                    None => out.push(p),
                }
            }
        }
        Ok(())
    }
    let mut files = Vec::new();
    let mut errors = Vec::new();
    for arg in args {
        let text = arg.to_string_lossy();
        if arg.is_dir() {
            let before = files.len();
            // Per argument: `fleet fleet/t7` lists t7's archives twice, and once below.
            let mut visited = std::collections::HashSet::new();
            let skipped_before = errors.len();
            if let Err(source) = walk(arg, &mut visited, &mut files, &mut errors) {
                errors.push(Error::Io {
                    path: arg.clone(),
                    error: source,
                });
            } else if files.len() == before && errors.len() == skipped_before {
                errors.push(Error::archive(
                    arg,
                    "directory holds no .h5/.hdf5/.mat file",
                ));
            }
        } else if !arg.exists() && text.contains(['*', '?', '[']) {
            match glob::glob(&text) {
                Ok(paths) => {
                    let mut found: Vec<PathBuf> = paths.filter_map(|p| p.ok()).collect();
                    found.sort();
                    if found.is_empty() {
                        errors.push(Error::archive(arg, "pattern matches no file"));
                    }
                    files.extend(found);
                }
                Err(e) => errors.push(Error::archive(arg, format!("bad pattern: {e}"))),
            }
        } else {
            files.push(arg.clone());
        }
    }
    // One archive given twice (`a.h5 ./a.h5`, overlapping globs, a link beside its target) is
    // diagnosed once, under the first of its names.
    let mut seen = std::collections::HashSet::new();
    files.retain(|p| seen.insert(std::fs::canonicalize(p).unwrap_or_else(|_| p.clone())));
    (files, errors)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::CpuBackend;
    use crate::backend::{Measured, RawRecord, RecordBands};
    use crate::method::comb::{CombConfig, LineMeasure};
    use crate::method::indicator::Alr;
    use crate::method::plan::Plan;
    use std::sync::Mutex;

    /// The CPU backend with `depth` chunks in flight, failing any batch that holds a record
    /// of speed `fail_at_rpm` (panicking instead with `panic`: a bug, not a device lost).
    struct Depth {
        depth: usize,
        fail_at_rpm: Option<f64>,
        panic: bool,
    }

    impl Backend for Depth {
        fn name(&self) -> String {
            format!("cpu, {} chunks in flight", self.depth)
        }
        fn measure_records(
            &self,
            plan: &Plan,
            sample_rate_hz: f64,
            records: &[RawRecord],
            baseline: Option<&[LineMeasure]>,
        ) -> Result<Vec<Measured>> {
            if records
                .iter()
                .any(|r| Some(r.input_rpm) == self.fail_at_rpm)
            {
                assert!(!self.panic, "a bug in the backend");
                return Err(Error::Backend {
                    backend: self.name(),
                    reason: "device lost".into(),
                });
            }
            CpuBackend.measure_records(plan, sample_rate_hz, records, baseline)
        }
        fn measure(
            &self,
            config: &CombConfig,
            batch: &[RecordBands],
        ) -> Result<Vec<Vec<LineMeasure>>> {
            CpuBackend.measure(config, batch)
        }
        fn alr(
            &self,
            plan: &Plan,
            measures: &[Vec<LineMeasure>],
            baseline: &[LineMeasure],
        ) -> Result<Vec<[Alr; 3]>> {
            CpuBackend.alr(plan, measures, baseline)
        }
        fn chunks_in_flight(&self) -> usize {
            self.depth
        }
    }

    /// What a sink was told, in order.
    #[derive(Clone, Default)]
    struct Log(Arc<Mutex<Vec<String>>>);

    impl Log {
        fn push(&self, event: String) {
            self.0.lock().unwrap().push(event);
        }
        fn events(&self) -> Vec<String> {
            self.0.lock().unwrap().clone()
        }
    }

    impl Sink for Log {
        fn row(&mut self, o: RecordOutcome) -> Result<()> {
            let name = o.file.file_name().unwrap().to_string_lossy().into_owned();
            self.push(format!("row {name} {:?} {:?}", o.record, o.result));
            Ok(())
        }
        fn chunk_done(&mut self) -> Result<()> {
            self.push("chunk done".into());
            Ok(())
        }
        fn file_opened(&mut self, path: &Path, records: usize) -> Result<()> {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            self.push(format!("opened {name} ({records} records)"));
            Ok(())
        }
    }

    fn bundled(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("datasets/paper-box")
            .join(name)
    }

    fn run(inputs: &[PathBuf], backend: &Depth, log: &Log) -> Result<JobSummary> {
        let baseline = bundled("baseline.h5");
        let job = Job {
            baseline: Some(&baseline),
            baseline_map: None,
            inputs,
            options: SourceOptions {
                chunk_records: 3,
                ..SourceOptions::default()
            },
            config: crate::method::plan::DiagnosisConfig::default(),
            skip: None,
        };
        run_job(&job, backend, log.clone())
    }

    /// Chunks measured two or three at a time reach the sink as one at a time do: the same
    /// rows, in input and record order, each chunk's rows followed by its `chunk_done`, and
    /// a file that cannot be opened in its place between two that can.
    #[test]
    fn chunks_in_flight_deliver_the_rows_of_one_at_a_time_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let copy = dir.path().join("copy.h5");
        std::fs::copy(bundled("fleet.h5"), &copy).unwrap();
        let inputs = [bundled("fleet.h5"), dir.path().join("missing.h5"), copy];
        let logs: Vec<Vec<String>> = [1, 2, 3]
            .map(|depth| {
                let log = Log::default();
                let backend = Depth {
                    depth,
                    fail_at_rpm: None,
                    panic: false,
                };
                let summary = run(&inputs, &backend, &log).unwrap();
                assert_eq!(
                    (summary.records_ok, summary.files_failed),
                    (22, 1),
                    "{depth}"
                );
                log.events()
            })
            .into();
        let one = &logs[0];
        // 2 × (opened, 11 rows, 4 chunks) and the missing file's row.
        assert_eq!(one.len(), 2 * (1 + 11 + 4) + 2, "{one:#?}");
        assert!(one[0].starts_with("opened fleet.h5 (11 records)"));
        assert!(one[1].starts_with("row fleet.h5 Some(0) Ok("), "{}", one[1]);
        assert!(
            one[16].starts_with("row missing.h5 None Err("),
            "{}",
            one[16]
        );
        assert!(one[18].starts_with("opened copy.h5"), "{}", one[18]);
        for (depth, log) in [2, 3].iter().zip(&logs[1..]) {
            assert_eq!(log, one, "{depth} chunks in flight");
        }
    }

    /// The bundled fleet, and two chunks in flight that fail (or panic) on the first record of
    /// the second chunk of 3.
    fn failing_in_the_second_chunk(panic: bool) -> (PathBuf, Depth) {
        let fleet = bundled("fleet.h5");
        let source = Source::open(&fleet, &SourceOptions::default()).unwrap();
        let backend = Depth {
            depth: 2,
            fail_at_rpm: Some(source.input_rpm[3]),
            panic,
        };
        (fleet, backend)
    }

    /// `run_job` inside a caller's own rayon loop (here a pool of one thread, which nothing
    /// else could steal a task from) runs its chunks in place rather than waiting on itself.
    #[test]
    fn a_run_on_a_pool_thread_does_not_wait_on_itself() {
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap();
            let backend = Depth {
                depth: 2,
                fail_at_rpm: None,
                panic: false,
            };
            let log = Log::default();
            let summary = pool.install(|| run(&[bundled("fleet.h5")], &backend, &log));
            let _ = done_tx.send(summary.map(|s| s.records_ok));
        });
        let ok = done_rx
            .recv_timeout(std::time::Duration::from_secs(120))
            .expect("the run finished");
        assert_eq!(ok.unwrap(), 11);
    }

    /// A chunk whose backend fails ends the run with that error once the chunks before it
    /// are delivered; the chunk in flight behind it is not, and nothing hangs.
    #[test]
    fn a_backend_failure_with_chunks_in_flight_ends_the_run_after_the_earlier_rows() {
        let (fleet, backend) = failing_in_the_second_chunk(false);
        let log = Log::default();
        let err = run(std::slice::from_ref(&fleet), &backend, &log)
            .err()
            .expect("the backend failed");
        assert!(err.to_string().contains("device lost"), "{err}");
        let events = log.events();
        assert_eq!(events.len(), 1 + 3 + 1, "{events:#?}");
        assert!(
            events[3].starts_with("row fleet.h5 Some(2) Ok("),
            "{}",
            events[3]
        );
        assert_eq!(events[4], "chunk done");
    }

    /// A task that panics (a bug) panics the run, after the rows before it, rather than
    /// hanging or finishing without its chunk.
    #[test]
    fn a_panic_in_a_chunk_in_flight_panics_the_run() {
        let (fleet, backend) = failing_in_the_second_chunk(true);
        let log = Log::default();
        let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run(std::slice::from_ref(&fleet), &backend, &log)
        }));
        assert!(run.is_err(), "the panic reaches the caller");
        let events = log.events();
        assert!(events.len() <= 1 + 3 + 1, "{events:#?}");
        assert!(events.iter().all(|e| !e.contains("Some(3)")), "{events:#?}");
    }

    /// A run's summary keeps a description of every baseline used but only the first few
    /// references whole (each kept one held 130-225 KB to the end of the run), and a
    /// reference dropped and built again is not listed twice.
    #[test]
    fn the_summary_keeps_descriptions_not_every_reference() {
        use crate::method::geometry::{Gearbox, GearboxSpec};
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let plan = Plan::new(gearbox, Default::default(), 913.0, 0.2).unwrap();
        let reference = |i: usize| {
            Arc::new(Reference {
                plan: plan.clone(),
                baseline: crate::fleet::record::Baseline {
                    lines: Vec::new(),
                    envelope: Vec::new(),
                    records: 4,
                    gearbox: GearboxSpec::paper_simulation(),
                    source: format!("b{i}.json").into(),
                    spread: None,
                },
            })
        };
        let mut used = Used::default();
        for i in 0..3 * REFERENCES_KEPT {
            used.add(&reference(i));
        }
        used.add(&reference(0));
        assert_eq!(used.references.len(), REFERENCES_KEPT);
        assert_eq!(used.baselines.len(), 3 * REFERENCES_KEPT);
        assert_eq!(used.baselines[5].source, Path::new("b5.json"));
        assert_eq!(used.baselines[5].records, 4);
        assert_eq!(used.warnings, plan.warnings());
    }

    #[test]
    fn inputs_expand_from_directories_and_globs() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("turbine-7");
        std::fs::create_dir(&sub).unwrap();
        for p in ["a.h5", "b.txt", "turbine-7/c.hdf5", "turbine-7/d.mat"] {
            std::fs::write(dir.path().join(p), b"x").unwrap();
        }
        let (files, errors) = expand_inputs(&[dir.path().to_path_buf()]);
        assert!(errors.is_empty());
        let names: Vec<String> = files
            .iter()
            .map(|p| p.strip_prefix(dir.path()).unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["a.h5", "turbine-7/c.hdf5", "turbine-7/d.mat"]);
        let pattern = dir.path().join("turbine-*/*.hdf5");
        let (files, errors) =
            expand_inputs(&[pattern, dir.path().join("a.h5"), dir.path().join("a.h5")]);
        assert!(errors.is_empty());
        assert_eq!(files.len(), 2, "{files:?}");
        let (_, errors) = expand_inputs(&[dir.path().join("none-*.h5")]);
        assert_eq!(errors.len(), 1);
    }

    /// A FIFO found in a folder is skipped, and said to be (opening it would wait for a
    /// writer); one named, or matched by a pattern, is listed, for its reader to refuse.
    #[cfg(unix)]
    #[test]
    fn fifos_in_folders_are_skipped_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::write(root.join("a.h5"), b"x").unwrap();
        let fifo = root.join("fifo.h5");
        let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: `name` is a NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0);
        let (files, errors) = expand_inputs(&[root.to_path_buf()]);
        assert_eq!(files, [root.join("a.h5")]);
        assert_eq!(errors.len(), 1, "{errors:?}");
        let e = errors[0].to_string();
        assert!(
            e.starts_with(fifo.to_str().unwrap()) && e.contains("not a regular file (a FIFO)"),
            "{e}"
        );
        let (files, errors) = expand_inputs(&[fifo.clone(), root.join("fifo*")]);
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(files, [fifo]);
    }

    /// A subfolder that cannot be listed is named in its error (not its readable parent), and
    /// the archives beside and after it are still listed.
    #[cfg(target_os = "linux")]
    #[test]
    fn an_unreadable_subfolder_is_named_and_the_rest_is_listed() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        for sub in ["locked", "z"] {
            std::fs::create_dir(root.join(sub)).unwrap();
        }
        for p in ["a.h5", "locked/c.h5", "z/d.h5"] {
            std::fs::write(root.join(p), b"x").unwrap();
        }
        let mode = |p: &Path, m| std::fs::set_permissions(p, std::fs::Permissions::from_mode(m));
        mode(root, 0o755).unwrap();
        mode(&root.join("z"), 0o755).unwrap();
        mode(&root.join("locked"), 0o000).unwrap();
        let root_buf = root.to_path_buf();
        // SAFETY: geteuid has no arguments.
        let (files, errors) = if unsafe { libc::geteuid() } == 0 {
            // Root reads any folder: this thread checks files as `nobody` (setfsuid is per
            // thread and drops the override capabilities while it is not 0).
            std::thread::spawn(move || {
                // SAFETY: setfsuid changes only this thread's file system identity.
                unsafe { libc::setfsuid(65534) };
                let got = expand_inputs(&[root_buf]);
                // SAFETY: as above, back to root before the thread ends.
                unsafe { libc::setfsuid(0) };
                got
            })
            .join()
            .unwrap()
        } else {
            expand_inputs(&[root_buf])
        };
        mode(&root.join("locked"), 0o755).unwrap();
        assert_eq!(files, [root.join("a.h5"), root.join("z/d.h5")]);
        assert_eq!(errors.len(), 1, "{errors:?}");
        let e = errors[0].to_string();
        assert!(
            e.starts_with(root.join("locked").to_str().unwrap()) && e.contains("ermission denied"),
            "{e}"
        );
    }

    /// A link back up the tree is walked once, not until the path is too long; an archive
    /// reached by two names, or given twice in two spellings, is listed once.
    #[cfg(unix)]
    #[test]
    fn links_and_second_names_list_each_archive_once() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::create_dir(root.join("sub")).unwrap();
        std::fs::write(root.join("a.h5"), b"x").unwrap();
        std::fs::write(root.join("sub/b.h5"), b"x").unwrap();
        std::os::unix::fs::symlink(root, root.join("sub/up")).unwrap();
        std::os::unix::fs::symlink(root.join("a.h5"), root.join("sub/link-to-a.h5")).unwrap();
        let (files, errors) = expand_inputs(&[root.to_path_buf()]);
        assert!(errors.is_empty(), "{errors:?}");
        let names: Vec<String> = files
            .iter()
            .map(|p| p.strip_prefix(root).unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["a.h5", "sub/b.h5"]);
        let dotted = root.join("sub/../a.h5");
        let (files, _) = expand_inputs(&[root.join("a.h5"), dotted]);
        assert_eq!(files, [root.join("a.h5")]);
        // A folder and one inside it: each archive once, and no "holds no file" error.
        let (files, errors) = expand_inputs(&[root.to_path_buf(), root.join("sub")]);
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(files.len(), 2, "{files:?}");
    }
}
