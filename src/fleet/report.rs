//! Diagnosis reports: one row per record as JSON lines, CSV, an aligned table, or HDF5
//! columns. The field names here are the stable output format.

use serde_json::{json, Map, Value};
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};
use crate::fleet::archive::{write_table, AttrValue, Column};
use crate::fleet::atomic::write_atomically_with;
use crate::fleet::record::{Diagnosis, RecordOutcome};
use crate::method::geometry::Fault;
use crate::method::indicator::{Alr, Basis, Fit, Location};

fn basis_name(b: Basis) -> &'static str {
    match b {
        Basis::Exclusive => "exclusive",
        Basis::Shared => "shared",
        Basis::None => "none",
    }
}

fn per_fault_value(values: [Value; 3]) -> Value {
    let mut m = Map::new();
    for (f, v) in Fault::ALL.iter().zip(values) {
        m.insert(f.name().into(), v);
    }
    Value::Object(m)
}

/// Output formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Table,
    Json,
    Csv,
    Hdf5,
}

impl Format {
    /// The format a path's extension asks for.
    pub fn from_path(path: &Path) -> Option<Format> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "json" | "jsonl" | "ndjson" => Some(Format::Json),
            "csv" => Some(Format::Csv),
            "h5" | "hdf5" => Some(Format::Hdf5),
            "txt" => Some(Format::Table),
            _ => None,
        }
    }
}

fn per_fault<T: Into<Value> + Copy>(values: [T; 3]) -> Value {
    let mut m = Map::new();
    for f in Fault::ALL {
        m.insert(f.name().into(), values[f.index()].into());
    }
    Value::Object(m)
}

/// The JSON object of one record.
pub fn json_row(o: &RecordOutcome) -> Value {
    let mut v = json!({
        "file": o.file.display().to_string(),
        "record": o.record,
        "id": o.id,
        "label": o.label,
        "input_rpm": o.input_rpm,
    });
    let m = v.as_object_mut().expect("object");
    match &o.result {
        Ok(d) => {
            m.insert("refined_rpm".into(), round(d.refined_rpm, 4).into());
            m.insert("alr".into(), per_fault(d.alr.map(|a| round(a.value, 6))));
            m.insert("location".into(), d.location.name().into());
            m.insert("severity".into(), d.severity.name().into());
            m.insert(
                "alr_shared".into(),
                per_fault_value(d.evidence.map(|e| {
                    if e.shared.lines == 0 {
                        Value::Null
                    } else {
                        round(e.shared.value, 6).into()
                    }
                })),
            );
            m.insert(
                "score".into(),
                per_fault_value(d.evidence.map(|e| e.score.map(|s| round(s, 6)).into())),
            );
            m.insert(
                "decided_by".into(),
                per_fault_value(d.evidence.map(|e| basis_name(e.basis).into())),
            );
            m.insert("confidence".into(), round(d.confidence, 3).into());
            m.insert(
                "fit".into(),
                per_fault_value(d.fit.map(|f| {
                    json!({
                        "explained": round(f.explained.value, 6),
                        "unexplained": round(f.unexplained.value, 6),
                        "residual": f.residual.map(|r| round(r, 6)),
                    })
                })),
            );
            m.insert("harmonics".into(), d.harmonics.clone().into());
            m.insert(
                "lines".into(),
                per_fault_value(d.evidence.map(|e| {
                    json!({
                        "exclusive": e.exclusive.lines,
                        "shared": e.shared.lines,
                        "attributed": e.attributed.lines,
                    })
                })),
            );
            m.insert(
                "envelope".into(),
                per_fault(d.envelope.map(|a| round(a.value, 6))),
            );
            m.insert(
                "envelope_lines".into(),
                per_fault(d.envelope.map(|a| a.lines as u64)),
            );
            m.insert("evidence".into(), d.witness.name().into());
            m.insert("agree".into(), d.agree.into());
            m.insert("alarm".into(), per_fault(d.alarms.alr.map(|a| round(a, 6))));
            m.insert(
                "envelope_alarm".into(),
                per_fault(d.alarms.envelope.map(|a| round(a, 6))),
            );
            m.insert("alarm_from".into(), alarm_from(d).into());
            m.insert("margin".into(), round(d.margin, 3).into());
            let t = &d.tracking;
            let mut tr = json!({
                "applied": t.applied,
                "rpm_min": round(t.rpm_min, 3),
                "rpm_max": round(t.rpm_max, 3),
                "confidence": round(t.confidence, 3),
            });
            if let Some(note) = &t.note {
                tr["note"] = note.as_str().into();
            }
            m.insert("tracking".into(), tr);
        }
        Err(e) => {
            m.insert("error".into(), e.to_string().into());
        }
    }
    v
}

fn lines_json(
    t: &crate::method::model::Template,
    comb: &[crate::method::model::Line],
    fc: f64,
) -> Value {
    let peak = t.max_magnitude();
    Value::Array(
        t.lines
            .iter()
            .map(|l| {
                json!({
                    "hz": l.order * fc,
                    "order": l.order,
                    "weight": l.magnitude() / peak,
                    "harmonic": l.harmonic,
                    "comb": comb.iter().any(|c| c.key == l.key),
                })
            })
            .collect(),
    )
}

/// The kinematics and templates of a gear set at one speed, as `epicycle model --format json`
/// prints them.
pub fn model_json(
    k: &crate::method::geometry::Kinematics,
    t: &crate::method::model::Templates,
) -> Value {
    let mut templates = serde_json::Map::new();
    templates.insert("healthy".into(), lines_json(&t.healthy, &[], k.carrier_hz));
    for f in Fault::ALL {
        templates.insert(
            f.name().into(),
            lines_json(t.fault(f), t.candidates(f), k.carrier_hz),
        );
    }
    json!({
        "kinematics": {
            "carrier_hz": k.carrier_hz,
            "mesh_hz": k.mesh_hz,
            "sun_hz": k.sun_hz,
            "sun_rel_hz": k.sun_rel_hz,
            "planet_rel_hz": k.planet_rel_hz,
            "planet_hz": k.planet_hz,
            "ratio": k.ratio,
            "fault_hz": {
                "ring": k.fault_hz(Fault::Ring),
                "sun": k.fault_hz(Fault::Sun),
                "planet": k.fault_hz(Fault::Planet),
            },
        },
        "templates": Value::Object(templates),
    })
}

fn round(x: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (x * s).round() / s
}

pub const CSV_HEADER: &str = "file,record,id,label,input_rpm,refined_rpm,alr_ring,alr_sun,\
alr_planet,lines_ring,lines_sun,lines_planet,location,severity,tracked,rpm_min,rpm_max,\
tracking_confidence,error,harmonics,confidence,lines_shared_ring,lines_shared_sun,\
lines_shared_planet,alr_shared_ring,alr_shared_sun,alr_shared_planet,score_ring,score_sun,\
score_planet,decided_by_ring,decided_by_sun,decided_by_planet,envelope_ring,envelope_sun,\
envelope_planet,envelope_lines_ring,envelope_lines_sun,envelope_lines_planet,evidence,agree,\
alarm_ring,alarm_sun,alarm_planet,envelope_alarm_ring,envelope_alarm_sun,envelope_alarm_planet,\
alarm_from,margin,fit_explained_ring,fit_explained_sun,fit_explained_planet,\
fit_unexplained_ring,fit_unexplained_sun,fit_unexplained_planet,fit_residual_ring,\
fit_residual_sun,fit_residual_planet";

/// Columns appended after `error` (CSV and .h5), in order.
const EXTRA_COLUMNS: usize = 39;

/// Where a row's alarms came from: `baseline` (learnt from its healthy spread, either
/// witness), or `fixed`.
fn alarm_from(d: &Diagnosis) -> &'static str {
    use crate::method::alarm::AlarmSource;
    let a = &d.alarms;
    if a.alr_source == AlarmSource::Baseline || a.envelope_source == AlarmSource::Baseline {
        "baseline"
    } else {
        "fixed"
    }
}

/// The magnitude-pattern fit's residuals for the table line, ring/sun/planet (`-` where there
/// is none), on fault rows that have them.
fn residuals_text(d: &Diagnosis) -> String {
    if d.location == Location::Healthy || d.fit.iter().all(|f| f.residual.is_none()) {
        return String::new();
    }
    let r = d
        .fit
        .map(|f| f.residual.map_or("-".to_string(), |r| format!("{r:.2}")));
    format!(", pattern residual {}/{}/{}", r[0], r[1], r[2])
}

fn harmonics_text(d: &Diagnosis) -> String {
    d.harmonics
        .iter()
        .map(|h| h.to_string())
        .collect::<Vec<_>>()
        .join(" ")
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn opt_num(x: Option<f64>) -> String {
    x.map(|v| format!("{v}")).unwrap_or_default()
}

/// One CSV line (no newline).
pub fn csv_row(o: &RecordOutcome) -> String {
    let mut cells = vec![
        csv_field(&o.file.display().to_string()),
        o.record.map_or(String::new(), |r| r.to_string()),
        csv_field(o.id.as_deref().unwrap_or("")),
        csv_field(o.label.as_deref().unwrap_or("")),
        opt_num(o.input_rpm),
    ];
    match &o.result {
        Ok(d) => {
            cells.push(format!("{:.4}", d.refined_rpm));
            cells.extend(d.alr.iter().map(|a| format!("{:.6}", a.value)));
            cells.extend(d.alr.iter().map(|a| a.lines.to_string()));
            cells.push(d.location.name().into());
            cells.push(d.severity.name().into());
            cells.push(d.tracking.applied.to_string());
            cells.push(format!("{:.3}", d.tracking.rpm_min));
            cells.push(format!("{:.3}", d.tracking.rpm_max));
            cells.push(format!("{:.3}", d.tracking.confidence));
            cells.push(String::new());
            cells.push(harmonics_text(d));
            cells.push(format!("{:.3}", d.confidence));
            cells.extend(d.evidence.iter().map(|e| e.shared.lines.to_string()));
            cells.extend(d.evidence.iter().map(|e| {
                if e.shared.lines == 0 {
                    String::new()
                } else {
                    format!("{:.6}", e.shared.value)
                }
            }));
            cells.extend(
                d.evidence
                    .iter()
                    .map(|e| e.score.map_or(String::new(), |s| format!("{s:.6}"))),
            );
            cells.extend(d.evidence.iter().map(|e| basis_name(e.basis).to_string()));
            cells.extend(d.envelope.iter().map(|a| format!("{:.6}", a.value)));
            cells.extend(d.envelope.iter().map(|a| a.lines.to_string()));
            cells.push(d.witness.name().into());
            cells.push(d.agree.to_string());
            cells.extend(d.alarms.alr.iter().map(|a| format!("{a:.6}")));
            cells.extend(d.alarms.envelope.iter().map(|a| format!("{a:.6}")));
            cells.push(alarm_from(d).into());
            cells.push(format!("{:.3}", d.margin));
            cells.extend(d.fit.iter().map(|f| format!("{:.6}", f.explained.value)));
            cells.extend(d.fit.iter().map(|f| format!("{:.6}", f.unexplained.value)));
            cells.extend(
                d.fit
                    .iter()
                    .map(|f| f.residual.map_or(String::new(), |r| format!("{r:.6}"))),
            );
        }
        Err(e) => {
            cells.extend(std::iter::repeat_n(String::new(), 13));
            cells.push(csv_field(&e.to_string()));
            cells.extend(std::iter::repeat_n(String::new(), EXTRA_COLUMNS));
        }
    }
    cells.join(",")
}

/// The aligned table's header line.
pub fn table_header() -> String {
    format!(
        "{:>6}  {:<12} {:<16} {:>9} {:>9}  {:>7} {:>7} {:>7}  {:<8} {:<9} {:<8}",
        "record",
        "id",
        "label",
        "rpm in",
        "rpm fit",
        "ring",
        "sun",
        "planet",
        "location",
        "severity",
        "evidence"
    )
}

/// An id or label as one table cell: control characters (a newline in an id) escaped, so
/// that a row stays one line.
fn table_cell(text: Option<&str>) -> String {
    match text {
        None => "-".into(),
        Some(t) if t.chars().any(char::is_control) => t
            .chars()
            .map(|c| match c.is_control() {
                true => c.escape_default().to_string(),
                false => c.to_string(),
            })
            .collect(),
        Some(t) => t.into(),
    }
}

/// The line a file's rows open with in the table, which has no file column: rows of
/// different files (synthetic ids restart at `rec-0000` in each) are told apart. The name is
/// escaped as ids are, so that it stays one line.
pub fn table_file_line(file: &Path) -> String {
    format!("== {} ==", table_cell(Some(&file.display().to_string())))
}

/// The table's file line before `r` when `r` opens another file than `prev`'s (updated).
fn file_line(
    w: &mut dyn Write,
    format: Format,
    prev: &mut Option<std::path::PathBuf>,
    r: &RecordOutcome,
) -> std::io::Result<()> {
    if format == Format::Table && prev.as_deref() != Some(r.file.as_path()) {
        writeln!(w, "{}", table_file_line(&r.file))?;
        *prev = Some(r.file.clone());
    }
    Ok(())
}

/// One aligned table line.
pub fn table_row(o: &RecordOutcome) -> String {
    let mut s = format!(
        "{:>6}  {:<12} {:<16} {:>9}",
        o.record.map_or("-".into(), |r| r.to_string()),
        table_cell(o.id.as_deref()),
        table_cell(o.label.as_deref()),
        o.input_rpm.map_or("-".into(), |r| format!("{r:.2}")),
    );
    match &o.result {
        Ok(d) => {
            let _ = write!(
                s,
                " {:>9.2}  {:>7.3} {:>7.3} {:>7.3}  {:<8} {:<9} {:<8} env {:.2}/{:.2}/{:.2}{} \
                 {:.1}-{:.1} rpm{}, confidence {:.2}, margin {:.2}, harmonics {}{}",
                d.refined_rpm,
                d.alr[0].value,
                d.alr[1].value,
                d.alr[2].value,
                d.location.name(),
                d.severity.name(),
                d.witness.name(),
                d.envelope[0].value,
                d.envelope[1].value,
                d.envelope[2].value,
                if d.agree { "" } else { " (disagree)" },
                d.tracking.rpm_min,
                d.tracking.rpm_max,
                if d.tracking.applied { ", tracked" } else { "" },
                d.confidence,
                d.margin,
                harmonics_text(d).replace(' ', ","),
                match d.location.fault() {
                    Some(f) if d.evidence[f.index()].basis == Basis::Shared => {
                        format!(", {f} from shared lines")
                    }
                    // Between two: the fit that could not tell them apart.
                    None if d.location.candidates() != 0 => format!(
                        ", change left unexplained {:.2}/{:.2}/{:.2}",
                        d.fit[0].unexplained.value,
                        d.fit[1].unexplained.value,
                        d.fit[2].unexplained.value
                    ),
                    _ => String::new(),
                } + &residuals_text(d)
            );
        }
        Err(e) => {
            let _ = write!(s, "  error: {e}");
        }
    }
    s
}

/// Writes a whole report to `path` atomically (temporary file, then rename).
pub fn write_report(
    path: &Path,
    format: Format,
    rows: &[RecordOutcome],
    parameters: &[(String, AttrValue)],
) -> Result<()> {
    if format == Format::Hdf5 {
        // Through a link, its target is replaced and the link kept (as for the text formats).
        let target = crate::fleet::atomic::output_target(path)?;
        crate::fleet::atomic::remove_stale_temporaries(&target);
        return write_table(&target, "/report", &columns(rows), parameters).map_err(|e| match e {
            Error::Archive { file, reason } => Error::Archive {
                reason: hdf5_write_failure(&reason).unwrap_or(reason),
                file,
            },
            e => e,
        });
    }
    write_atomically_with(path, |w| {
        write_header(w, format)?;
        let mut prev = None;
        for r in rows {
            file_line(w, format, &mut prev, r)?;
            write_row(w, format, r)?;
        }
        Ok(())
    })
}

/// One line for a failed HDF5 write (a full disk, a quota), whose message from the library is
/// a dump of the failing call (time, descriptor, buffer address, sizes): the step and the
/// system's reason (`No space left on device`), or None when the message is not such a dump.
fn hdf5_write_failure(reason: &str) -> Option<String> {
    let at = reason.find("file write failed")?;
    let step = reason[..at]
        .split(": H5")
        .next()
        .unwrap_or_default()
        .trim_end_matches(':');
    let field = |name: &str| {
        let from = reason.find(name)? + name.len();
        let rest = reason[from..].strip_prefix('\'').unwrap_or(&reason[from..]);
        let end = rest.find(['\'', ',']).unwrap_or(rest.len());
        Some(rest[..end].trim().to_string())
    };
    let why = match (field("error message = "), field("errno = ")) {
        (Some(m), Some(n)) if !m.is_empty() => format!("{m} (os error {n})"),
        (Some(m), None) if !m.is_empty() => m,
        _ => "the write failed (a full disk, a quota, or an I/O error)".to_string(),
    };
    Some(
        format!("{step}: {why}")
            .trim_start_matches(": ")
            .to_string(),
    )
}

/// The header line of a text report, if the format has one.
pub fn write_header(w: &mut dyn Write, format: Format) -> std::io::Result<()> {
    match format {
        Format::Csv => writeln!(w, "{CSV_HEADER}"),
        Format::Table => writeln!(w, "{}", table_header()),
        Format::Json | Format::Hdf5 => Ok(()),
    }
}

/// One row of a text report, with its newline.
pub fn write_row(w: &mut dyn Write, format: Format, r: &RecordOutcome) -> std::io::Result<()> {
    match format {
        Format::Json => writeln!(w, "{}", json_row(r)),
        Format::Csv => writeln!(w, "{}", csv_row(r)),
        Format::Table | Format::Hdf5 => writeln!(w, "{}", table_row(r)),
    }
}

/// The canonical order of report rows: by file (as text), then record, a whole-file row
/// first.
pub fn row_key(r: &RecordOutcome) -> (String, Option<usize>) {
    (r.file.display().to_string(), r.record)
}

/// Writes a report from rows that come in canonical order (a run's journal), streaming for
/// the text formats (the HDF5 columns are gathered in memory). `each` sees every row. Rows
/// out of order are sorted, and a row repeated is kept once, so the report is canonical
/// whatever the journal holds. Returns the row count.
pub fn write_report_streaming<I>(
    path: &Path,
    format: Format,
    rows: impl Fn() -> Result<I>,
    parameters: &[(String, AttrValue)],
    mut each: impl FnMut(&RecordOutcome),
) -> Result<usize>
where
    I: Iterator<Item = Result<RecordOutcome>>,
{
    let mut ordered = true;
    let mut prev: Option<(String, Option<usize>)> = None;
    for r in rows()? {
        let k = row_key(&r?);
        if prev.as_ref().is_some_and(|p| *p >= k) {
            ordered = false;
            break;
        }
        prev = Some(k);
    }
    if !ordered || format == Format::Hdf5 {
        let mut all = rows()?.collect::<Result<Vec<_>>>()?;
        all.sort_by_key(row_key);
        all.dedup_by(|a, b| row_key(a) == row_key(b));
        all.iter().for_each(&mut each);
        write_report(path, format, &all, parameters)?;
        return Ok(all.len());
    }
    let mut n = 0;
    let mut failed = None;
    write_atomically_with(path, |w| {
        write_header(w, format)?;
        let mut prev = None;
        for r in rows().map_err(std::io::Error::other)? {
            match r {
                Ok(r) => {
                    each(&r);
                    file_line(w, format, &mut prev, &r)?;
                    write_row(w, format, &r)?;
                    n += 1;
                }
                Err(e) => {
                    failed = Some(e);
                    return Err(std::io::Error::other("journal unreadable"));
                }
            }
        }
        Ok(())
    })
    .map_err(|e| failed.take().unwrap_or(e))?;
    Ok(n)
}

fn ok(r: &RecordOutcome) -> Option<&Diagnosis> {
    r.result.as_ref().ok()
}

/// The report as HDF5 columns.
pub fn columns(rows: &[RecordOutcome]) -> Vec<(String, Column)> {
    let f64s = |f: &dyn Fn(&RecordOutcome) -> f64| Column::F64(rows.iter().map(f).collect());
    let strs = |f: &dyn Fn(&RecordOutcome) -> String| Column::Str(rows.iter().map(f).collect());
    let mut cols = vec![
        ("file".to_string(), strs(&|r| r.file.display().to_string())),
        (
            "record".to_string(),
            Column::I64(
                rows.iter()
                    .map(|r| r.record.map_or(-1, |r| r as i64))
                    .collect(),
            ),
        ),
        (
            "id".to_string(),
            strs(&|r| r.id.clone().unwrap_or_default()),
        ),
        (
            "label".to_string(),
            strs(&|r| r.label.clone().unwrap_or_default()),
        ),
        (
            "input_rpm".to_string(),
            f64s(&|r| r.input_rpm.unwrap_or(f64::NAN)),
        ),
        (
            "refined_rpm".to_string(),
            f64s(&|r| ok(r).map_or(f64::NAN, |d| d.refined_rpm)),
        ),
    ];
    // Per hypothesis: value and line count of the ALR, then of the envelope witness.
    type Witness = fn(&Diagnosis) -> &[Alr; 3];
    let witnesses: [(&str, &str, Witness); 2] = [
        ("alr", "lines", |d| &d.alr),
        ("envelope", "envelope_lines", |d| &d.envelope),
    ];
    for (value_name, lines_name, of) in witnesses {
        for f in Fault::ALL {
            cols.push((
                format!("{value_name}_{f}"),
                f64s(&|r| ok(r).map_or(f64::NAN, |d| of(d)[f.index()].value)),
            ));
        }
        for f in Fault::ALL {
            cols.push((
                format!("{lines_name}_{f}"),
                Column::I64(
                    rows.iter()
                        .map(|r| ok(r).map_or(-1, |d| of(d)[f.index()].lines as i64))
                        .collect(),
                ),
            ));
        }
    }
    cols.push((
        "evidence".into(),
        strs(&|r| ok(r).map_or(String::new(), |d| d.witness.name().into())),
    ));
    cols.push((
        "agree".into(),
        Column::I64(
            rows.iter()
                .map(|r| ok(r).map_or(-1, |d| d.agree as i64))
                .collect(),
        ),
    ));
    for (name, of) in [
        (
            "alarm",
            (|d: &Diagnosis| d.alarms.alr) as fn(&Diagnosis) -> [f64; 3],
        ),
        ("envelope_alarm", |d: &Diagnosis| d.alarms.envelope),
    ] {
        for f in Fault::ALL {
            cols.push((
                format!("{name}_{f}"),
                f64s(&|r| ok(r).map_or(f64::NAN, |d| of(d)[f.index()])),
            ));
        }
    }
    cols.push((
        "alarm_from".into(),
        strs(&|r| ok(r).map_or(String::new(), |d| alarm_from(d).into())),
    ));
    cols.push((
        "margin".into(),
        f64s(&|r| ok(r).map_or(f64::NAN, |d| d.margin)),
    ));
    type FitPart = fn(&Fit) -> f64;
    let parts: [(&str, FitPart); 3] = [
        ("fit_explained", |f| f.explained.value),
        ("fit_unexplained", |f| f.unexplained.value),
        ("fit_residual", |f| f.residual.unwrap_or(f64::NAN)),
    ];
    for (name, part) in parts {
        for f in Fault::ALL {
            cols.push((
                format!("{name}_{f}"),
                f64s(&|r| ok(r).map_or(f64::NAN, |d| part(&d.fit[f.index()]))),
            ));
        }
    }
    cols.push((
        "location".into(),
        strs(&|r| ok(r).map_or(String::new(), |d| d.location.name().into())),
    ));
    cols.push((
        "severity".into(),
        strs(&|r| ok(r).map_or(String::new(), |d| d.severity.name().into())),
    ));
    cols.push((
        "tracked".into(),
        Column::I64(
            rows.iter()
                .map(|r| ok(r).map_or(-1, |d| d.tracking.applied as i64))
                .collect(),
        ),
    ));
    cols.push((
        "rpm_min".into(),
        f64s(&|r| ok(r).map_or(f64::NAN, |d| d.tracking.rpm_min)),
    ));
    cols.push((
        "rpm_max".into(),
        f64s(&|r| ok(r).map_or(f64::NAN, |d| d.tracking.rpm_max)),
    ));
    cols.push((
        "error".into(),
        strs(&|r| {
            r.result
                .as_ref()
                .err()
                .map_or(String::new(), |e| e.to_string())
        }),
    ));
    cols.push((
        "harmonics".into(),
        strs(&|r| ok(r).map_or(String::new(), harmonics_text)),
    ));
    cols.push((
        "confidence".into(),
        f64s(&|r| ok(r).map_or(f64::NAN, |d| d.confidence)),
    ));
    for f in Fault::ALL {
        cols.push((
            format!("lines_shared_{f}"),
            Column::I64(
                rows.iter()
                    .map(|r| ok(r).map_or(-1, |d| d.evidence[f.index()].shared.lines as i64))
                    .collect(),
            ),
        ));
    }
    for f in Fault::ALL {
        cols.push((
            format!("alr_shared_{f}"),
            f64s(&|r| {
                ok(r)
                    .map(|d| d.evidence[f.index()].shared)
                    .filter(|a| a.lines > 0)
                    .map_or(f64::NAN, |a| a.value)
            }),
        ));
    }
    for f in Fault::ALL {
        cols.push((
            format!("score_{f}"),
            f64s(&|r| {
                ok(r)
                    .and_then(|d| d.evidence[f.index()].score)
                    .unwrap_or(f64::NAN)
            }),
        ));
    }
    for f in Fault::ALL {
        cols.push((
            format!("decided_by_{f}"),
            strs(&|r| {
                ok(r).map_or(String::new(), |d| {
                    basis_name(d.evidence[f.index()].basis).into()
                })
            }),
        ));
    }
    cols
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Error;
    use crate::method::alarm::Alarms;
    use crate::method::indicator::{Location, Severity, Thresholds, Witness};
    use crate::method::track::TrackInfo;

    fn outcome(result: std::result::Result<Diagnosis, Error>) -> RecordOutcome {
        RecordOutcome {
            file: "a.h5".into(),
            record: Some(3),
            id: None,
            label: None,
            input_rpm: Some(900.0),
            result,
        }
    }

    /// A newline or tab in an id or label is escaped in the table, which keeps one line a row;
    /// plain text is left as it is.
    /// A full disk under an `.h5` report is one line with the system's reason, not the HDF5
    /// library's dump of the failing call.
    #[test]
    fn a_failed_hdf5_write_is_told_in_one_line() {
        let dump = "cannot close w/.r.h5.7.0.tmp: H5F__close_cb(): can't close file: \
            H5F__dest(): problems closing file: H5FD_sec2_write(): file write failed: time = \
            Thu Dec 24 13:00:00 2026\n, filename = 'w/.r.h5.7.0.tmp', file descriptor = 5, \
            errno = 28, error message = 'No space left on device', buf = 0x55d0, total write \
            size = 2048, bytes this sub-write = 2048, bytes actually written = \
            18446744073709551615, offset = 0";
        let line = hdf5_write_failure(dump).unwrap();
        assert_eq!(
            line,
            "cannot close w/.r.h5.7.0.tmp: No space left on device (os error 28)"
        );
        let bare = "cannot close x: H5F__close_cb(): file write failed: time = now, offset = 0";
        assert_eq!(
            hdf5_write_failure(bare).unwrap(),
            "cannot close x: the write failed (a full disk, a quota, or an I/O error)"
        );
        assert_eq!(
            hdf5_write_failure("cannot create x: Permission denied"),
            None
        );
    }

    #[test]
    fn table_rows_stay_one_line() {
        let mut o = outcome(Err(Error::record("a.h5", 3, "bad")));
        o.id = Some("new\nline".into());
        o.label = Some("tab\there ü".into());
        let row = table_row(&o);
        assert!(!row.contains('\n') && !row.contains('\t'), "{row}");
        assert!(
            row.contains("new\\nline") && row.contains("tab\\there ü"),
            "{row}"
        );
        o.label = Some("ring: ü, \"quoted\"".into());
        assert!(table_row(&o).contains("ring: ü, \"quoted\""));
    }

    fn untracked() -> TrackInfo {
        TrackInfo {
            applied: false,
            rpm_min: 900.0,
            rpm_max: 900.0,
            rpm_mean: 900.0,
            confidence: 0.0,
            note: None,
        }
    }

    /// The evidence of combs with no shared line, at the fixed alarms.
    fn exclusive_only(
        alr: &[Alr; 3],
        comb_lines: &[usize; 3],
    ) -> [crate::method::indicator::Evidence; 3] {
        crate::method::indicator::evidence(
            alr,
            comb_lines,
            &[vec![], vec![], vec![]],
            &Default::default(),
            &Thresholds::default().fixed_alarms(&Default::default()),
        )
    }

    #[test]
    fn rows_carry_both_witnesses_and_keep_the_csv_rectangular() {
        let w = |v: [f64; 3]| v.map(|value| Alr { value, lines: 4 });
        let d = Diagnosis {
            carrier_hz: 15.0,
            refined_rpm: 900.0,
            alr: w([0.0, 0.05, 0.0]),
            envelope: w([0.1, 1.5, 0.0]),
            location: Location::Sun,
            severity: Severity::Moderate,
            witness: Witness::Envelope,
            agree: false,
            tracking: untracked(),
            evidence: exclusive_only(&w([0.0, 0.05, 0.0]), &[4, 0, 4]),
            fit: Default::default(),
            confidence: 0.5,
            harmonics: vec![4, 5, 6],
            alarms: Alarms::fixed(0.2, 3, 0.5, 2),
            margin: 3.0,
        };
        let ok = outcome(Ok(d));
        let j = json_row(&ok);
        assert_eq!(j["envelope"]["sun"], 1.5);
        assert_eq!(j["envelope_lines"]["ring"], 4);
        assert_eq!(j["evidence"], "envelope");
        assert_eq!(j["agree"], false);
        let header: Vec<&str> = CSV_HEADER.split(',').collect();
        let row = csv_row(&ok);
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells.len(), header.len(), "{row}");
        let at = |name: &str| cells[header.iter().position(|h| *h == name).unwrap()];
        assert_eq!(at("envelope_sun"), "1.500000");
        assert_eq!(at("evidence"), "envelope");
        assert_eq!(at("agree"), "false");
        let failed = csv_row(&outcome(Err(Error::record("a.h5", 3, "bad"))));
        assert_eq!(failed.split(',').count(), header.len(), "{failed}");
        let names: Vec<String> = columns(&[ok]).into_iter().map(|c| c.0).collect();
        for n in [
            "envelope_ring",
            "envelope_lines_planet",
            "evidence",
            "agree",
        ] {
            assert!(names.iter().any(|c| c == n), "{names:?}");
        }
    }

    /// A fault between two hypotheses reads the same in every format, with the fit that
    /// could not tell them apart.
    #[test]
    fn a_fault_between_two_reads_alike_in_every_format() {
        let a = |value| Alr { value, lines: 12 };
        let d = Diagnosis {
            carrier_hz: 15.0,
            refined_rpm: 900.0,
            alr: [a(0.0); 3],
            envelope: [a(0.5), a(0.7), a(0.3)],
            location: Location::RingOrSun,
            severity: Severity::Moderate,
            witness: Witness::Envelope,
            agree: true,
            tracking: untracked(),
            evidence: exclusive_only(&[a(0.0); 3], &[0, 0, 4]),
            fit: [(1.0, 0.25, 0.3), (1.0, 0.25, 0.35), (0.7, 0.0, 0.9)].map(|(e, u, r)| Fit {
                explained: a(e),
                unexplained: a(u),
                residual: Some(r),
            }),
            confidence: 0.0,
            harmonics: vec![1, 2, 3],
            alarms: Alarms::fixed(0.2, 3, 0.5, 2),
            margin: 2.8,
        };
        let ok = outcome(Ok(d));
        let j = json_row(&ok);
        assert_eq!(j["location"], "ring or sun");
        assert_eq!(j["fit"]["sun"]["unexplained"], 0.25);
        assert_eq!(j["fit"]["planet"]["explained"], 0.7);
        assert_eq!(j["fit"]["sun"]["residual"], 0.35);
        let header: Vec<&str> = CSV_HEADER.split(',').collect();
        let row = csv_row(&ok);
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells.len(), header.len(), "{row}");
        let at = |name: &str| cells[header.iter().position(|h| *h == name).unwrap()];
        assert_eq!(at("location"), "ring or sun");
        assert_eq!(at("fit_unexplained_ring"), "0.250000");
        assert_eq!(at("fit_residual_planet"), "0.900000");
        let table = table_row(&ok);
        assert!(table.contains("ring or sun"), "{table}");
        assert!(
            table.contains(
                "change left unexplained 0.25/0.25/0.00, pattern residual 0.30/0.35/0.90"
            ),
            "{table}"
        );
        let cols = columns(&[ok]);
        let col = |name: &str| &cols.iter().find(|c| c.0 == name).unwrap().1;
        assert!(matches!(col("location"), Column::Str(v) if v[0] == "ring or sun"));
        assert!(matches!(col("fit_explained_planet"), Column::F64(v) if v[0] == 0.7));
        assert!(matches!(col("fit_residual_sun"), Column::F64(v) if v[0] == 0.35));
    }
}
