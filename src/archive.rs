//! HDF5 archives of vibration records: reading the user's layout and writing archives and
//! report tables.
//!
//! The HDF5 C library's error-stack printing is silenced by `hdf5-metno` itself on first use,
//! so failures surface only as [`Error`] values.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};
use hdf5::{Attribute, Dataset, File, Group, Location};
use ndarray::{s, Array2};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::GearboxSpec;

/// Where the datasets live inside an archive (absolute HDF5 paths).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Layout {
    /// 2-D numeric signal, `[n_records, n_samples]`, with attribute `sample_rate_hz`.
    pub signal: String,
    /// Optional 1-D input (carrier) speed per record, rpm.
    pub input_rpm: String,
    /// Optional 1-D string record ids.
    pub id: String,
    /// Optional 1-D string record labels.
    pub label: String,
    /// Optional group whose attributes hold the tooth counts.
    pub gearbox: String,
    /// The signal is stored `[n_samples, n_records]`, as MATLAB v7.3 stores an
    /// n_records × n_samples matrix; 1-D datasets may then be `[n, 1]` or `[1, n]`.
    pub transposed: bool,
    /// Optional scalar dataset holding the sample rate in Hz (a MATLAB variable such as `fs`),
    /// read when the signal has no `sample_rate_hz` attribute. Empty: none.
    pub sample_rate: String,
}

impl Layout {
    /// The layout of a MATLAB v7.3 `.mat` file: the records are variable `signal` (an
    /// n_records × n_samples matrix), the speeds and the sample rate optional variables.
    pub fn mat(signal: &str, input_rpm: Option<&str>, sample_rate: Option<&str>) -> Self {
        let var = |v: &str| format!("/{}", v.trim_start_matches('/'));
        Layout {
            signal: var(signal),
            input_rpm: input_rpm.map(var).unwrap_or_default(),
            id: String::new(),
            label: String::new(),
            gearbox: "/gearbox".into(),
            transposed: true,
            sample_rate: sample_rate.map(var).unwrap_or_default(),
        }
    }
}

impl Default for Layout {
    fn default() -> Self {
        Layout {
            signal: "/records/signal".into(),
            input_rpm: "/records/input_rpm".into(),
            id: "/records/id".into(),
            label: "/records/label".into(),
            gearbox: "/gearbox".into(),
            transposed: false,
            sample_rate: String::new(),
        }
    }
}

/// The small per-record metadata of an archive.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordMeta {
    pub id: Option<String>,
    pub label: Option<String>,
    pub input_rpm: Option<f64>,
}

/// An open archive: the layout has been checked, metadata read, the signal left on disk.
#[derive(Debug)]
pub struct ArchiveReader {
    path: PathBuf,
    file: File,
    signal: Dataset,
    layout: Layout,
    n_records: usize,
    n_samples: usize,
    input_rpm: Option<Vec<f64>>,
    ids: Option<Vec<String>>,
    labels: Option<Vec<String>>,
}

impl ArchiveReader {
    /// Opens and checks the layout: the signal dataset exists, is 2-D, numeric; optional datasets,
    /// when present, have `n_records` entries (else an [`Error::Archive`] naming the dataset and
    /// both counts). Metadata (rpm, ids, labels) are read eagerly; the signal is not read here.
    pub fn open(path: &Path, layout: &Layout) -> Result<Self> {
        let err = |reason: String| Error::archive(path, reason);
        match std::fs::metadata(path) {
            Ok(m) if m.is_dir() => return Err(err("is a directory, not an HDF5 file".into())),
            Ok(_) => {}
            Err(source) => {
                return Err(Error::Io {
                    path: path.to_path_buf(),
                    source,
                })
            }
        }
        let file = open_unlocked(path)?;

        let sig_path = layout.signal.as_str();
        let signal = match open_dataset(&file, sig_path).map_err(err)? {
            Some(d) => d,
            None => {
                let hint = mat_hint(path, &file);
                return Err(err(format!("`{sig_path}` is missing{hint}")));
            }
        };
        if let Some(class) = matlab_class(&signal) {
            if !MATLAB_NUMERIC.contains(&class.as_str()) {
                return Err(err(format!(
                    "MATLAB variable `{}` is of class {class}, expected a numeric matrix",
                    sig_path.trim_start_matches('/')
                )));
            }
        }
        let shape = signal.shape();
        let (rows, cols) = if layout.transposed {
            ("n_samples", "n_records")
        } else {
            ("n_records", "n_samples")
        };
        if shape.len() != 2 {
            return Err(err(format!(
                "`{sig_path}` has rank {}, expected 2 ([{rows}, {cols}])",
                shape.len()
            )));
        }
        let desc = descriptor(signal.dtype(), sig_path).map_err(err)?;
        if !is_numeric(&desc) {
            return Err(err(format!(
                "`{sig_path}` holds {}, expected floats",
                describe(&desc)
            )));
        }
        let (n_records, n_samples) = if layout.transposed {
            (shape[1], shape[0])
        } else {
            (shape[0], shape[1])
        };
        if n_samples == 0 && n_records > 0 {
            return Err(err(format!("`{sig_path}` has no samples per record")));
        }
        // Metadata is read whole: refuse counts no archive can have before allocating.
        if n_records > MAX_RECORDS {
            return Err(err(format!(
                "`{sig_path}` claims {n_records} records, more than the {MAX_RECORDS} supported"
            )));
        }

        let check_len = |name: &str, len: usize| -> Result<()> {
            if len != n_records {
                return Err(err(format!(
                    "`{name}` has {len} entries but `{sig_path}` has {n_records} records"
                )));
            }
            Ok(())
        };
        let open_meta = |name: &str| -> Result<Option<Dataset>> {
            let ds = open_1d(&file, name, layout.transposed).map_err(err)?;
            if let Some(ds) = &ds {
                check_len(name, ds.size())?;
            }
            Ok(ds)
        };
        let input_rpm = match open_meta(&layout.input_rpm)? {
            None => None,
            Some(ds) => {
                let name = layout.input_rpm.as_str();
                let desc = descriptor(ds.dtype(), name).map_err(err)?;
                if !is_numeric(&desc) {
                    return Err(err(format!(
                        "`{name}` holds {}, expected floats",
                        describe(&desc)
                    )));
                }
                let v: Vec<f64> = ds
                    .read_raw()
                    .map_err(|e| err(format!("cannot read `{name}`: {e}")))?;
                check_len(name, v.len())?;
                Some(v)
            }
        };
        let strings = |name: &str| -> Result<Option<Vec<String>>> {
            match open_meta(name)? {
                None => Ok(None),
                Some(ds) => {
                    let v = read_strings(&ds, name).map_err(err)?;
                    check_len(name, v.len())?;
                    Ok(Some(v))
                }
            }
        };
        let ids = strings(&layout.id)?;
        let labels = strings(&layout.label)?;

        Ok(ArchiveReader {
            path: path.to_path_buf(),
            file,
            signal,
            layout: layout.clone(),
            n_records,
            n_samples,
            input_rpm,
            ids,
            labels,
        })
    }

    /// The file this reader was opened on.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The layout this reader was opened with.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Number of records (rows of the signal).
    pub fn n_records(&self) -> usize {
        self.n_records
    }

    /// Samples per record (columns of the signal).
    pub fn n_samples(&self) -> usize {
        self.n_samples
    }

    /// `sample_rate_hz` attribute of the signal dataset, if present (Err if present but not a
    /// finite positive number).
    pub fn sample_rate_hz(&self) -> Result<Option<f64>> {
        let err = |reason: String| Error::archive(&self.path, reason);
        let what = format!("attribute `sample_rate_hz` of `{}`", self.layout.signal);
        let v = match open_attr(&self.signal, "sample_rate_hz").map_err(err)? {
            Some(attr) => read_numeric_attr(&attr, &what).map_err(err)?,
            None => {
                let name = self.layout.sample_rate.as_str();
                let Some(ds) = open_dataset(&self.file, name).map_err(err)? else {
                    return Ok(None);
                };
                let what = format!("`{name}`");
                let desc = descriptor(ds.dtype(), name).map_err(err)?;
                if !is_numeric(&desc) {
                    return Err(err(format!(
                        "{what} holds {}, expected a number",
                        describe(&desc)
                    )));
                }
                if ds.size() != 1 {
                    return Err(err(format!(
                        "{what} has {} values, expected one",
                        ds.size()
                    )));
                }
                let v: Vec<f64> = ds
                    .read_raw()
                    .map_err(|e| err(format!("cannot read {what}: {e}")))?;
                return check_rate(v[0], &what).map(Some).map_err(err);
            }
        };
        if v.len() != 1 {
            return Err(err(format!("{what} has {} values, expected one", v.len())));
        }
        check_rate(v[0], &what).map(Some).map_err(err)
    }

    /// The gearbox group's attributes; `Ok(None)` if the group is absent; [`Error::Archive`] naming
    /// the attribute if one is missing, not an integer, not positive, or too large for u32.
    pub fn gearbox(&self) -> Result<Option<GearboxSpec>> {
        let err = |reason: String| Error::archive(&self.path, reason);
        let gpath = self.layout.gearbox.as_str();
        if !exists(&self.file, gpath) {
            return Ok(None);
        }
        let group = self
            .file
            .group(gpath)
            .map_err(|_| err(format!("`{gpath}` is not a group")))?;
        let count = |name: &str| read_count(&group, gpath, name).map_err(err);
        let ring_teeth = count("ring_teeth")?;
        let sun_teeth = count("sun_teeth")?;
        let planet_teeth = count("planet_teeth")?;
        let planets = count("planets")?;
        let planet_angles_deg = match open_attr(&group, "planet_angles_deg").map_err(err)? {
            None => None,
            Some(attr) => {
                let what = format!("attribute `planet_angles_deg` of `{gpath}`");
                Some(read_numeric_attr(&attr, &what).map_err(err)?)
            }
        };
        Ok(Some(GearboxSpec {
            ring_teeth,
            sun_teeth,
            planet_teeth,
            planets,
            planet_angles_deg,
        }))
    }

    /// Metadata of one record; fields are `None` where the archive has no such dataset or the
    /// record is out of range.
    pub fn meta(&self, record: usize) -> RecordMeta {
        RecordMeta {
            id: self.ids.as_ref().and_then(|v| v.get(record).cloned()),
            label: self.labels.as_ref().and_then(|v| v.get(record).cloned()),
            input_rpm: self.input_rpm.as_ref().and_then(|v| v.get(record).copied()),
        }
    }

    /// All record ids, if the archive has them.
    pub fn ids(&self) -> Option<&[String]> {
        self.ids.as_deref()
    }

    /// All record labels, if the archive has them.
    pub fn labels(&self) -> Option<&[String]> {
        self.labels.as_deref()
    }

    /// All input speeds, if the archive has them.
    pub fn input_rpm(&self) -> Option<&[f64]> {
        self.input_rpm.as_deref()
    }

    /// Reads rows `[start, start+count)` as f64, one Vec per record, via a hyperslab selection.
    /// `count` is clamped at the end; a `start` at or past the end gives an empty Vec.
    /// [`Error::Archive`] if the read fails.
    pub fn read_records(&self, start: usize, count: usize) -> Result<Vec<Vec<f64>>> {
        let end = start.saturating_add(count).min(self.n_records);
        if start >= end {
            return Ok(Vec::new());
        }
        let read = if self.layout.transposed {
            self.signal
                .read_slice_2d(s![.., start..end])
                .map(|a: Array2<f64>| a.reversed_axes())
        } else {
            self.signal.read_slice_2d(s![start..end, ..])
        };
        let arr = read.map_err(|e| {
            Error::archive(
                &self.path,
                format!(
                    "cannot read records {start}..{end} of `{}`: {e}",
                    self.layout.signal
                ),
            )
        })?;
        Ok(arr.outer_iter().map(|row| row.to_vec()).collect())
    }
}

/// Records per archive beyond which the metadata (speeds, ids) could not be held.
const MAX_RECORDS: usize = 1 << 28;

fn check_rate(rate: f64, what: &str) -> std::result::Result<f64, String> {
    if !(rate.is_finite() && rate > 0.0) {
        return Err(format!("{what} is {rate}, expected a positive number"));
    }
    Ok(rate)
}

/// MATLAB classes a signal may have.
const MATLAB_NUMERIC: [&str; 10] = [
    "double", "single", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
];

/// The `MATLAB_class` attribute of a MATLAB v7.3 variable, if any.
fn matlab_class(ds: &Dataset) -> Option<String> {
    let attr = open_attr(ds, "MATLAB_class").ok()??;
    read_string_attr(&attr)
}

/// A scalar string attribute of any HDF5 string type (None for other types).
fn read_string_attr(attr: &Attribute) -> Option<String> {
    match attr.dtype().ok()?.to_descriptor().ok()? {
        TypeDescriptor::VarLenUnicode => attr
            .read_scalar::<VarLenUnicode>()
            .ok()
            .map(|s| s.to_string()),
        TypeDescriptor::VarLenAscii => attr
            .read_scalar::<VarLenAscii>()
            .ok()
            .map(|s| s.to_string()),
        TypeDescriptor::FixedAscii(n) if n <= 64 => attr
            .read_scalar::<FixedAscii<64>>()
            .ok()
            .map(|s| s.as_str().to_owned()),
        _ => None,
    }
}

/// True if the file starts with MATLAB's v7.3 text header (in HDF5's user block).
pub fn is_mat_file(path: &Path) -> bool {
    let mut head = [0u8; 19];
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .is_ok()
        && &head == b"MATLAB 7.3 MAT-file"
}

/// A MATLAB variable at the root of a v7.3 file.
#[derive(Clone, Debug, PartialEq)]
pub struct MatVariable {
    pub name: String,
    /// `MATLAB_class` (double, single, char, cell, ...), or "" without one.
    pub class: String,
    /// As MATLAB shows it (rows × columns): HDF5's shape reversed.
    pub matlab_shape: Vec<usize>,
}

/// The root datasets of a MATLAB v7.3 file (at most 200).
pub fn mat_variables(path: &Path) -> Result<Vec<MatVariable>> {
    let file = open_unlocked(path)?;
    Ok(mat_variables_of(&file))
}

fn mat_variables_of(file: &File) -> Vec<MatVariable> {
    let mut names = file.member_names().unwrap_or_default();
    names.sort();
    names
        .into_iter()
        .filter(|n| !n.starts_with('#'))
        .take(200)
        .filter_map(|name| {
            let ds = file.dataset(&name).ok()?;
            let mut matlab_shape = ds.shape();
            matlab_shape.reverse();
            Some(MatVariable {
                class: matlab_class(&ds).unwrap_or_default(),
                name,
                matlab_shape,
            })
        })
        .collect()
}

/// For a missing signal in a `.mat` file: which variables could be named instead.
fn mat_hint(path: &Path, file: &File) -> String {
    if !is_mat_file(path) {
        return String::new();
    }
    let vars: Vec<String> = mat_variables_of(file)
        .iter()
        .filter(|v| MATLAB_NUMERIC.contains(&v.class.as_str()) && v.matlab_shape.len() == 2)
        .map(|v| format!("{} ({}×{})", v.name, v.matlab_shape[0], v.matlab_shape[1]))
        .collect();
    format!(
        " (a MATLAB v7.3 file: name the records' variable with --mat-variable; numeric \
         matrices: {})",
        if vars.is_empty() {
            "none".to_string()
        } else {
            vars.join(", ")
        }
    )
}

/// True if every component of the absolute or relative `path` exists; an empty path is
/// absent (the layout's way of saying "none").
fn exists(file: &File, path: &str) -> bool {
    let trimmed = path.trim_matches('/');
    if trimmed.is_empty() {
        return path == "/";
    }
    let mut prefix = String::new();
    for part in trimmed.split('/').filter(|p| !p.is_empty()) {
        prefix.push('/');
        prefix.push_str(part);
        if !file.link_exists(&prefix) {
            return false;
        }
    }
    true
}

fn open_dataset(file: &File, path: &str) -> std::result::Result<Option<Dataset>, String> {
    if !exists(file, path) {
        return Ok(None);
    }
    file.dataset(path)
        .map(Some)
        .map_err(|_| format!("`{path}` is not a dataset"))
}

/// A 1-D dataset; with `vector_ok`, also a 2-D one with a single row or column (a MATLAB
/// vector).
fn open_1d(
    file: &File,
    path: &str,
    vector_ok: bool,
) -> std::result::Result<Option<Dataset>, String> {
    let Some(ds) = open_dataset(file, path)? else {
        return Ok(None);
    };
    let ndim = ds.ndim();
    let shape = ds.shape();
    let vector = ndim == 2 && shape.contains(&1);
    if ndim != 1 && !(vector_ok && vector) {
        return Err(format!(
            "`{path}` has rank {ndim}, expected 1 ([n_records])"
        ));
    }
    Ok(Some(ds))
}

fn open_attr(loc: &Location, name: &str) -> std::result::Result<Option<Attribute>, String> {
    let names = loc
        .attr_names()
        .map_err(|e| format!("cannot list attributes of `{}`: {e}", loc.name()))?;
    if !names.iter().any(|n| n == name) {
        return Ok(None);
    }
    loc.attr(name)
        .map(Some)
        .map_err(|e| format!("cannot open attribute `{name}` of `{}`: {e}", loc.name()))
}

fn descriptor(
    dtype: hdf5::Result<hdf5::Datatype>,
    what: &str,
) -> std::result::Result<TypeDescriptor, String> {
    dtype
        .and_then(|t| t.to_descriptor())
        .map_err(|e| format!("`{what}` has an unsupported element type: {e}"))
}

fn is_numeric(desc: &TypeDescriptor) -> bool {
    matches!(
        desc,
        TypeDescriptor::Float(_) | TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_)
    )
}

fn is_integer(desc: &TypeDescriptor) -> bool {
    matches!(
        desc,
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_)
    )
}

/// One object of an HDF5 file, for `epicycle inspect`.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub path: String,
    /// "group", or the dataset's element type in plain words.
    pub kind: String,
    /// Dataset shape (empty for groups and scalars).
    pub shape: Vec<usize>,
    /// Attribute names.
    pub attributes: Vec<String>,
}

/// Every group and dataset of the file, depth first in name order (at most `limit`).
pub fn contents(path: &Path, limit: usize) -> Result<Vec<Entry>> {
    let file = open_unlocked(path)?;
    let mut out = Vec::new();
    fn walk(group: &Group, prefix: &str, out: &mut Vec<Entry>, limit: usize) {
        let mut names = group.member_names().unwrap_or_default();
        names.sort();
        for name in names {
            if out.len() >= limit {
                return;
            }
            let full = format!("{prefix}/{name}");
            if let Ok(g) = group.group(&name) {
                out.push(Entry {
                    path: full.clone(),
                    kind: "group".into(),
                    shape: Vec::new(),
                    attributes: g.attr_names().unwrap_or_default(),
                });
                walk(&g, &full, out, limit);
            } else if let Ok(d) = group.dataset(&name) {
                let kind = d
                    .dtype()
                    .and_then(|t| t.to_descriptor())
                    .map(|t| describe(&t).to_string())
                    .unwrap_or_else(|_| "unknown type".into());
                out.push(Entry {
                    path: full,
                    kind,
                    shape: d.shape(),
                    attributes: d.attr_names().unwrap_or_default(),
                });
            }
        }
    }
    let root: &Group = &file;
    out.push(Entry {
        path: "/".into(),
        kind: "group".into(),
        shape: Vec::new(),
        attributes: root.attr_names().unwrap_or_default(),
    });
    walk(root, "", &mut out, limit);
    Ok(out)
}

/// Plain words for an element type, for error messages.
fn describe(desc: &TypeDescriptor) -> &'static str {
    use TypeDescriptor as T;
    match desc {
        T::Integer(_) | T::Unsigned(_) => "integers",
        T::Float(_) => "floats",
        T::Boolean => "booleans",
        T::Enum(_) => "enum values",
        T::Compound(_) => "compound records",
        T::FixedArray(..) | T::VarLenArray(_) => "arrays",
        T::FixedAscii(_) | T::FixedUnicode(_) | T::VarLenAscii | T::VarLenUnicode => "strings",
        T::Reference(_) => "references",
    }
}

/// Any numeric attribute (scalar or array) as f64 values.
fn read_numeric_attr(attr: &Attribute, what: &str) -> std::result::Result<Vec<f64>, String> {
    let desc = descriptor(attr.dtype(), what)?;
    if !is_numeric(&desc) {
        return Err(format!(
            "{what} holds {}, expected numbers",
            describe(&desc)
        ));
    }
    attr.read_raw::<f64>()
        .map_err(|e| format!("cannot read {what}: {e}"))
}

/// A positive integer attribute that fits in u32, of any integer type.
fn read_count(group: &Group, gpath: &str, name: &str) -> std::result::Result<u32, String> {
    let what = format!("attribute `{name}` of `{gpath}`");
    let attr = open_attr(group, name)?.ok_or_else(|| format!("{what} is missing"))?;
    let desc = descriptor(attr.dtype(), &what)?;
    if !is_integer(&desc) {
        return Err(format!(
            "{what} holds {}, expected an integer",
            describe(&desc)
        ));
    }
    let size = attr.size();
    if size != 1 {
        return Err(format!("{what} has {size} values, expected one integer"));
    }
    let value: i128 = if matches!(desc, TypeDescriptor::Unsigned(_)) {
        attr.read_raw::<u64>()
            .map_err(|e| format!("cannot read {what}: {e}"))?[0]
            .into()
    } else {
        attr.read_raw::<i64>()
            .map_err(|e| format!("cannot read {what}: {e}"))?[0]
            .into()
    };
    if value <= 0 {
        return Err(format!("{what} is {value}, expected a positive integer"));
    }
    u32::try_from(value).map_err(|_| format!("{what} is {value}, too large (at most {})", u32::MAX))
}

/// A 1-D string dataset: variable-length (as h5py writes) or fixed-length, ASCII or UTF-8.
fn read_strings(ds: &Dataset, name: &str) -> std::result::Result<Vec<String>, String> {
    let desc = descriptor(ds.dtype(), name)?;
    let rd = |e: hdf5::Error| format!("cannot read `{name}`: {e}");
    macro_rules! fixed {
        ($ty:ident, $n:expr, $($cap:literal),+) => {{
            $(
                if $n <= $cap {
                    return Ok(ds
                        .read_raw::<$ty<$cap>>()
                        .map_err(rd)?
                        .iter()
                        .map(|s| s.as_str().to_owned())
                        .collect());
                }
            )+
            Err(format!(
                "`{name}` holds fixed-length strings of {} bytes, longer than the 4096 supported",
                $n
            ))
        }};
    }
    match desc {
        TypeDescriptor::VarLenUnicode => Ok(ds
            .read_raw::<VarLenUnicode>()
            .map_err(rd)?
            .iter()
            .map(|s| s.as_str().to_owned())
            .collect()),
        TypeDescriptor::VarLenAscii => Ok(ds
            .read_raw::<VarLenAscii>()
            .map_err(rd)?
            .iter()
            .map(|s| s.as_str().to_owned())
            .collect()),
        TypeDescriptor::FixedAscii(n) => fixed!(FixedAscii, n, 16, 64, 256, 4096),
        TypeDescriptor::FixedUnicode(n) => fixed!(FixedUnicode, n, 16, 64, 256, 4096),
        other => Err(format!(
            "`{name}` holds {}, expected strings",
            describe(&other)
        )),
    }
}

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

/// A file builder with HDF5's `flock` locking off. Reads then work on file systems without
/// locks (NFS, Lustre) and on files whose lock a child process inherited: HDF5 opens files
/// without `O_CLOEXEC`, so any process spawned while a file is open keeps its lock alive.
/// Writes go to a private temporary file, where a lock protects nothing.
fn unlocked() -> hdf5::file::FileBuilder {
    let mut b = File::with_options();
    b.with_fapl(|p| p.file_locking(false));
    b
}

fn open_unlocked(path: &Path) -> Result<File> {
    unlocked().open(path).map_err(|e| {
        Error::archive(
            path,
            format!("cannot be opened as HDF5 (not an HDF5 file, or truncated or corrupt): {e}"),
        )
    })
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
            source,
        })
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    const PY: &str = "/usr/bin/python3";

    /// Runs a Python script with h5py; false (after printing the skip notice) if unavailable.
    fn python(script: &str) -> Option<String> {
        let ok = Path::new(PY).exists()
            && Command::new(PY)
                .args(["-c", "import h5py"])
                .output()
                .is_ok_and(|o| o.status.success());
        if !ok {
            println!("skipped: h5py not available");
            return None;
        }
        let out = Command::new(PY).args(["-c", script]).output().unwrap();
        assert!(
            out.status.success(),
            "python failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Some(String::from_utf8(out.stdout).unwrap())
    }

    fn signals(n: usize, m: usize) -> Vec<Vec<f64>> {
        (0..n)
            .map(|r| {
                (0..m)
                    .map(|i| (r as f64) + (i as f64 * 0.37).sin())
                    .collect()
            })
            .collect()
    }

    fn write_sample(path: &Path, gearbox: &GearboxSpec, n: usize, m: usize) -> Vec<Vec<f64>> {
        let sig = signals(n, m);
        let rpm: Vec<f64> = (0..n).map(|i| 900.0 + i as f64).collect();
        let ids: Vec<String> = (0..n).map(|i| format!("rec-{i}")).collect();
        let labels: Vec<String> = (0..n).map(|i| format!("label é {i}")).collect();
        let attrs = [
            ("seed".to_string(), AttrValue::I64(42)),
            ("snr_db".to_string(), AttrValue::F64(-3.5)),
            ("model".to_string(), AttrValue::Str("paper".into())),
            ("faults".to_string(), AttrValue::F64s(vec![1.0, 2.0])),
        ];
        write_archive(
            path,
            &ArchiveContents {
                gearbox,
                sample_rate_hz: 10_000.0,
                signals: &sig,
                input_rpm: &rpm,
                ids: Some(&ids),
                labels: Some(&labels),
                attributes: &attrs,
            },
        )
        .unwrap();
        sig
    }

    fn open_err(path: &Path) -> String {
        ArchiveReader::open(path, &Layout::default())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.h5");
        let mut gb = GearboxSpec::paper_simulation();
        for angles in [None, Some(vec![0.0, 90.5, 180.0, 270.0])] {
            gb.planet_angles_deg = angles;
            let sig = write_sample(&path, &gb, 7, 50);
            let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
            assert_eq!(r.path(), path);
            assert_eq!((r.n_records(), r.n_samples()), (7, 50));
            assert_eq!(r.sample_rate_hz().unwrap(), Some(10_000.0));
            assert_eq!(r.gearbox().unwrap().as_ref(), Some(&gb));
            assert_eq!(
                r.meta(3),
                RecordMeta {
                    id: Some("rec-3".into()),
                    label: Some("label é 3".into()),
                    input_rpm: Some(903.0),
                }
            );
            assert_eq!(r.meta(7), RecordMeta::default());
            let all = r.read_records(0, 7).unwrap();
            assert_eq!(all.len(), 7);
            for (got, want) in all.iter().zip(&sig) {
                assert_eq!(got.len(), 50);
                for (g, w) in got.iter().zip(want) {
                    assert_eq!(*g, *w as f32 as f64);
                }
            }
            let tail = r.read_records(5, 4).unwrap();
            assert_eq!(tail.len(), 2);
            assert_eq!(tail[1], all[6]);
            assert!(r.read_records(7, 3).unwrap().is_empty());
            assert!(r.read_records(usize::MAX, usize::MAX).unwrap().is_empty());
        }
    }

    #[test]
    fn write_rejects_inconsistent_contents() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.h5");
        let gb = GearboxSpec::paper_simulation();
        let sig = vec![vec![0.0; 10], vec![0.0; 9]];
        let contents = ArchiveContents {
            gearbox: &gb,
            sample_rate_hz: 1000.0,
            signals: &sig,
            input_rpm: &[1.0, 2.0],
            ids: None,
            labels: None,
            attributes: &[],
        };
        let e = write_archive(&path, &contents).unwrap_err().to_string();
        assert!(e.contains("signal 1 has 9 samples"), "{e}");
        let sig = vec![vec![0.0; 10]; 2];
        let e = write_archive(
            &path,
            &ArchiveContents {
                signals: &sig,
                input_rpm: &[1.0],
                ..contents.clone()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("1 input_rpm given for 2 signals"), "{e}");
        assert!(!path.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn writes_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.h5");
        std::fs::write(&path, b"old contents").unwrap();
        write_sample(&path, &GearboxSpec::paper_simulation(), 3, 8);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, ["a.h5"]);
        assert_eq!(
            ArchiveReader::open(&path, &Layout::default())
                .unwrap()
                .n_records(),
            3
        );
        write_table(&dir.path().join("r.h5"), "/report", &[], &[]).unwrap();
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn reads_h5py_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("py.h5");
        let script = format!(
            r#"
import h5py, numpy as np
with h5py.File({path:?}, "w") as f:
    g = f.create_group("gearbox")
    g.attrs["ring_teeth"] = np.int64(100)
    g.attrs["sun_teeth"] = np.uint8(28)
    g.attrs["planet_teeth"] = np.array([36], dtype=np.int16)
    g.attrs["planets"] = np.uint64(4)
    g.attrs["planet_angles_deg"] = np.array([0, 90, 180, 270], dtype=np.float32)
    sig = np.arange(12, dtype=np.float64).reshape(3, 4) / 8
    d = f.create_dataset("records/signal", data=sig)
    d.attrs["sample_rate_hz"] = 2560
    f["records/input_rpm"] = np.array([900.0, 910.0, 920.0])
    f.create_dataset("records/id", data=["a", "bé", "c"], dtype=h5py.string_dtype())
    f.create_dataset("records/label", data=np.array([b"x", b"yy", b"zzz"], dtype="S3"))
"#,
            path = path.to_str().unwrap()
        );
        if python(&script).is_none() {
            return;
        }
        let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
        assert_eq!((r.n_records(), r.n_samples()), (3, 4));
        assert_eq!(r.sample_rate_hz().unwrap(), Some(2560.0));
        let mut want = GearboxSpec::paper_simulation();
        want.planet_angles_deg = Some(vec![0.0, 90.0, 180.0, 270.0]);
        assert_eq!(r.gearbox().unwrap(), Some(want));
        assert_eq!(r.ids().unwrap(), ["a", "bé", "c"]);
        assert_eq!(r.labels().unwrap(), ["x", "yy", "zzz"]);
        assert_eq!(r.meta(1).input_rpm, Some(910.0));
        let rows = r.read_records(1, 10).unwrap();
        assert_eq!(
            rows,
            [vec![0.5, 0.625, 0.75, 0.875], vec![1.0, 1.125, 1.25, 1.375]]
        );
    }

    /// Writes a file with h5py from `body` (which sees `f`); None when h5py is missing.
    fn py_file(dir: &Path, name: &str, body: &str) -> Option<PathBuf> {
        let path = dir.join(name);
        let script = format!(
            "import h5py, numpy as np\nwith h5py.File({:?}, 'w') as f:\n{}",
            path.to_str().unwrap(),
            body.lines()
                .map(|l| format!("    {l}\n"))
                .collect::<String>()
        );
        python(&script).map(|_| path)
    }

    #[test]
    fn layout_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (
                "f['records/other'] = np.zeros(3)",
                "`/records/signal` is missing",
            ),
            (
                "f['records/signal'] = np.zeros(3)",
                "`/records/signal` has rank 1, expected 2 ([n_records, n_samples])",
            ),
            (
                "f.create_dataset('records/signal', data=[['a', 'b']], dtype=h5py.string_dtype())",
                "`/records/signal` holds strings, expected floats",
            ),
            (
                "f['records/signal'] = np.zeros((6, 4))\nf['records/input_rpm'] = np.zeros(5)",
                "`/records/input_rpm` has 5 entries but `/records/signal` has 6 records",
            ),
            (
                "f['records/signal'] = np.zeros((2, 4))\nf['records/id'] = np.zeros(2)",
                "`/records/id` holds floats, expected strings",
            ),
        ];
        for (i, (body, want)) in cases.iter().enumerate() {
            let Some(path) = py_file(dir.path(), &format!("e{i}.h5"), body) else {
                return;
            };
            let e = open_err(&path);
            assert!(e.contains(want), "{e}");
            assert!(e.contains(&format!("e{i}.h5")), "{e}");
        }
    }

    #[test]
    fn gearbox_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (
                "g.attrs['ring_teeth'] = 100\ng.attrs['planet_teeth'] = 36\ng.attrs['planets'] = 4",
                "attribute `sun_teeth` of `/gearbox` is missing",
            ),
            (
                "g.attrs['ring_teeth'] = 100.0\ng.attrs['sun_teeth'] = 28\ng.attrs['planet_teeth'] = 36\ng.attrs['planets'] = 4",
                "attribute `ring_teeth` of `/gearbox` holds floats, expected an integer",
            ),
            (
                "g.attrs['ring_teeth'] = 100\ng.attrs['sun_teeth'] = np.int8(-28)\ng.attrs['planet_teeth'] = 36\ng.attrs['planets'] = 4",
                "attribute `sun_teeth` of `/gearbox` is -28, expected a positive integer",
            ),
            (
                "g.attrs['ring_teeth'] = 2**40\ng.attrs['sun_teeth'] = 28\ng.attrs['planet_teeth'] = 36\ng.attrs['planets'] = 4",
                "attribute `ring_teeth` of `/gearbox` is 1099511627776, too large",
            ),
            (
                "g.attrs['ring_teeth'] = 100\ng.attrs['sun_teeth'] = 28\ng.attrs['planet_teeth'] = [36, 37]\ng.attrs['planets'] = 4",
                "attribute `planet_teeth` of `/gearbox` has 2 values, expected one integer",
            ),
        ];
        for (i, (attrs, want)) in cases.iter().enumerate() {
            let body = format!(
                "f['records/signal'] = np.zeros((2, 4))\ng = f.create_group('gearbox')\n{attrs}"
            );
            let Some(path) = py_file(dir.path(), &format!("g{i}.h5"), &body) else {
                return;
            };
            let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
            let e = r.gearbox().unwrap_err();
            assert!(matches!(e, Error::Archive { .. }));
            let e = e.to_string();
            assert!(e.contains(want), "{e}");
            assert_eq!(r.sample_rate_hz().unwrap(), None);
        }
        // No gearbox group at all, and a bad sample rate.
        let body = "d = f.create_dataset('records/signal', data=np.zeros((2, 4), dtype=np.int16))\nd.attrs['sample_rate_hz'] = -1.0";
        let Some(path) = py_file(dir.path(), "nogb.h5", body) else {
            return;
        };
        let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
        assert_eq!(r.gearbox().unwrap(), None);
        let e = r.sample_rate_hz().unwrap_err().to_string();
        assert!(
            e.contains("attribute `sample_rate_hz` of `/records/signal` is -1"),
            "{e}"
        );
        assert_eq!(r.read_records(0, 2).unwrap(), vec![vec![0.0; 4]; 2]);
    }

    #[test]
    fn missing_gearbox_attribute_in_own_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.h5");
        write_sample(&path, &GearboxSpec::paper_simulation(), 2, 4);
        let layout = Layout {
            gearbox: "/records".into(),
            ..Layout::default()
        };
        let e = ArchiveReader::open(&path, &layout)
            .unwrap()
            .gearbox()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("attribute `ring_teeth` of `/records` is missing"),
            "{e}"
        );
    }

    #[test]
    fn own_files_with_bad_layout() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.h5");
        write_sample(&path, &GearboxSpec::paper_simulation(), 2, 4);
        let e = ArchiveReader::open(
            &path,
            &Layout {
                signal: "/nope/signal".into(),
                ..Layout::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`/nope/signal` is missing"), "{e}");
        // A 1-D dataset used as the signal.
        let e = ArchiveReader::open(
            &path,
            &Layout {
                signal: "/records/input_rpm".into(),
                ..Layout::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`/records/input_rpm` has rank 1, expected 2"),
            "{e}"
        );
        // A group used as the signal.
        let e = ArchiveReader::open(
            &path,
            &Layout {
                signal: "/records".into(),
                ..Layout::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`/records` is not a dataset"), "{e}");
    }

    /// A MATLAB-style transposed layout, written with the hdf5 crate (no h5py needed).
    #[test]
    fn transposed_layout_reads_columns_as_records() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.h5");
        {
            let f = File::create(&path).unwrap();
            // 3 records of 4 samples, stored [n_samples, n_records]: value = 10 * record + k.
            let sig = Array2::from_shape_fn((4, 3), |(k, r)| (10 * r + k) as f64);
            f.new_dataset_builder()
                .with_data(&sig)
                .create("vib")
                .unwrap();
            f.new_dataset_builder()
                .with_data(&Array2::from_shape_vec((3, 1), vec![900.0, 910.0, 920.0]).unwrap())
                .create("rpm")
                .unwrap();
            f.new_dataset_builder()
                .with_data(&Array2::from_elem((1, 1), 2560.0))
                .create("fs")
                .unwrap();
        }
        let r = ArchiveReader::open(&path, &Layout::mat("vib", Some("rpm"), Some("fs"))).unwrap();
        assert_eq!((r.n_records(), r.n_samples()), (3, 4));
        assert_eq!(
            r.read_records(1, 5).unwrap(),
            [[10.0, 11.0, 12.0, 13.0], [20.0, 21.0, 22.0, 23.0]]
        );
        assert_eq!(r.input_rpm().unwrap(), [900.0, 910.0, 920.0]);
        assert_eq!(r.sample_rate_hz().unwrap(), Some(2560.0));
        assert!(r.ids().is_none() && r.gearbox().unwrap().is_none());
        // The same file without the transposed layout: the vector is not 1-D.
        let e = open_err_with(&path, &Layout::mat("vib", Some("rpm"), None), false);
        assert!(e.contains("`/rpm` has rank 2, expected 1"), "{e}");
    }

    fn open_err_with(path: &Path, layout: &Layout, transposed: bool) -> String {
        let layout = Layout {
            transposed,
            ..layout.clone()
        };
        ArchiveReader::open(path, &layout).unwrap_err().to_string()
    }

    /// Errors on files written with the hdf5 crate directly, so they run without h5py.
    #[test]
    fn layout_errors_without_python() {
        let dir = tempfile::tempdir().unwrap();
        let strings = dir.path().join("strings.h5");
        {
            let f = File::create(&strings).unwrap();
            let v: Vec<VarLenUnicode> = ["a", "b", "c", "d"]
                .iter()
                .map(|s| s.parse().unwrap())
                .collect();
            let arr = Array2::from_shape_vec((2, 2), v).unwrap();
            let rec = f.create_group("records").unwrap();
            rec.new_dataset_builder()
                .with_data(&arr)
                .create("signal")
                .unwrap();
        }
        let e = open_err(&strings);
        assert!(
            e.contains("`/records/signal` holds strings, expected floats"),
            "{e}"
        );

        let rpm = dir.path().join("rpm.h5");
        {
            let f = File::create(&rpm).unwrap();
            let rec = f.create_group("records").unwrap();
            rec.new_dataset_builder()
                .with_data(&Array2::<u8>::zeros((6, 4)))
                .create("signal")
                .unwrap();
            rec.new_dataset_builder()
                .with_data(&[900.0; 5])
                .create("input_rpm")
                .unwrap();
        }
        let e = open_err(&rpm);
        assert!(
            e.contains("`/records/input_rpm` has 5 entries but `/records/signal` has 6 records"),
            "{e}"
        );
        assert!(e.starts_with(rpm.to_str().unwrap()), "{e}");
    }

    #[test]
    fn not_hdf5_and_truncated() {
        let dir = tempfile::tempdir().unwrap();
        let garbage = dir.path().join("garbage.h5");
        std::fs::write(
            &garbage,
            b"this is not an HDF5 file at all, just bytes".repeat(100),
        )
        .unwrap();
        let e = open_err(&garbage);
        assert!(
            e.contains("garbage.h5") && e.contains("cannot be opened as HDF5"),
            "{e}"
        );

        let good = dir.path().join("good.h5");
        write_sample(&good, &GearboxSpec::paper_simulation(), 40, 300);
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.path().join("cut.h5");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        // HDF5 compares the superblock's end-of-file address with the file size on open.
        let e = open_err(&cut);
        assert!(
            e.contains("cut.h5")
                && e.contains("cannot be opened as HDF5")
                && e.contains("truncated"),
            "{e}"
        );

        let e = ArchiveReader::open(&dir.path().join("absent.h5"), &Layout::default()).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
    }

    #[test]
    fn table_read_by_h5py() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.h5");
        let columns = vec![
            ("record".to_string(), Column::I64(vec![0, 1, 2])),
            ("score".to_string(), Column::F64(vec![0.5, 1.5, -2.0])),
            (
                "fault".to_string(),
                Column::Str(vec!["sun".into(), "ring".into(), "planète".into()]),
            ),
        ];
        let attrs = [
            ("version".to_string(), AttrValue::Str("0.1".into())),
            ("threshold".to_string(), AttrValue::F64(3.0)),
            ("n".to_string(), AttrValue::I64(3)),
            ("bands".to_string(), AttrValue::F64s(vec![1.0, 2.5])),
        ];
        write_table(&path, "/report", &columns, &attrs).unwrap();
        let bad = [
            ("a".to_string(), Column::I64(vec![0])),
            ("b".to_string(), Column::F64(vec![])),
        ];
        let e = write_table(&dir.path().join("x.h5"), "/report", &bad, &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("column `b` has 0 rows but column `a` has 1"),
            "{e}"
        );

        let script = format!(
            r#"
import h5py
with h5py.File({:?}, "r") as f:
    g = f["report"]
    print(sorted(g.keys()))
    print(g["record"].dtype, list(g["record"][()]))
    print(g["score"].dtype, list(g["score"][()]))
    print(list(g["fault"].asstr()[()]), type(g["fault"][0]).__name__)
    print(g.attrs["version"], type(g.attrs["version"]).__name__, g.attrs["threshold"], g.attrs["n"], list(g.attrs["bands"]))
"#,
            path.to_str().unwrap()
        );
        let Some(out) = python(&script) else {
            return;
        };
        let want = "['fault', 'record', 'score']\n\
                    int64 [0, 1, 2]\n\
                    float64 [0.5, 1.5, -2.0]\n\
                    ['sun', 'ring', 'planète'] bytes\n\
                    0.1 str 3.0 3 [1.0, 2.5]\n";
        assert_eq!(out, want);
    }

    #[test]
    fn archive_read_by_h5py() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.h5");
        write_sample(&path, &GearboxSpec::paper_simulation(), 3, 5);
        let script = format!(
            r#"
import h5py
with h5py.File({:?}, "r") as f:
    s = f["records/signal"]
    print(s.dtype, s.shape, s.chunks, s.attrs["sample_rate_hz"])
    print(f["records/id"][0], f["records/label"].asstr()[2], f.attrs["model"], f["gearbox"].attrs["sun_teeth"])
"#,
            path.to_str().unwrap()
        );
        let Some(out) = python(&script) else {
            return;
        };
        assert_eq!(
            out,
            "float32 (3, 5) (3, 5) 10000.0\nb'rec-0' label é 2 paper 28\n"
        );
    }

    #[test]
    fn reader_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<ArchiveReader>();
    }
}
