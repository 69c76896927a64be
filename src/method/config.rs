//! The TOML file that describes a user's gearbox and, optionally, tunes the diagnosis:
//!
//! ```toml
//! [gearbox]
//! ring_teeth = 100
//! sun_teeth = 28
//! planet_teeth = 36
//! planets = 4
//! # planet_angles_deg = [0, 90, 180, 270]
//!
//! [thresholds]          # optional; written by calibration
//! alarm = 0.2           # a fixed alarm level; without it the alarms are learnt from the
//!                       # baseline's healthy spread (`[alarms]`, `method::alarm`)
//! moderate = 0.34
//! severe = 1.09
//!
//! [thresholds.sun]      # optional per-location grades (calibrate writes one per location)
//! moderate = 0.30
//! severe = 0.62
//! ```
//!
//! Sections `[model]`, `[comb]`, `[speed]`, `[harmonics]`, `[envelope]`, `[alarms]` and
//! `[screen]` take the fields of `ModelConfig`, `CombConfig`, `SpeedConfig`, `HarmonicsConfig`,
//! `EnvelopeConfig`, `AlarmConfig` and `ScreenConfig`.
//! `[harmonics] choose = "fixed"` makes the combs use `[model] mesh_harmonics` instead of the
//! harmonics chosen from the baseline.

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::error::{Error, Result};
use crate::method::geometry::GearboxSpec;
use crate::method::plan::DiagnosisConfig;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ConfigFile {
    pub gearbox: Option<GearboxSpec>,
    #[serde(flatten)]
    pub diagnosis: DiagnosisConfig,
}

impl ConfigFile {
    pub fn load(path: &Path) -> Result<Self> {
        let text = crate::error::read_text_file(path)?;
        Self::parse(&text).map_err(|reason| Error::archive(path, reason))
    }

    pub fn parse(text: &str) -> std::result::Result<Self, String> {
        // Each part straight from the text, not through `flatten`, which buffers the values
        // and loses their spans: errors then point at line 1 without naming the key.
        let gearbox: GearboxOnly = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        let mut diagnosis: DiagnosisConfig =
            toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        // As `--harmonics` takes them: ascending, each once. A repeated harmonic would count
        // its lines twice in every mean over the comb.
        let harmonics = &mut diagnosis.model.mesh_harmonics;
        harmonics.sort_unstable();
        harmonics.dedup();
        // The geometry is checked here, where the file is known: later the error would be
        // reported against whatever file the plan is built for (a baseline, the records).
        if let Some(spec) = &gearbox.gearbox {
            crate::method::geometry::Gearbox::new(spec.clone()).map_err(|e| match e {
                Error::Geometry { reason } => format!("[gearbox]: {reason}"),
                e => format!("[gearbox]: {e}"),
            })?;
        }
        let mut file = ConfigFile {
            gearbox: gearbox.gearbox,
            diagnosis,
        };
        file.diagnosis.validate().map_err(|e| e.to_string())?;
        // A misspelt key would otherwise be ignored without a word and its default used.
        let given: toml::Table = text.parse().map_err(|e| format!("invalid TOML: {e}"))?;
        // Set by the program (an `alarm` key below, `--alarm`), not settings of their own.
        for internal in INTERNAL_KEYS {
            if let Some(toml::Value::Table(section)) = given.get(internal[0]) {
                if section.contains_key(internal[1]) {
                    return Err(format!(
                        "unknown setting `{}.{}` (misspelt, or not for this version?); an \
                         `alarm` key in `[thresholds]` or `[envelope.thresholds]` fixes that \
                         alarm",
                        internal[0], internal[1]
                    ));
                }
            }
        }
        // An alarm level written in the file is meant: it is not learnt from the baseline.
        let has = |path: &[&str]| {
            let mut t = &given;
            for (i, k) in path.iter().enumerate() {
                match t.get(*k) {
                    Some(toml::Value::Table(next)) if i + 1 < path.len() => t = next,
                    Some(_) if i + 1 == path.len() => return true,
                    _ => return false,
                }
            }
            false
        };
        let alarms = &mut file.diagnosis.alarms;
        alarms.fixed_alr |= has(&["thresholds", "alarm"]);
        alarms.fixed_envelope |= has(&["envelope", "thresholds", "alarm"]);
        let known = toml::Table::try_from(&file).map_err(|e| format!("internal: {e}"))?;
        if let Some(key) = unknown_key(&given, &known, "") {
            return Err(format!(
                "unknown setting `{key}` (misspelt, or not for this version?)"
            ));
        }
        Ok(file)
    }
}

/// The `[gearbox]` section alone (every other key is left to `DiagnosisConfig`).
#[derive(Deserialize)]
struct GearboxOnly {
    gearbox: Option<GearboxSpec>,
}

/// A TOML error naming the key it is about and its line: the span's line, under the last
/// table header before it.
fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let reason = e.message().trim_end();
    let Some(span) = e.span() else {
        return format!("invalid TOML: {reason}");
    };
    let start = span.start.min(text.len());
    let line_no = text[..start].matches('\n').count() + 1;
    let mut table = String::new();
    let mut key = None;
    for (i, line) in text.lines().enumerate().take(line_no) {
        let line = line.trim();
        let header = line
            .strip_prefix("[[")
            .and_then(|l| l.split_once("]]"))
            .or_else(|| line.strip_prefix('[').and_then(|l| l.split_once(']')));
        if let Some((name, _)) = header {
            table = key_path(name);
            key = (i + 1 == line_no).then(|| table.clone());
        } else if i + 1 == line_no {
            key = line.split_once('=').map(|(k, _)| {
                let k = key_path(k);
                if table.is_empty() {
                    k
                } else {
                    format!("{table}.{k}")
                }
            });
        }
    }
    match key.filter(|k| !k.is_empty()) {
        Some(key) => format!("invalid TOML: `{key}` (line {line_no}): {reason}"),
        None => format!("invalid TOML at line {line_no}: {reason}"),
    }
}

/// A dotted key as written, without spaces or quotes around its parts.
fn key_path(raw: &str) -> String {
    raw.split('.')
        .map(|p| p.trim().trim_matches(|c| c == '"' || c == '\''))
        .collect::<Vec<_>>()
        .join(".")
}

/// Fields of the configuration that the program sets and the file may not.
const INTERNAL_KEYS: &[[&str; 2]] = &[["alarms", "fixed_alr"], ["alarms", "fixed_envelope"]];

/// Sections read by other parts of the program from the same file.
const OTHER_SECTIONS: &[&str] = &["simulation"];

/// The first key of `given` that `known` (what the parsed file writes back) does not have.
fn unknown_key(given: &toml::Table, known: &toml::Table, prefix: &str) -> Option<String> {
    given.iter().find_map(|(k, v)| {
        if prefix.is_empty() && OTHER_SECTIONS.contains(&k.as_str()) {
            return None;
        }
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (v, known.get(k)) {
            (_, None) => Some(path),
            (toml::Value::Table(g), Some(toml::Value::Table(kn))) => unknown_key(g, kn, &path),
            _ => None,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_gearbox_and_thresholds() {
        let f = ConfigFile::parse(
            "[gearbox]\nring_teeth = 84\nsun_teeth = 28\nplanet_teeth = 28\nplanets = 4\n\
             [thresholds]\nalarm = 0.1\nmoderate = 0.3\nsevere = 1.0\n",
        )
        .unwrap();
        assert_eq!(f.gearbox.unwrap(), GearboxSpec::new(84, 28, 28, 4));
        assert_eq!(f.diagnosis.thresholds.severe, 1.0);
        assert_eq!(f.diagnosis.model.mesh_harmonics, vec![1, 2, 3]);
    }

    #[test]
    fn parses_per_location_grades() {
        use crate::method::geometry::Fault;
        let f = ConfigFile::parse(
            "[thresholds]\nalarm = 0.1\n[thresholds.planet]\nmoderate = 0.12\nsevere = 0.2\n",
        )
        .unwrap();
        let t = &f.diagnosis.thresholds;
        assert_eq!(t.grades(Fault::Planet).severe, 0.2);
        assert_eq!(t.grades(Fault::Sun).severe, 1.09);
        // Grades under the alarm, or a misspelt field, are refused.
        assert!(ConfigFile::parse(
            "[thresholds]\nalarm = 0.3\n[thresholds.ring]\nmoderate = 0.1\nsevere = 0.5\n"
        )
        .is_err());
        assert!(ConfigFile::parse("[thresholds.sun]\nmoderate = 0.4\nsevre = 1.0\n").is_err());
    }

    #[test]
    fn an_alarm_in_the_file_is_fixed_and_otherwise_learnt() {
        let f = ConfigFile::parse("[thresholds]\nmoderate = 0.3\n").unwrap();
        let a = f.diagnosis.alarms;
        assert!(a.learn && !a.fixed_alr && !a.fixed_envelope);
        let f = ConfigFile::parse("[thresholds]\nalarm = 0.15\n").unwrap();
        assert!(f.diagnosis.alarms.fixed_alr && !f.diagnosis.alarms.fixed_envelope);
        let f = ConfigFile::parse("[envelope.thresholds]\nalarm = 0.6\nmoderate = 1.0\n").unwrap();
        assert!(!f.diagnosis.alarms.fixed_alr && f.diagnosis.alarms.fixed_envelope);
        let f = ConfigFile::parse("[alarms]\nlearn = false\nk = 4.0\n").unwrap();
        assert!(!f.diagnosis.alarms.learn);
        assert_eq!(f.diagnosis.alarms.k, 4.0);
        assert!(ConfigFile::parse("[alarms]\nkk = 4.0\n").is_err());
        assert!(ConfigFile::parse("[alarms]\nmin_records = 1\n").is_err());
    }

    #[test]
    fn harmonics_default_to_auto_and_can_be_fixed() {
        use crate::method::plan::HarmonicsMode;
        let f = ConfigFile::parse("").unwrap();
        assert_eq!(f.diagnosis.harmonics.choose, HarmonicsMode::Auto);
        assert_eq!(f.diagnosis.harmonics.min_prominence_db, 20.0);
        let f = ConfigFile::parse(
            "[harmonics]\nchoose = \"fixed\"\n[model]\nmesh_harmonics = [5, 7]\n",
        )
        .unwrap();
        assert_eq!(f.diagnosis.harmonics.choose, HarmonicsMode::Fixed);
        assert_eq!(f.diagnosis.model.mesh_harmonics, vec![5, 7]);
        assert!(ConfigFile::parse("[harmonics]\nchoose = \"sometimes\"\n").is_err());
    }

    #[test]
    fn rejects_misspelt_keys_and_keeps_other_sections() {
        let e = ConfigFile::parse("[comb]\nfloor_gate_db = 6.0\n").unwrap_err();
        assert!(e.contains("`comb.floor_gate_db`"), "{e}");
        let e = ConfigFile::parse("[thersholds]\nalarm = 0.1\n").unwrap_err();
        assert!(e.contains("`thersholds`"), "{e}");
        let e = ConfigFile::parse("[gearbox]\nring_teeth = 84\nsun_teeth = 28\nplanet_teeth = 28\nplanets = 4\nplanet = 3\n")
            .unwrap_err();
        assert!(e.contains("`gearbox.planet`"), "{e}");
        ConfigFile::parse("[simulation]\ninput_rpm = 913\n[comb]\nfloor_gate = 4.0\n").unwrap();
        let shipped = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/datasets/paper-box/gearbox.toml"
        ))
        .unwrap();
        ConfigFile::parse(&shipped).unwrap();
    }

    #[test]
    fn type_errors_name_the_key_and_line() {
        let gearbox =
            "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n";
        for (section, key, line) in [
            ("[alarms]\nmin_records = -1\n", "`alarms.min_records`", 7),
            // A window's fields default, so a bad name is the error here, not a missing key.
            (
                "[model.window]\nshape = \"hanning\"\n",
                "`model.window.shape`",
                7,
            ),
            ("[thresholds]\nring = 5\n", "`thresholds.ring`", 7),
        ] {
            let e = ConfigFile::parse(&format!("{gearbox}{section}")).unwrap_err();
            assert!(e.contains(key), "{e}");
            assert!(e.contains(&format!("line {line}")), "{e}");
        }
        let e = ConfigFile::parse("[gearbox]\nring_teeth = \"many\"\n").unwrap_err();
        assert!(e.contains("`gearbox.ring_teeth` (line 2)"), "{e}");
    }

    #[test]
    fn unbounded_counts_are_refused() {
        for (text, key) in [
            ("[envelope]\nmax_k = 10000000\n", "envelope.max_k"),
            ("[envelope]\nmax_k = 4294967295\n", "envelope.max_k"),
            (
                "[comb]\nmin_half_width_bins = 20000\n",
                "comb.min_half_width_bins",
            ),
            (
                "[alarms]\nsilent_lines_factor = 100000\n",
                "alarms.silent_lines_factor",
            ),
        ] {
            let e = ConfigFile::parse(text).unwrap_err();
            assert!(e.contains(key), "{e}");
        }
        ConfigFile::parse("[envelope]\nmax_k = 1000\n").unwrap();
        ConfigFile::parse("[comb]\nmin_half_width_bins = 1000\n").unwrap();
    }

    /// As `--harmonics 1,1,2` and `2,1`: ascending, each once (a repeat counted its lines
    /// twice and moved verdicts).
    #[test]
    fn mesh_harmonics_are_sorted_and_each_taken_once() {
        let f = ConfigFile::parse(
            "[harmonics]\nchoose = \"fixed\"\n[model]\nmesh_harmonics = [2, 1, 1, 2]\n",
        )
        .unwrap();
        assert_eq!(f.diagnosis.model.mesh_harmonics, vec![1, 2]);
        let f = ConfigFile::parse("[model]\nmesh_harmonics = [3, 1]\n").unwrap();
        assert_eq!(f.diagnosis.model.mesh_harmonics, vec![1, 3]);
    }

    /// Values that used to be taken and changed the run (or did nothing) are refused with
    /// the key and the rule.
    #[test]
    fn settings_without_a_meaning_are_refused_with_their_key() {
        for (text, key, why) in [
            (
                "[thresholds]\nmin_lines = 0\n",
                "thresholds.min_lines",
                "1..=1000",
            ),
            (
                "[thresholds]\nmin_lines = 100000\n",
                "thresholds.min_lines",
                "1..=1000",
            ),
            (
                "[envelope.thresholds]\nmin_lines = 0\n",
                "envelope.thresholds.min_lines",
                "1..=1000",
            ),
            (
                "[model]\nfault_amplitude = -1.0\n",
                "fault_amplitude",
                "negative",
            ),
            (
                "[harmonics]\nrecords = 0\n",
                "harmonics.records",
                "no baseline record",
            ),
            (
                "[harmonics]\nmax_harmonic = 0\n",
                "harmonics.max_harmonic",
                "no harmonic",
            ),
            (
                "[comb]\nresolution_bins = 0\n",
                "comb.resolution_bins",
                "under 1",
            ),
            (
                "[comb]\nresolution_bins = 0.5\n",
                "comb.resolution_bins",
                "under 1",
            ),
            (
                "[alarms]\nfixed_alr = true\n",
                "alarms.fixed_alr",
                "unknown setting",
            ),
            (
                "[alarms]\nfixed_envelope = false\n",
                "alarms.fixed_envelope",
                "unknown setting",
            ),
        ] {
            let e = ConfigFile::parse(text).unwrap_err();
            assert!(e.contains(key) && e.contains(why), "{text}: {e}");
        }
        // Their neighbours stay valid.
        for text in [
            "[thresholds]\nmin_lines = 1\n",
            "[thresholds]\nmin_lines = 1000\n",
            "[model]\nfault_amplitude = 0.0\nfault_phase = 0.5\n",
            "[harmonics]\nrecords = 1\nmax_harmonic = 1\n",
            "[comb]\nresolution_bins = 1\n",
        ] {
            ConfigFile::parse(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        }
    }

    /// A bad `[gearbox]` is refused with the file's section, and [`ConfigFile::load`] names
    /// the file: later the plan would blame the baseline it was built for.
    #[test]
    fn a_bad_gearbox_is_refused_naming_the_file() {
        let text = "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n\
                    planet_angles_deg = [0, 90, 180]\n";
        let e = ConfigFile::parse(text).unwrap_err();
        assert_eq!(e, "[gearbox]: 3 planet angles given for 4 planets");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("angles3.toml");
        std::fs::write(&path, text).unwrap();
        let e = ConfigFile::load(&path).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("{}: [gearbox]: 3 planet angles", path.display())),
            "{e}"
        );
        let e = ConfigFile::parse(
            "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 8\n",
        )
        .unwrap_err();
        assert!(
            e.starts_with("[gearbox]: planets of 36 teeth collide"),
            "{e}"
        );
    }

    /// `[model.window]` takes a shape by name, and every field defaults.
    #[test]
    fn window_shapes_are_names_and_fields_default() {
        use crate::method::model::{Window, WindowShape, DEFAULT_TUKEY_TAPER};
        let window = |text: &str| {
            ConfigFile::parse(&format!("[model.window]\n{text}\n"))
                .map(|f| f.diagnosis.model.window)
        };
        assert_eq!(window("shape = \"hann\"").unwrap(), Window::default());
        assert_eq!(
            window("shape = \"tukey\"").unwrap().shape,
            WindowShape::Tukey {
                taper: DEFAULT_TUKEY_TAPER
            }
        );
        // The table form, as saved baselines write it, still reads.
        assert_eq!(
            window("shape = { shape = \"tukey\", taper = 0.2 }\nwidth_deg = 100.0").unwrap(),
            Window {
                shape: WindowShape::Tukey { taper: 0.2 },
                width_deg: 100.0,
                floor: 0.0
            }
        );
        assert_eq!(
            window("shape = { shape = \"hann\" }").unwrap(),
            Window::default()
        );
        let w = window("width_deg = 120.0").unwrap();
        assert_eq!((w.shape, w.width_deg), (WindowShape::Hann, 120.0));
        // What a saved baseline holds reads back as it was.
        let tukey = Window {
            shape: WindowShape::Tukey { taper: 0.3 },
            ..Window::default()
        };
        let json = serde_json::to_string(&tukey).unwrap();
        assert_eq!(serde_json::from_str::<Window>(&json).unwrap(), tukey);
        for (text, want) in [
            ("shape = \"hanning\"", "`hann` or `tukey`"),
            ("shape = { shape = \"cosine\" }", "`hann` or `tukey`"),
            ("shape = { taper = 0.5 }", "missing field `shape`"),
            (
                "shape = { shape = \"hann\", taper = 0.5 }",
                "takes no taper",
            ),
            ("shape = 3", "`hann` or `tukey`"),
        ] {
            let e = window(text).unwrap_err();
            assert!(
                e.contains("`model.window.shape`") && e.contains(want),
                "{text}: {e}"
            );
        }
    }

    /// `[screen]`: its defaults, its keys, and values out of range or misspelt refused with
    /// the key.
    #[test]
    fn the_screen_section_is_read_and_checked() {
        use crate::method::screen::ScreenConfig;
        let f = ConfigFile::parse("").unwrap();
        assert_eq!(f.diagnosis.screen, ScreenConfig::default());
        let s = ScreenConfig::default();
        assert!(s.enabled);
        assert_eq!(
            (s.max_clipped, s.max_dropout, s.dropout_run),
            (0.01, 0.01, 16)
        );
        let f = ConfigFile::parse(
            "[screen]\nenabled = false\nmax_clipped = 0.05\nmax_dropout = 0.002\n\
             dropout_run = 64\ngain_change_db = inf\nmissing_lines_db = 20\n",
        )
        .unwrap();
        assert_eq!(
            f.diagnosis.screen,
            ScreenConfig {
                enabled: false,
                max_clipped: 0.05,
                max_dropout: 0.002,
                dropout_run: 64,
                gain_change_db: f64::INFINITY,
                missing_lines_db: 20.0,
            }
        );
        assert_eq!(f.diagnosis.screen.level_limits(), None);
        for (text, key) in [
            ("[screen]\nmax_clip = 0.1\n", "`screen.max_clip`"),
            ("[screen]\nmax_clipped = 1.5\n", "`screen.max_clipped`"),
            ("[screen]\nmax_clipped = -0.01\n", "`screen.max_clipped`"),
            ("[screen]\nmax_dropout = nan\n", "`screen.max_dropout`"),
            ("[screen]\ndropout_run = 2\n", "`screen.dropout_run`"),
            (
                "[screen]\ndropout_run = 100000000\n",
                "`screen.dropout_run`",
            ),
            ("[screen]\ndropout_run = -4\n", "`screen.dropout_run`"),
            ("[screen]\nenabled = \"yes\"\n", "`screen.enabled`"),
            ("[screen]\ngain_change_db = 2\n", "`screen.gain_change_db`"),
            (
                "[screen]\nmissing_lines_db = nan\n",
                "`screen.missing_lines_db`",
            ),
            (
                "[screen]\nmissing_lines_db = -10\n",
                "`screen.missing_lines_db`",
            ),
        ] {
            let e = ConfigFile::parse(text).unwrap_err();
            assert!(e.contains(key), "{text}: {e}");
        }
    }

    #[test]
    fn rejects_bad_values() {
        assert!(ConfigFile::parse("[gearbox]\nring_teeth = -1\n").is_err());
        assert!(ConfigFile::parse("[thresholds]\nmoderate = 2.0\nsevere = 1.0\n").is_err());
        assert!(ConfigFile::parse("not toml [").is_err());
    }
}
