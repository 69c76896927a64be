//! `epicycle demo`: the main job with no input. Labelled records are simulated with the
//! lumped-parameter model (or, with `--analytical`, a synthetic fleet from the analytical model
//! with noise, manufacturing scatter and speed known to ±1 %), written as HDF5, diagnosed, and
//! compared with the truth.

use anyhow::{Context, Result};
use clap::Args;
use std::time::Instant;

use super::synth::FleetArgs;
use super::{BackendArgs, Outcome};
use epicycle::fleet::pipeline::{run_job, Job, JobSummary};
use epicycle::fleet::source::SourceOptions;
use epicycle::method::indicator::Location;
use epicycle::simulate::synth::{depth_class, write_records};

#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Keep the generated archives in this directory (default: a temporary one).
    #[arg(long, value_name = "DIR")]
    pub keep: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Use the analytical model's synthetic fleet (the fleet options above apply only then)
    /// instead of the dynamic simulation.
    #[arg(long)]
    pub analytical: bool,
}

/// The simulated demo: the paper's box, 4 s records at 12 kHz and 40 dB SNR (short, so it
/// runs in seconds; at 10 dB the 35 % sun fault sits under the noise floor, see
/// docs/study-paper.md), a healthy record and a 65 % stiffness loss (the paper's severe case)
/// at the sun, the ring and one planet.
fn run_simulated(args: &DemoArgs) -> Result<Outcome> {
    use epicycle::method::geometry::Fault;
    use epicycle::simulate::{simulate_records, write_simulated, LocalFault, SimConfig};
    let base = SimConfig {
        duration_s: 4.0,
        sample_rate_hz: 12_000.0,
        snr_db: 40.0,
        ..SimConfig::paper()
    };
    let cases: Vec<Option<(Fault, f64)>> = vec![
        None,
        Some((Fault::Sun, 0.65)),
        Some((Fault::Ring, 0.65)),
        Some((Fault::Planet, 0.65)),
    ];
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let dir = match &args.keep {
        Some(d) => keep_dir(d)?,
        None => tmp.path().to_path_buf(),
    };
    let t0 = Instant::now();
    let baseline = dir.join("baseline.h5");
    write_simulated(&baseline, &base, &simulate_records(&base, 2, 1)?)?;
    // One record per case; the cases are simulated in parallel, written one at a time.
    use rayon::prelude::*;
    let configs: Vec<SimConfig> = cases
        .iter()
        .map(|case| SimConfig {
            fault: case.map(|(f, l)| LocalFault {
                location: f,
                stiffness_loss: l,
                planet: 0,
            }),
            ..base.clone()
        })
        .collect();
    let records = configs
        .par_iter()
        .enumerate()
        .map(|(k, c)| simulate_records(c, 1, 100 + k as u64))
        .collect::<epicycle::error::Result<Vec<_>>>()?;
    let mut inputs = Vec::new();
    for (k, (config, recs)) in configs.iter().zip(&records).enumerate() {
        let path = dir.join(format!("case-{k}.h5"));
        write_simulated(&path, config, recs)?;
        inputs.push(path);
    }
    let t_sim = t0.elapsed();
    let backend = args.backend.open()?;
    let backend = backend.as_ref();
    let job = Job {
        baseline: Some(&baseline),
        baseline_map: None,
        inputs: &inputs,
        options: SourceOptions::default(),
        config: Default::default(),
        skip: None,
    };
    let t1 = Instant::now();
    let mut rows = Vec::new();
    let summary = run_job(&job, backend, |o| rows.push(o))?;
    let t_diag = t1.elapsed();
    report_failures(&[], &summary);
    println!(
        "epicycle demo (simulated): the paper's box at 913 rpm, {} records of {} s at {} Hz, {} dB SNR, baseline of 2 healthy records",
        inputs.len(), base.duration_s, base.sample_rate_hz, base.snr_db
    );
    println!();
    println!(
        "{:<10} {:<6} {:>7} {:>7} {:>7}  {:<8} {:<9} verdict",
        "truth", "loss", "ring", "sun", "planet", "found", "severity"
    );
    let mut wrong = 0;
    for (o, case) in rows.iter().zip(&cases) {
        let want = case.map_or(Location::Healthy, |(f, _)| Location::from(f));
        let loss = case.map_or(0.0, |c| c.1 * 100.0);
        match &o.result {
            Ok(d) => {
                wrong += (d.location != want) as usize;
                println!(
                    "{:<10} {:<6} {:>7.3} {:>7.3} {:>7.3}  {:<8} {:<9} {}",
                    want.name(),
                    format!("{loss:.0} %"),
                    d.alr[0].value,
                    d.alr[1].value,
                    d.alr[2].value,
                    d.location.name(),
                    d.severity.name(),
                    if d.location == want { "ok" } else { "WRONG" }
                );
            }
            Err(e) => {
                wrong += 1;
                println!(
                    "{:<10} {:<6} error: {e}",
                    want.name(),
                    format!("{loss:.0} %")
                );
            }
        }
    }
    println!();
    println!(
        "time: simulation {:.1} s, diagnosis {:.2} s on {}",
        t_sim.as_secs_f64(),
        t_diag.as_secs_f64(),
        backend.name()
    );
    if let Some(d) = &args.keep {
        println!("archives kept in {}", d.display());
    }
    Ok(if wrong == 0 && !summary.any_failed() {
        Outcome::Clean
    } else {
        Outcome::SomeFailed
    })
}

/// The fleet options as clap gives them when none is on the command line.
#[derive(clap::Parser)]
struct DefaultFleet {
    #[command(flatten)]
    fleet: FleetArgs,
}

/// Refuses fleet options without `--analytical`: the simulated demo has its own box and
/// settings, and ignored them without a word (even a `--gearbox` file that does not exist).
fn check_no_fleet_options(fleet: &FleetArgs) -> Result<()> {
    use clap::Parser;
    let default = DefaultFleet::try_parse_from(["demo"])
        .context("reading the fleet options' defaults")?
        .fleet;
    // Debug text compares every field, and FleetArgs has no PartialEq (GearboxArgs is not ours).
    anyhow::ensure!(
        format!("{fleet:?}") == format!("{default:?}"),
        "the fleet options (--gearbox, --ring, --samples, --snr-db, --depths, ...) apply only \
         with --analytical; the simulated demo always runs the paper's box (4 s records at \
         12 kHz, 40 dB SNR): add --analytical, or drop those options"
    );
    Ok(())
}

/// The `--keep` directory, created if need be; the error names it.
fn keep_dir(dir: &std::path::Path) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--keep {}: cannot create the directory", dir.display()))?;
    Ok(dir.to_path_buf())
}

/// Prints what failed outside the rows of the table: whole files and baseline records.
fn report_failures(rows: &[epicycle::fleet::record::RecordOutcome], summary: &JobSummary) {
    for o in rows.iter().filter(|o| o.record.is_none()) {
        if let Err(e) = &o.result {
            eprintln!("epicycle: error: {e}");
        }
    }
    for e in &summary.baseline_failures {
        eprintln!("epicycle: baseline: {e}");
    }
}

pub fn run(args: DemoArgs) -> Result<Outcome> {
    if !args.analytical {
        check_no_fleet_options(&args.fleet)?;
        return run_simulated(&args);
    }
    let config = args.fleet.config()?;
    let t0 = Instant::now();
    let fleet = config.generate()?;
    let t_synth = t0.elapsed();
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let dir = match &args.keep {
        Some(d) => keep_dir(d)?,
        None => tmp.path().to_path_buf(),
    };
    let (base, test) = (dir.join("baseline.h5"), dir.join("fleet.h5"));
    write_records(&base, &config, &fleet.baseline)?;
    write_records(&test, &config, &fleet.test)?;

    let backend = args.backend.open()?;
    let backend = backend.as_ref();
    let inputs = [test.clone()];
    let job = Job {
        baseline: Some(&base),
        baseline_map: None,
        inputs: &inputs,
        options: SourceOptions {
            chunk_records: 16,
            ..SourceOptions::default()
        },
        config: Default::default(),
        skip: None,
    };
    let t1 = Instant::now();
    let mut rows = Vec::new();
    let summary = run_job(&job, backend, |o| rows.push(o))?;
    let t_diag = t1.elapsed();
    report_failures(&rows, &summary);
    rows.retain(|o| o.record.is_some());

    for w in summary.warnings() {
        eprintln!("epicycle: warning: {w}");
    }
    let g = &config.gearbox;
    println!(
        "epicycle demo: gear set Na={} Ns={} Np={} P={} at {} rpm, {} records of {} samples at {} Hz, {} dB SNR",
        g.ring_teeth, g.sun_teeth, g.planet_teeth, g.planets, config.nominal_rpm,
        fleet.test.len(), config.sensor.n_samples, config.sensor.sample_rate_hz, config.sensor.snr_db
    );
    if let Some(r) = summary.primary() {
        println!(
            "baseline: {} healthy records; comb lines ring {} / sun {} / planet {}",
            r.baseline.records,
            r.plan.combs[0].lines.len(),
            r.plan.combs[1].lines.len(),
            r.plan.combs[2].lines.len()
        );
    }
    println!();
    println!(
        "{:<10} {:<9} {:>7} {:>7} {:>7}  {:<8} {:<9} verdict",
        "truth", "depth", "ring", "sun", "planet", "found", "severity"
    );
    let (mut right, mut graded, mut false_alarms, mut healthy) = (0, 0, 0, 0);
    for (o, truth) in rows.iter().zip(&fleet.test) {
        let want = truth.fault.map_or(Location::Healthy, Location::from);
        let class = depth_class(truth.depth);
        match &o.result {
            Ok(d) => {
                let verdict = if d.location == want {
                    "ok"
                } else if class == "small" {
                    "missed (small)"
                } else {
                    "WRONG"
                };
                if want == Location::Healthy {
                    healthy += 1;
                    false_alarms += (d.location != Location::Healthy) as usize;
                } else if class != "small" {
                    graded += 1;
                    right += (d.location == want) as usize;
                }
                println!(
                    "{:<10} {:<9} {:>7.3} {:>7.3} {:>7.3}  {:<8} {:<9} {}",
                    want.name(),
                    class,
                    d.alr[0].value,
                    d.alr[1].value,
                    d.alr[2].value,
                    d.location.name(),
                    d.severity.name(),
                    verdict
                );
            }
            Err(e) => println!("{:<10} {:<9} error: {e}", want.name(), class),
        }
    }
    println!();
    println!(
        "moderate and large faults located: {right} of {graded}; healthy records raising an alarm: {false_alarms} of {healthy}"
    );
    println!(
        "time: synthesis {:.2} s, diagnosis {:.2} s ({:.1} records/s, baseline included) on {}",
        t_synth.as_secs_f64(),
        t_diag.as_secs_f64(),
        (fleet.test.len() + fleet.baseline.len()) as f64 / t_diag.as_secs_f64(),
        backend.name()
    );
    if let Some(d) = &args.keep {
        println!("archives kept in {}", d.display());
    }
    Ok(
        if right == graded && false_alarms == 0 && !summary.any_failed() {
            Outcome::Clean
        } else {
            Outcome::SomeFailed
        },
    )
}
