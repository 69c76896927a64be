//! `epicycle._epicycle`: the Python binding of the epicycle library. Every computation is the
//! library's (plans, backends, the fleet pipeline); this crate converts arguments and rows,
//! and releases the GIL while the library works. The documented API is the pure-Python
//! package around it (`python/epicycle/__init__.py`).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use numpy::{PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde_json::Value;

use epicycle::backend::{select, Backend, BackendChoice, RawRecord, SampleSlice};
use epicycle::fleet::archive::Layout;
use epicycle::fleet::baseline::{check_resolution, BaselineMap, Reference, SavedBaseline};
use epicycle::fleet::record::RecordOutcome;
use epicycle::fleet::report::{json_row, model_json};
use epicycle::fleet::source::{
    build_baseline_from_records, diagnose_records, plan_for_records, SourceOptions,
};
use epicycle::method::config::ConfigFile;
use epicycle::method::geometry::{Gearbox as GearboxModel, GearboxSpec};
use epicycle::method::model::Templates;
use epicycle::method::plan::{DiagnosisConfig, HarmonicsMode};
use epicycle::method::track::TrackingMode;
use epicycle::{run_job, Error, Job};

/// The name in-memory records go by in baselines and errors.
const IN_MEMORY: &str = "<records>";

/// Raises the library's error as the package's exception class for its kind (defined in
/// `epicycle/__init__.py`): input the library refused is an `InputError` (a `ValueError`).
fn raise(e: Error) -> PyErr {
    let class = match &e {
        Error::Geometry { .. }
        | Error::Parameter { .. }
        | Error::Archive { .. }
        | Error::Record { .. }
        | Error::Baseline { .. } => "InputError",
        Error::Io { .. } => "FileError",
        Error::Backend { .. } => "BackendError",
        _ => "Error",
    };
    raise_as(class, e.to_string())
}

fn raise_as(class: &str, message: String) -> PyErr {
    Python::attach(|py| {
        match py
            .import("epicycle")
            .and_then(|m| m.getattr(class))
            .and_then(|c| c.call1((message.clone(),)))
        {
            Ok(exception) => PyErr::from_value(exception),
            Err(e) => e,
        }
    })
}

fn input_error(message: impl Into<String>) -> PyErr {
    raise_as("InputError", message.into())
}

/// A planetary gear set: tooth counts and planet positions.
#[pyclass(module = "epicycle", name = "Gearbox", frozen, from_py_object)]
#[derive(Clone)]
struct Gearbox {
    spec: GearboxSpec,
}

#[pymethods]
impl Gearbox {
    #[new]
    #[pyo3(signature = (ring, sun, planet, planets, planet_angles_deg=None))]
    fn new(
        ring: u32,
        sun: u32,
        planet: u32,
        planets: u32,
        planet_angles_deg: Option<Vec<f64>>,
    ) -> PyResult<Self> {
        let spec = GearboxSpec {
            ring_teeth: ring,
            sun_teeth: sun,
            planet_teeth: planet,
            planets,
            planet_angles_deg,
        };
        GearboxModel::new(spec.clone()).map_err(raise)?;
        Ok(Gearbox { spec })
    }

    #[getter]
    fn ring(&self) -> u32 {
        self.spec.ring_teeth
    }
    #[getter]
    fn sun(&self) -> u32 {
        self.spec.sun_teeth
    }
    #[getter]
    fn planet(&self) -> u32 {
        self.spec.planet_teeth
    }
    #[getter]
    fn planets(&self) -> u32 {
        self.spec.planets
    }
    #[getter]
    fn planet_angles_deg(&self) -> Option<Vec<f64>> {
        self.spec.planet_angles_deg.clone()
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.spec == other.spec
    }

    fn __repr__(&self) -> String {
        let s = &self.spec;
        let angles = match &s.planet_angles_deg {
            Some(a) => format!(", planet_angles_deg={a:?}"),
            None => String::new(),
        };
        format!(
            "Gearbox(ring={}, sun={}, planet={}, planets={}{angles})",
            s.ring_teeth, s.sun_teeth, s.planet_teeth, s.planets
        )
    }
}

/// The kinematics and templates of a gear set at `input_rpm`, as `epicycle model --format
/// json` prints them.
#[pyfunction]
#[pyo3(signature = (gearbox, input_rpm, harmonics=None))]
fn model<'py>(
    py: Python<'py>,
    gearbox: &Gearbox,
    input_rpm: f64,
    harmonics: Option<Vec<u32>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut config = DiagnosisConfig::default();
    if let Some(h) = harmonics {
        config.model.mesh_harmonics = h;
    }
    let g = GearboxModel::new(gearbox.spec.clone()).map_err(raise)?;
    let k = g.kinematics(input_rpm).map_err(raise)?;
    let templates = Templates::new(&g, &config.model).map_err(raise)?;
    to_py(py, &model_json(&k, &templates))
}

/// A healthy reference: the saved baseline of `epicycle baseline build`.
#[pyclass(module = "epicycle", name = "Baseline", frozen)]
struct Baseline {
    saved: SavedBaseline,
    /// Where it was loaded from; the in-memory name otherwise.
    path: PathBuf,
    /// Healthy records that could not be used, as "record N: reason".
    skipped: Vec<String>,
}

#[pymethods]
impl Baseline {
    /// Measures healthy records (2-D records × samples) into a baseline.
    #[staticmethod]
    #[pyo3(signature = (signals, sample_rate, rpm, gearbox, *, backend="auto", harmonics=None, order_tracking="auto", config=None))]
    #[allow(clippy::too_many_arguments)]
    fn from_records(
        py: Python<'_>,
        signals: &Bound<'_, PyAny>,
        sample_rate: f64,
        rpm: &Bound<'_, PyAny>,
        gearbox: &Gearbox,
        backend: &str,
        harmonics: Option<&Bound<'_, PyAny>>,
        order_tracking: &str,
        config: Option<PathBuf>,
    ) -> PyResult<Self> {
        let mut config = load_config(config.as_deref())?.1;
        config.tracking.mode = tracking_mode(order_tracking)?;
        if let Some(h) = harmonics {
            apply_harmonics(h, &mut config)?;
        }
        let backend = open_backend(backend)?;
        let signals = Signals::extract(signals)?;
        let rpm = speeds(rpm, signals.n_records())?;
        check_sample_rate(sample_rate)?;
        let spec = gearbox.spec.clone();
        let name = Path::new(IN_MEMORY);
        let rows = signals.rows();
        let (saved, skipped) = py
            .detach(|| {
                rows.with_records(&rpm, |records| {
                    let plan = plan_for_records(config, name, &spec, sample_rate, records)?;
                    let (baseline, failures) = build_baseline_from_records(
                        &plan,
                        backend.as_ref(),
                        &spec,
                        name,
                        sample_rate,
                        records,
                    )?;
                    let n_samples = records.first().map_or(0, |r| r.samples.len());
                    let saved =
                        SavedBaseline::new(&Reference { plan, baseline }, sample_rate, n_samples);
                    Ok((saved, failures))
                })
            })
            .map_err(raise)?;
        Ok(Baseline {
            saved,
            path: name.to_path_buf(),
            skipped: skipped
                .into_iter()
                .map(|(i, reason)| format!("record {i}: {reason}"))
                .collect(),
        })
    }

    /// Reads a saved baseline (the JSON of `epicycle baseline build`).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let saved = py.detach(|| SavedBaseline::load(&path)).map_err(raise)?;
        Ok(Baseline {
            saved,
            path,
            skipped: Vec::new(),
        })
    }

    /// Writes it as `epicycle baseline build` does (atomically), for `diagnose --baseline`.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| self.saved.save(&path)).map_err(raise)
    }

    /// The saved baseline's JSON text.
    fn to_json(&self) -> String {
        self.saved.to_json()
    }

    #[getter]
    fn records(&self) -> usize {
        self.saved.records
    }
    #[getter]
    fn gearbox(&self) -> Gearbox {
        Gearbox {
            spec: self.saved.gearbox.clone(),
        }
    }
    #[getter]
    fn nominal_rpm(&self) -> f64 {
        self.saved.nominal_rpm
    }
    #[getter]
    fn resolution_hz(&self) -> f64 {
        self.saved.resolution_hz
    }
    #[getter]
    fn sample_rate_hz(&self) -> f64 {
        self.saved.sample_rate_hz
    }
    #[getter]
    fn n_samples(&self) -> usize {
        self.saved.n_samples
    }
    #[getter]
    fn harmonics(&self) -> Vec<u32> {
        self.saved.config.model.mesh_harmonics.clone()
    }
    #[getter]
    fn skipped(&self) -> Vec<String> {
        self.skipped.clone()
    }
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "Baseline({} records, {} lines, {:.1} rpm, from {})",
            self.saved.records,
            self.saved.lines.len(),
            self.saved.nominal_rpm,
            self.saved.source.display()
        )
    }
}

/// Diagnoses records held in memory against a baseline: one row (a dict of the CLI's JSON
/// row fields) per record.
#[pyfunction]
#[pyo3(signature = (signals, sample_rate, rpm, baseline, *, backend="auto", ids=None, labels=None, alarm=None, moderate=None, severe=None, order_tracking="auto", config=None))]
#[allow(clippy::too_many_arguments)]
fn diagnose<'py>(
    py: Python<'py>,
    signals: &Bound<'py, PyAny>,
    sample_rate: f64,
    rpm: &Bound<'py, PyAny>,
    baseline: &Baseline,
    backend: &str,
    ids: Option<Vec<String>>,
    labels: Option<Vec<String>>,
    alarm: Option<f64>,
    moderate: Option<f64>,
    severe: Option<f64>,
    order_tracking: &str,
    config: Option<PathBuf>,
) -> PyResult<Bound<'py, PyList>> {
    let mut config = load_config(config.as_deref())?.1;
    apply_thresholds(&mut config, alarm, moderate, severe);
    config.tracking.mode = tracking_mode(order_tracking)?;
    let backend = open_backend(backend)?;
    let signals = Signals::extract(signals)?;
    let n = signals.n_records();
    let rpm = speeds(rpm, n)?;
    check_sample_rate(sample_rate)?;
    for (what, v) in [("ids", &ids), ("labels", &labels)] {
        if let Some(v) = v {
            if v.len() != n {
                return Err(input_error(format!(
                    "{what}: {} given for {n} records",
                    v.len()
                )));
            }
        }
    }
    let reference = baseline
        .saved
        .reference(&baseline.path, &config)
        .map_err(raise)?;
    let df = sample_rate / signals.n_samples() as f64;
    check_resolution(&reference.plan, df, &baseline.path, Path::new(IN_MEMORY)).map_err(raise)?;
    let rows = signals.rows();
    let results = py
        .detach(|| {
            rows.with_records(&rpm, |records| {
                diagnose_records(
                    &reference.plan,
                    backend.as_ref(),
                    &reference.baseline,
                    sample_rate,
                    records,
                )
            })
        })
        .map_err(raise)?;
    let rows = PyList::empty(py);
    for (i, result) in results.into_iter().enumerate() {
        let outcome = RecordOutcome {
            file: PathBuf::new(),
            record: Some(i),
            id: ids.as_ref().map(|v| v[i].clone()),
            label: labels.as_ref().map(|v| v[i].clone()),
            input_rpm: Some(rpm[i]),
            result: result.map_err(|reason| Error::record(IN_MEMORY, i, reason)),
        };
        let mut row = json_row(&outcome);
        let m = row.as_object_mut().expect("a row is an object");
        m.insert("file".into(), Value::Null);
        if let Err(Error::Record { record, reason, .. }) = &outcome.result {
            m.insert("error".into(), format!("record {record}: {reason}").into());
        }
        rows.append(to_py(py, &row)?)?;
    }
    Ok(rows)
}

/// `epicycle diagnose` over archives: the rows of its JSON output, read in a worker process
/// per file (`isolation`, the reader executable) unless it is None; and what the CLI warns of
/// on stderr (baseline records skipped, plan warnings, notes on the pairing of baselines).
#[pyfunction]
#[pyo3(signature = (paths, *, baseline=None, baseline_map=None, backend="auto", isolation=None, gearbox=None, sample_rate=None, input_rpm=None, chunk_records=0, signal_dataset=None, rpm_dataset=None, mat_variable=None, mat_rpm_variable=None, mat_fs_variable=None, alarm=None, moderate=None, severe=None, order_tracking="auto", harmonics=None, config=None))]
#[allow(clippy::too_many_arguments)]
fn diagnose_files<'py>(
    py: Python<'py>,
    paths: Vec<PathBuf>,
    baseline: Option<PathBuf>,
    baseline_map: Option<PathBuf>,
    backend: &str,
    isolation: Option<PathBuf>,
    gearbox: Option<Gearbox>,
    sample_rate: Option<f64>,
    input_rpm: Option<f64>,
    chunk_records: usize,
    signal_dataset: Option<String>,
    rpm_dataset: Option<String>,
    mat_variable: Option<String>,
    mat_rpm_variable: Option<String>,
    mat_fs_variable: Option<String>,
    alarm: Option<f64>,
    moderate: Option<f64>,
    severe: Option<f64>,
    order_tracking: &str,
    harmonics: Option<&Bound<'py, PyAny>>,
    config: Option<PathBuf>,
) -> PyResult<(Bound<'py, PyList>, Vec<String>)> {
    if baseline.is_none() && baseline_map.is_none() {
        return Err(input_error("give baseline= or baseline_map="));
    }
    // As the CLI's --mat-rpm-variable and --mat-fs-variable, which require --mat-variable.
    if mat_variable.is_none() && (mat_rpm_variable.is_some() || mat_fs_variable.is_some()) {
        return Err(input_error(
            "mat_rpm_variable and mat_fs_variable name variables of a .mat whose records \
             mat_variable names: give mat_variable= too",
        ));
    }
    let (file_gearbox, mut config) = load_config(config.as_deref())?;
    apply_thresholds(&mut config, alarm, moderate, severe);
    config.tracking.mode = tracking_mode(order_tracking)?;
    if let Some(h) = harmonics {
        apply_harmonics(h, &mut config)?;
    }
    let backend = open_backend(backend)?;
    let (mut inputs, unmatched) = epicycle::fleet::pipeline::expand_inputs(&paths);
    if let Some(e) = unmatched.first() {
        return Err(raise_as("FileError", e.to_string()));
    }
    epicycle::fleet::pipeline::canonical_order(&mut inputs);
    let baseline_map = match &baseline_map {
        Some(p) => Some(py.detach(|| BaselineMap::load(p)).map_err(raise)?),
        None => None,
    };
    let mut options = SourceOptions {
        sample_rate_hz: sample_rate,
        input_rpm,
        gearbox: gearbox.map(|g| g.spec).or(file_gearbox),
        chunk_records,
        // One pool for the call: each file's worker opens the next.
        workers: isolation
            .is_some()
            .then(epicycle::fleet::ingest::WorkerPool::new),
        isolation,
        ..SourceOptions::default()
    };
    if let Some(s) = signal_dataset {
        options.layout.signal = s;
    }
    if let Some(r) = rpm_dataset {
        options.layout.input_rpm = r;
    }
    options.mat_layout = mat_variable
        .as_deref()
        .map(|v| Layout::mat(v, mat_rpm_variable.as_deref(), mat_fs_variable.as_deref()));
    let job = Job {
        baseline: baseline.as_deref(),
        baseline_map,
        inputs: &inputs,
        options,
        config,
        skip: None,
    };
    let rows: Arc<Mutex<Vec<Value>>> = Arc::default();
    let sink_rows = rows.clone();
    let summary = py
        .detach(|| {
            run_job(&job, backend.as_ref(), move |o: RecordOutcome| {
                sink_rows
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push(json_row(&o))
            })
        })
        .map_err(raise)?;
    let list = PyList::empty(py);
    for row in rows.lock().unwrap_or_else(|p| p.into_inner()).iter() {
        list.append(to_py(py, row)?)?;
    }
    let mut warnings: Vec<String> = summary
        .baseline_failures
        .iter()
        .map(|e| format!("baseline record skipped: {e}"))
        .collect();
    warnings.extend(summary.warnings());
    warnings.extend(summary.notes.iter().cloned());
    Ok((list, warnings))
}

/// The reader worker's side, for `python -m epicycle._worker`: `args` are what the library
/// passes its worker executable (`__read-worker FILE LAYOUT [--scratch PATH]`).
#[pyfunction]
fn _serve_reader(py: Python<'_>, args: Vec<String>) -> PyResult<()> {
    let bad = || input_error(format!("not a reader worker's arguments: {args:?}"));
    let (file, layout, scratch) = match args.as_slice() {
        [w, file, layout] if w == epicycle::fleet::ingest::WORKER_SUBCOMMAND => {
            (file, layout, None)
        }
        [w, file, layout, flag, scratch]
            if w == epicycle::fleet::ingest::WORKER_SUBCOMMAND && flag == "--scratch" =>
        {
            (file, layout, Some(PathBuf::from(scratch)))
        }
        _ => return Err(bad()),
    };
    py.detach(|| {
        let (stdin, stdout) = (std::io::stdin(), std::io::stdout());
        // A parent that went away is no failure of ours.
        let _ = epicycle::fleet::ingest::serve(
            Path::new(file),
            layout,
            scratch.as_deref(),
            &mut stdin.lock(),
            &mut std::io::BufWriter::with_capacity(1 << 20, stdout.lock()),
        );
    });
    Ok(())
}

/// A 2-D array of records × samples, borrowed from numpy: float32 rows, and int16 ADC counts
/// (which the backends take as stored), are used in place when the array is C-contiguous;
/// other dtypes and layouts are converted to f32 (as the archive reader converts them).
enum Signals<'py> {
    F32(PyReadonlyArray2<'py, f32>),
    F64(PyReadonlyArray2<'py, f64>),
    I16(PyReadonlyArray2<'py, i16>),
}

impl<'py> Signals<'py> {
    fn extract(obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        let signals = if let Ok(a) = obj.extract::<PyReadonlyArray2<f32>>() {
            Signals::F32(a)
        } else if let Ok(a) = obj.extract::<PyReadonlyArray2<f64>>() {
            Signals::F64(a)
        } else if let Ok(a) = obj.extract::<PyReadonlyArray2<i16>>() {
            Signals::I16(a)
        } else {
            let what = match (obj.getattr("ndim"), obj.getattr("dtype")) {
                (Ok(ndim), Ok(dtype)) => format!("a {ndim}-D array of {dtype}"),
                _ => format!("a {}", obj.get_type().name()?),
            };
            return Err(input_error(format!(
                "signals: {what}; expected a 2-D numpy array (records × samples) of float32, \
                 float64 or int16"
            )));
        };
        let (n, m) = (signals.n_records(), signals.n_samples());
        if n == 0 || m == 0 {
            return Err(input_error(format!(
                "signals: shape ({n}, {m}) holds no samples; expected records × samples"
            )));
        }
        Ok(signals)
    }

    fn shape(&self) -> [usize; 2] {
        let s = match self {
            Signals::F32(a) => a.shape(),
            Signals::F64(a) => a.shape(),
            Signals::I16(a) => a.shape(),
        };
        [s[0], s[1]]
    }

    fn n_records(&self) -> usize {
        self.shape()[0]
    }

    fn n_samples(&self) -> usize {
        self.shape()[1]
    }

    /// The rows, borrowed for use without the GIL.
    fn rows(&self) -> Rows<'_> {
        match self {
            // In place only in C order (numpy's as_slice accepts Fortran order too).
            Signals::F32(a) => match a.as_array().to_slice() {
                Some(flat) => Rows::InPlace(
                    flat.chunks(self.n_samples())
                        .map(SampleSlice::F32)
                        .collect(),
                ),
                None => Rows::F32(a.as_array()),
            },
            Signals::F64(a) => Rows::F64(a.as_array()),
            Signals::I16(a) => match a.as_array().to_slice() {
                Some(flat) => Rows::InPlace(
                    flat.chunks(self.n_samples())
                        .map(SampleSlice::I16)
                        .collect(),
                ),
                None => Rows::I16(a.as_array()),
            },
        }
    }
}

/// The records of [`Signals`] as they can be read without the GIL: C-contiguous float32 or
/// int16 rows in place, or a view whose rows are converted to f32.
enum Rows<'a> {
    InPlace(Vec<SampleSlice<'a>>),
    F32(numpy::ndarray::ArrayView2<'a, f32>),
    F64(numpy::ndarray::ArrayView2<'a, f64>),
    I16(numpy::ndarray::ArrayView2<'a, i16>),
}

impl Rows<'_> {
    /// Runs `f` on the records as the backend takes them, with their speeds.
    fn with_records<T>(&self, rpm: &[f64], f: impl FnOnce(&[RawRecord]) -> T) -> T {
        let owned: Vec<Vec<f32>> = match self {
            Rows::InPlace(_) => Vec::new(),
            Rows::F32(a) => converted(a, |&x| x),
            Rows::F64(a) => converted(a, |&x| x as f32),
            Rows::I16(a) => converted(a, |&x| x as f32),
        };
        let rows: Vec<SampleSlice> = match self {
            Rows::InPlace(rows) => rows.clone(),
            _ => owned.iter().map(|r| r.as_slice().into()).collect(),
        };
        let records: Vec<RawRecord> = rows
            .into_iter()
            .zip(rpm)
            .map(|(samples, &input_rpm)| RawRecord { samples, input_rpm })
            .collect();
        f(&records)
    }
}

fn converted<T>(a: &numpy::ndarray::ArrayView2<'_, T>, f: impl Fn(&T) -> f32) -> Vec<Vec<f32>> {
    a.rows()
        .into_iter()
        .map(|row| row.iter().map(&f).collect())
        .collect()
}
/// One input speed per record: a scalar for all, or a sequence of `n`.
fn speeds(rpm: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<f64>> {
    let rpm: Vec<f64> = match rpm.extract::<f64>() {
        Ok(r) => vec![r; n],
        Err(_) => rpm.extract::<Vec<f64>>().map_err(|_| {
            input_error("rpm: expected a number or one number per record".to_string())
        })?,
    };
    if rpm.len() != n {
        return Err(input_error(format!(
            "rpm: {} speeds given for {n} records",
            rpm.len()
        )));
    }
    if let Some((i, r)) = rpm
        .iter()
        .enumerate()
        .find(|(_, r)| !(r.is_finite() && **r > 0.0))
    {
        return Err(input_error(format!(
            "record {i}: input speed {r} rpm is not a positive number"
        )));
    }
    Ok(rpm)
}

fn check_sample_rate(sample_rate: f64) -> PyResult<()> {
    if sample_rate.is_finite() && sample_rate > 0.0 {
        Ok(())
    } else {
        Err(input_error(format!(
            "sample_rate: {sample_rate} Hz is not a positive number"
        )))
    }
}

fn load_config(path: Option<&Path>) -> PyResult<(Option<GearboxSpec>, DiagnosisConfig)> {
    let file = match path {
        Some(p) => ConfigFile::load(p).map_err(raise)?,
        None => ConfigFile::default(),
    };
    Ok((file.gearbox, file.diagnosis))
}

/// The CLI's `--alarm`, `--moderate` and `--severe`.
fn apply_thresholds(
    config: &mut DiagnosisConfig,
    alarm: Option<f64>,
    moderate: Option<f64>,
    severe: Option<f64>,
) {
    let t = &mut config.thresholds;
    if let Some(v) = alarm {
        t.alarm = v;
        config.alarms.fixed_alr = true;
    }
    if let Some(v) = moderate {
        t.moderate = v;
    }
    if let Some(v) = severe {
        t.severe = v;
    }
}

/// The CLI's `--harmonics`: "auto" or a list of harmonics ≥ 1.
fn apply_harmonics(h: &Bound<'_, PyAny>, config: &mut DiagnosisConfig) -> PyResult<()> {
    if let Ok(s) = h.extract::<String>() {
        if s.eq_ignore_ascii_case("auto") {
            config.harmonics.choose = HarmonicsMode::Auto;
            return Ok(());
        }
    }
    match h.extract::<Vec<u32>>() {
        Ok(mut list) if !list.is_empty() && !list.contains(&0) => {
            list.sort_unstable();
            list.dedup();
            config.harmonics.choose = HarmonicsMode::Fixed;
            config.model.mesh_harmonics = list;
            Ok(())
        }
        _ => Err(input_error(format!(
            "harmonics: {h} is neither \"auto\" nor a list of harmonics >= 1 such as [1, 2, 3]"
        ))),
    }
}

fn tracking_mode(s: &str) -> PyResult<TrackingMode> {
    match s {
        "auto" => Ok(TrackingMode::Auto),
        "on" => Ok(TrackingMode::On),
        "off" => Ok(TrackingMode::Off),
        _ => Err(input_error(format!(
            "order_tracking: {s:?} is not \"auto\", \"on\" or \"off\""
        ))),
    }
}

/// The backend of a choice, opened once per process (a GPU device is costly to request).
fn open_backend(choice: &str) -> PyResult<Arc<dyn Backend>> {
    static OPENED: Mutex<Vec<(String, Arc<dyn Backend>)>> = Mutex::new(Vec::new());
    let kind = match choice {
        "auto" => BackendChoice::Auto,
        "cpu" => BackendChoice::Cpu,
        "gpu" => BackendChoice::Gpu,
        _ => {
            return Err(input_error(format!(
                "backend: {choice:?} is not \"auto\", \"cpu\" or \"gpu\""
            )))
        }
    };
    let mut opened = OPENED.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((_, b)) = opened.iter().find(|(c, _)| c == choice) {
        return Ok(b.clone());
    }
    let warn: epicycle::backend::Warn = Arc::new(|m: &str| eprintln!("epicycle: warning: {m}"));
    let backend: Arc<dyn Backend> = Arc::from(select(kind, warn).map_err(raise)?);
    opened.push((choice.to_string(), backend.clone()));
    Ok(backend)
}

/// The name of the backend a choice opens (for the user).
#[pyfunction]
#[pyo3(signature = (backend="auto"))]
fn backend_name(backend: &str) -> PyResult<String> {
    Ok(open_backend(backend)?.name())
}

/// A JSON value as the Python object `json.loads` would give.
fn to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => match (n.as_i64(), n.as_u64()) {
            (Some(i), _) => i.into_pyobject(py)?.into_any(),
            (None, Some(u)) => u.into_pyobject(py)?.into_any(),
            _ => n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any(),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(a) => {
            let list = PyList::empty(py);
            for x in a {
                list.append(to_py(py, x)?)?;
            }
            list.into_any()
        }
        Value::Object(o) => {
            let dict = PyDict::new(py);
            for (k, x) in o {
                dict.set_item(k, to_py(py, x)?)?;
            }
            dict.into_any()
        }
    })
}

#[pymodule]
fn _epicycle(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Gearbox>()?;
    m.add_class::<Baseline>()?;
    m.add_function(wrap_pyfunction!(model, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose_files, m)?)?;
    m.add_function(wrap_pyfunction!(backend_name, m)?)?;
    m.add_function(wrap_pyfunction!(_serve_reader, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
