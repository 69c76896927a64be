//! `epicycle diagnose`: archives in, one diagnosis per record out.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::progress::{ErrorLines, Progress};
use super::{BackendArgs, GearboxArgs, Outcome, OutputFormat, ThresholdArgs};
use epicycle::backend::Backend;
use epicycle::fleet::archive::{AttrValue, Layout};
use epicycle::fleet::ingest::WorkerPool;
use epicycle::fleet::journal::{journal_path, Done, Journal};
use epicycle::fleet::pipeline::{run_job, Job, JobSummary, Sink};
use epicycle::fleet::record::RecordOutcome;
use epicycle::fleet::report::{self, Format};
use epicycle::fleet::source::SourceOptions;
use epicycle::fleet::summary::{summary_path, SummaryBuilder};

#[derive(Args, Debug)]
pub struct DiagnoseArgs {
    /// HDF5 archives to diagnose (layout: see datasets/README.md): files, directories
    /// (searched recursively for .h5, .hdf5, .mat) or glob patterns such as 'fleet/*/2026-*.h5'.
    #[arg(required = true, value_name = "INPUT.h5")]
    pub inputs: Vec<PathBuf>,
    /// Archive of healthy records of the same gearbox, whose line magnitudes are combined
    /// (median) into the "before" of the ALR, or a saved baseline (`.json`, written by
    /// `epicycle baseline build`). With --baseline-map, the baseline of files the map misses.
    #[arg(
        long,
        value_name = "BASELINE.h5|.json",
        required_unless_present = "baseline_map"
    )]
    pub baseline: Option<PathBuf>,
    /// Per-file baselines: a TOML file of `[[baseline]]` entries (`inputs = "GLOB"`,
    /// `baseline = "PATH"`) or a CSV of `pattern,baseline` rows; the first pattern matching an
    /// input's path names its baseline (relative paths are relative to the map).
    #[arg(long, value_name = "MAP.toml|.csv")]
    pub baseline_map: Option<PathBuf>,
    /// What to print on standard output, without --output (with it, the output's extension
    /// decides the report's format and nothing is printed there).
    #[arg(long, value_enum, default_value = "table")]
    pub format: OutputFormat,
    /// Write the report to a file instead, by extension: .json (JSON lines), .csv or .h5.
    #[arg(long, value_name = "PATH")]
    pub output: Option<PathBuf>,
    #[command(flatten)]
    pub gearbox: GearboxArgs,
    #[command(flatten)]
    pub thresholds: ThresholdArgs,
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Tachless order tracking: `auto` tracks a record whose speed varies measurably (its
    /// lines would smear over more than a bin), `on` always (a record where the mesh line
    /// cannot be followed is then an error), `off` never.
    #[arg(long, value_enum, default_value = "auto")]
    pub order_tracking: TrackingArg,
    /// Mesh harmonics the combs are built on: `auto` chooses, from the baseline's spectra,
    /// up to 3 harmonics whose mesh lines stand at least 20 dB above their regional floor
    /// and whose sidebands fit below fs/2; or a list such as `1,2,3` [default: auto, or the
    /// gearbox file's `[harmonics]`].
    #[arg(long, value_name = "auto|J,J,..", value_parser = parse_harmonics)]
    pub harmonics: Option<HarmonicsArg>,
    /// Draw the paper's figures (predicted spectra; raw and comb-filtered spectra of every
    /// input record against the baseline's first) as SVG and PNG into this folder, named
    /// `STEM-rINDEX-…` by input file stem and record index (`FOLDER-STEM-rINDEX-…` where
    /// inputs share a stem).
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Continue an interrupted run of the same job from the journal beside --output
    /// (`.NAME.journal`); records already done are neither read nor repeated.
    #[arg(long, requires = "output")]
    pub resume: bool,
    /// Process shard K of N (1-based, 1 <= K <= N): the inputs whose index in the sorted input
    /// list is K-1 modulo N. Every shard must be given the same inputs; `epicycle merge`
    /// combines the shard reports.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Where to write the per-file summary (JSON) [default with --output: REPORT.summary.json
    /// beside the report].
    #[arg(long, value_name = "PATH")]
    pub summary: Option<PathBuf>,
    /// No progress and no per-record error lines on stderr (errors stay in the report, and
    /// the exit code is still 2).
    #[arg(long, short)]
    pub quiet: bool,
    /// Seconds between progress lines when stderr is not a terminal.
    #[arg(long, default_value_t = 10.0, hide = true)]
    pub progress_interval: f64,
    /// With --plot: draw at most this many records of each input file (the first ones); 0
    /// for all. Each record costs a few figure files and ~0.3 s.
    #[arg(long, value_name = "N", default_value_t = 16, requires = "plot")]
    pub plot_records: usize,
}

fn parse_shard(s: &str) -> std::result::Result<(usize, usize), String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("`{s}` is not K/N (e.g. 2/8)"))?;
    let k: usize = k
        .trim()
        .parse()
        .map_err(|_| format!("`{k}` is not a shard number"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("`{n}` is not a shard count"))?;
    if n == 0 || k == 0 || k > n {
        return Err(format!(
            "shard {k}/{n}: K counts from 1 and must be at most N (N >= 1)"
        ));
    }
    Ok((k, n))
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HarmonicsArg {
    Auto,
    Fixed(Vec<u32>),
}

fn parse_harmonics(s: &str) -> std::result::Result<HarmonicsArg, String> {
    if s.trim().eq_ignore_ascii_case("auto") {
        return Ok(HarmonicsArg::Auto);
    }
    let list: std::result::Result<Vec<u32>, _> =
        s.split(',').map(|j| j.trim().parse::<u32>()).collect();
    match list {
        Ok(mut l) if !l.is_empty() && !l.contains(&0) => {
            l.sort_unstable();
            l.dedup();
            Ok(HarmonicsArg::Fixed(l))
        }
        _ => Err(format!(
            "`{s}` is neither `auto` nor a list of harmonics ≥ 1 such as `1,2,3`"
        )),
    }
}

impl HarmonicsArg {
    pub fn apply(&self, config: &mut epicycle::method::plan::DiagnosisConfig) {
        use epicycle::method::plan::HarmonicsMode;
        match self {
            HarmonicsArg::Auto => config.harmonics.choose = HarmonicsMode::Auto,
            HarmonicsArg::Fixed(list) => {
                config.harmonics.choose = HarmonicsMode::Fixed;
                config.model.mesh_harmonics = list.clone();
            }
        }
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackingArg {
    Auto,
    On,
    Off,
}

impl TrackingArg {
    pub fn mode(self) -> epicycle::method::track::TrackingMode {
        use epicycle::method::track::TrackingMode;
        match self {
            TrackingArg::Auto => TrackingMode::Auto,
            TrackingArg::On => TrackingMode::On,
            TrackingArg::Off => TrackingMode::Off,
        }
    }
}

/// Where the archive keeps things, and values that override it.
#[derive(Args, Debug, Clone)]
pub struct SourceArgs {
    /// Dataset holding the records, shape [n_records, n_samples].
    #[arg(long, default_value = "/records/signal", value_name = "PATH")]
    pub signal_dataset: String,
    /// Dataset of approximate input speeds in rpm, one per record.
    #[arg(long, default_value = "/records/input_rpm", value_name = "PATH")]
    pub rpm_dataset: String,
    /// Sample rate in Hz, overriding the signal's `sample_rate_hz` attribute.
    #[arg(long, value_name = "HZ")]
    pub sample_rate: Option<f64>,
    /// Approximate input (carrier) speed in rpm for every record, overriding the archive's.
    /// Known to about ±1 % is enough: the speed is refined from each record.
    #[arg(long, value_name = "RPM")]
    pub input_rpm: Option<f64>,
    /// Records read and processed at a time (bounds memory) [default: as many as make 32 MiB
    /// of samples].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub chunk_records: Option<u64>,
    /// MATLAB v7.3 .mat inputs (and baseline): the variable holding the records, an
    /// n_records × n_samples matrix. Other HDF5 files keep the --signal-dataset layout.
    #[arg(long, value_name = "NAME")]
    pub mat_variable: Option<String>,
    /// MATLAB variable with one input speed (rpm) per record.
    #[arg(long, value_name = "NAME", requires = "mat_variable")]
    pub mat_rpm_variable: Option<String>,
    /// MATLAB scalar variable holding the sample rate in Hz (such as `fs`).
    #[arg(long, value_name = "NAME", requires = "mat_variable")]
    pub mat_fs_variable: Option<String>,
    /// Read archives in this process instead of a worker process per file (faster to start,
    /// but a crash of the HDF5 library on a malformed file then ends the whole run).
    #[arg(long)]
    pub in_process: bool,
}

impl SourceArgs {
    pub fn options(
        &self,
        gearbox: Option<epicycle::method::geometry::GearboxSpec>,
    ) -> SourceOptions {
        let layout = Layout {
            signal: self.signal_dataset.clone(),
            input_rpm: self.rpm_dataset.clone(),
            ..Layout::default()
        };
        let mat_layout = self.mat_variable.as_deref().map(|var| {
            Layout::mat(
                var,
                self.mat_rpm_variable.as_deref(),
                self.mat_fs_variable.as_deref(),
            )
        });
        // Without a path to ourselves there is no worker to run: read in-process.
        let isolation = if self.in_process {
            None
        } else {
            std::env::current_exe().ok()
        };
        SourceOptions {
            layout,
            sample_rate_hz: self.sample_rate,
            input_rpm: self.input_rpm,
            gearbox,
            chunk_records: self.chunk_records.map_or(0, |n| n as usize),
            mat_layout,
            // One pool for the run: each file's worker opens the next file.
            workers: isolation.is_some().then(WorkerPool::new),
            isolation,
        }
    }
}

pub fn run(args: DiagnoseArgs) -> Result<Outcome> {
    let (gearbox, mut config) = args.gearbox.resolve()?;
    args.thresholds.apply(&mut config);
    config.tracking.mode = args.order_tracking.mode();
    if let Some(h) = &args.harmonics {
        h.apply(&mut config);
    }
    // A bad option is the option's error, before any file is opened (not the baseline's).
    config.validate()?;
    let out_format = match &args.output {
        None => None,
        Some(p) => match Format::from_path(p) {
            Some(f) => Some(f),
            None => bail!(
                "cannot tell the report format of {}: use .json, .csv, .h5 or .txt",
                p.display()
            ),
        },
    };
    // Said before any record is read, not after the run, when its journal cannot be written.
    if let Some(out) = &args.output {
        super::check_output_folder(out, "the report")?;
    }
    let backend = args.backend.open()?;
    let backend = backend.as_ref();
    let (mut inputs, unmatched) = epicycle::fleet::pipeline::expand_inputs(&args.inputs);
    // Inputs skipped while expanding (a FIFO, a pattern matching nothing, a folder that
    // cannot be listed) are whole-file error rows, in shard 1 only, so a merge counts each
    // once.
    let reports_skipped = args.shard.is_none_or(|(k, _)| k == 1);
    let mut skipped: Vec<RecordOutcome> = Vec::new();
    for e in unmatched {
        if reports_skipped {
            eprintln!("epicycle: error: {e}");
            skipped.push(skipped_row(e));
        } else {
            eprintln!("epicycle: note: {e} (an error row of shard 1's report)");
        }
    }
    skipped.sort_by_key(report::row_key);
    skipped.dedup_by(|a, b| report::row_key(a) == report::row_key(b));
    epicycle::fleet::pipeline::canonical_order(&mut inputs);
    let summary_file = args
        .summary
        .clone()
        .or_else(|| args.output.as_deref().map(summary_path));
    let baseline_map = match &args.baseline_map {
        Some(p) => Some(epicycle::fleet::baseline::BaselineMap::load(p)?),
        None => None,
    };
    for w in baseline_map.iter().flat_map(|m| &m.warnings) {
        eprintln!("epicycle: warning: {w}");
    }
    {
        // Every file the run reads: the archives, the map and the baselines it may name.
        let read = || {
            inputs
                .iter()
                .chain(&args.baseline)
                .chain(&args.baseline_map)
                .chain(
                    baseline_map
                        .iter()
                        .flat_map(|m| m.entries.iter().map(|e| &e.baseline)),
                )
                .map(PathBuf::as_path)
        };
        if let Some(out) = &args.output {
            super::check_not_an_input(out, "the report", read())?;
            epicycle::fleet::summary::check_not_a_summary(out)?;
        }
        if let Some(s) = &summary_file {
            super::check_output_folder(s, "the summary")?;
            super::check_not_an_input(s, "the summary", read())?;
            if let Some(out) = &args.output {
                super::check_distinct_outputs((out, "the report"), (s, "the summary"))?;
            }
            // Before the run, not after it: the summary replaces no other report's summary,
            // nor a report (`r.h5` and `r.json` share `r.summary.json`).
            epicycle::fleet::summary::check_replaceable(s, args.output.as_deref(), "--summary")?;
        }
    }
    if let Some((k, n)) = args.shard {
        let all = inputs.len();
        inputs = epicycle::fleet::pipeline::shard(&inputs, k, n);
        eprintln!("epicycle: shard {k}/{n}: {} of {all} inputs", inputs.len());
    }
    let options = args.source.options(gearbox.clone());

    // With --output, rows go to a journal first; the report is made from it at the end.
    let journal_file = args.output.as_deref().map(journal_path);
    let mut journal = None;
    let mut done = Done::default();
    let mut fresh = false;
    if let Some(jp) = &journal_file {
        let desc = job_description(&args, &inputs, &config);
        // A journal with no complete header line (a run killed as it started, a full disk)
        // holds no row: it stands for none, and `create` replaces it.
        if jp.exists() && (args.resume || !epicycle::fleet::journal::is_headerless(jp)) {
            if !args.resume {
                bail!(
                    "{} holds the journal of an interrupted run of this report: pass --resume \
                     to continue it, or delete it to start over",
                    jp.display()
                );
            }
            let (j, d) = Journal::resume(jp, &desc)?;
            // The skipped inputs' rows are this run's too.
            let known: Vec<PathBuf> = inputs
                .iter()
                .cloned()
                .chain(skipped.iter().map(|o| o.file.clone()))
                .collect();
            d.check_inputs(&known)?;
            eprintln!("epicycle: resuming: {} rows already done", d.len());
            journal = Some(j);
            done = d;
        } else {
            if args.resume {
                eprintln!(
                    "epicycle: no journal at {}: starting from the beginning",
                    jp.display()
                );
            }
            journal = Some(Journal::create(jp, &desc)?);
            fresh = true;
        }
    }
    // Rows an earlier run (--resume) journaled are not repeated.
    skipped.retain(|o| !done.contains(&o.file, None));
    let mut skipped: std::collections::VecDeque<RecordOutcome> = skipped.into();
    let skip = |p: &Path, r: Option<usize>| done.contains(p, r);
    let job = Job {
        baseline: args.baseline.as_deref(),
        baseline_map,
        inputs: &inputs,
        options: options.clone(),
        config,
        skip: (!done.is_empty()).then_some(&skip as _),
    };
    let mut progress = if args.quiet {
        Progress::off()
    } else {
        let files = inputs.iter().filter(|p| !done.contains(p, None)).count();
        Progress::new(
            files as u64,
            std::time::Duration::from_secs_f64(args.progress_interval.max(0.0)),
        )
    };
    let streaming = args.output.is_none().then_some(args.format);
    match streaming {
        Some(OutputFormat::Table) => println!("{}", report::table_header()),
        Some(OutputFormat::Csv) => println!("{}", report::CSV_HEADER),
        _ => {}
    }
    let mut summary = SummaryBuilder::default();
    let mut rows_written = 0usize;
    let mut errors = ErrorLines::default();
    let mut out = Rows {
        journal: journal.as_mut(),
        streaming,
        summary: &mut summary,
        table_file: None,
    };
    let result = run_job(
        &job,
        backend,
        DiagnoseSink {
            out: &mut out,
            progress: &mut progress,
            errors: &mut errors,
            quiet: args.quiet,
            rows: &mut rows_written,
            done: &done,
            last_opened: None,
            skipped: &mut skipped,
        },
    );
    errors.end_file(&progress);
    // Skipped inputs after the last row, in order.
    let result = result.and_then(|run| {
        while let Some(o) = skipped.pop_front() {
            out.put(&o)?;
            rows_written += 1;
        }
        Ok(run)
    });
    drop(out);
    progress.finish();
    let run = match result {
        Ok(run) => run,
        Err(e) => {
            // A run that failed before its first row leaves nothing to resume.
            if let (true, 0, Some(jp)) = (fresh, rows_written, &journal_file) {
                drop(journal);
                let _ = std::fs::remove_file(jp);
            }
            return Err(e.into());
        }
    };
    // Kept, with its lock, until the report and the summary are written and it is removed.
    if let Some(j) = journal.as_mut() {
        j.sync()?;
    }
    // Harmonics chosen from each baseline used (one line per distinct choice).
    let mut said: std::collections::HashSet<String> = Default::default();
    // Every baseline used, from its description: the run keeps only a few references whole.
    let used = run
        .reference
        .iter()
        .map(|r| (&r.baseline.source, &r.plan.harmonic_choice))
        .chain(
            run.baselines
                .iter()
                .map(|b| (&b.source, &b.harmonic_choice)),
        );
    for (source, choice) in used {
        if let Some(c) = choice {
            let list: Vec<String> = c
                .harmonics
                .iter()
                .map(|j| {
                    let db = c.seen.iter().find(|s| s.0 == *j).map_or(f64::NAN, |s| s.2);
                    format!("{j} ({db:.0} dB)")
                })
                .collect();
            let line = format!(
                "epicycle: mesh harmonics chosen from the baseline {}: {}{}",
                source.display(),
                list.join(", "),
                c.window_floor.map_or(String::new(), |f| format!(
                    "; transfer path windowed only in part (window floor {f:.2})"
                ))
            );
            if said.insert(line.clone()) {
                eprintln!("{line}");
            }
        }
    }
    for w in run.warnings().iter().chain(&run.notes) {
        eprintln!("epicycle: warning: {w}");
    }
    for e in &run.baseline_failures {
        eprintln!("epicycle: warning: baseline record skipped: {e}");
    }
    if let Some(dir) = &args.plot {
        let drawn = match run.primary() {
            Some(r) => plot(r, &args, &inputs, gearbox, dir),
            None => Err(anyhow::anyhow!("no file was diagnosed")),
        };
        match drawn {
            Ok(files) => eprintln!(
                "epicycle: wrote {} figure files to {}",
                distinct_files(&files),
                dir.display()
            ),
            Err(e) => eprintln!("epicycle: warning: figures not drawn: {e:#}"),
        }
    }
    if let (Some(path), Some(format), Some(jp)) = (&args.output, out_format, &journal_file) {
        let n = report::write_report_streaming(
            path,
            format,
            || epicycle::fleet::journal::read_rows(jp),
            &parameters(&run, backend, &args),
            |o| summary.add(o),
        )?;
        eprintln!("epicycle: wrote {n} rows to {}", path.display());
    }
    let mut summary = summary.finish();
    summary.shard = args.shard.map(|(k, n)| format!("{k}/{n}"));
    if !args.quiet {
        for line in summary.lines() {
            eprintln!("epicycle: {line}");
        }
    }
    if let Some(p) = &summary_file {
        // Again: another run may have written there since.
        epicycle::fleet::summary::check_replaceable(p, args.output.as_deref(), "--summary")?;
        summary.report = args
            .output
            .as_deref()
            .map(|o| epicycle::fleet::summary::report_reference(p, o));
        summary.write(p)?;
    }
    // Report, then summary, then the journal goes: a run killed between them leaves its
    // journal, so it is resumed (and `merge` refuses the shard) rather than leaving a new
    // report beside an old summary.
    if let Some(jp) = &journal_file {
        if args.output.is_some() && out_format.is_some() {
            std::fs::remove_file(jp).with_context(|| format!("removing {}", jp.display()))?;
        }
    }
    drop(journal);
    let t = &summary.totals;
    // One entry per baseline, though it serves several record resolutions.
    let mut baselines: Vec<String> = Vec::new();
    let mut listed: std::collections::HashSet<String> = Default::default();
    for b in &run.baselines {
        let b = format!("{} ({} records)", b.source.display(), b.records);
        if listed.insert(b.clone()) {
            baselines.push(b);
        }
    }
    // The exit code counts them too: say so where the counts are.
    let skipped = match run.baseline_failures.len() {
        0 => String::new(),
        1 => "; 1 baseline record skipped (see the warning above)".to_string(),
        n => format!("; {n} baseline records skipped (see the warnings above)"),
    };
    eprintln!(
        "epicycle: {} records diagnosed, {} failed, {} files unreadable; baseline {}{skipped}; \
         backend {}",
        t.records_ok,
        t.records_failed,
        t.files_failed,
        if baselines.is_empty() {
            "none used".to_string()
        } else {
            baselines.join(", ")
        },
        backend.name()
    );
    Ok(
        if summary.any_failed() || !run.baseline_failures.is_empty() {
            Outcome::SomeFailed
        } else {
            Outcome::Clean
        },
    )
}

/// Where `diagnose`'s rows go: the journal (with --output) or stdout, and the summary and
/// progress on the way.
struct DiagnoseSink<'a, 'b> {
    out: &'a mut Rows<'b>,
    progress: &'a mut Progress,
    errors: &'a mut ErrorLines,
    quiet: bool,
    rows: &'a mut usize,
    /// Rows an earlier run wrote (--resume), for the progress.
    done: &'a Done,
    /// The input last opened: a file-level error row for it is not another input.
    last_opened: Option<PathBuf>,
    /// Rows of inputs skipped while expanding, in canonical order, put among the others'.
    skipped: &'a mut std::collections::VecDeque<RecordOutcome>,
}

/// The whole-file error row of an input skipped while expanding the arguments.
fn skipped_row(e: epicycle::error::Error) -> RecordOutcome {
    use epicycle::error::Error;
    let file = match &e {
        Error::Archive { file, .. } | Error::Record { file, .. } | Error::Baseline { file, .. } => {
            file.clone()
        }
        Error::Io { path, .. } => path.clone(),
        _ => PathBuf::from("<inputs>"),
    };
    RecordOutcome::file_failed(file, e)
}

/// Where rows go: the journal (with --output), or the summary and stdout, the table with a
/// line naming each file before its rows.
struct Rows<'a> {
    journal: Option<&'a mut Journal>,
    streaming: Option<OutputFormat>,
    summary: &'a mut SummaryBuilder,
    /// The file of the last table row on stdout.
    table_file: Option<PathBuf>,
}

impl Rows<'_> {
    fn put(&mut self, o: &RecordOutcome) -> epicycle::error::Result<()> {
        if let Some(j) = self.journal.as_mut() {
            return j.append(o);
        }
        self.summary.add(o);
        let mut out = std::io::stdout().lock();
        let io = |source| epicycle::error::Error::Io {
            path: "<stdout>".into(),
            error: source,
        };
        let line = match self.streaming {
            Some(OutputFormat::Json) => report::json_row(o).to_string(),
            Some(OutputFormat::Csv) => report::csv_row(o),
            _ => {
                if self.table_file.as_deref() != Some(o.file.as_path()) {
                    writeln!(out, "{}", report::table_file_line(&o.file)).map_err(io)?;
                    self.table_file = Some(o.file.clone());
                }
                report::table_row(o)
            }
        };
        writeln!(out, "{line}").map_err(io)
    }
}

impl Sink for DiagnoseSink<'_, '_> {
    fn row(&mut self, o: RecordOutcome) -> epicycle::error::Result<()> {
        // Skipped inputs that sort before this row go first: the rows stay in canonical
        // order (the report streams from the journal only when they are).
        let key = report::row_key(&o);
        while self
            .skipped
            .front()
            .is_some_and(|s| report::row_key(s) < key)
        {
            let s = self.skipped.pop_front().expect("a front row");
            self.out.put(&s)?;
            *self.rows += 1;
        }
        if !self.quiet {
            self.errors
                .row(self.progress, &o.file, o.result.as_ref().err());
        }
        self.out.put(&o)?;
        *self.rows += 1;
        if o.record.is_some() {
            self.progress.inc();
        } else if self.last_opened.as_deref() != Some(o.file.as_path()) {
            self.progress.file_failed();
        }
        Ok(())
    }

    fn file_opened(&mut self, path: &Path, records: usize) -> epicycle::error::Result<()> {
        // Only now is the file's record count known: a journal row past it is not this job's.
        self.done.check_records(path, records)?;
        let already = (0..records)
            .filter(|&r| self.done.contains(path, Some(r)))
            .count();
        self.progress.file_opened(records as u64, already as u64);
        self.last_opened = Some(path.to_path_buf());
        Ok(())
    }

    fn chunk_done(&mut self) -> epicycle::error::Result<()> {
        match self.out.journal.as_mut() {
            Some(j) => j.sync(),
            None => Ok(()),
        }
    }
}

/// What identifies a job for `--resume`: inputs (with sizes and times), baseline, settings,
/// backend and shard. Options that do not change a row (chunk size, output format) are left
/// out.
fn job_description(
    args: &DiagnoseArgs,
    inputs: &[PathBuf],
    config: &epicycle::method::plan::DiagnosisConfig,
) -> serde_json::Value {
    fn stamp(p: &Path) -> serde_json::Value {
        let m = std::fs::metadata(p).ok();
        let secs = m
            .as_ref()
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_secs());
        serde_json::json!({"path": p.display().to_string(), "bytes": m.map(|m| m.len()), "mtime": secs})
    }
    // FNV-1a over every input's path, size and time: the list can be long.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in inputs {
        for b in stamp(p).to_string().bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    let s = &args.source;
    serde_json::json!({
        "epicycle": env!("CARGO_PKG_VERSION"),
        "baseline": args.baseline.as_deref().map(stamp),
        "baseline_map": args.baseline_map.as_deref().map(stamp),
        "inputs": {"count": inputs.len(), "fnv1a": format!("{h:016x}")},
        "config": serde_json::to_value(config).unwrap_or_default(),
        "gearbox": format!("{:?}", args.gearbox),
        "layout": [&s.signal_dataset, &s.rpm_dataset],
        "sample_rate": s.sample_rate,
        "input_rpm": s.input_rpm,
        "backend": format!("{:?}", args.backend.backend),
        "shard": args.shard.map(|(k, n)| format!("{k}/{n}")),
    })
}

/// `--plot`: Fig 2 for the plan, Figs 9 and 10 for every input record (up to
/// `--plot-records` per file) against the baseline's first.
fn plot(
    reference: &epicycle::fleet::baseline::Reference,
    args: &DiagnoseArgs,
    inputs: &[PathBuf],
    gearbox: Option<epicycle::method::geometry::GearboxSpec>,
    dir: &std::path::Path,
) -> Result<Vec<PathBuf>> {
    use epicycle::fleet::source::Source;
    use epicycle::method::geometry::Fault;
    use epicycle::simulate::figures::{predicted_spectra, record_figures, Trace};
    let plan = &reference.plan;
    let baseline_path = &reference.baseline.source;
    let options = args.source.options(gearbox);
    // Fig 2 needs only the plan, which a saved baseline has too.
    let mut files = predicted_spectra(
        &plan.templates,
        plan.gearbox.ring_teeth(),
        plan.nominal.carrier_hz,
        1,
        30.0,
        dir,
    )?;
    if epicycle::fleet::baseline::is_saved(baseline_path) {
        eprintln!(
            "epicycle: warning: Figs 9 and 10 not drawn: they need the baseline's records, and \
             {} is a saved baseline; pass the healthy archive as --baseline to draw them",
            baseline_path.display()
        );
        return Ok(files);
    }
    let base = Source::open(baseline_path, &options)?;
    let nominal = plan.nominal.carrier_hz * 60.0;
    let rpm = |s: &Source, i: usize| s.input_rpm.get(i).copied().unwrap_or(nominal);
    let b = base.reader.read_records(0, 1)?;
    let Some(b) = b.first() else {
        anyhow::bail!("{} holds no record", base.path().display());
    };
    let baseline = Trace {
        name: "baseline".into(),
        signal: b,
        input_rpm: rpm(&base, 0),
        sample_rate_hz: base.sample_rate_hz,
    };
    for (input, stem) in inputs.iter().zip(figure_stems(inputs)) {
        // Files and records that failed are already reported; they get no figure.
        let Ok(src) = Source::open(input, &options) else {
            continue;
        };
        let n = src.reader.n_records();
        let n = if args.plot_records == 0 {
            n
        } else {
            n.min(args.plot_records)
        };
        // One record in memory at a time: the archive may be large.
        for i in 0..n {
            let Ok(mut r) = src.reader.read_records(i, 1) else {
                continue;
            };
            let Some(signal) = r.pop() else {
                continue;
            };
            let name = format!("{stem}-r{i}");
            let drawn = record_figures(
                plan,
                &baseline,
                &Trace {
                    name: name.clone(),
                    signal: &signal,
                    input_rpm: rpm(&src, i),
                    sample_rate_hz: src.sample_rate_hz,
                },
                &Fault::ALL,
                2,
                dir,
                &format!("{name}-"),
            );
            match drawn {
                Ok(f) => files.extend(f),
                Err(e) => eprintln!("epicycle: warning: no figure for {name}: {e:#}"),
            }
        }
    }
    Ok(files)
}

/// The name each input's figures start with: its file stem, or where inputs share a stem
/// (`t07/2026-01.h5`, `t08/2026-01.h5`) `FOLDER-STEM`, then `-2`, `-3`, ... until unique, so
/// that no input's figures are drawn over another's.
fn figure_stems(inputs: &[PathBuf]) -> Vec<String> {
    let stem_of = |p: &PathBuf| {
        p.file_stem()
            .map_or("input".into(), |s| s.to_string_lossy().into_owned())
    };
    let stems: Vec<String> = inputs.iter().map(stem_of).collect();
    let shared = |s: &String| stems.iter().filter(|t| *t == s).count() > 1;
    let mut used: std::collections::HashSet<String> =
        stems.iter().filter(|s| !shared(s)).cloned().collect();
    inputs
        .iter()
        .zip(&stems)
        .map(|(input, stem)| {
            if !shared(stem) {
                return stem.clone();
            }
            let folder = std::path::absolute(input)
                .ok()
                .and_then(|p| Some(p.parent()?.file_name()?.to_string_lossy().into_owned()));
            let first = folder.map_or_else(|| stem.clone(), |f| format!("{f}-{stem}"));
            let name = std::iter::once(first.clone())
                .chain((2..).map(|k| format!("{first}-{k}")))
                .find(|n| !used.contains(n))
                .expect("an unused name");
            used.insert(name.clone());
            name
        })
        .collect()
}

/// How many distinct files `files` names that exist: what `--plot` says it wrote.
fn distinct_files(files: &[PathBuf]) -> usize {
    let set: std::collections::HashSet<&PathBuf> = files.iter().collect();
    set.into_iter().filter(|f| f.is_file()).count()
}

/// The parameters a report carries, so that it can be reproduced.
fn parameters(
    s: &JobSummary,
    backend: &dyn Backend,
    args: &DiagnoseArgs,
) -> Vec<(String, AttrValue)> {
    let mut v: Vec<(String, AttrValue)> = vec![
        (
            "epicycle_version".into(),
            AttrValue::Str(env!("CARGO_PKG_VERSION").into()),
        ),
        ("backend".into(), AttrValue::Str(backend.name())),
    ];
    if let Some(map) = &args.baseline_map {
        v.push((
            "baseline_map".into(),
            AttrValue::Str(map.display().to_string()),
        ));
    }
    // Only the default baseline's plan is the same in every shard; per-file plans are not
    // parameters of the run.
    let Some(reference) = &s.reference else {
        return v;
    };
    let p = &reference.plan;
    let g = p.gearbox.spec();
    let t = &p.config.thresholds;
    let m = &p.config.model;
    v.extend([
        (
            "baseline_file".into(),
            AttrValue::Str(reference.baseline.source.display().to_string()),
        ),
        (
            "baseline_records".into(),
            AttrValue::I64(reference.baseline.records as i64),
        ),
        ("ring_teeth".into(), AttrValue::I64(g.ring_teeth as i64)),
        ("sun_teeth".into(), AttrValue::I64(g.sun_teeth as i64)),
        ("planet_teeth".into(), AttrValue::I64(g.planet_teeth as i64)),
        ("planets".into(), AttrValue::I64(g.planets as i64)),
        (
            "planet_angles_deg".into(),
            AttrValue::F64s(
                p.gearbox
                    .planet_angles()
                    .iter()
                    .map(|a| a.to_degrees())
                    .collect(),
            ),
        ),
        (
            "nominal_rpm".into(),
            AttrValue::F64(p.nominal.carrier_hz * 60.0),
        ),
        ("resolution_hz".into(), AttrValue::F64(p.resolution_hz)),
        ("threshold_alarm".into(), AttrValue::F64(t.alarm)),
        ("threshold_moderate".into(), AttrValue::F64(t.moderate)),
        ("threshold_severe".into(), AttrValue::F64(t.severe)),
        (
            "threshold_min_lines".into(),
            AttrValue::I64(t.min_lines as i64),
        ),
        (
            "mesh_harmonics".into(),
            AttrValue::F64s(m.mesh_harmonics.iter().map(|&h| h as f64).collect()),
        ),
        (
            "harmonics_choice".into(),
            AttrValue::Str(
                match p.harmonic_choice {
                    Some(_) => "auto",
                    None => "fixed",
                }
                .into(),
            ),
        ),
        ("window_floor".into(), AttrValue::F64(m.window.floor)),
        (
            "fault_harmonics".into(),
            AttrValue::I64(m.fault_harmonics as i64),
        ),
        (
            "window_width_deg".into(),
            AttrValue::F64(m.window.width_deg),
        ),
        ("prune".into(), AttrValue::F64(m.prune)),
        (
            "floor_gate".into(),
            AttrValue::F64(p.config.comb.floor_gate),
        ),
        (
            "resolution_bins".into(),
            AttrValue::F64(p.config.comb.resolution_bins),
        ),
        (
            "speed_tolerance".into(),
            AttrValue::F64(p.config.speed.tolerance),
        ),
    ]);
    // Per-location grades, where a location has its own (calibrated).
    for f in epicycle::method::geometry::Fault::ALL {
        if let Some(g) = t.own_grades(f) {
            v.push((
                format!("threshold_moderate_{f}"),
                AttrValue::F64(g.moderate),
            ));
            v.push((format!("threshold_severe_{f}"), AttrValue::F64(g.severe)));
        }
    }
    for c in &p.combs {
        v.push((
            format!("comb_lines_{}", c.fault),
            AttrValue::I64(c.lines.len() as i64),
        ));
        v.push((
            format!("comb_shared_lines_{}", c.fault),
            AttrValue::I64(c.shared.len() as i64),
        ));
    }
    if let Some(c) = &p.harmonic_choice {
        let prominence = c
            .harmonics
            .iter()
            .map(|j| c.seen.iter().find(|s| s.0 == *j).map_or(f64::NAN, |s| s.2))
            .collect();
        v.push(("harmonic_prominence_db".into(), AttrValue::F64s(prominence)));
    }
    let e = &p.config.envelope;
    v.push(("envelope_enabled".into(), AttrValue::I64(e.enabled as i64)));
    v.push(("envelope_max_k".into(), AttrValue::I64(e.max_k as i64)));
    v.push(("envelope_alarm".into(), AttrValue::F64(e.thresholds.alarm)));
    v.push((
        "envelope_moderate".into(),
        AttrValue::F64(e.thresholds.moderate),
    ));
    v.push((
        "envelope_severe".into(),
        AttrValue::F64(e.thresholds.severe),
    ));
    for f in epicycle::method::geometry::Fault::ALL {
        let orders: Vec<f64> = p
            .envelope
            .orders
            .iter()
            .filter(|o| o.fault == f)
            .map(|o| o.order)
            .collect();
        let shared = p.envelope.shared_orders(f).len();
        if !orders.is_empty() {
            v.push((format!("envelope_orders_{f}"), AttrValue::F64s(orders)));
        }
        v.push((
            format!("envelope_shared_orders_{f}"),
            AttrValue::I64(shared as i64),
        ));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Figure names stay the file stem where it is unique; inputs that share one get their
    /// folder's name, then a counter, and never another input's name.
    #[test]
    fn figure_stems_are_unique_and_plain_where_they_can_be() {
        let paths = |ps: &[&str]| ps.iter().map(PathBuf::from).collect::<Vec<_>>();
        assert_eq!(
            figure_stems(&paths(&["a/fleet.h5", "b/other.h5"])),
            ["fleet", "other"]
        );
        assert_eq!(
            figure_stems(&paths(&[
                "t07/2026-01.h5",
                "t08/2026-01.mat",
                "x/t07-2026-01.h5"
            ])),
            ["t07-2026-01-2", "t08-2026-01", "t07-2026-01"]
        );
        assert_eq!(
            figure_stems(&paths(&["x/t/a.h5", "y/t/a.h5"])),
            ["t-a", "t-a-2"]
        );
    }
}
