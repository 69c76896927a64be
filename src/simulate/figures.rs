//! Figures (paper Figs 2, 9 and 10) drawn with plotters as SVG and PNG.
//!
//! - Fig 2: the analytical model's predicted spectra around the mesh fundamental for the
//!   healthy box and each fault hypothesis ([`predicted_spectra`]).
//! - Fig 9: a record's raw spectrum against the baseline's, around one mesh harmonic.
//! - Fig 10: the same records through one hypothesis's comb filter: only the bands the
//!   kurtosis search kept and the floor gate let through, zero elsewhere.
//!
//! PNG text needs a font file: DejaVu Sans is loaded at run time from Debian's
//! `fonts-dejavu-core` (or `EPICYCLE_FONT`); without one the figures are refused with a clear
//! error rather than drawn without labels.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::backend::cpu::{prepare, Prepared};
use crate::error::{Error, Result};
use crate::method::comb::measure_line;
use crate::method::geometry::Fault;
use crate::method::model::Templates;
use crate::method::plan::{DiagnosisConfig, Plan};
use crate::method::spectrum::SpectrumAnalyzer;
use crate::simulate::study::StudyResult;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a sans-serif font once per process; the reason when none can be loaded.
fn font() -> Result<()> {
    static LOADED: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let candidates: Vec<PathBuf> = std::env::var_os("EPICYCLE_FONT")
                .map(PathBuf::from)
                .into_iter()
                .chain(FONT_PATHS.iter().map(PathBuf::from))
                .collect();
            for p in &candidates {
                if let Ok(bytes) = std::fs::read(p) {
                    // plotters keeps fonts for the process's lifetime.
                    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                    if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                        .is_ok()
                    {
                        return Ok(());
                    }
                }
            }
            Err(format!(
                "no usable font (tried {}; install fonts-dejavu-core or set EPICYCLE_FONT)",
                FONT_PATHS.join(", ")
            ))
        })
        .clone()
        .map_err(|reason| Error::Figure {
            path: PathBuf::new(),
            reason,
        })
}

/// One curve of a panel: a line, or stems from zero.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub stems: bool,
    pub color: RGBColor,
}

/// One panel of a figure, stacked vertically with the others.
pub struct Panel {
    pub title: String,
    pub series: Vec<Series>,
}

/// Axis labels and ranges shared by every panel of a figure.
pub struct Axes {
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
}

fn render<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    axes: &Axes,
    panels: &[Panel],
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (area, panel) in areas.iter().zip(panels) {
        let (lo, hi) = panel
            .series
            .iter()
            .flat_map(|s| &s.points)
            .filter(|p| p.0 >= axes.x_range.0 && p.0 <= axes.x_range.1)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        let stems = panel.series.iter().any(|s| s.stems);
        let (y0, y1) = if !lo.is_finite() {
            (0.0, 1.0)
        } else if stems || lo >= 0.0 {
            (0.0, (hi * 1.08).max(1e-12))
        } else {
            (lo, hi + 0.05 * (hi - lo).max(1.0))
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(34)
            .y_label_area_size(56)
            .build_cartesian_2d(axes.x_range.0..axes.x_range.1, y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(&axes.x_label)
            .y_desc(&axes.y_label)
            .label_style(("sans-serif", 12))
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        for s in &panel.series {
            let color = s.color;
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0 >= axes.x_range.0 && p.0 <= axes.x_range.1)
                .map(|(x, y)| (x, y.max(y0)))
                .collect();
            let drawn = if s.stems {
                chart
                    .draw_series(pts.iter().map(|&(x, y)| {
                        PathElement::new(vec![(x, y0), (x, y)], color.stroke_width(2))
                    }))
                    .map_err(|e| e.to_string())?
            } else {
                chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(1)))
                    .map_err(|e| e.to_string())?
            };
            drawn.label(&s.label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
        }
        if panel.series.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(|e| e.to_string())?;
        }
    }
    root.present().map_err(|e| e.to_string())
}

/// Draws `panels` as `<stem>.svg` and `<stem>.png` in `dir`.
pub fn draw(dir: &Path, stem: &str, axes: &Axes, panels: &[Panel]) -> Result<Vec<PathBuf>> {
    font()?;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        error: source,
    })?;
    let height = 80 + 220 * panels.len() as u32;
    let size = (900, height);
    let svg = dir.join(format!("{stem}.svg"));
    let png = dir.join(format!("{stem}.png"));
    let fail = |path: &Path| {
        let path = path.to_path_buf();
        move |reason: String| Error::Figure { path, reason }
    };
    render(
        SVGBackend::new(&svg, size).into_drawing_area(),
        axes,
        panels,
    )
    .map_err(fail(&svg))?;
    render(
        BitMapBackend::new(&png, size).into_drawing_area(),
        axes,
        panels,
    )
    .map_err(fail(&png))?;
    Ok(vec![svg, png])
}

const COLORS: [RGBColor; 4] = [
    RGBColor(40, 40, 40),
    RGBColor(200, 30, 30),
    RGBColor(30, 90, 200),
    RGBColor(20, 140, 60),
];

/// Fig 2: predicted line magnitudes within ±`span` carrier orders of mesh harmonic
/// `harmonic`, one panel per condition, each scaled to its largest line in view.
pub fn predicted_spectra(
    templates: &Templates,
    ring_teeth: u32,
    carrier_hz: f64,
    harmonic: u32,
    span: f64,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let centre = (harmonic * ring_teeth) as f64;
    let lo = (centre - span) * carrier_hz;
    let hi = (centre + span) * carrier_hz;
    let panels: Vec<Panel> = std::iter::once(("healthy", &templates.healthy))
        .chain(Fault::ALL.iter().map(|&f| (f.name(), templates.fault(f))))
        .enumerate()
        .map(|(i, (name, t))| {
            let pts: Vec<(f64, f64)> = t
                .lines
                .iter()
                .map(|l| (l.order * carrier_hz, l.magnitude()))
                .filter(|p| p.0 >= lo && p.0 <= hi)
                .collect();
            let top = pts.iter().map(|p| p.1).fold(0.0, f64::max).max(1e-300);
            Panel {
                title: format!("predicted spectrum, {name}"),
                series: vec![Series {
                    label: name.into(),
                    points: pts.into_iter().map(|(x, y)| (x, y / top)).collect(),
                    stems: true,
                    color: COLORS[i],
                }],
            }
        })
        .collect();
    draw(
        dir,
        "fig2-predicted-spectra",
        &Axes {
            x_label: "frequency (Hz)".into(),
            y_label: "relative magnitude".into(),
            x_range: (lo, hi),
        },
        &panels,
    )
}

/// One record to draw: its samples, nominal speed and a name for the legend.
pub struct Trace<'a> {
    pub name: String,
    pub signal: &'a [f32],
    pub input_rpm: f64,
    pub sample_rate_hz: f64,
}

/// Fig 9 and Fig 10 for a baseline record and a test record: the raw spectra (dB) around
/// mesh harmonic `harmonic`, and both through each of `faults`' combs around the fundamental.
pub fn record_figures(
    plan: &Plan,
    baseline: &Trace,
    record: &Trace,
    faults: &[Fault],
    harmonic: u32,
    dir: &Path,
    prefix: &str,
) -> Result<Vec<PathBuf>> {
    let n = baseline.signal.len().min(record.signal.len());
    if baseline.sample_rate_hz != record.sample_rate_hz {
        return Err(Error::Figure {
            path: dir.to_path_buf(),
            reason: "the baseline and the record have different sample rates".into(),
        });
    }
    let analyzer = SpectrumAnalyzer::new(n, record.sample_rate_hz);
    let df = analyzer.df();
    let prep = |t: &Trace| {
        prepare(plan, &analyzer, &t.signal[..n], t.input_rpm).map_err(|reason| Error::Figure {
            path: dir.to_path_buf(),
            reason: format!("{}: {reason}", t.name),
        })
    };
    let (pb, pr) = (prep(baseline)?, prep(record)?);
    let fc = pr.carrier_hz;
    let na = plan.gearbox.ring_teeth() as f64;
    let mut files = Vec::new();

    // Fig 9: raw spectra, dB re the record's largest line in view.
    let centre = harmonic as f64 * na * fc;
    let span = 30.0 * fc;
    let (lo, hi) = (centre - span, centre + span);
    let db = |p: &Prepared| -> Vec<(f64, f64)> {
        p.bands
            .magnitude
            .iter()
            .enumerate()
            .map(|(k, m)| (k as f64 * df, 20.0 * m.max(1e-12).log10()))
            .filter(|q| q.0 >= lo && q.0 <= hi)
            .collect()
    };
    let raw = [(&pb, baseline), (&pr, record)];
    let panels: Vec<Panel> = raw
        .iter()
        .enumerate()
        .map(|(i, (p, t))| Panel {
            title: format!("raw spectrum, {}", t.name),
            series: vec![Series {
                label: t.name.clone(),
                points: db(p),
                stems: false,
                color: COLORS[i],
            }],
        })
        .collect();
    files.extend(draw(
        dir,
        &format!("{prefix}fig9-raw-spectrum"),
        &Axes {
            x_label: "frequency (Hz)".into(),
            y_label: "magnitude (dB re 1 m/s²)".into(),
            x_range: (lo, hi),
        },
        &panels,
    )?);

    // Fig 10: what the hypothesis's comb keeps of each spectrum around the fundamental.
    for &fault in faults {
        let range = plan.fault_ranges()[fault.index()].clone();
        let filtered = |p: &Prepared| -> Vec<(f64, f64)> {
            let mut out = Vec::new();
            for band in &p.bands.bands[range.clone()] {
                let m = measure_line(&p.bands.magnitude, *band, &plan.config.comb);
                if m.present() {
                    let c = band.centre;
                    let h = m.half_width as usize;
                    for k in c.saturating_sub(h)..=(c + h).min(p.bands.magnitude.len() - 1) {
                        out.push((k as f64 * df, p.bands.magnitude[k]));
                    }
                }
            }
            out
        };
        let (lo, hi) = ((na - 30.0) * fc, (na + 30.0) * fc);
        let panels: Vec<Panel> = raw
            .iter()
            .enumerate()
            .map(|(i, (p, t))| Panel {
                title: format!("{} comb, {}", fault.name(), t.name),
                series: vec![Series {
                    label: t.name.clone(),
                    points: filtered(p),
                    stems: true,
                    color: COLORS[i],
                }],
            })
            .collect();
        files.extend(draw(
            dir,
            &format!("{prefix}fig10-comb-{}", fault.name()),
            &Axes {
                x_label: "frequency (Hz)".into(),
                y_label: "magnitude (m/s²)".into(),
                x_range: (lo, hi),
            },
            &panels,
        )?);
    }
    Ok(files)
}

/// The study's figures into `dir`: Fig 2 for its gearbox, and Figs 9 and 10 for the first
/// baseline record against the most severe sun-fault run.
pub fn study_figures(
    result: &StudyResult,
    diagnosis: &DiagnosisConfig,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    use crate::fleet::archive::ArchiveReader;
    let base = ArchiveReader::open(&result.baseline, &Default::default())?;
    let gearbox = crate::method::geometry::Gearbox::new(base.gearbox()?.ok_or_else(|| {
        Error::archive(&result.baseline, "no gearbox in the simulated baseline")
    })?)?;
    let fs = base.sample_rate_hz()?.ok_or_else(|| {
        Error::archive(&result.baseline, "no sample rate in the simulated baseline")
    })?;
    let rpm = base
        .input_rpm()
        .and_then(|r| r.first().copied())
        .unwrap_or(0.0);
    let plan = Plan::new(
        gearbox.clone(),
        diagnosis.clone(),
        rpm,
        fs / base.n_samples() as f64,
    )?;
    let mut files = predicted_spectra(
        &plan.templates,
        gearbox.ring_teeth(),
        rpm / 60.0,
        1,
        30.0,
        dir,
    )?;
    let severe = result
        .rows
        .iter()
        .filter(|r| r.fault == Some(Fault::Sun))
        .max_by(|a, b| a.loss.total_cmp(&b.loss));
    if let Some(row) = severe {
        let faulty = ArchiveReader::open(&row.file, &Default::default())?;
        let b = base.read_records(0, 1)?;
        let f = faulty.read_records(0, 1)?;
        let frpm = faulty
            .input_rpm()
            .and_then(|r| r.first().copied())
            .unwrap_or(rpm);
        files.extend(record_figures(
            &plan,
            &Trace {
                name: "healthy".into(),
                signal: &b[0],
                input_rpm: rpm,
                sample_rate_hz: fs,
            },
            &Trace {
                name: format!("sun fault, {:.0} % stiffness loss", row.loss * 100.0),
                signal: &f[0],
                input_rpm: frpm,
                sample_rate_hz: fs,
            },
            &[Fault::Sun],
            2,
            dir,
            "",
        )?);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::geometry::{Gearbox, GearboxSpec};
    use crate::method::model::ModelConfig;

    /// Fig 2 is written as SVG and PNG with its labels. Without a font it is refused, and the
    /// test fails or skips as `EPICYCLE_REQUIRE` says.
    #[test]
    fn predicted_spectra_are_drawn_as_svg_and_png() {
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let templates = Templates::new(&gearbox, &ModelConfig::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        match predicted_spectra(&templates, 100, 913.0 / 60.0, 1, 30.0, dir.path()) {
            Ok(files) => {
                assert_eq!(files.len(), 2);
                let svg = std::fs::read_to_string(&files[0]).unwrap();
                assert!(svg.contains("predicted spectrum, sun"), "no title");
                let png = std::fs::read(&files[1]).unwrap();
                assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
            }
            Err(e) if e.to_string().contains("no usable font") => {
                crate::fleet::archive::tests::require::missing("fonts", &e.to_string())
            }
            Err(e) => panic!("{e}"),
        }
    }
}
