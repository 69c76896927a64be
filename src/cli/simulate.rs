//! `epicycle simulate`: records from the lumped-parameter dynamic model (section 4.1).

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

use super::Outcome;
use epicycle::method::geometry::{Fault, GearboxSpec};
use epicycle::simulate::{
    load_simulation_file, simulate_records_for, write_simulated, FixedStage, LocalFault, SimConfig,
};

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultArg {
    None,
    Sun,
    Ring,
    Planet,
}

/// The simulated gearbox and sensor, shared by `simulate`, `study` and `calibrate`.
#[derive(Args, Debug, Clone)]
pub struct SimArgs {
    /// TOML with [gearbox] and optional [simulation] (input_rpm, fixed_stage, parameters);
    /// default: the paper's box with its fixed-axis stage. `study` and `calibrate` also
    /// diagnose with its [comb], [model], ... sections, as `diagnose --gearbox` would.
    #[arg(long, value_name = "FILE.toml")]
    pub gearbox: Option<PathBuf>,
    /// Input (carrier) speed in rpm [default: the file's, or 913].
    #[arg(long)]
    pub input_rpm: Option<f64>,
    /// Seconds of signal per record.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Output sample rate in Hz.
    #[arg(long, default_value_t = 20_000.0)]
    pub sample_rate: f64,
    /// Signal-to-noise ratio of the added white noise, dB.
    #[arg(long, default_value_t = 10.0)]
    pub snr_db: f64,
    /// Integrator relative tolerance (Dormand-Prince 5(4)).
    #[arg(long, default_value_t = 1e-4)]
    pub rtol: f64,
    /// Leave out the fixed-axis stage even if the configuration has one.
    #[arg(long)]
    pub no_fixed_stage: bool,
    /// Random seed (start phases and noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl SimArgs {
    /// The diagnosis settings `study` and `calibrate` diagnose their runs with: the gearbox
    /// file's `[comb]`, `[model]`, `[thresholds]`, ... sections, as `diagnose --gearbox` reads
    /// them, or the defaults without a file.
    pub fn diagnosis(&self) -> Result<epicycle::method::plan::DiagnosisConfig> {
        Ok(match &self.gearbox {
            Some(path) => epicycle::method::config::ConfigFile::load(path)?.diagnosis,
            None => epicycle::method::plan::DiagnosisConfig::default(),
        })
    }

    /// [`Self::diagnosis`], once `config`'s records are known to have the sample rate those
    /// settings need (as `diagnose --gearbox` with the same file would check it, not the
    /// defaults), before anything is simulated.
    pub fn checked_diagnosis(
        &self,
        config: &SimConfig,
    ) -> Result<epicycle::method::plan::DiagnosisConfig> {
        let diagnosis = self.diagnosis()?;
        config.check_diagnosable(&diagnosis).with_context(|| {
            self.gearbox.as_ref().map_or(
                "checking the sample rate against the default diagnosis settings".to_string(),
                |g| {
                    format!(
                        "checking the sample rate against the settings of {}",
                        g.display()
                    )
                },
            )
        })?;
        Ok(diagnosis)
    }

    pub fn config(&self) -> Result<SimConfig> {
        let mut c = SimConfig::paper();
        if let Some(path) = &self.gearbox {
            let (gearbox, section) = load_simulation_file(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let Some(g) = gearbox else {
                bail!("{} has no [gearbox] section", path.display());
            };
            c.gearbox = g;
            // The default box has a fixed-axis stage; a file without [simulation] has none,
            // which is easy to miss when comparing with records of plain `simulate`.
            if section.is_none() {
                eprintln!(
                    "epicycle: warning: {} has no [simulation] section: the planetary stage is \
                     simulated alone (no fixed-axis stage) at the default parameters",
                    path.display()
                );
            }
            let s = section.unwrap_or_default();
            c.fixed_stage = s.fixed_stage;
            c.parameters = s.parameters;
            if let Some(rpm) = s.input_rpm {
                c.input_rpm = rpm;
            }
            if let Some(w) = s.window_width_deg {
                c.window.width_deg = w;
            }
        }
        if let Some(rpm) = self.input_rpm {
            c.input_rpm = rpm;
        }
        if self.no_fixed_stage {
            c.fixed_stage = None;
        }
        c.duration_s = self.duration;
        c.sample_rate_hz = self.sample_rate;
        c.snr_db = self.snr_db;
        c.rtol = self.rtol;
        c.layout()?;
        Ok(c)
    }
}

#[derive(Args, Debug)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub sim: SimArgs,
    /// Where the damaged tooth is.
    #[arg(long, value_enum, default_value = "none")]
    pub fault: FaultArg,
    /// Local mesh-stiffness loss of the damaged tooth, in [0, 1).
    #[arg(long, default_value_t = 0.35)]
    pub stiffness_loss: f64,
    /// The faulty planet (0-based), for --fault planet.
    #[arg(long, default_value_t = 0)]
    pub faulty_planet: usize,
    /// Records (start-phase and noise realisations) in the archive.
    #[arg(long, default_value_t = 1)]
    pub records: usize,
    /// Archive to write (HDF5, the default layout).
    #[arg(long, value_name = "FILE.h5")]
    pub output: PathBuf,
}

pub fn fault_of(arg: FaultArg) -> Option<Fault> {
    match arg {
        FaultArg::None => None,
        FaultArg::Sun => Some(Fault::Sun),
        FaultArg::Ring => Some(Fault::Ring),
        FaultArg::Planet => Some(Fault::Planet),
    }
}

pub fn run(args: SimulateArgs) -> Result<Outcome> {
    super::check_output_folder(&args.output, "the archive")?;
    super::check_not_an_input(&args.output, "the archive", args.sim.gearbox.as_deref())?;
    if args.faulty_planet != 0 && args.fault != FaultArg::Planet {
        bail!(
            "--faulty-planet {} is for --fault planet: {} has no planet of its own",
            args.faulty_planet,
            fault_of(args.fault).map_or("a healthy record".into(), |f| format!(
                "a {} fault",
                f.name()
            ))
        );
    }
    let mut config = args.sim.config()?;
    let planets = config.gearbox.planets as usize;
    if args.fault == FaultArg::Planet && args.faulty_planet >= planets {
        bail!(
            "--faulty-planet {}: the gearbox has {planets} planets, numbered 0 to {}",
            args.faulty_planet,
            planets.saturating_sub(1)
        );
    }
    config.fault = fault_of(args.fault).map(|location| LocalFault {
        location,
        stiffness_loss: args.stiffness_loss,
        planet: args.faulty_planet,
    });
    config.layout()?;
    if args.records == 0 {
        bail!("--records must be at least 1");
    }
    config.parameters.check_held()?;
    let diagnosis = args.sim.checked_diagnosis(&config)?;
    let t = std::time::Instant::now();
    let records = simulate_records_for(&config, args.records, args.sim.seed, &diagnosis)?;
    write_simulated(&args.output, &config, &records)?;
    warn_contact(&records);
    let g: &GearboxSpec = &config.gearbox;
    let fixed = config
        .fixed_stage
        .as_ref()
        .map_or("no fixed-axis stage".to_string(), |f: &FixedStage| {
            format!("fixed-axis {}/{}", f.wheel_teeth, f.pinion_teeth)
        });
    println!(
        "wrote {}: {} record(s) '{}' of {} samples at {} Hz, Na={} Ns={} Np={} P={}, {fixed}, {} rpm, {} dB SNR ({:.1} s)",
        args.output.display(),
        records.len(),
        config.label(),
        config.n_samples(),
        config.sample_rate_hz,
        g.ring_teeth,
        g.sun_teeth,
        g.planet_teeth,
        g.planets,
        config.input_rpm,
        config.snr_db,
        t.elapsed().as_secs_f64()
    );
    Ok(Outcome::Clean)
}

/// Warns when a mesh force changed sign: real teeth would have separated, which the linear
/// model does not show, so the records misrepresent that gearbox at that load.
pub fn warn_contact(records: &[epicycle::simulate::SimRecord]) {
    let worst = records
        .iter()
        .map(|r| r.contact_margin)
        .fold(f64::INFINITY, f64::min);
    if worst < 0.0 {
        eprintln!(
            "warning: a mesh force fell to {worst:.2}× its static value: the teeth would \
             separate, which this linear model does not represent; raise output_torque_nm \
             or lower te_amplitude in [simulation.parameters]"
        );
    }
}
