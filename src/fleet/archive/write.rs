//! Writing archives and report tables, each to a temporary file renamed over the target.

use std::path::Path;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};

use hdf5::types::VarLenUnicode;
use hdf5::{File, Group, Location};
use ndarray::{s, Array2};

use crate::error::{Error, Result};
use crate::method::geometry::GearboxSpec;

use super::unlocked;

/// An attribute value to write.
#[derive(Clone, Debug, PartialEq)]
pub enum AttrValue {
    F64(f64),
    I64(i64),
    Str(String),
    F64s(Vec<f64>),
}

/// One archive to write (used by the dataset generator, the demo and tests).
#[derive(Clone, Debug)]
pub struct ArchiveContents<'a> {
    pub gearbox: &'a GearboxSpec,
    pub sample_rate_hz: f64,
    /// All the same length; stored as float32.
    pub signals: &'a [Vec<f64>],
    pub input_rpm: &'a [f64],
    pub ids: Option<&'a [String]>,
    pub labels: Option<&'a [String]>,
    /// Extra attributes put on the root group, e.g. generator parameters.
    pub attributes: &'a [(String, AttrValue)],
}

/// Writes an archive in the default [`Layout`], atomically: to a temporary file in the same
/// directory, then renamed over `path`. The signal is stored as float32 chunked by rows, strings
/// as variable-length UTF-8. Err if signal lengths differ or counts disagree.
pub fn write_archive(path: &Path, contents: &ArchiveContents) -> Result<()> {
    let err = |reason: String| Error::archive(path, reason);
    let n = contents.signals.len();
    let m = contents.signals.first().map_or(0, Vec::len);
    if let Some((i, s)) = contents
        .signals
        .iter()
        .enumerate()
        .find(|(_, s)| s.len() != m)
    {
        return Err(err(format!(
            "signal {i} has {} samples but signal 0 has {m}",
            s.len()
        )));
    }
    if n > 0 && m == 0 {
        return Err(err("signals have no samples".into()));
    }
    let rate = contents.sample_rate_hz;
    if !(rate.is_finite() && rate > 0.0) {
        return Err(err(format!(
            "sample rate {rate} Hz is not a positive number"
        )));
    }
    let counts = [
        ("input_rpm", Some(contents.input_rpm.len())),
        ("ids", contents.ids.map(<[String]>::len)),
        ("labels", contents.labels.map(<[String]>::len)),
    ];
    for (name, len) in counts {
        if let Some(len) = len.filter(|&l| l != n) {
            return Err(err(format!("{len} {name} given for {n} signals")));
        }
    }
    let ids = contents.ids.map(to_vlen).transpose().map_err(err)?;
    let labels = contents.labels.map(to_vlen).transpose().map_err(err)?;

    write_atomically(path, |file| {
        write_attrs(file, contents.attributes)?;
        let gb = file.create_group("gearbox")?;
        let g = contents.gearbox;
        for (name, v) in [
            ("ring_teeth", g.ring_teeth),
            ("sun_teeth", g.sun_teeth),
            ("planet_teeth", g.planet_teeth),
            ("planets", g.planets),
        ] {
            write_attr(&gb, name, &AttrValue::I64(v.into()))?;
        }
        if let Some(angles) = &g.planet_angles_deg {
            write_attr(&gb, "planet_angles_deg", &AttrValue::F64s(angles.clone()))?;
        }

        let rec = file.create_group("records")?;
        let rows_per_chunk = (256 * 1024 / (4 * m.max(1))).clamp(1, 16).min(n);
        let mut builder = rec.new_dataset::<f32>();
        if rows_per_chunk > 0 {
            builder = builder.chunk((rows_per_chunk, m));
        }
        let sig = builder.shape((n, m)).create("signal")?;
        for start in (0..n).step_by(rows_per_chunk.max(1)) {
            let end = (start + rows_per_chunk).min(n);
            let mut block = Array2::<f32>::zeros((end - start, m));
            for (mut row, src) in block.outer_iter_mut().zip(&contents.signals[start..end]) {
                row.iter_mut().zip(src).for_each(|(d, &s)| *d = s as f32);
            }
            sig.write_slice(&block, s![start..end, ..])?;
        }
        write_attr(&sig, "sample_rate_hz", &AttrValue::F64(rate))?;

        rec.new_dataset_builder()
            .with_data(contents.input_rpm)
            .create("input_rpm")?;
        if let Some(ids) = &ids {
            rec.new_dataset_builder().with_data(ids).create("id")?;
        }
        if let Some(labels) = &labels {
            rec.new_dataset_builder()
                .with_data(labels)
                .create("label")?;
        }
        Ok(())
    })
}

/// A column of a table written by [`write_table`].
#[derive(Clone, Debug, PartialEq)]
pub enum Column {
    F64(Vec<f64>),
    I64(Vec<i64>),
    Str(Vec<String>),
}

impl Column {
    /// Number of rows.
    pub fn len(&self) -> usize {
        match self {
            Column::F64(v) => v.len(),
            Column::I64(v) => v.len(),
            Column::Str(v) => v.len(),
        }
    }

    /// True when the column has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Writes `group` (e.g. `/report`; nested paths are created, `/` is the root) with one 1-D
/// dataset per column, all the same length, plus the attributes on that group. Strings are
/// variable-length UTF-8. Atomically (temporary file + rename).
pub fn write_table(
    path: &Path,
    group: &str,
    columns: &[(String, Column)],
    attributes: &[(String, AttrValue)],
) -> Result<()> {
    let err = |reason: String| Error::archive(path, reason);
    let rows = columns.first().map_or(0, |(_, c)| c.len());
    for (i, (name, col)) in columns.iter().enumerate() {
        if name.is_empty() || name.contains('/') || name == "." {
            return Err(err(format!(
                "column name `{name}` is not a valid dataset name"
            )));
        }
        if columns[..i].iter().any(|(other, _)| other == name) {
            return Err(err(format!("column `{name}` is given twice")));
        }
        if col.len() != rows {
            return Err(err(format!(
                "column `{name}` has {} rows but column `{}` has {rows}",
                col.len(),
                columns[0].0
            )));
        }
    }
    let strings: Vec<Option<Vec<VarLenUnicode>>> = columns
        .iter()
        .map(|(_, c)| match c {
            Column::Str(v) => to_vlen(v).map(Some),
            _ => Ok(None),
        })
        .collect::<std::result::Result<_, _>>()
        .map_err(err)?;

    write_atomically(path, |file| {
        let mut g: Group = (**file).clone();
        for part in group.split('/').filter(|p| !p.is_empty()) {
            g = g.create_group(part)?;
        }
        write_attrs(&g, attributes)?;
        for ((name, col), s) in columns.iter().zip(&strings) {
            let b = g.new_dataset_builder();
            match (col, s) {
                (_, Some(s)) => b.with_data(s).create(name.as_str())?,
                (Column::F64(v), _) => b.with_data(v).create(name.as_str())?,
                (Column::I64(v), _) => b.with_data(v).create(name.as_str())?,
                (Column::Str(_), None) => unreachable!("string columns are converted above"),
            };
        }
        Ok(())
    })
}

fn to_vlen(v: &[String]) -> std::result::Result<Vec<VarLenUnicode>, String> {
    v.iter()
        .map(|s| {
            VarLenUnicode::from_str(s).map_err(|_| format!("string {s:?} contains a NUL character"))
        })
        .collect()
}

fn write_attrs(loc: &Location, attributes: &[(String, AttrValue)]) -> hdf5::Result<()> {
    attributes
        .iter()
        .try_for_each(|(name, v)| write_attr(loc, name, v))
}

fn write_attr(loc: &Location, name: &str, value: &AttrValue) -> hdf5::Result<()> {
    match value {
        AttrValue::F64(v) => loc
            .new_attr::<f64>()
            .shape(())
            .create(name)?
            .write_scalar(v),
        AttrValue::I64(v) => loc
            .new_attr::<i64>()
            .shape(())
            .create(name)?
            .write_scalar(v),
        AttrValue::Str(s) => {
            let v = VarLenUnicode::from_str(s)
                .map_err(|_| hdf5::Error::from(format!("attribute `{name}` contains a NUL")))?;
            loc.new_attr::<VarLenUnicode>()
                .shape(())
                .create(name)?
                .write_scalar(&v)
        }
        AttrValue::F64s(v) => loc
            .new_attr_builder()
            .with_data(v.as_slice())
            .create(name)
            .map(drop),
    }
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Runs `fill` on a new HDF5 file at a temporary path next to `path`, closes it and renames it
/// over `path`; the temporary file is removed on any failure.
fn write_atomically(path: &Path, fill: impl FnOnce(&File) -> hdf5::Result<()>) -> Result<()> {
    let err = |reason: String| Error::archive(path, reason);
    let file_name = path
        .file_name()
        .ok_or_else(|| err("is not a file path".into()))?
        .to_string_lossy();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let tmp = dir.join(format!(
        ".{file_name}.{}.{}.tmp",
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let file = unlocked()
            .create_excl(&tmp)
            .map_err(|e| err(format!("cannot create {}: {e}", tmp.display())))?;
        fill(&file).map_err(|e| err(format!("cannot write: {e}")))?;
        file.close()
            .map_err(|e| err(format!("cannot close {}: {e}", tmp.display())))?;
        std::fs::rename(&tmp, path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            error: source,
        })
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
