//! `epicycle synth`: labelled synthetic archives from the analytical model.

use anyhow::{anyhow, Context, Result};
use clap::Args;
use std::path::PathBuf;

use super::{GearboxArgs, Outcome};
use epicycle::method::geometry::{Fault, GearboxSpec};
use epicycle::simulate::synth::{write_records, FleetConfig, SensorConfig, SpeedProfile};

/// Fleet generation parameters shared by `synth` and `demo`.
#[derive(Args, Debug, Clone)]
pub struct FleetArgs {
    #[command(flatten)]
    pub gearbox: GearboxArgs,
    /// Input (carrier) speed in rpm.
    #[arg(long, default_value_t = 913.0)]
    pub rpm: f64,
    /// Samples per record.
    #[arg(long, default_value_t = 1 << 17)]
    pub samples: usize,
    /// Sample rate in Hz.
    #[arg(long, default_value_t = 12_000.0)]
    pub sample_rate: f64,
    /// Signal-to-noise ratio in dB (white noise).
    #[arg(long, default_value_t = 10.0)]
    pub snr_db: f64,
    /// Healthy records in the baseline archive.
    #[arg(long, default_value_t = 6)]
    pub baseline_records: usize,
    /// Healthy records among the test records.
    #[arg(long, default_value_t = 4)]
    pub healthy_records: usize,
    /// Fault modulation depths to generate, comma-separated (each for ring, sun and planet).
    #[arg(long, value_delimiter = ',', default_value = "0.05,0.2,0.5")]
    pub depths: Vec<f64>,
    /// Records per fault and depth.
    #[arg(long, default_value_t = 1)]
    pub records_per_case: usize,
    /// Random seed.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Speed variation within each record: `constant`, `drift` (slow wander of ±depth),
    /// `sine` (±depth, 2 cycles per record) or `runup` (a ramp of depth through the mean).
    #[arg(long, value_enum, default_value = "constant")]
    pub speed: SpeedArg,
    /// Relative size of that variation.
    #[arg(long, default_value_t = 0.03)]
    pub speed_depth: f64,
    /// Share of each planet's vibration that reaches the sensor wherever the planet is
    /// (0 = fully windowed path, as in the paper; 0.8 leaves a window weight of 0.2).
    #[arg(long, default_value_t = 0.0)]
    pub window_floor: f64,
    /// Mesh harmonics and their amplitudes, `j:gain,...` (e.g. a structural resonance:
    /// `1:0.05,5:1,6:0.7,7:0.5`) [default: 1:1,2:0.7,3:0.5]. Harmonics above Nyquist are
    /// removed by the simulated anti-alias filter (flat to 0.4·fs), not folded back.
    #[arg(long, value_delimiter = ',', value_parser = parse_harmonic_gain)]
    pub harmonic_gains: Vec<(u32, f64)>,
}

fn parse_harmonic_gain(s: &str) -> std::result::Result<(u32, f64), String> {
    let (j, g) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}` is not HARMONIC:GAIN"))?;
    let j: u32 = j
        .trim()
        .parse()
        .map_err(|_| format!("bad harmonic in `{s}`"))?;
    let g: f64 = g.trim().parse().map_err(|_| format!("bad gain in `{s}`"))?;
    if j == 0 || !(g.is_finite() && g >= 0.0) {
        return Err(format!("`{s}`: need a harmonic ≥ 1 and a finite gain ≥ 0"));
    }
    Ok((j, g))
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpeedArg {
    Constant,
    Drift,
    Sine,
    Runup,
}

impl FleetArgs {
    pub fn config(&self) -> Result<FleetConfig> {
        let (spec, _) = self.gearbox.resolve()?;
        let gearbox = spec.unwrap_or_else(GearboxSpec::paper_simulation);
        let cases = Fault::ALL
            .iter()
            .flat_map(|&f| self.depths.iter().map(move |&d| (f, d)))
            .collect();
        let mut sensor = SensorConfig {
            sample_rate_hz: self.sample_rate,
            n_samples: self.samples,
            snr_db: self.snr_db,
            ..SensorConfig::default()
        };
        if !(0.0..1.0).contains(&self.window_floor) {
            return Err(anyhow!(
                "--window-floor {} is not in [0, 1)",
                self.window_floor
            ));
        }
        sensor.window.floor = self.window_floor;
        // Both archives are written and `diagnose` refuses an empty one.
        if self.baseline_records == 0 {
            return Err(anyhow!(
                "--baseline-records 0: the baseline archive would hold no record"
            ));
        }
        if self.healthy_records == 0 && (self.records_per_case == 0 || self.depths.is_empty()) {
            return Err(anyhow!(
                "--healthy-records 0 with no fault case (--records-per-case {}, {} depth(s)): \
                 the test archive would hold no record",
                self.records_per_case,
                self.depths.len()
            ));
        }
        if !self.harmonic_gains.is_empty() {
            sensor.harmonics = self.harmonic_gains.clone();
        }
        let config = FleetConfig {
            gearbox,
            sensor,
            nominal_rpm: self.rpm,
            baseline_records: self.baseline_records,
            healthy_records: self.healthy_records,
            cases,
            records_per_case: self.records_per_case,
            seed: self.seed,
            speed: match self.speed {
                SpeedArg::Constant => SpeedProfile::Constant,
                SpeedArg::Drift => SpeedProfile::Drift {
                    depth: self.speed_depth,
                    phase: 0.0,
                },
                SpeedArg::Sine => SpeedProfile::Sine {
                    depth: self.speed_depth,
                    cycles: 2.0,
                    phase: 0.0,
                },
                SpeedArg::Runup => SpeedProfile::RunUp {
                    fraction: self.speed_depth,
                },
            },
            ..FleetConfig::default()
        };
        config.validate()?;
        Ok(config)
    }
}

#[derive(Args, Debug)]
pub struct SynthArgs {
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Directory that receives baseline.h5 (healthy) and fleet.h5 (labelled test records).
    #[arg(long, value_name = "DIR")]
    pub output_dir: PathBuf,
}

pub fn run(args: SynthArgs) -> Result<Outcome> {
    let config = args.fleet.config()?;
    let fleet = config.generate()?;
    std::fs::create_dir_all(&args.output_dir)
        .with_context(|| format!("creating {}", args.output_dir.display()))?;
    let base = args.output_dir.join("baseline.h5");
    let test = args.output_dir.join("fleet.h5");
    write_records(&base, &config, &fleet.baseline)?;
    write_records(&test, &config, &fleet.test)?;
    let size = |p: &PathBuf| {
        std::fs::metadata(p)
            .map(|m| m.len())
            .map_err(|e| anyhow!(e))
    };
    println!(
        "wrote {} ({} records, {} bytes) and {} ({} records, {} bytes)",
        base.display(),
        fleet.baseline.len(),
        size(&base)?,
        test.display(),
        fleet.test.len(),
        size(&test)?
    );
    Ok(Outcome::Clean)
}
