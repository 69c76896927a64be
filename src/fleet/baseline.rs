//! Baselines: the healthy "before" of the ALR, per gearbox.
//!
//! A baseline is either an archive of healthy records, measured when the run starts, or a
//! saved baseline (`epicycle baseline build`): the combined line magnitudes with the plan they
//! were measured under, as JSON, so the raw records are not needed again. A fleet run maps each
//! input file to its own baseline with a [`BaselineMap`]; [`References`] builds or loads each
//! baseline once and serves the plan and baseline for every file.
//!
//! The plan used for a file depends only on its baseline and the file's own bin spacing, never
//! on which other files are in the run, so a shard of a fleet diagnoses a file exactly as the
//! whole run does.

use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fleet::record::Baseline;
use crate::fleet::source::{
    alarms_for, build_baseline_from, check_same_gearbox, plan_for_reading, FirstChunk, Source,
    SourceOptions,
};
use crate::method::alarm::{Alarms, HealthySpread};
use crate::method::comb::LineMeasure;
use crate::method::geometry::{Fault, Gearbox, GearboxSpec};
use crate::method::plan::{DiagnosisConfig, HarmonicChoice, HarmonicsMode, Plan};

/// What `format` says in every saved baseline.
pub const SAVED_FORMAT: &str = "epicycle-baseline";
/// Bumped whenever the saved layout or the meaning of its lines changes.
pub const SAVED_VERSION: u32 = 1;

/// The plan and the baseline that one input file is diagnosed against.
#[derive(Clone, Debug)]
pub struct Reference {
    pub plan: Plan,
    pub baseline: Baseline,
}

/// One comb line of a saved baseline: where it is, and what the baseline measured there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedLine {
    pub hypothesis: Fault,
    pub order: f64,
    #[serde(flatten)]
    pub measure: LineMeasure,
}

/// A baseline as written by `epicycle baseline build`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedBaseline {
    pub format: String,
    pub version: u32,
    /// The epicycle version that wrote it.
    pub written_by: String,
    /// The healthy archive it was measured from.
    pub source: PathBuf,
    /// Healthy records combined (median per line).
    pub records: usize,
    pub gearbox: GearboxSpec,
    /// Typical input speed of the baseline records (rpm): the plan's nominal speed.
    pub nominal_rpm: f64,
    /// The coarsest bin spacing (Hz) the plan serves; records must resolve at least this.
    pub resolution_hz: f64,
    /// Sample rate and length of the baseline records: the resolution notes compare them.
    pub sample_rate_hz: f64,
    pub n_samples: usize,
    /// Model, comb, speed and tracking settings the lines were measured with (the mesh
    /// harmonics and window floor as chosen from the baseline, when they were).
    pub config: DiagnosisConfig,
    /// What the harmonic choice saw, when the harmonics were chosen from the baseline.
    #[serde(default)]
    pub harmonic_choice: Option<crate::method::plan::HarmonicChoice>,
    /// Every comb line, exclusive lines then shared ones, in the plan's flat order.
    pub lines: Vec<SavedLine>,
    /// Median envelope order lines in the plan's `bands × orders` layout; absent in files
    /// written before the envelope witness, which then diagnose on the ALR alone.
    #[serde(default)]
    pub envelope: Vec<LineMeasure>,
    /// Each healthy record's scores against the median of the others, when it had at least 3
    /// records: the alarms are learnt from it (`method::alarm`). Absent in files written
    /// before, which then diagnose at the fixed alarm levels.
    #[serde(default)]
    pub spread: Option<HealthySpread>,
    /// The alarms learnt from `spread` under the settings it was built with (for the reader;
    /// `diagnose` learns them again under its own `[alarms]` settings).
    #[serde(default)]
    pub alarms: Option<Alarms>,
}

impl SavedBaseline {
    /// Captures a measured baseline with its plan.
    pub fn new(reference: &Reference, sample_rate_hz: f64, n_samples: usize) -> Self {
        let plan = &reference.plan;
        let lines = plan_lines(plan)
            .zip(&reference.baseline.lines)
            .map(|((hypothesis, order), m)| SavedLine {
                hypothesis,
                order,
                measure: *m,
            })
            .collect();
        SavedBaseline {
            format: SAVED_FORMAT.into(),
            version: SAVED_VERSION,
            written_by: format!("epicycle {}", env!("CARGO_PKG_VERSION")),
            source: reference.baseline.source.clone(),
            records: reference.baseline.records,
            gearbox: reference.baseline.gearbox.clone(),
            nominal_rpm: plan.nominal.carrier_hz * 60.0,
            resolution_hz: plan.resolution_hz,
            sample_rate_hz,
            n_samples,
            config: plan.config.clone(),
            harmonic_choice: plan.harmonic_choice.clone(),
            lines,
            envelope: reference.baseline.envelope.clone(),
            spread: reference.baseline.spread.clone(),
            alarms: Some(alarms_for(plan, &reference.baseline).0),
        }
    }

    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self).unwrap_or_default();
        text.push('\n');
        text
    }

    /// Writes the baseline atomically; refuses one that would not load again (a measure that is
    /// not a number is written as JSON's null, which [`SavedBaseline::load`] cannot read).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = self.to_json();
        if let Err(e) = serde_json::from_str::<SavedBaseline>(&text) {
            return Err(Error::Baseline {
                file: self.source.clone(),
                reason: format!(
                    "cannot be saved to {}: a measure is not a number ({e})",
                    path.display()
                ),
            });
        }
        crate::fleet::atomic::write_atomically(path, text.as_bytes())
    }

    pub fn load(path: &Path) -> Result<Self> {
        let bad = |reason: String| Error::Baseline {
            file: path.to_path_buf(),
            reason,
        };
        let text = crate::error::read_text_file(path)?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| bad(format!("not a saved baseline (invalid JSON: {e})")))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(SAVED_FORMAT) {
            return Err(bad(format!(
                "not a saved baseline: no \"format\": \"{SAVED_FORMAT}\""
            )));
        }
        let version = value.get("version").and_then(|v| v.as_u64());
        if version != Some(SAVED_VERSION as u64) {
            return Err(bad(format!(
                "saved baseline version {} is not the version {SAVED_VERSION} this epicycle \
                 reads; rebuild it with `epicycle baseline build`",
                version.map_or("(none)".to_string(), |v| v.to_string())
            )));
        }
        serde_json::from_value(value).map_err(|e| bad(format!("malformed saved baseline: {e}")))
    }

    /// Rebuilds the plan the lines were measured under and checks that it predicts the same
    /// lines. `thresholds` (which do not move lines) may differ from the saved ones.
    pub fn reference(&self, path: &Path, config: &DiagnosisConfig) -> Result<Reference> {
        let bad = |reason: String| Error::Baseline {
            file: path.to_path_buf(),
            reason,
        };
        self.check_fields().map_err(bad)?;
        self.check_asked_harmonics(config).map_err(bad)?;
        let mut saved_config = self.config.clone();
        saved_config.thresholds = config.thresholds;
        saved_config.alarms = config.alarms;
        saved_config.tracking.mode = config.tracking.mode;
        let gearbox = Gearbox::new(self.gearbox.clone()).map_err(|e| bad(e.to_string()))?;
        let mut plan = Plan::new(gearbox, saved_config, self.nominal_rpm, self.resolution_hz)
            .map_err(|e| bad(e.to_string()))?;
        if let Some(c) = &self.harmonic_choice {
            self.check_harmonic_choice(c).map_err(bad)?;
            plan.set_harmonic_choice(c.clone());
        }
        self.check_lines(&plan).map_err(bad)?;
        self.check_envelope(&plan).map_err(bad)?;
        if let Some(spread) = &self.spread {
            self.check_spread(spread).map_err(bad)?;
        }
        Ok(Reference {
            plan,
            baseline: Baseline {
                lines: self.lines.iter().map(|s| s.measure).collect(),
                envelope: self.envelope.clone(),
                records: self.records,
                gearbox: self.gearbox.clone(),
                source: path.to_path_buf(),
                spread: self.spread.clone(),
            },
        })
    }

    /// The fields that describe the baseline's records.
    fn check_fields(&self) -> std::result::Result<(), String> {
        if !(self.sample_rate_hz > 0.0 && self.sample_rate_hz.is_finite()) {
            return Err(format!(
                "`sample_rate_hz` is {}, not a positive sample rate (Hz); {REBUILD}",
                self.sample_rate_hz
            ));
        }
        if self.n_samples == 0 {
            return Err(format!(
                "`n_samples` is 0: its records hold no samples; {REBUILD}"
            ));
        }
        if self.records == 0 {
            return Err("combines no records".into());
        }
        Ok(())
    }

    /// A saved baseline's lines were measured at its own harmonics: a run that asks for
    /// others must measure the archive again, not read them silently at the saved ones.
    fn check_asked_harmonics(&self, config: &DiagnosisConfig) -> std::result::Result<(), String> {
        if config.harmonics.choose != HarmonicsMode::Fixed {
            return Ok(());
        }
        let (asked, saved) = (
            harmonic_set(&config.model.mesh_harmonics),
            harmonic_set(&self.config.model.mesh_harmonics),
        );
        if asked == saved {
            return Ok(());
        }
        Err(format!(
            "mesh harmonics {} were asked for, but its lines were measured at harmonics {} \
             and a saved baseline holds no records to measure them again: rebuild it from \
             its archive {} with those harmonics (`epicycle baseline build` with a \
             --gearbox file holding `[harmonics] choose = \"fixed\"` and \
             `[model] mesh_harmonics = [{}]`), or give that archive as --baseline",
            list(&asked),
            list(&saved),
            self.source.display(),
            list(&asked)
        ))
    }

    /// The harmonic choice must name the harmonics the lines were measured at.
    fn check_harmonic_choice(&self, c: &HarmonicChoice) -> std::result::Result<(), String> {
        if c.harmonics.is_empty() || c.harmonics.contains(&0) {
            return Err(format!(
                "`harmonic_choice.harmonics` is [{}]: mesh harmonics are a list of numbers \
                 ≥ 1; {REBUILD}",
                list(&c.harmonics)
            ));
        }
        let measured = &self.config.model.mesh_harmonics;
        if harmonic_set(&c.harmonics) != harmonic_set(measured) {
            return Err(format!(
                "`harmonic_choice.harmonics` [{}] are not the mesh harmonics its lines were \
                 measured at (`config.model.mesh_harmonics` [{}]); {REBUILD}",
                list(&c.harmonics),
                list(measured)
            ));
        }
        Ok(())
    }

    /// The saved lines against the plan's, then their measures.
    fn check_lines(&self, plan: &Plan) -> std::result::Result<(), String> {
        let predicted: Vec<(Fault, f64)> = plan_lines(plan).collect();
        let settings = format!(
            "this epicycle plans for its settings (`nominal_rpm` {:.4}, `resolution_hz` {:.5}, \
             `gearbox`, `config`; written by {})",
            self.nominal_rpm, self.resolution_hz, self.written_by
        );
        if predicted.len() != self.lines.len() {
            return Err(format!(
                "its {} lines do not match the {} lines {settings}; {REBUILD}",
                self.lines.len(),
                predicted.len(),
            ));
        }
        let differs = predicted
            .iter()
            .zip(&self.lines)
            .position(|(&(f, o), s)| f != s.hypothesis || (o - s.order).abs() > 1e-9 * o.max(1.0));
        if let Some(i) = differs {
            let (s, (f, o)) = (&self.lines[i], predicted[i]);
            return Err(format!(
                "its lines do not match the lines {settings}: `lines[{i}]` is the {} line at \
                 order {}, where the plan has the {f} line at order {o}; {REBUILD}",
                s.hypothesis, s.order
            ));
        }
        for (i, s) in self.lines.iter().enumerate() {
            check_measure(&format!("lines[{i}]"), &s.measure)?;
        }
        Ok(())
    }

    /// The envelope lines: none (files written before the witness) or the plan's layout.
    fn check_envelope(&self, plan: &Plan) -> std::result::Result<(), String> {
        let expected = plan.envelope.n_lines();
        if !self.envelope.is_empty() && self.envelope.len() != expected {
            return Err(format!(
                "its {} `envelope` lines do not match the {expected} envelope lines this \
                 epicycle plans for its settings (written by {}); {REBUILD}",
                self.envelope.len(),
                self.written_by
            ));
        }
        for (i, m) in self.envelope.iter().enumerate() {
            check_measure(&format!("envelope[{i}]"), m)?;
        }
        Ok(())
    }

    /// The healthy spread: one score per healthy record and hypothesis, each an ALR (≥ 0).
    fn check_spread(&self, spread: &HealthySpread) -> std::result::Result<(), String> {
        let n = self.records;
        let lists = [("alr", &spread.alr), ("envelope", &spread.envelope)];
        for (name, scores) in lists {
            for (h, list) in scores.iter().enumerate() {
                let field = format!("spread.{name}[{h}]");
                if list.len() != n {
                    return Err(format!(
                        "`{field}` ({}) holds {} scores for its {n} healthy records \
                         (`records`); {REBUILD}",
                        Fault::ALL[h],
                        list.len()
                    ));
                }
                if let Some((r, v)) = list
                    .iter()
                    .enumerate()
                    .find_map(|(r, v)| v.filter(|v| !(v.is_finite() && *v >= 0.0)).map(|v| (r, v)))
                {
                    return Err(format!(
                        "`{field}[{r}]` is {v}, not a finite score ≥ 0; {REBUILD}"
                    ));
                }
            }
        }
        // Empty in files saved before the line counts were kept.
        if spread.alr_lines.iter().any(|l| !l.is_empty()) {
            if let Some(h) = spread.alr_lines.iter().position(|l| l.len() != n) {
                return Err(format!(
                    "`spread.alr_lines[{h}]` ({}) holds {} line counts for its {n} healthy \
                     records (`records`); {REBUILD}",
                    Fault::ALL[h],
                    spread.alr_lines[h].len()
                ));
            }
        }
        Ok(())
    }
}

/// What every refusal of a damaged or foreign saved baseline ends with.
const REBUILD: &str = "rebuild it with `epicycle baseline build`";

/// A line's measures, named by its field (`lines[3]`): finite and not negative.
fn check_measure(field: &str, m: &LineMeasure) -> std::result::Result<(), String> {
    for (name, v) in [("magnitude", m.magnitude), ("limit", m.limit)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(format!(
                "`{field}.{name}` is {v}, not a finite number ≥ 0; {REBUILD}"
            ));
        }
    }
    Ok(())
}

/// Harmonics as a set: the order a list is given in does not move lines.
fn harmonic_set(h: &[u32]) -> Vec<u32> {
    let mut h = h.to_vec();
    h.sort_unstable();
    h.dedup();
    h
}

fn list(h: &[u32]) -> String {
    h.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
}

/// Every comb line of a plan as (hypothesis, order), in the flat order of line arrays:
/// exclusive lines ring, sun, planet, then shared lines ring, sun, planet.
fn plan_lines(plan: &Plan) -> impl Iterator<Item = (Fault, f64)> + '_ {
    let exclusive = plan
        .combs
        .iter()
        .flat_map(|c| c.lines.iter().map(move |l| (c.fault, l.order)));
    let shared = plan
        .combs
        .iter()
        .flat_map(|c| c.shared.iter().map(move |l| (c.fault, l.order)));
    exclusive.chain(shared)
}

/// The same plan for another bin spacing, with the harmonics as chosen for `plan`.
fn replan(plan: &Plan, resolution_hz: f64) -> Result<Plan> {
    plan.at_resolution(resolution_hz)
}

/// The reason of a baseline error without the "baseline FILE:" prefix its display adds.
fn reason_of(e: Error) -> String {
    match e {
        Error::Baseline { reason, .. } => reason,
        other => other.to_string(),
    }
}

/// Why `reference`'s alarms are the fixed levels, when learning was wanted. A saved baseline
/// with records enough but no `spread` is told so: counting its records would not explain it.
fn alarm_note(path: &Path, reference: &Reference) -> Option<String> {
    let (fixed, why) = alarms_for(&reference.plan, &reference.baseline);
    let why = why?;
    let records = reference.baseline.records;
    let why = if reference.baseline.spread.is_none()
        && records >= reference.plan.config.alarms.min_records
    {
        format!(
            "it holds no `spread` (each healthy record's scores against the others), so no \
             alarm levels are learnt from its {records} healthy records: the fixed levels \
             serve (alarm {}, envelope {}); rebuild it with `epicycle baseline build` to \
             learn them",
            fixed.alr[0], fixed.envelope[0]
        )
    } else {
        why
    };
    Some(format!("baseline {}: {why}", path.display()))
}

/// Checks that a baseline's plan serves records resolving `df` Hz (those of `input`): a
/// saved baseline's plan is fixed, and records coarser than it but fine enough to be served
/// need a baseline built for them.
pub fn check_resolution(plan: &Plan, df: f64, baseline: &Path, input: &Path) -> Result<()> {
    let usable = plan.nominal.carrier_hz / plan.config.speed.min_bins_per_order;
    if df > plan.resolution_hz * (1.0 + 1e-9) && df <= usable {
        return Err(Error::Baseline {
            file: baseline.to_path_buf(),
            reason: format!(
                "built for records resolving {:.5} Hz or finer; {} resolves {df:.5} Hz. \
                 Rebuild it with `epicycle baseline build --resolution {df:.5}`",
                plan.resolution_hz,
                input.display()
            ),
        });
    }
    Ok(())
}

/// Whether a baseline path names a saved baseline (JSON) rather than an archive.
pub fn is_saved(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

/// Measures a healthy archive into a baseline whose plan serves records resolving
/// `resolution_hz` or finer (the archive's own resolution when `None`).
pub fn measure(
    path: &Path,
    options: &SourceOptions,
    config: &DiagnosisConfig,
    backend: &dyn Backend,
    resolution_hz: Option<f64>,
) -> Result<(Reference, Source, Vec<Error>)> {
    let source = Source::open_to_read(path, options).map_err(|e| Error::Baseline {
        file: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let (mut plan, first) = plan_for_reading(config.clone(), &source, &[])?;
    if let Some(r) = resolution_hz {
        if !(r.is_finite() && r > 0.0) {
            return Err(Error::Baseline {
                file: path.to_path_buf(),
                reason: format!("--resolution {r} Hz is not a positive, finite bin spacing"),
            });
        }
        if r < plan.resolution_hz {
            return Err(Error::Baseline {
                file: path.to_path_buf(),
                reason: format!(
                    "--resolution {r} Hz is finer than its records resolve ({:.5} Hz)",
                    plan.resolution_hz
                ),
            });
        }
        plan = replan(&plan, r).map_err(|e| Error::Baseline {
            file: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    }
    let (baseline, failures) = build_baseline_from(&plan, backend, &source, first)?;
    Ok((Reference { plan, baseline }, source, failures))
}

/// Which baseline each input file is diagnosed against: `[[baseline]]` entries of a TOML file,
/// or `pattern,baseline` rows of a CSV file, tried in order; the first whose glob pattern
/// matches the input's path wins. A path is tried as given with `.` and doubled `/` dropped,
/// then relative to the working directory and absolute, so that `./fleet/t07`, `fleet//t07`
/// and `/srv/x/fleet/t07` all meet `fleet/t07/*`. Relative baseline paths are relative to the
/// map file.
#[derive(Clone, Debug, Default)]
pub struct BaselineMap {
    pub entries: Vec<MapEntry>,
    /// The map's file, for messages (None when parsed from text).
    pub path: Option<PathBuf>,
    /// Entries that can never match (an equal pattern, or a catch-all, earlier), each once.
    pub warnings: Vec<String>,
    /// Which entries `lookup` tries for a path, so that it need not try all of them.
    index: MapIndex,
}

/// The entries a path may match, found without trying every pattern: patterns without
/// wildcards by their text, others by one plain component (`*/t07/*` by `t07`) that any path
/// they match holds, the rest always tried. Rebuilt from `entries` when they are edited.
#[derive(Clone, Debug, Default)]
struct MapIndex {
    /// How many entries it was built for (`entries` is public and may be edited).
    built_for: usize,
    /// Pattern text without wildcards → the first such entry.
    exact: HashMap<String, usize>,
    /// A plain component of the pattern → the entries of that component, in order.
    by_component: HashMap<String, Vec<usize>>,
    /// Entries with neither (`*`, `**/*.h5`, classes `[...]`), in order.
    others: Vec<usize>,
}

impl MapIndex {
    fn new(entries: &[MapEntry]) -> Self {
        let mut index = MapIndex {
            built_for: entries.len(),
            ..MapIndex::default()
        };
        for (k, e) in entries.iter().enumerate() {
            let text = e.pattern.as_str();
            if !text.contains(['*', '?', '[']) {
                // Only characters: it matches exactly the path spelt as its text.
                index.exact.entry(text.to_string()).or_insert(k);
            } else if let Some(c) = plain_component(text) {
                index.by_component.entry(c.to_string()).or_default().push(k);
            } else {
                index.others.push(k);
            }
        }
        index
    }
}

/// The longest component of a glob pattern that any path it matches holds as a whole
/// component. A component without `*` or `?` is one: the `/` around it are literal (only `**`
/// takes the `/` after it, and `**/` ends at a component's start). Patterns with a class
/// (`[...]`, which may hold a `/`) have none.
fn plain_component(pattern: &str) -> Option<&str> {
    if pattern.contains('[') {
        return None;
    }
    pattern
        .split('/')
        .filter(|c| !c.is_empty() && !c.contains(['*', '?']))
        .max_by_key(|c| c.len())
}

#[derive(Clone, Debug)]
pub struct MapEntry {
    pub pattern: glob::Pattern,
    pub baseline: PathBuf,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    baseline: Vec<MapFileEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFileEntry {
    /// Glob pattern on the input path, e.g. "fleet/turbine-07/**".
    inputs: String,
    baseline: PathBuf,
}

/// The fields of one CSV line, trimmed: a field may be quoted (`"a,b"`, with `""` for a
/// quote inside), as spreadsheets write them.
fn csv_fields(line: &str) -> std::result::Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut chars = line.chars().peekable();
    loop {
        while chars.next_if(|c| *c == ' ' || *c == '\t').is_some() {}
        let mut field = String::new();
        if chars.next_if_eq(&'"').is_some() {
            loop {
                match chars.next() {
                    Some('"') if chars.next_if_eq(&'"').is_some() => field.push('"'),
                    Some('"') => break,
                    Some(c) => field.push(c),
                    None => return Err("a quoted field is not closed".into()),
                }
            }
            while chars.next_if(|c| *c == ' ' || *c == '\t').is_some() {}
            if !matches!(chars.peek(), None | Some(',')) {
                return Err("text after a quoted field".into());
            }
        } else {
            while let Some(c) = chars.next_if(|c| *c != ',') {
                field.push(c);
            }
            field.truncate(field.trim_end().len());
        }
        fields.push(field);
        if chars.next().is_none() {
            return Ok(fields);
        }
    }
}

impl BaselineMap {
    pub fn load(path: &Path) -> Result<Self> {
        let text = crate::error::read_text_file(path)?;
        let is_csv = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
        let dir = path.parent().unwrap_or(Path::new(""));
        let mut map =
            Self::parse(&text, is_csv, dir).map_err(|reason| Error::archive(path, reason))?;
        for w in &mut map.warnings {
            *w = format!("baseline map {}: {w}", path.display());
        }
        map.path = Some(path.to_path_buf());
        Ok(map)
    }

    /// Parses a map; `dir` anchors relative baseline paths.
    pub fn parse(text: &str, csv: bool, dir: &Path) -> std::result::Result<Self, String> {
        let rows: Vec<(String, PathBuf)> = if csv {
            let mut rows = Vec::new();
            for (i, line) in text.lines().enumerate() {
                let line = line.trim();
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                let fields = csv_fields(line).map_err(|e| format!("line {}: {e}", i + 1))?;
                let [pattern, baseline] = fields.as_slice() else {
                    return Err(format!(
                        "line {}: expected two fields `pattern,baseline`, found {}",
                        i + 1,
                        fields.len()
                    ));
                };
                let header = matches!(pattern.as_str(), "pattern" | "inputs");
                if rows.is_empty() && header && baseline == "baseline" {
                    continue;
                }
                if pattern.is_empty() || baseline.is_empty() {
                    return Err(format!(
                        "line {}: no {} (expected `pattern,baseline`)",
                        i + 1,
                        if pattern.is_empty() {
                            "pattern"
                        } else {
                            "baseline path"
                        }
                    ));
                }
                rows.push((pattern.clone(), PathBuf::from(baseline)));
            }
            rows
        } else {
            let file: MapFile = toml::from_str(text).map_err(|e| format!("invalid TOML: {e}"))?;
            let rows: Vec<(String, PathBuf)> = file
                .baseline
                .into_iter()
                .map(|e| (e.inputs, e.baseline))
                .collect();
            if let Some(k) = rows
                .iter()
                .position(|(p, b)| p.is_empty() || b.as_os_str().is_empty())
            {
                return Err(format!(
                    "entry {} of [[baseline]]: an empty `inputs` or `baseline`",
                    k + 1
                ));
            }
            rows
        };
        if rows.is_empty() {
            return Err("the baseline map has no entry".into());
        }
        // One pass: the patterns seen, and the first catch-all (scanning the earlier entries
        // for each was quadratic: seconds for 20 000 entries).
        let mut warnings = Vec::new();
        let mut seen = std::collections::HashSet::new();
        let mut catch_all: Option<&str> = None;
        for (k, (pattern, _)) in rows.iter().enumerate() {
            let why = if !seen.insert(pattern.as_str()) {
                Some("the same pattern comes earlier".to_string())
            } else {
                catch_all.map(|p| format!("`{p}` earlier matches every file"))
            };
            if let Some(why) = why {
                warnings.push(format!(
                    "entry {} (`{pattern}`) can never match: {why}",
                    k + 1
                ));
            }
            if catch_all.is_none() && pattern.chars().all(|c| c == '*' || c == '/') {
                catch_all = Some(pattern);
            }
        }
        let entries = rows
            .into_iter()
            .map(|(pattern, baseline)| {
                let pattern = glob::Pattern::new(&pattern)
                    .map_err(|e| format!("bad pattern `{pattern}`: {e}"))?;
                let baseline = if baseline.is_relative() {
                    dir.join(baseline)
                } else {
                    baseline
                };
                Ok(MapEntry { pattern, baseline })
            })
            .collect::<std::result::Result<Vec<MapEntry>, String>>()?;
        let index = MapIndex::new(&entries);
        Ok(BaselineMap {
            entries,
            path: None,
            warnings,
            index,
        })
    }

    /// The baseline for `input`, if an entry matches its path in one of its spellings
    /// ([`BaselineMap`]); the first entry in the map's order that matches wins.
    pub fn lookup(&self, input: &Path) -> Option<&Path> {
        // Glob patterns match text only: a name that is not UTF-8 matches none.
        let spellings: Vec<String> = path_spellings(input)
            .into_iter()
            .filter_map(|p| p.into_os_string().into_string().ok())
            .collect();
        let matches = |k: &usize| {
            let e = &self.entries[*k];
            spellings.iter().any(|p| e.pattern.matches(p))
        };
        if self.index.built_for != self.entries.len() {
            // Entries edited after parsing: the index no longer describes them.
            return (0..self.entries.len())
                .find(matches)
                .map(|k| self.entries[k].baseline.as_path());
        }
        self.candidates(&spellings)
            .iter()
            .find(|k| matches(k))
            .map(|&k| self.entries[k].baseline.as_path())
    }

    /// The entries any of `spellings` may match, in the map's order: every entry that can
    /// match is among them.
    fn candidates(&self, spellings: &[String]) -> Vec<usize> {
        let index = &self.index;
        let mut candidates: Vec<usize> = index.others.clone();
        for p in spellings {
            candidates.extend(index.exact.get(p.as_str()));
            for c in p.split('/') {
                if let Some(ks) = index.by_component.get(c) {
                    candidates.extend(ks);
                }
            }
        }
        candidates.sort_unstable();
        candidates.dedup();
        candidates
    }
}

/// `path` as given, without `.` components and doubled separators; then relative to the
/// working directory (when it lies below it) and absolute. Lexical only: links are not
/// followed, so a pattern sees the names the user gave.
fn path_spellings(path: &Path) -> Vec<PathBuf> {
    use std::path::Component;
    let clean: PathBuf = path
        .components()
        .filter(|c| !matches!(c, Component::CurDir))
        .collect();
    let mut out = vec![path.to_path_buf()];
    let mut add = |p: PathBuf| {
        // By text: `Path`'s equality would take `fleet//t07` for `fleet/t07`.
        if !p.as_os_str().is_empty() && !out.iter().any(|q| q.as_os_str() == p.as_os_str()) {
            out.push(p);
        }
    };
    add(clean.clone());
    if let Ok(cwd) = std::env::current_dir() {
        if clean.is_absolute() {
            if let Ok(rel) = clean.strip_prefix(&cwd) {
                add(rel.to_path_buf());
            }
        } else {
            add(cwd.join(&clean));
        }
    }
    out
}

/// How many baselines [`References`] keeps loaded besides the default one. A run lists its
/// inputs in path order, so one machine's files, and so its baseline, follow each other; a
/// baseline needed again once dropped is loaded (or measured) again, to the same reference.
/// Each one kept holds about 100-250 KB (its plans, lines and open archive).
pub const KEPT_BASELINES: usize = 8;

/// A baseline loaded or measured, kept while it is among the recently used.
// At most KEPT_BASELINES + 1 exist at once: the variants' sizes do not add up to anything.
#[allow(clippy::large_enum_variant)]
enum Loaded {
    Saved(Arc<Reference>),
    Archive {
        source: Source,
        /// The plan at the archive's own resolution (its harmonics chosen once).
        own_plan: Plan,
        /// The first chunk the own plan read, until the baseline is measured.
        first: Option<FirstChunk>,
        /// The references measured, by bin spacing (its bits).
        measured: Vec<(u64, Arc<Reference>)>,
    },
}

/// Builds, loads and caches the references of a run: one per baseline and bin spacing. Only
/// the default baseline and the [`KEPT_BASELINES`] last used stay loaded, so memory does not
/// grow with the baselines a map names; what cannot be used is remembered (a reason, small),
/// so it is tried once.
pub struct References<'a> {
    options: SourceOptions,
    config: DiagnosisConfig,
    backend: &'a dyn Backend,
    map: Option<BaselineMap>,
    default: Option<PathBuf>,
    /// Baselines loaded, most recently used first.
    loaded: VecDeque<(PathBuf, Loaded)>,
    /// How many besides the default stay in `loaded`.
    keep: usize,
    /// Baselines that cannot be used at all (not loaded, opened or planned), with the reason.
    failed: HashMap<PathBuf, String>,
    /// Measurements that failed, by baseline and bin spacing.
    failed_at: HashMap<(PathBuf, u64), String>,
    /// Archive baselines whose skipped records are in `skipped` already.
    reported: HashSet<PathBuf>,
    /// Baseline records that could not be used, reported once per baseline.
    pub skipped: Vec<Error>,
    /// What the user should know about the pairing of files and baselines, each once.
    pub notes: Vec<String>,
    /// The notes said, to keep each once without searching `notes`.
    noted: HashSet<String>,
    /// Bin spacing of each baseline's own records.
    baseline_resolution: HashMap<PathBuf, f64>,
}

impl<'a> References<'a> {
    pub fn new(
        options: SourceOptions,
        config: DiagnosisConfig,
        backend: &'a dyn Backend,
        map: Option<BaselineMap>,
        default: Option<PathBuf>,
    ) -> Self {
        References {
            options,
            config,
            backend,
            map,
            default,
            loaded: VecDeque::new(),
            keep: KEPT_BASELINES,
            failed: HashMap::new(),
            failed_at: HashMap::new(),
            reported: HashSet::new(),
            skipped: Vec::new(),
            notes: Vec::new(),
            noted: HashSet::new(),
            baseline_resolution: HashMap::new(),
        }
    }

    /// Keeps `n` baselines loaded besides the default (at least 1) instead of
    /// [`KEPT_BASELINES`].
    pub fn keeping(mut self, n: usize) -> Self {
        self.keep = n.max(1);
        self
    }

    /// Adds a note unless it was said already.
    pub fn note(&mut self, note: String) {
        if self.noted.insert(note.clone()) {
            self.notes.push(note);
        }
    }

    /// The baseline path a file maps to.
    pub fn baseline_path(&self, input: &Path) -> Result<PathBuf> {
        self.map
            .as_ref()
            .and_then(|m| m.lookup(input))
            .or(self.default.as_deref())
            .map(Path::to_path_buf)
            .ok_or_else(|| {
                let map = self
                    .map
                    .as_ref()
                    .and_then(|m| m.path.as_ref())
                    .map_or(String::new(), |p| format!(" {}", p.display()));
                Error::archive(
                    input,
                    format!(
                        "no baseline: no entry of the baseline map{map} matches this path \
                         (tried as given, relative to the working directory and absolute) and \
                         no --baseline was given"
                    ),
                )
            })
    }

    /// Loads or measures the default baseline now, so that a baseline nothing can be
    /// diagnosed against stops the run before any file is read. Returns its reference at its
    /// own resolution: the same whichever files are in the run.
    pub fn check_default(&mut self) -> Result<Arc<Reference>> {
        let Some(path) = self.default.clone() else {
            return Err(Error::parameter(
                "baseline",
                "no baseline given: pass --baseline or --baseline-map",
            ));
        };
        let reference = if is_saved(&path) {
            self.saved_reference(&path)
        } else {
            self.measured_for(&path, 0.0)
        };
        reference.map_err(|reason| Error::Baseline { file: path, reason })
    }

    /// The plan and baseline to diagnose `source` with. A baseline that cannot be used fails
    /// every file that maps to it, with the same reason, and is tried only once.
    pub fn for_source(&mut self, source: &Source) -> Result<Arc<Reference>> {
        let path = self.baseline_path(source.path())?;
        let reference = if is_saved(&path) {
            self.saved_reference(&path)
        } else {
            self.measured_for(&path, source.resolution_hz())
        };
        let reference = reference.map_err(|reason| Error::Baseline {
            file: path.clone(),
            reason,
        })?;
        // Named by the input, which is what is wrong for this run.
        check_same_gearbox(&reference.baseline.gearbox, &source.gearbox, &path)
            .map_err(|e| Error::archive(source.path(), e.to_string()))?;
        let df = source.resolution_hz();
        check_resolution(&reference.plan, df, &path, source.path())?;
        if let Some(&own) = self.baseline_resolution.get(&path) {
            if (df - own).abs() > 0.01 * own {
                self.note(format!(
                    "{} resolves {df:.5} Hz and its baseline {} was measured on records \
                     resolving {own:.5} Hz: lines near the noise floor compare less well across \
                     resolutions, and healthy records may read higher ALRs; a baseline of \
                     records of the same length is better",
                    source.path().display(),
                    path.display()
                ));
            }
        }
        Ok(reference)
    }

    /// Says once per baseline why its alarms are the fixed levels, when they could not be
    /// learnt.
    fn note_alarms(&mut self, path: &Path, reference: &Reference) {
        if let Some(note) = alarm_note(path, reference) {
            self.note(note);
        }
    }

    /// Takes a loaded baseline out of `loaded`, to be put back with [`References::put`].
    fn take(&mut self, path: &Path) -> Option<Loaded> {
        let i = self.loaded.iter().position(|(p, _)| p == path)?;
        self.loaded.remove(i).map(|(_, l)| l)
    }

    /// Puts a baseline first in `loaded` and drops the least recently used beyond `keep`
    /// (never the default: files the map does not name use it throughout the run).
    fn put(&mut self, path: PathBuf, loaded: Loaded) {
        self.loaded.push_front((path, loaded));
        let default = self.default.as_deref();
        let others = self
            .loaded
            .iter()
            .filter(|(p, _)| Some(p.as_path()) != default)
            .count();
        if others > self.keep {
            if let Some(i) = self
                .loaded
                .iter()
                .rposition(|(p, _)| Some(p.as_path()) != default)
            {
                if let Some((_, Loaded::Archive { source, .. })) = self.loaded.remove(i) {
                    source.release_worker();
                }
            }
        }
    }

    fn saved_reference(&mut self, path: &Path) -> std::result::Result<Arc<Reference>, String> {
        if let Some(reason) = self.failed.get(path) {
            return Err(reason.clone());
        }
        let reference = match self.take(path) {
            Some(Loaded::Saved(r)) => r,
            _ => {
                let result = SavedBaseline::load(path).and_then(|s| {
                    self.baseline_resolution.insert(
                        path.to_path_buf(),
                        s.sample_rate_hz / s.n_samples.max(1) as f64,
                    );
                    s.reference(path, &self.config)
                });
                match result {
                    Ok(r) => {
                        let r = Arc::new(r);
                        self.note_alarms(path, &r);
                        r
                    }
                    Err(e) => {
                        let reason = reason_of(e);
                        self.failed.insert(path.to_path_buf(), reason.clone());
                        return Err(reason);
                    }
                }
            }
        };
        self.put(path.to_path_buf(), Loaded::Saved(reference.clone()));
        Ok(reference)
    }

    /// Opens an archive baseline and plans it at its own resolution.
    fn open_archive(&mut self, path: &Path) -> std::result::Result<Loaded, String> {
        // Its records are read next, for the plan and the baseline.
        let source = Source::open_to_read(path, &self.options).map_err(|e| e.to_string())?;
        if let Some(note) = source.gearbox_note() {
            self.note(note);
        }
        self.baseline_resolution
            .insert(path.to_path_buf(), source.resolution_hz());
        match plan_for_reading(self.config.clone(), &source, &[]) {
            Ok((own_plan, first)) => Ok(Loaded::Archive {
                source,
                own_plan,
                first,
                measured: Vec::new(),
            }),
            Err(e) => {
                source.release_worker();
                Err(reason_of(e))
            }
        }
    }

    fn measured_for(
        &mut self,
        path: &Path,
        test_resolution_hz: f64,
    ) -> std::result::Result<Arc<Reference>, String> {
        if let Some(reason) = self.failed.get(path) {
            return Err(reason.clone());
        }
        let mut loaded = match self.take(path) {
            Some(l @ Loaded::Archive { .. }) => l,
            _ => match self.open_archive(path) {
                Ok(l) => l,
                Err(reason) => {
                    self.failed.insert(path.to_path_buf(), reason.clone());
                    return Err(reason);
                }
            },
        };
        let Loaded::Archive {
            source,
            own_plan,
            first,
            measured,
        } = &mut loaded
        else {
            return Err("not an archive baseline".into());
        };
        // The plan depends on the baseline and this file's bin spacing alone; files too coarse
        // for the carrier sidebands get the baseline's plan and fail record by record.
        let usable = own_plan.nominal.carrier_hz / own_plan.config.speed.min_bins_per_order;
        let resolution = if test_resolution_hz <= usable {
            test_resolution_hz.max(own_plan.resolution_hz)
        } else {
            own_plan.resolution_hz
        };
        let bits = resolution.to_bits();
        let key = (path.to_path_buf(), bits);
        let result = if let Some((_, r)) = measured.iter().find(|(b, _)| *b == bits) {
            Ok(r.clone())
        } else if let Some(reason) = self.failed_at.get(&key) {
            Err(reason.clone())
        } else {
            let result = replan(own_plan, resolution)
                .map_err(|e| Error::Baseline {
                    file: path.to_path_buf(),
                    reason: e.to_string(),
                })
                .and_then(|plan| {
                    let (baseline, failures) =
                        build_baseline_from(&plan, self.backend, source, first.take())?;
                    Ok((Reference { plan, baseline }, failures))
                });
            // Every record was read (or the baseline failed): no worker waits on this archive.
            source.release_worker();
            match result {
                Ok((reference, failures)) => {
                    // Skipped records are the same under every plan: report them once.
                    if self.reported.insert(path.to_path_buf()) {
                        self.skipped.extend(failures);
                    }
                    let reference = Arc::new(reference);
                    self.note_alarms(path, &reference);
                    measured.push((bits, reference.clone()));
                    Ok(reference)
                }
                Err(e) => {
                    let reason = reason_of(e);
                    self.failed_at.insert(key, reason.clone());
                    Err(reason)
                }
            }
        };
        self.put(path.to_path_buf(), loaded);
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_parses_toml_and_csv_and_matches_in_order() {
        let dir = Path::new("/maps");
        let toml = r#"
            [[baseline]]
            inputs = "fleet/turbine-07/**"
            baseline = "t07.json"
            [[baseline]]
            inputs = "*"
            baseline = "/abs/any.h5"
        "#;
        let map = BaselineMap::parse(toml, false, dir).unwrap();
        assert_eq!(
            map.lookup(Path::new("fleet/turbine-07/2026/a.h5")),
            Some(Path::new("/maps/t07.json"))
        );
        assert_eq!(
            map.lookup(Path::new("fleet/turbine-08/a.h5")),
            Some(Path::new("/abs/any.h5"))
        );
        let csv = "inputs,baseline\n# comment\nsite-a/*.h5, a.h5\n";
        let map = BaselineMap::parse(csv, true, dir).unwrap();
        assert_eq!(
            map.lookup(Path::new("site-a/x.h5")),
            Some(Path::new("/maps/a.h5"))
        );
        assert_eq!(map.lookup(Path::new("site-b/x.h5")), None);
    }

    /// `./fleet/t07`, `fleet//t07` and the absolute path meet `fleet/t07/*` as `fleet/t07` does
    /// (they were "no baseline" error rows); an empty field, and entries that can never match,
    /// are told.
    #[test]
    fn map_patterns_meet_every_spelling_of_a_path() {
        let dir = Path::new("/maps");
        let map = BaselineMap::parse("fleet/t07/*,t07.json\n", true, dir).unwrap();
        let cwd = std::env::current_dir().unwrap();
        let want = Some(Path::new("/maps/t07.json"));
        for p in [
            PathBuf::from("fleet/t07/a.h5"),
            PathBuf::from("./fleet/t07/a.h5"),
            PathBuf::from("fleet//t07/./a.h5"),
            cwd.join("fleet/t07/a.h5"),
        ] {
            assert_eq!(map.lookup(&p), want, "{}", p.display());
        }
        assert_eq!(map.lookup(Path::new("fleet/t08/a.h5")), None);
        assert!(map.warnings.is_empty());
        let err = BaselineMap::parse("fleet/t07/*,\n", true, dir).unwrap_err();
        assert!(err.contains("line 1: no baseline path"), "{err}");
        let err = BaselineMap::parse(
            "[[baseline]]\ninputs = \"\"\nbaseline = \"b.h5\"\n",
            false,
            dir,
        )
        .unwrap_err();
        assert!(err.contains("empty `inputs`"), "{err}");
        let map = BaselineMap::parse(
            "a/*,a.json\n*,any.json\nb/*,b.json\na/*,c.json\n",
            true,
            dir,
        )
        .unwrap();
        assert_eq!(map.warnings.len(), 2, "{:?}", map.warnings);
        assert!(map.warnings[0].contains("entry 3") && map.warnings[0].contains("`*` earlier"));
        assert!(map.warnings[1].contains("entry 4") && map.warnings[1].contains("same pattern"));
    }

    /// `lookup` as it was: every entry tried in order.
    fn lookup_by_scan<'m>(map: &'m BaselineMap, input: &Path) -> Option<&'m Path> {
        let spellings = path_spellings(input);
        map.entries
            .iter()
            .find(|e| spellings.iter().any(|p| e.pattern.matches_path(p)))
            .map(|e| e.baseline.as_path())
    }

    /// The index finds what trying every entry found: the first entry in the map's order,
    /// whether exact paths, patterns indexed by a component or others come first.
    #[test]
    fn lookup_keeps_the_first_match_whatever_the_kinds_of_entries() {
        let cwd = std::env::current_dir().unwrap();
        let abs = cwd.join("fleet/t07/a.h5");
        let abs = abs.to_str().unwrap();
        let entries = [
            "fleet/t07/a.h5".to_string(),
            "fleet/t07/*".into(),
            "*/t07/*".into(),
            "**/a.h5".into(),
            "fleet/**/a.h5".into(),
            "fleet/t0[0-9]/a.h5".into(),
            "*".into(),
            "fleet/t07/b.h5".into(),
            "fleet/t0?/a.h5".into(),
            "t07".into(),
            abs.to_string(),
            "fleet/*7/a.h5".into(),
            "fleet/t07/a.h5/*".into(),
        ];
        let inputs = [
            PathBuf::from("fleet/t07/a.h5"),
            PathBuf::from("./fleet/t07/a.h5"),
            PathBuf::from("fleet//t07/a.h5"),
            PathBuf::from(abs),
            PathBuf::from("fleet/t07/b.h5"),
            PathBuf::from("fleet/t08/a.h5"),
            PathBuf::from("other/t07/c.h5"),
            PathBuf::from("fleet/x/y/a.h5"),
            PathBuf::from("t07"),
            PathBuf::from("a.h5"),
        ];
        let n = entries.len();
        // Each entry first, then the others in order and in reverse; and each pair swapped.
        let mut orders: Vec<Vec<usize>> = Vec::new();
        for first in 0..n {
            let rest = (0..n).filter(|&k| k != first);
            orders.push(std::iter::once(first).chain(rest.clone()).collect());
            orders.push(std::iter::once(first).chain(rest.rev()).collect());
        }
        for (a, b) in (0..n).flat_map(|a| (a + 1..n).map(move |b| (a, b))) {
            orders.push(vec![a, b]);
            orders.push(vec![b, a]);
        }
        for order in &orders {
            let csv: String = order
                .iter()
                .map(|&k| format!("{},b{k}.json\n", entries[k]))
                .collect();
            let map = BaselineMap::parse(&csv, true, Path::new("/maps")).unwrap();
            for input in &inputs {
                assert_eq!(
                    map.lookup(input),
                    lookup_by_scan(&map, input),
                    "{} in {order:?}",
                    input.display()
                );
            }
        }
        // An exact path after a pattern that matches it loses, and wins before it.
        let map = BaselineMap::parse("fleet/*,p.json\nfleet/a.h5,e.json\n", true, Path::new("/m"));
        assert_eq!(
            map.unwrap().lookup(Path::new("fleet/a.h5")),
            Some(Path::new("/m/p.json"))
        );
        let map = BaselineMap::parse("fleet/a.h5,e.json\nfleet/*,p.json\n", true, Path::new("/m"));
        let map = map.unwrap();
        assert_eq!(
            map.lookup(Path::new("./fleet/a.h5")),
            Some(Path::new("/m/e.json"))
        );
        assert_eq!(
            map.lookup(Path::new("fleet/b.h5")),
            Some(Path::new("/m/p.json"))
        );
    }

    /// A map of one entry per machine tries a few entries per file, not all of them (it
    /// tried all 20 000: 23 ms a file); the warnings are found in one pass.
    #[test]
    fn a_large_map_tries_only_the_entries_a_path_may_match() {
        let mut csv: String = (0..20_000)
            .map(|i| format!("*/machine{i:05}/*,m{i}.json\nfleet/exact{i:05}.h5,e{i}.json\n"))
            .collect();
        csv.push_str("*/machine00042/*,again.json\n*,all.json\nlast/*,last.json\n");
        let map = BaselineMap::parse(&csv, true, Path::new("/m")).unwrap();
        let input = Path::new("fleet/machine00042/2026/a.h5");
        assert_eq!(map.lookup(input), Some(Path::new("/m/m42.json")));
        assert!(
            map.candidates(&["fleet/machine00042/2026/a.h5".into()])
                .len()
                <= 3
        );
        assert_eq!(
            map.lookup(Path::new("fleet/exact19999.h5")),
            Some(Path::new("/m/e19999.json"))
        );
        assert_eq!(
            map.lookup(Path::new("last/x.h5")),
            Some(Path::new("/m/all.json"))
        );
        assert_eq!(map.warnings.len(), 2, "{:?}", map.warnings);
        assert!(map.warnings[0].contains(
            "entry 40001 (`*/machine00042/*`) can never match: the same pattern comes earlier"
        ));
        assert!(map.warnings[1]
            .contains("entry 40003 (`last/*`) can never match: `*` earlier matches every file"));
    }

    /// A repeated catch-all is said to repeat itself; a later entry names the first one.
    #[test]
    fn shadowed_entries_name_the_first_catch_all() {
        let map = BaselineMap::parse(
            "*,a.json\n**,b.json\n*,c.json\nx/*,d.json\n",
            true,
            Path::new(""),
        );
        let w = map.unwrap().warnings;
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(
            w[0].starts_with("entry 2 (`**`) can never match: `*` earlier"),
            "{w:?}"
        );
        assert!(
            w[1].starts_with("entry 3 (`*`) can never match: the same pattern"),
            "{w:?}"
        );
        assert!(
            w[2].starts_with("entry 4 (`x/*`) can never match: `*` earlier"),
            "{w:?}"
        );
    }

    /// Only a few baselines stay loaded: one needed again after it was dropped is measured
    /// again, to the same reference, its skipped records not reported twice; one that cannot
    /// be used is tried once, and fails every file with the same reason.
    #[test]
    fn dropped_baselines_come_back_the_same() {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-box");
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        for sub in ["a", "b", "c"] {
            std::fs::create_dir(root.join(sub)).unwrap();
            std::fs::copy(data.join("fleet.h5"), root.join(sub).join("x.h5")).unwrap();
        }
        std::fs::copy(data.join("baseline.h5"), root.join("base-a.h5")).unwrap();
        std::fs::copy(data.join("baseline.h5"), root.join("base-b.h5")).unwrap();
        let csv = "*/a/*,base-a.h5\n*/b/*,base-b.h5\n*/c/*,missing.h5\n";
        let map = BaselineMap::parse(csv, true, root).unwrap();
        let options = SourceOptions::default();
        let backend = crate::backend::cpu::CpuBackend;
        let mut refs = References::new(
            options.clone(),
            DiagnosisConfig::default(),
            &backend,
            Some(map),
            None,
        )
        .keeping(1);
        let open =
            |sub: &str| Source::open_to_read(&root.join(sub).join("x.h5"), &options).unwrap();
        let first = refs.for_source(&open("a")).unwrap();
        let b = refs.for_source(&open("b")).unwrap();
        assert_eq!(refs.loaded.len(), 1);
        let again = refs.for_source(&open("a")).unwrap();
        assert!(!Arc::ptr_eq(&first, &again), "measured again");
        assert_eq!(again.baseline.lines, first.baseline.lines);
        assert_eq!(again.baseline.envelope, first.baseline.envelope);
        assert_eq!(again.plan.harmonic_choice, first.plan.harmonic_choice);
        assert_eq!(again.plan.combs, first.plan.combs);
        assert_eq!(b.baseline.lines, first.baseline.lines);
        assert!(refs.skipped.is_empty());
        let e1 = refs.for_source(&open("c")).unwrap_err().to_string();
        let e2 = refs.for_source(&open("c")).unwrap_err().to_string();
        assert_eq!(e1, e2);
        assert!(e1.contains("missing.h5"), "{e1}");
        assert_eq!(refs.failed.len(), 1);
        assert_eq!(refs.loaded.len(), 1);
    }

    #[test]
    fn map_rejects_bad_files() {
        let dir = Path::new("");
        assert!(BaselineMap::parse("", false, dir).is_err());
        assert!(BaselineMap::parse("[[baseline]]\ninputs = \"a\"\n", false, dir).is_err());
        assert!(BaselineMap::parse("no comma here\n", true, dir).is_err());
        let err = BaselineMap::parse("[*,x.h5\n", true, dir).unwrap_err();
        assert!(err.contains("bad pattern"), "{err}");
        // The header the help names is a header, not an entry matching files named `pattern`.
        let err = BaselineMap::parse("pattern,baseline\n", true, dir).unwrap_err();
        assert!(err.contains("no entry"), "{err}");
        let err = BaselineMap::parse("a.h5,b.h5,c.h5\n", true, dir).unwrap_err();
        assert!(
            err.contains("line 1: expected two fields") && err.contains("found 3"),
            "{err}"
        );
        let err = BaselineMap::parse("\"a.h5,b.h5\n", true, dir).unwrap_err();
        assert!(err.contains("not closed"), "{err}");
    }

    /// Quoted fields, as spreadsheets write them, with a comma or a quote inside.
    #[test]
    fn csv_maps_take_quoted_fields() {
        let csv = "pattern,baseline\n\"site-a/*.h5\" , \"base, \"\"a\"\".h5\"\n";
        let map = BaselineMap::parse(csv, true, Path::new("/maps")).unwrap();
        assert_eq!(
            map.lookup(Path::new("site-a/x.h5")),
            Some(Path::new("/maps/base, \"a\".h5"))
        );
        assert_eq!(csv_fields(" a ,b,  ").unwrap(), ["a", "b", ""]);
        assert!(csv_fields("\"a\" x,b").is_err());
    }

    /// A line measured as NaN was written as null, and the file then failed to load.
    #[test]
    fn a_baseline_that_would_not_load_again_is_not_saved() {
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let plan = Plan::new(gearbox, DiagnosisConfig::default(), 913.0, 0.2).unwrap();
        let mut lines = vec![
            LineMeasure {
                magnitude: 0.5,
                limit: 0.1,
                half_width: 2,
            };
            plan.n_lines()
        ];
        lines[7].magnitude = f64::NAN;
        let reference = Reference {
            baseline: Baseline {
                lines,
                envelope: Vec::new(),
                records: 4,
                gearbox: GearboxSpec::paper_simulation(),
                source: "baseline.h5".into(),
                spread: None,
            },
            plan,
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("saved.json");
        let err = SavedBaseline::new(&reference, 12_000.0, 1 << 16)
            .save(&path)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a number"), "{err}");
        assert!(!path.exists());
    }

    #[test]
    fn saved_baseline_round_trips_and_rebuilds_its_plan() {
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let plan = Plan::new(gearbox, DiagnosisConfig::default(), 913.0, 0.2).unwrap();
        let lines: Vec<LineMeasure> = (0..plan.n_lines())
            .map(|i| LineMeasure {
                magnitude: if i % 3 == 0 {
                    0.0
                } else {
                    0.1 + i as f64 / 7.0
                },
                limit: 0.05 + i as f64 / 1000.0,
                half_width: 2 + (i % 5) as u32,
            })
            .collect();
        let reference = Reference {
            baseline: Baseline {
                lines: lines.clone(),
                envelope: Vec::new(),
                records: 4,
                gearbox: GearboxSpec::paper_simulation(),
                source: "baseline.h5".into(),
                spread: None,
            },
            plan,
        };
        let saved = SavedBaseline::new(&reference, 12_000.0, 1 << 16);
        let path = Path::new("saved.json");
        let back: SavedBaseline = serde_json::from_str(&saved.to_json()).unwrap();
        assert_eq!(back, saved);
        let mut config = DiagnosisConfig::default();
        config.thresholds.severe = 2.0;
        let rebuilt = back.reference(path, &config).unwrap();
        assert_eq!(rebuilt.baseline.lines, lines);
        assert_eq!(rebuilt.plan.combs, reference.plan.combs);
        assert_eq!(rebuilt.plan.config.thresholds.severe, 2.0);

        // Lines that no longer match the plan are refused, not silently misaligned.
        let mut shifted = saved.clone();
        shifted.lines[0].order += 0.5;
        let err = shifted.reference(path, &config).unwrap_err().to_string();
        assert!(err.contains("do not match"), "{err}");
        // Equal counts: the message names the line that differs, not two equal counts.
        assert!(err.contains("`lines[0]` is the"), "{err}");
        let mut fewer = saved.clone();
        fewer.lines.pop();
        assert!(fewer.reference(path, &config).is_err());
    }

    #[test]
    fn load_names_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.json");
        for (text, expect) in [
            ("{", "invalid JSON"),
            ("{\"a\": 1}", "not a saved baseline"),
            (
                "{\"format\": \"epicycle-baseline\", \"version\": 99}",
                "version 99",
            ),
            (
                "{\"format\": \"epicycle-baseline\", \"version\": 1}",
                "malformed",
            ),
        ] {
            std::fs::write(&p, text).unwrap();
            let err = SavedBaseline::load(&p).unwrap_err().to_string();
            assert!(err.contains(expect), "{text}: {err}");
        }
    }

    /// A saved baseline as `baseline build` writes one, with envelope lines, a harmonic
    /// choice and a healthy spread of 4 records.
    fn full_saved() -> SavedBaseline {
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let mut plan = Plan::new(gearbox, DiagnosisConfig::default(), 913.0, 0.2).unwrap();
        assert_eq!(plan.harmonics(), [1, 2, 3]);
        plan.set_harmonic_choice(HarmonicChoice {
            harmonics: vec![1, 2, 3],
            seen: vec![(1, 1.0, 50.0), (2, 0.5, 45.0), (3, 0.2, 30.0)],
            window_floor: None,
        });
        let measure = |i: usize| LineMeasure {
            magnitude: 0.1 + i as f64 / 7.0,
            limit: 0.05,
            half_width: 2,
        };
        let n_envelope = plan.envelope.n_lines();
        assert!(n_envelope > 0);
        let reference = Reference {
            baseline: Baseline {
                lines: (0..plan.n_lines()).map(measure).collect(),
                envelope: (0..n_envelope).map(measure).collect(),
                records: 4,
                gearbox: GearboxSpec::paper_simulation(),
                source: "baseline.h5".into(),
                spread: Some(HealthySpread {
                    alr: [vec![Some(0.05); 4], vec![None; 4], vec![Some(0.1); 4]],
                    envelope: [vec![Some(0.1); 4], vec![None; 4], vec![Some(0.2); 4]],
                    alr_lines: [vec![3; 4], vec![0; 4], vec![5; 4]],
                }),
            },
            plan,
        };
        SavedBaseline::new(&reference, 12_000.0, 1 << 16)
    }

    /// One damage done to a saved baseline or its spread.
    type Edit<T> = fn(&mut T);

    fn refusal(saved: &SavedBaseline) -> String {
        let config = DiagnosisConfig::default();
        match saved.reference(Path::new("b.json"), &config) {
            Ok(_) => panic!("accepted"),
            Err(e) => e.to_string(),
        }
    }

    /// A wrong number of envelope lines would switch the envelope witness off unseen.
    #[test]
    fn saved_envelope_lines_must_match_the_plan() {
        let saved = full_saved();
        let config = DiagnosisConfig::default();
        let kept = saved.reference(Path::new("b.json"), &config).unwrap();
        assert_eq!(kept.baseline.envelope, saved.envelope);
        let mut short = saved.clone();
        let n = short.envelope.len();
        short.envelope.pop();
        let err = refusal(&short);
        assert!(
            err.contains(&format!(
                "its {} `envelope` lines do not match the {n} envelope lines",
                n - 1
            )),
            "{err}"
        );
        assert!(err.starts_with("baseline b.json: "), "{err}");
        let mut negative = saved.clone();
        negative.envelope[2].limit = -1.0;
        let err = refusal(&negative);
        assert!(err.contains("`envelope[2].limit` is -1"), "{err}");
        // Files written before the envelope witness hold none: they diagnose on the ALR alone.
        let mut old = saved.clone();
        old.envelope.clear();
        let r = old.reference(Path::new("b.json"), &config).unwrap();
        assert!(r.baseline.envelope.is_empty());
    }

    /// Spread scores are ALRs (never negative), one per healthy record and hypothesis.
    #[test]
    fn saved_spread_is_checked_by_field() {
        let saved = full_saved();
        let cases: [(Edit<HealthySpread>, &str); 6] = [
            (
                |s| s.alr[0][0] = Some(-5.0),
                "`spread.alr[0][0]` is -5, not a finite",
            ),
            (
                |s| s.envelope[2][3] = Some(f64::INFINITY),
                "`spread.envelope[2][3]` is inf",
            ),
            (
                |s| s.alr[2][1] = Some(f64::NAN),
                "`spread.alr[2][1]` is NaN",
            ),
            (
                |s| {
                    s.alr[1].pop();
                },
                "`spread.alr[1]` (sun) holds 3 scores for its 4 healthy records",
            ),
            (
                |s| s.envelope[0].push(Some(0.1)),
                "`spread.envelope[0]` (ring) holds 5 scores",
            ),
            (
                |s| {
                    s.alr_lines[2].pop();
                },
                "`spread.alr_lines[2]` (planet) holds 3 line counts",
            ),
        ];
        for (edit, expect) in cases {
            let mut bad = saved.clone();
            edit(bad.spread.as_mut().unwrap());
            let err = refusal(&bad);
            assert!(err.contains(expect), "{expect}: {err}");
        }
        // Files saved before the line counts were kept hold none.
        let mut old = saved.clone();
        old.spread.as_mut().unwrap().alr_lines = Default::default();
        let config = DiagnosisConfig::default();
        assert!(old.reference(Path::new("b.json"), &config).is_ok());
    }

    /// Without a spread the note says it is missing, not that 4 records are fewer than 3.
    #[test]
    fn a_missing_spread_is_named_as_missing() {
        let config = DiagnosisConfig::default();
        let path = Path::new("b.json");
        let saved = full_saved();
        let learnt = saved.reference(path, &config).unwrap();
        assert_eq!(alarm_note(path, &learnt), None);
        let mut missing = saved.clone();
        missing.spread = None;
        let r = missing.reference(path, &config).unwrap();
        let note = alarm_note(path, &r).unwrap();
        assert!(
            note.starts_with("baseline b.json: it holds no `spread`")
                && note.contains("its 4 healthy records: the fixed levels serve"),
            "{note}"
        );
        assert!(!note.contains("fewer than"), "{note}");
        // Too few records is still said as such.
        let mut two = missing.clone();
        two.records = 2;
        let r = two.reference(path, &config).unwrap();
        let note = alarm_note(path, &r).unwrap();
        assert!(
            note.contains("2 healthy records, fewer than the 3"),
            "{note}"
        );
    }

    #[test]
    fn saved_record_fields_and_harmonics_are_checked_by_name() {
        let saved = full_saved();
        let cases: [(Edit<SavedBaseline>, &str); 8] = [
            (
                |s| s.sample_rate_hz = -12_000.0,
                "`sample_rate_hz` is -12000, not a positive sample rate",
            ),
            (|s| s.sample_rate_hz = f64::NAN, "`sample_rate_hz` is NaN"),
            (|s| s.n_samples = 0, "`n_samples` is 0"),
            (
                |s| s.lines[0].measure.limit = -1.0,
                "`lines[0].limit` is -1",
            ),
            (
                |s| s.lines[4].measure.magnitude = f64::INFINITY,
                "`lines[4].magnitude` is inf",
            ),
            (
                |s| s.harmonic_choice.as_mut().unwrap().harmonics = vec![1, 2, 99],
                "`harmonic_choice.harmonics` [1, 2, 99] are not the mesh harmonics its lines \
                 were measured at (`config.model.mesh_harmonics` [1, 2, 3])",
            ),
            (
                |s| s.harmonic_choice.as_mut().unwrap().harmonics = vec![0, 1, 2],
                "`harmonic_choice.harmonics` is [0, 1, 2]",
            ),
            (
                |s| s.harmonic_choice.as_mut().unwrap().harmonics = vec![],
                "`harmonic_choice.harmonics` is []",
            ),
        ];
        for (edit, expect) in cases {
            let mut bad = saved.clone();
            edit(&mut bad);
            let err = refusal(&bad);
            assert!(err.contains(expect), "{expect}: {err}");
        }
        // The same count of lines with one moved names the line, not two equal counts.
        let mut moved = saved.clone();
        moved.nominal_rpm *= 2.0;
        let err = refusal(&moved);
        assert!(
            err.contains("its lines do not match") && err.contains("`lines["),
            "{err}"
        );
    }

    /// A saved baseline cannot measure its lines again at other harmonics: asking for them
    /// is an error that says what to do, `auto` keeps the saved ones.
    #[test]
    fn explicit_harmonics_must_be_the_saved_ones() {
        let saved = full_saved();
        let path = Path::new("b.json");
        let mut config = DiagnosisConfig::default();
        config.harmonics.choose = HarmonicsMode::Fixed;
        config.model.mesh_harmonics = vec![1, 2];
        let err = saved.reference(path, &config).unwrap_err().to_string();
        assert!(
            err.contains("mesh harmonics 1, 2 were asked for, but its lines were measured at harmonics 1, 2, 3")
                && err.contains("rebuild it from its archive baseline.h5")
                && err.contains("`[model] mesh_harmonics = [1, 2]`")
                && err.contains("or give that archive as --baseline"),
            "{err}"
        );
        // The saved harmonics, in any order, serve.
        config.model.mesh_harmonics = vec![3, 1, 2];
        let r = saved.reference(path, &config).unwrap();
        assert_eq!(r.plan.harmonics(), [1, 2, 3]);
        // `auto` takes the saved harmonics whatever the list says.
        config.harmonics.choose = HarmonicsMode::Auto;
        config.model.mesh_harmonics = vec![7];
        let r = saved.reference(path, &config).unwrap();
        assert_eq!(r.plan.harmonics(), [1, 2, 3]);
    }
}
