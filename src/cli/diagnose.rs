//! `epicycle diagnose`: archives in, one diagnosis per record out.

use anyhow::{bail, Result};
use clap::Args;
use std::io::Write;
use std::path::PathBuf;

use super::{BackendArgs, GearboxArgs, Outcome, OutputFormat, ThresholdArgs};
use epicycle::archive::{AttrValue, Layout};
use epicycle::backend::Backend;
use epicycle::pipeline::{run_job, Job, JobSummary, RecordOutcome, SourceOptions};
use epicycle::report::{self, Format};

#[derive(Args, Debug)]
pub struct DiagnoseArgs {
    /// HDF5 archives to diagnose (layout: see datasets/README.md): files, directories
    /// (searched recursively for .h5, .hdf5, .mat) or glob patterns such as 'fleet/*/2026-*.h5'.
    #[arg(required = true, value_name = "INPUT.h5")]
    pub inputs: Vec<PathBuf>,
    /// Archive of healthy records of the same gearbox; their line magnitudes are combined
    /// (median) into the "before" of the ALR.
    #[arg(long, value_name = "BASELINE.h5")]
    pub baseline: PathBuf,
    /// What to print on standard output.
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
    /// Draw the paper's figures (predicted spectra; raw and comb-filtered spectra of each
    /// input's first record against the baseline's first) as SVG and PNG into this folder.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackingArg {
    Auto,
    On,
    Off,
}

impl TrackingArg {
    pub fn mode(self) -> epicycle::track::TrackingMode {
        use epicycle::track::TrackingMode;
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
    /// Records read and processed at a time (bounds memory).
    #[arg(long, default_value_t = 64, value_name = "N")]
    pub chunk_records: usize,
}

impl SourceArgs {
    pub fn options(&self, gearbox: Option<epicycle::geometry::GearboxSpec>) -> SourceOptions {
        SourceOptions {
            layout: Layout {
                signal: self.signal_dataset.clone(),
                input_rpm: self.rpm_dataset.clone(),
                ..Layout::default()
            },
            sample_rate_hz: self.sample_rate,
            input_rpm: self.input_rpm,
            gearbox,
            chunk_records: self.chunk_records,
        }
    }
}

pub fn run(args: DiagnoseArgs) -> Result<Outcome> {
    let (gearbox, mut config) = args.gearbox.resolve()?;
    args.thresholds.apply(&mut config);
    config.tracking.mode = args.order_tracking.mode();
    let out_format = match &args.output {
        None => None,
        Some(p) => match Format::from_path(p) {
            Some(f) => Some(f),
            None => bail!(
                "cannot tell the report format of {}: use .json, .csv or .h5",
                p.display()
            ),
        },
    };
    let backend = args.backend.open()?;
    let backend = backend.as_ref();
    let (inputs, unmatched) = epicycle::pipeline::expand_inputs(&args.inputs);
    for e in &unmatched {
        eprintln!("epicycle: error: {e}");
    }
    let job = Job {
        baseline: &args.baseline,
        inputs: &inputs,
        options: args.source.options(gearbox.clone()),
        config,
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let streaming = args.output.is_none();
    if streaming && args.format == OutputFormat::Table {
        writeln!(out, "{}", report::table_header())?;
    }
    if streaming && args.format == OutputFormat::Csv {
        writeln!(out, "{}", report::CSV_HEADER)?;
    }
    let mut rows: Vec<RecordOutcome> = Vec::new();
    let summary = run_job(&job, backend, |o| {
        if let Err(e) = &o.result {
            eprintln!("epicycle: error: {e}");
        }
        if streaming {
            let line = match args.format {
                OutputFormat::Json => report::json_row(&o).to_string(),
                OutputFormat::Csv => report::csv_row(&o),
                OutputFormat::Table => report::table_row(&o),
            };
            let _ = writeln!(out, "{line}");
        } else {
            rows.push(o);
        }
    })?;
    for w in summary.plan.warnings() {
        eprintln!("epicycle: warning: {w}");
    }
    for e in &summary.baseline_failures {
        eprintln!("epicycle: warning: baseline record skipped: {e}");
    }
    if let Some(dir) = &args.plot {
        match plot(&summary.plan, &args, &inputs, gearbox, dir) {
            Ok(files) => eprintln!(
                "epicycle: wrote {} figure files to {}",
                files.len(),
                dir.display()
            ),
            Err(e) => eprintln!("epicycle: warning: figures not drawn: {e:#}"),
        }
    }
    if let (Some(path), Some(format)) = (&args.output, out_format) {
        report::write_report(path, format, &rows, &parameters(&summary, backend, &args))?;
        eprintln!("epicycle: wrote {} rows to {}", rows.len(), path.display());
    }
    eprintln!(
        "epicycle: {} records diagnosed, {} failed, {} files unreadable; baseline of {} records; backend {}",
        summary.records_ok,
        summary.records_failed,
        summary.files_failed,
        summary.baseline.records,
        backend.name()
    );
    Ok(if summary.any_failed() || !unmatched.is_empty() {
        Outcome::SomeFailed
    } else {
        Outcome::Clean
    })
}

/// `--plot`: Fig 2 for the plan, Figs 9 and 10 for each input's first record.
fn plot(
    plan: &epicycle::plan::Plan,
    args: &DiagnoseArgs,
    inputs: &[PathBuf],
    gearbox: Option<epicycle::geometry::GearboxSpec>,
    dir: &std::path::Path,
) -> Result<Vec<PathBuf>> {
    use epicycle::figures::{predicted_spectra, record_figures, Trace};
    use epicycle::geometry::Fault;
    use epicycle::pipeline::Source;
    let options = args.source.options(gearbox);
    let mut files = predicted_spectra(
        &plan.templates,
        plan.gearbox.ring_teeth(),
        plan.nominal.carrier_hz,
        1,
        30.0,
        dir,
    )?;
    let base = Source::open(&args.baseline, &options)?;
    let nominal = plan.nominal.carrier_hz * 60.0;
    let first = |s: &Source| -> Result<(Vec<f64>, f64)> {
        let mut r = s.reader.read_records(0, 1)?;
        anyhow::ensure!(!r.is_empty(), "{} holds no record", s.path().display());
        Ok((
            r.swap_remove(0),
            s.input_rpm.first().copied().unwrap_or(nominal),
        ))
    };
    let (b, b_rpm) = first(&base)?;
    for input in inputs {
        // Files that failed are already reported; they get no figure.
        let Ok(src) = Source::open(input, &options) else {
            continue;
        };
        let Ok((r, r_rpm)) = first(&src) else {
            continue;
        };
        let stem = input
            .file_stem()
            .map_or("input".into(), |s| s.to_string_lossy().into_owned());
        files.extend(record_figures(
            plan,
            &Trace {
                name: "baseline".into(),
                signal: &b,
                input_rpm: b_rpm,
                sample_rate_hz: base.sample_rate_hz,
            },
            &Trace {
                name: stem.clone(),
                signal: &r,
                input_rpm: r_rpm,
                sample_rate_hz: src.sample_rate_hz,
            },
            &Fault::ALL,
            2,
            dir,
            &format!("{stem}-"),
        )?);
    }
    Ok(files)
}

/// The parameters a report carries, so that it can be reproduced.
fn parameters(
    s: &JobSummary,
    backend: &dyn Backend,
    args: &DiagnoseArgs,
) -> Vec<(String, AttrValue)> {
    let p = &s.plan;
    let g = p.gearbox.spec();
    let t = &p.config.thresholds;
    let m = &p.config.model;
    let mut v = vec![
        (
            "epicycle_version".into(),
            AttrValue::Str(env!("CARGO_PKG_VERSION").into()),
        ),
        ("backend".into(), AttrValue::Str(backend.name())),
        (
            "baseline_file".into(),
            AttrValue::Str(args.baseline.display().to_string()),
        ),
        (
            "baseline_records".into(),
            AttrValue::I64(s.baseline.records as i64),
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
    ];
    for c in &p.combs {
        v.push((
            format!("comb_lines_{}", c.fault),
            AttrValue::I64(c.lines.len() as i64),
        ));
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
    for f in epicycle::geometry::Fault::ALL {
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
