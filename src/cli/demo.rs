//! `epicycle demo`: the main job with no input. A labelled synthetic fleet is generated from
//! the analytical model (noise, manufacturing scatter, speed known to ±1 %), written as HDF5,
//! diagnosed, and compared with the truth.

use anyhow::{Context, Result};
use clap::Args;
use std::time::Instant;

use super::synth::FleetArgs;
use super::{BackendArgs, Outcome};
use epicycle::indicator::Location;
use epicycle::pipeline::{run_job, Job, SourceOptions};
use epicycle::synth::{depth_class, write_records};

#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Keep the generated archives in this directory (default: a temporary one).
    #[arg(long, value_name = "DIR")]
    pub keep: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

pub fn run(args: DemoArgs) -> Result<Outcome> {
    let config = args.fleet.config()?;
    let t0 = Instant::now();
    let fleet = config.generate()?;
    let t_synth = t0.elapsed();
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let dir = match &args.keep {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.clone()
        }
        None => tmp.path().to_path_buf(),
    };
    let (base, test) = (dir.join("baseline.h5"), dir.join("fleet.h5"));
    write_records(&base, &config, &fleet.baseline)?;
    write_records(&test, &config, &fleet.test)?;

    let backend = args.backend.open()?;
    let backend = backend.as_ref();
    let inputs = [test.clone()];
    let job = Job {
        baseline: &base,
        inputs: &inputs,
        options: SourceOptions {
            chunk_records: 16,
            ..SourceOptions::default()
        },
        config: Default::default(),
    };
    let t1 = Instant::now();
    let mut rows = Vec::new();
    let summary = run_job(&job, backend, |o| rows.push(o))?;
    let t_diag = t1.elapsed();

    for w in summary.plan.warnings() {
        eprintln!("epicycle: warning: {w}");
    }
    let g = &config.gearbox;
    println!(
        "epicycle demo: gear set Na={} Ns={} Np={} P={} at {} rpm, {} records of {} samples at {} Hz, {} dB SNR",
        g.ring_teeth, g.sun_teeth, g.planet_teeth, g.planets, config.nominal_rpm,
        fleet.test.len(), config.sensor.n_samples, config.sensor.sample_rate_hz, config.sensor.snr_db
    );
    println!(
        "baseline: {} healthy records; comb lines ring {} / sun {} / planet {}",
        summary.baseline.records,
        summary.plan.combs[0].lines.len(),
        summary.plan.combs[1].lines.len(),
        summary.plan.combs[2].lines.len()
    );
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
