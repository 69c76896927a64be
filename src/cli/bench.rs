//! `epicycle bench`: records/s and time per stage, on synthetic records.

use anyhow::{Context, Result};
use clap::Args;
use rand::SeedableRng;
use rayon::prelude::*;
use std::time::Instant;

use super::{BackendKind, Outcome};
use epicycle::archive::{ArchiveReader, Layout};
use epicycle::backend::gpu::{AdapterChoice, GpuBackend, GpuContext};
use epicycle::backend::{cpu::CpuBackend, Backend};
use epicycle::geometry::{Fault, Gearbox, GearboxSpec};
use epicycle::indicator::combine_baseline;
use epicycle::model::FaultModulation;
use epicycle::pipeline::prepare;
use epicycle::plan::{DiagnosisConfig, Plan};
use epicycle::spectrum::SpectrumAnalyzer;
use epicycle::synth::{
    add_noise, constant_speed_angles, ideal_condition, planetary_signal, write_records,
    FleetConfig, SensorConfig, SynthRecord,
};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Records to process.
    #[arg(long, default_value_t = 32)]
    pub records: usize,
    /// Samples per record.
    #[arg(long, default_value_t = 1 << 20)]
    pub samples: usize,
    /// Sample rate in Hz.
    #[arg(long, default_value_t = 20_000.0)]
    pub sample_rate: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// `cpu` (rayon), `gpu` (any adapter, lavapipe included), or `auto` (a hardware GPU if
    /// there is one).
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendKind,
}

pub fn run(args: BenchArgs) -> Result<Outcome> {
    let spec = GearboxSpec::paper_simulation();
    let gearbox = Gearbox::new(spec.clone())?;
    let rpm = 913.0;
    let sensor = SensorConfig {
        sample_rate_hz: args.sample_rate,
        n_samples: args.samples,
        ..SensorConfig::default()
    };
    // Two clean signals (healthy, sun fault), then fresh noise per record.
    let phi = constant_speed_angles(rpm / 60.0, args.sample_rate, args.samples);
    let clean: Vec<Vec<f64>> = [
        None,
        Some(FaultModulation::uniform(Fault::Sun, 8, 0.3, 0.05)),
    ]
    .into_iter()
    .map(|m| {
        planetary_signal(
            &gearbox,
            &sensor,
            &ideal_condition(&gearbox, &sensor, m),
            &phi,
        )
    })
    .collect();
    let records: Vec<SynthRecord> = (0..args.records)
        .into_par_iter()
        .map(|i| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
            let mut signal = clean[i % 2].clone();
            add_noise(&mut signal, 10.0, &mut rng);
            SynthRecord {
                id: format!("bench-{i}"),
                label: String::new(),
                fault: None,
                depth: 0.0,
                true_rpm: rpm,
                input_rpm: rpm * 1.004,
                signal,
            }
        })
        .collect();
    let dir = tempfile::tempdir().context("temporary directory")?;
    let path = dir.path().join("bench.h5");
    let fleet_cfg = FleetConfig {
        gearbox: spec,
        sensor: sensor.clone(),
        ..FleetConfig::default()
    };
    write_records(&path, &fleet_cfg, &records)?;
    drop(records);

    // Read: the archive in chunks of 16 records, as diagnose does.
    let t = Instant::now();
    let reader = ArchiveReader::open(&path, &Layout::default())?;
    let mut signals = Vec::with_capacity(args.records);
    let mut start = 0;
    while start < args.records {
        signals.extend(reader.read_records(start, 16)?);
        start += 16;
    }
    let t_read = t.elapsed().as_secs_f64();

    let df = args.sample_rate / args.samples as f64;
    let plan = Plan::new(gearbox, DiagnosisConfig::default(), rpm, df)?;
    let analyzer = SpectrumAnalyzer::new(args.samples, args.sample_rate);
    let rpms = vec![rpm * 1.004; signals.len()];

    // Each compute stage runs twice; the faster run counts (the first warms caches and pages).
    // FFT only: the same mean removal, window and real FFT, nothing else.
    let t_fft = best_of_two(|| {
        let total: f64 = signals
            .par_iter()
            .map(|s| analyzer.with_transform(s, |out| out[1].re))
            .sum();
        std::hint::black_box(total);
    });

    // Spectrum, floors, speed refinement and band limits.
    let run_prepare = || -> Result<Vec<_>> {
        signals
            .par_iter()
            .zip(&rpms)
            .map(|(s, &r)| prepare(&plan, &analyzer, s, r).map(|p| p.bands))
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| anyhow::anyhow!(e))
    };
    let t_prepare = best_of_two(|| {
        std::hint::black_box(run_prepare().ok());
    });
    let batch = run_prepare()?;

    let cpu = CpuBackend;
    let refs_of = |m: &[Vec<_>]| -> Vec<_> {
        let r: Vec<&[_]> = m.iter().step_by(2).map(|m: &Vec<_>| m.as_slice()).collect();
        combine_baseline(&r)
    };
    let gpu = match args.backend {
        BackendKind::Cpu => None,
        BackendKind::Gpu | BackendKind::Auto => {
            let choice = if args.backend == BackendKind::Gpu {
                AdapterChoice::Any
            } else {
                AdapterChoice::Hardware
            };
            match GpuContext::new(choice)? {
                Some(ctx) => Some(GpuBackend::new(ctx)?),
                None if args.backend == BackendKind::Gpu => {
                    anyhow::bail!("no GPU adapter found (use --backend cpu)")
                }
                None => None,
            }
        }
    };
    let (name, t_band, t_alr, t_transfer, bytes_up) = match &gpu {
        None => {
            let t_band = best_of_two(|| {
                std::hint::black_box(cpu.measure(&plan.config.comb, &batch).ok());
            });
            let measures = cpu.measure(&plan.config.comb, &batch)?;
            let baseline = refs_of(&measures);
            let t = Instant::now();
            std::hint::black_box(cpu.alr(&plan, &measures, &baseline)?);
            (cpu.name(), t_band, t.elapsed().as_secs_f64(), 0.0, 0u64)
        }
        Some(g) => {
            let measures = g.measure(&plan.config.comb, &batch)?;
            let baseline = refs_of(&measures);
            // Warm-up, then the timed fused run (band search and ALR on the device).
            g.run_timed(&plan.config.comb, &batch, Some((&plan, &baseline)), false)?;
            let (_, t) = g.run_timed(&plan.config.comb, &batch, Some((&plan, &baseline)), false)?;
            let transfer = (t.pack + t.upload + t.readback).as_secs_f64();
            (
                g.name(),
                t.band_search.as_secs_f64(),
                t.alr.as_secs_f64(),
                transfer,
                t.bytes_up,
            )
        }
    };

    let n = args.records as f64;
    let pipeline = t_prepare + t_band + t_alr + t_transfer;
    let threads = rayon::current_num_threads();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "backend": name, "threads": threads, "bytes_to_device": bytes_up, "records": args.records,
                "samples": args.samples, "lines": plan.n_lines(),
                "read_s": t_read, "fft_only_s": t_fft, "spectrum_speed_s": t_prepare,
                "band_search_s": t_band, "alr_s": t_alr, "transfer_s": t_transfer,
                "pipeline_records_per_s": n / pipeline, "fft_only_records_per_s": n / t_fft,
                "pipeline_over_fft": pipeline / t_fft,
            })
        );
    } else {
        println!(
            "epicycle bench: {} records × {} samples, {} comb lines, backend {}",
            args.records,
            args.samples,
            plan.n_lines(),
            name
        );
        let row = |name: &str, s: f64| {
            println!("  {name:<34} {:>9.3} s  {:>9.2} ms/record", s, s * 1e3 / n)
        };
        row("read (HDF5, chunks of 16)", t_read);
        row("FFT only (window + real FFT)", t_fft);
        row("spectrum + floors + speed + bands", t_prepare);
        row("band search (kurtosis, gate)", t_band);
        row("ALR", t_alr);
        row("transfers (pack, upload, readback)", t_transfer);
        if bytes_up > 0 {
            println!("  {:.1} MB to the device", bytes_up as f64 / 1e6);
        }
        println!(
            "  pipeline {:.1} records/s, FFT only {:.1} records/s: pipeline / FFT = {:.2}",
            n / pipeline,
            n / t_fft,
            pipeline / t_fft
        );
    }
    Ok(Outcome::Clean)
}

fn best_of_two(mut f: impl FnMut()) -> f64 {
    (0..2)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}
