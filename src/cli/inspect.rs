//! `epicycle inspect`: what an archive holds, and what `diagnose` would read from it.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

use super::diagnose::SourceArgs;
use super::{GearboxArgs, Outcome};
use epicycle::fleet::archive::contents;
use epicycle::fleet::source::Source;
use epicycle::method::geometry::Gearbox;
use epicycle::method::plan::{HarmonicsMode, Plan};

#[derive(Args, Debug)]
pub struct InspectArgs {
    /// The archive to look into.
    pub file: PathBuf,
    #[command(flatten)]
    pub gearbox: GearboxArgs,
    #[command(flatten)]
    pub source: SourceArgs,
}

pub fn run(args: InspectArgs) -> Result<Outcome> {
    println!("{}", args.file.display());
    let entries = match contents(&args.file, 200) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("epicycle: error: {e}");
            return Ok(Outcome::SomeFailed);
        }
    };
    for e in &entries {
        let shape = if e.shape.is_empty() {
            String::new()
        } else {
            format!(
                " [{}]",
                e.shape
                    .iter()
                    .map(|d| d.to_string())
                    .collect::<Vec<_>>()
                    .join(" × ")
            )
        };
        let attrs = if e.attributes.is_empty() {
            String::new()
        } else {
            format!("  attributes: {}", e.attributes.join(", "))
        };
        println!("  {:<28} {}{}{}", e.path, e.kind, shape, attrs);
    }
    if entries.len() == 200 {
        println!("  (first 200 objects)");
    }
    println!();
    if epicycle::fleet::archive::is_mat_file(&args.file) {
        print_mat_variables(&args);
    }
    let (gearbox, config) = args.gearbox.resolve()?;
    let source = match Source::open(&args.file, &args.source.options(gearbox)) {
        Ok(s) => s,
        Err(e) => {
            println!("diagnose would refuse it: {e}");
            return Ok(Outcome::SomeFailed);
        }
    };
    let n = source.reader.n_records();
    let m = source.reader.n_samples();
    let g = &source.gearbox;
    println!("diagnose would read:");
    println!(
        "  {n} records × {m} samples at {} Hz ({:.2} s, {:.4} Hz resolution)",
        epicycle::method::plan::compact(source.sample_rate_hz, None),
        m as f64 / source.sample_rate_hz,
        source.resolution_hz()
    );
    println!(
        "  gear set Na={} Ns={} Np={} P={}{}",
        g.ring_teeth,
        g.sun_teeth,
        g.planet_teeth,
        g.planets,
        g.planet_angles_deg
            .as_ref()
            .map_or(String::new(), |a| format!(", planet angles {a:?}°"))
    );
    // Speeds `diagnose` takes; the others fail their records there.
    if let Some(note) = source.gearbox_note() {
        println!("  warning: {note}");
    }
    let rpm: Vec<f64> = source
        .input_rpm
        .iter()
        .copied()
        .filter(|r| r.is_finite() && *r > 0.0)
        .collect();
    let (lo, hi) = rpm
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| {
            (a.min(r), b.max(r))
        });
    if !rpm.is_empty() {
        println!("  input speed {lo:.2} to {hi:.2} rpm");
    }
    let bad_speeds: Vec<usize> = (0..source.input_rpm.len())
        .filter(|&i| !(source.input_rpm[i].is_finite() && source.input_rpm[i] > 0.0))
        .collect();
    if let Some(&first) = bad_speeds.first() {
        println!(
            "  {} of the records' speeds are not a positive number (record {first}: {} rpm): \
             diagnose fails those records",
            bad_speeds.len(),
            source.input_rpm[first]
        );
    }
    println!(
        "  ids: {}, labels: {}",
        if source.reader.ids().is_some() {
            "yes"
        } else {
            "no"
        },
        if source.reader.labels().is_some() {
            "yes"
        } else {
            "no"
        }
    );
    // Would a plan at these settings accept the records? With the harmonics chosen from the
    // baseline (the default), `diagnose` takes those below the Nyquist frequency: the
    // fundamental must fit, and the settings' list is not used.
    let auto = config.harmonics.choose == HarmonicsMode::Auto;
    let mut config = config;
    if auto {
        config.model.mesh_harmonics = vec![1];
    }
    let verdict = Gearbox::new(g.clone())
        .map_err(|e| e.to_string())
        .and_then(|gb| {
            let rpm = if rpm.is_empty() {
                0.0
            } else {
                epicycle::method::spectrum::median(&rpm)
            };
            Plan::new(gb, config, rpm, source.resolution_hz()).map_err(|e| e.to_string())
        })
        .and_then(|plan| {
            plan.check_record(m, source.sample_rate_hz, plan.nominal.carrier_hz)
                .map(|_| plan)
        });
    match verdict {
        Ok(plan) if auto => {
            println!(
                "  records can be diagnosed: comb lines ring {} / sun {} / planet {} at the mesh \
                 fundamental; `diagnose` chooses up to {} mesh harmonics from the baseline, \
                 among those below the Nyquist frequency ([harmonics] choose = \"fixed\" takes \
                 [model] mesh_harmonics instead)",
                plan.combs[0].lines.len(),
                plan.combs[1].lines.len(),
                plan.combs[2].lines.len(),
                plan.config.harmonics.max_count
            );
            for w in plan.warnings() {
                println!("  warning: {w}");
            }
            Ok(Outcome::Clean)
        }
        Ok(plan) => {
            println!(
                "  records can be diagnosed: comb lines ring {} / sun {} / planet {} at mesh \
                 harmonics {:?}",
                plan.combs[0].lines.len(),
                plan.combs[1].lines.len(),
                plan.combs[2].lines.len(),
                plan.config.model.mesh_harmonics
            );
            for w in plan.warnings() {
                println!("  warning: {w}");
            }
            Ok(Outcome::Clean)
        }
        Err(why) => {
            println!("  records cannot be diagnosed: {why}");
            Ok(Outcome::SomeFailed)
        }
    }
}

/// What a MATLAB v7.3 file holds, in MATLAB's terms, and the flags that read it.
fn print_mat_variables(args: &InspectArgs) {
    println!("a MATLAB v7.3 file; its variables (as MATLAB shows them):");
    for v in epicycle::fleet::archive::mat_variables(&args.file).unwrap_or_default() {
        let shape: Vec<String> = v.matlab_shape.iter().map(|d| d.to_string()).collect();
        println!("  {:<28} {} {}", v.name, v.class, shape.join("×"));
    }
    match &args.source.mat_variable {
        Some(var) => println!(
            "records read from variable `{var}` (one row per record){}{}",
            args.source
                .mat_rpm_variable
                .as_ref()
                .map_or(String::new(), |r| format!(", speeds from `{r}`")),
            args.source
                .mat_fs_variable
                .as_ref()
                .map_or(String::new(), |f| format!(", sample rate from `{f}`"))
        ),
        None => println!(
            "name the records' variable with --mat-variable (and --mat-rpm-variable, \
             --mat-fs-variable or --input-rpm, --sample-rate)"
        ),
    }
    println!();
}
