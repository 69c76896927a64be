//! `epicycle bench`: records/s and time per stage, on synthetic records processed in chunks
//! (so that 10k records of 2^20 samples fit in memory).

use anyhow::{Context, Result};
use clap::Args;
use rand::SeedableRng;
use rayon::prelude::*;
use realfft::{RealFftPlanner, RealToComplex};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use super::{BackendKind, Outcome};
use epicycle::backend::cpu::{prepare, CpuBackend};
use epicycle::backend::gpu::{
    fft_passes, upload_bandwidth, AdapterChoice, GpuBackend, GpuContext, RecordTimings, Submission,
    DEVICE_STAGES, HOST_STAGES,
};
use epicycle::backend::{Backend, RawRecord, RecordBands};
use epicycle::fleet::archive::{ArchiveReader, Layout};
use epicycle::fleet::ingest::{Reader, WorkerPool};
use epicycle::fleet::source::{plan_for, Source, SourceOptions};
use epicycle::method::comb::LineMeasure;
use epicycle::method::geometry::{Fault, Gearbox, GearboxSpec};
use epicycle::method::indicator::combine_baseline;
use epicycle::method::model::{FaultModulation, Templates};
use epicycle::method::plan::{DiagnosisConfig, Plan};
use epicycle::method::screen;
use epicycle::method::spectrum::SpectrumAnalyzer;
use epicycle::method::track::{line_band, ridge, track, TrackingMode};
use epicycle::simulate::synth::{
    add_noise, constant_speed_angles, ideal_condition, planetary_signal, write_records,
    FleetConfig, SensorConfig, SpeedProfile, SynthRecord,
};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Records to process.
    #[arg(long, default_value_t = 32,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub records: usize,
    /// Samples per record.
    #[arg(long, default_value_t = 1 << 20)]
    pub samples: usize,
    /// Sample rate in Hz.
    #[arg(long, default_value_t = 20_000.0)]
    pub sample_rate: f64,
    /// Records generated and processed at a time.
    #[arg(long, default_value_t = 256,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub chunk: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// `cpu` (rayon), `gpu` (any adapter, lavapipe included), or `auto` (a hardware GPU if
    /// there is one).
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendKind,
    /// The records' sample type: `f32`, or `int16` ADC counts (the signals quantized; the
    /// GPU backend then uploads the counts as stored, half the bytes). The CPU stages and the
    /// archive read run on f32 either way (the counts' f32 values for `int16`).
    #[arg(long, value_enum, default_value = "f32")]
    pub dtype: BenchDtype,
    /// Instead of benchmarking, print as JSON the plan `diagnose` builds against this baseline
    /// archive at the default settings (lines, bands, regions, speed references), for
    /// `benches/numpy_reference.py`.
    #[arg(long, value_name = "BASELINE.h5")]
    pub dump_plan: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchDtype {
    F32,
    Int16,
}

impl BenchDtype {
    fn size(self) -> usize {
        match self {
            BenchDtype::F32 => 4,
            BenchDtype::Int16 => 2,
        }
    }
}

#[derive(Default)]
struct Stages {
    /// The floor: f32 Hann window and real FFT of each record, over all threads.
    floor: f64,
    /// The stages of `prepare`, each timed alone over all threads: the amplitude spectrum
    /// (mean removal, window, FFT, magnitudes up to the plan's highest bin) and the envelope
    /// witness; `prepare` is all of it with the floors, the speed and the bands.
    spectrum: f64,
    envelope: f64,
    /// The sample screen's one pass (the sum, the extremes, equal neighbours), which
    /// `prepare` takes instead of the spectrum stage's plain sum.
    screen: f64,
    /// A plan for these records: cold (templates evaluated) and with the templates cached.
    plan_cold: f64,
    plan_cached: f64,
    /// Order tracking per record: the ridge alone (what `auto` costs on a steady record),
    /// and ridge + demodulation + resampling (a record that is tracked).
    track_ridge: f64,
    track_full: f64,
    /// One FFT on one thread, for comparison with the tracking times.
    track_fft: f64,
    read: f64,
    read_records: usize,
    /// The same read through a worker process (start, frames, exit).
    read_worker: Option<f64>,
    /// The same read by a worker kept from an earlier file, as every file after the first of
    /// a `diagnose` run is read (request `O`, frames; no process start).
    read_kept_worker: Option<f64>,
    fft: f64,
    prepare: f64,
    band: f64,
    alr: f64,
    transfer: f64,
    bytes_up: u64,
    /// The GPU backend's whole `measure_records` (raw samples in, measures out).
    gpu: Option<GpuStages>,
}

#[derive(Default)]
struct GpuStages {
    /// Wall time of `measure_records` over all timed chunks.
    end_to_end: f64,
    stages: RecordTimings,
    /// Host to device, bytes/s (`write_buffer` + submit, best of three).
    bandwidth: f64,
}

pub fn run(args: BenchArgs) -> Result<Outcome> {
    if let Some(baseline) = &args.dump_plan {
        return dump_plan(baseline);
    }
    let spec = GearboxSpec::paper_simulation();
    let gearbox = Gearbox::new(spec.clone())?;
    let rpm = 913.0;
    let sensor = SensorConfig {
        sample_rate_hz: args.sample_rate,
        n_samples: args.samples,
        ..SensorConfig::default()
    };
    sensor.validate().context("--samples / --sample-rate")?;
    // A chunk's records are all held at once (records are generated chunk by chunk).
    let held = args.chunk.max(2).min(args.records).max(1);
    if held.saturating_mul(args.samples) > epicycle::simulate::MAX_TOTAL_SAMPLES {
        anyhow::bail!(
            "--chunk {} of --samples {} holds {held} records at once, more than {} samples; \
             use a smaller --chunk",
            args.chunk,
            args.samples,
            epicycle::simulate::MAX_TOTAL_SAMPLES
        );
    }
    // Two clean signals (healthy, sun fault); each record adds its own noise.
    let phi = constant_speed_angles(rpm / 60.0, args.sample_rate, args.samples);
    let clean: Vec<Vec<f64>> = [
        None,
        Some(FaultModulation::uniform(Fault::Sun, 8, 0.3, 0.05)),
    ]
    .into_par_iter()
    .map(|m| {
        let condition = ideal_condition(&gearbox, &sensor, m);
        planetary_signal(&gearbox, &sensor, &condition, &phi)
    })
    .collect();
    let make = |range: std::ops::Range<usize>| -> Vec<Vec<f64>> {
        range
            .into_par_iter()
            .map(|i| {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
                let mut signal = clean[i % 2].clone();
                add_noise(&mut signal, 10.0, &mut rng);
                signal
            })
            .collect()
    };

    let df = args.sample_rate / args.samples as f64;
    let mut st = Stages::default();
    let config = DiagnosisConfig::default();
    let t = Instant::now();
    let templates = Templates::compute(&gearbox, &config.model)?;
    let plan = Plan::with_templates(gearbox.clone(), config.clone(), templates, rpm, df)?;
    st.plan_cold = t.elapsed().as_secs_f64();
    std::hint::black_box(Plan::new(gearbox.clone(), config.clone(), rpm, df)?);
    let t = Instant::now();
    std::hint::black_box(Plan::new(gearbox, config, rpm, df)?);
    st.plan_cached = t.elapsed().as_secs_f64();
    let analyzer = SpectrumAnalyzer::new(args.samples, args.sample_rate);
    let input_rpm = rpm * 1.004;
    let gpu = open_gpu(args.backend)?;
    let cpu = CpuBackend;
    let name = gpu.as_ref().map_or(cpu.name(), |g| g.name());
    if let Some(g) = &gpu {
        let bytes = (256usize << 20).min(g.context().limits.max_buffer_size as usize);
        st.gpu = Some(GpuStages {
            bandwidth: upload_bandwidth(g, bytes)?,
            ..GpuStages::default()
        });
    }
    let chunk = args.chunk.max(2);
    let floor = FftFloor::new(args.samples);

    // Reading: one chunk written to HDF5 and read back as `diagnose` reads it.
    {
        let n = chunk.min(args.records).max(1);
        let signals = make(0..n);
        let dir = tempfile::tempdir().context("temporary directory")?;
        let path = dir.path().join("bench.h5");
        let records: Vec<SynthRecord> = signals
            .into_iter()
            .enumerate()
            .map(|(i, signal)| SynthRecord {
                id: format!("bench-{i}"),
                label: String::new(),
                fault: None,
                depth: 0.0,
                true_rpm: rpm,
                speed: epicycle::simulate::synth::SpeedProfile::Constant,
                input_rpm,
                signal,
            })
            .collect();
        let fleet_cfg = FleetConfig {
            gearbox: spec,
            sensor: sensor.clone(),
            ..FleetConfig::default()
        };
        write_records(&path, &fleet_cfg, &records)?;
        drop(records);
        let t = Instant::now();
        let reader = ArchiveReader::open(&path, &Layout::default())?;
        let mut start = 0;
        while start < n {
            std::hint::black_box(reader.read_block(start, 16)?);
            start += 16;
        }
        st.read = t.elapsed().as_secs_f64();
        st.read_records = n;
        drop(reader);
        // The same through a worker process, as `diagnose` reads by default (one worker
        // reads the metadata and then the records).
        if let Ok(exe) = std::env::current_exe() {
            let t = Instant::now();
            let reader = Reader::open_to_read(&path, &Layout::default(), Some(&exe))?;
            let mut start = 0;
            while start < n {
                std::hint::black_box(reader.read_block(start, 16)?);
                start += 16;
            }
            drop(reader);
            st.read_worker = Some(t.elapsed().as_secs_f64());
            let pool = WorkerPool::new();
            let read_all = |reader: Reader| -> Result<()> {
                let mut start = 0;
                while start < n {
                    std::hint::black_box(reader.read_block(start, 16)?);
                    start += 16;
                }
                Ok(())
            };
            let open =
                || Reader::open_with(&path, &Layout::default(), Some(&exe), true, Some(&pool));
            read_all(open()?)?;
            let t = Instant::now();
            read_all(open()?)?;
            st.read_kept_worker = Some(t.elapsed().as_secs_f64());
        }
    }

    // Order tracking on a few records whose speed drifts by ±3 %.
    {
        let n = chunk.min(args.records).clamp(1, 16);
        let profile = SpeedProfile::Drift {
            depth: 0.03,
            phase: 0.4,
        };
        let phi = profile.angles(rpm / 60.0, args.sample_rate, args.samples);
        let gearbox = &plan.gearbox;
        let clean = planetary_signal(
            gearbox,
            &sensor,
            &ideal_condition(gearbox, &sensor, None),
            &phi,
        );
        let drifting: Vec<Vec<f32>> = (0..n)
            .map(|i| {
                let mut s = clean.clone();
                add_noise(
                    &mut s,
                    10.0,
                    &mut rand_chacha::ChaCha8Rng::seed_from_u64(i as u64),
                );
                s.into_iter().map(|v| v as f32).collect()
            })
            .collect();
        let fc = input_rpm / 60.0;
        // Tracking works on the record's transform, which the record's spectrum pays for:
        // only what tracking adds is timed.
        for s in &drifting {
            analyzer.with_transform(s, |x| {
                let t = Instant::now();
                let band = line_band(x, args.samples, args.sample_rate, fc, &plan.track_target);
                std::hint::black_box(band.and_then(|b| ridge(&b, fc, &plan.track_target)).ok());
                st.track_ridge += t.elapsed().as_secs_f64() / n as f64;
                let t = Instant::now();
                let r = track(
                    s,
                    x,
                    args.sample_rate,
                    fc,
                    &plan.track_target,
                    TrackingMode::On,
                    1.0,
                );
                std::hint::black_box(r);
                st.track_full += t.elapsed().as_secs_f64() / n as f64;
            });
        }
        let t = Instant::now();
        for s in &drifting {
            std::hint::black_box(analyzer.with_transform(s, |out| out[1].re));
        }
        st.track_fft = t.elapsed().as_secs_f64() / n as f64;
    }

    // A baseline from the first records, then every chunk through every stage. The first
    // chunk runs once untimed to warm caches, pages and (on a GPU) pipelines.
    // int16: counts of an ADC whose full scale is four times the clean healthy peak.
    let peak = clean[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let counts_per_unit = f64::from(i16::MAX) / (4.0 * peak.max(f64::MIN_POSITIVE));
    let to_f32 = |s: Vec<Vec<f64>>| -> Vec<Vec<f32>> {
        s.into_iter()
            .map(|r| match args.dtype {
                BenchDtype::F32 => r.into_iter().map(|v| v as f32).collect(),
                BenchDtype::Int16 => r
                    .into_iter()
                    .map(|v| (v * counts_per_unit).round().clamp(-32768.0, 32767.0) as f32)
                    .collect(),
            })
            .collect()
    };
    let first = run_prepare(&plan, &analyzer, &to_f32(make(0..chunk.min(8))), input_rpm)?;
    let base_measures = cpu.measure(&plan.config.comb, &first)?;
    let refs: Vec<&[LineMeasure]> = base_measures.iter().map(|m| m.as_slice()).collect();
    let baseline = combine_baseline(&refs);

    let mut done = 0;
    let mut warm = false;
    while done < args.records {
        let n = chunk.min(args.records - done);
        let signals = to_f32(make(done..done + n));
        let timed = warm;
        // The stages one after the other, each over all threads. `prepare` runs them (and
        // the floors, the speed and the bands) in one go per record.
        let t_floor = timed_sum(|| floor.run(&signals));
        let t_screen = timed_sum(|| {
            signals
                .par_iter()
                .map(|s| screen::sum_and_screen(&plan.config.screen, s).0)
                .sum()
        });
        let t_fft = timed_sum(|| {
            signals
                .par_iter()
                .map(|s| analyzer.with_transform(s, |out| out[1].re as f64))
                .sum()
        });
        let t_spectrum = timed_sum(|| {
            signals
                .par_iter()
                .map(|s| run_spectrum(&plan, &analyzer, s, input_rpm))
                .sum()
        });
        // The witness reads the record's own transform: what it adds is timed.
        let t_envelope = (timed_sum(|| {
            signals
                .par_iter()
                .map(|s| run_envelope(&plan, &analyzer, s, input_rpm))
                .sum()
        }) - t_fft)
            .max(0.0);
        let t = Instant::now();
        let batch = run_prepare(&plan, &analyzer, &signals, input_rpm)?;
        let t_prepare = t.elapsed().as_secs_f64();
        // The GPU backend's whole record: raw samples up, measures back.
        let gpu_run = match &gpu {
            Some(g) => {
                // The counts as stored (exact: each value is an integer within i16).
                let counts: Vec<Vec<i16>> = match args.dtype {
                    BenchDtype::F32 => Vec::new(),
                    BenchDtype::Int16 => signals
                        .iter()
                        .map(|s| s.iter().map(|&v| v as i16).collect())
                        .collect(),
                };
                let raw: Vec<RawRecord> = match args.dtype {
                    BenchDtype::F32 => signals
                        .iter()
                        .map(|s| RawRecord {
                            samples: s.into(),
                            input_rpm,
                        })
                        .collect(),
                    BenchDtype::Int16 => counts
                        .iter()
                        .map(|s| RawRecord {
                            samples: s.as_slice().into(),
                            input_rpm,
                        })
                        .collect(),
                };
                // End to end as `diagnose` runs it (double-buffered), then once more with
                // every stage waited for, for the time of each.
                let t = Instant::now();
                let (out, _) = g.measure_records_with(
                    &plan,
                    args.sample_rate,
                    &raw,
                    Some(&baseline),
                    Submission::Overlapped,
                    None,
                )?;
                let wall = t.elapsed().as_secs_f64();
                if let Some(e) = out.iter().find_map(|m| m.as_ref().err()) {
                    anyhow::bail!("the GPU backend refused a bench record: {e}");
                }
                let (_, stages) =
                    g.measure_records_timed(&plan, args.sample_rate, &raw, Some(&baseline))?;
                Some((wall, stages))
            }
            None => None,
        };
        drop(signals);
        let (band, alr, transfer, bytes) = match &gpu {
            None => {
                let t = Instant::now();
                let m = cpu.measure(&plan.config.comb, &batch)?;
                let band = t.elapsed().as_secs_f64();
                let t = Instant::now();
                std::hint::black_box(cpu.alr(&plan, &m, &baseline)?);
                (band, t.elapsed().as_secs_f64(), 0.0, 0)
            }
            Some(g) => {
                let (_, t) =
                    g.run_timed(&plan.config.comb, &batch, Some((&plan, &baseline)), false)?;
                (
                    t.band_search.as_secs_f64(),
                    t.alr.as_secs_f64(),
                    (t.pack + t.upload + t.readback).as_secs_f64(),
                    t.bytes_up,
                )
            }
        };
        if !timed {
            warm = true;
            continue;
        }
        st.floor += t_floor;
        st.fft += t_fft;
        st.spectrum += t_spectrum;
        st.envelope += t_envelope;
        st.screen += t_screen;
        st.prepare += t_prepare;
        st.band += band;
        st.alr += alr;
        st.transfer += transfer;
        st.bytes_up += bytes;
        if let (Some(acc), Some((wall, stages))) = (st.gpu.as_mut(), gpu_run) {
            acc.end_to_end += wall;
            acc.stages.add(&stages);
        }
        done += n;
    }

    report(&args, &plan, &name, &st);
    Ok(Outcome::Clean)
}

fn open_gpu(kind: BackendKind) -> Result<Option<GpuBackend>> {
    let choice = match kind {
        BackendKind::Cpu => return Ok(None),
        BackendKind::Gpu => AdapterChoice::Any,
        BackendKind::Auto => AdapterChoice::Hardware,
    };
    match GpuContext::new(choice) {
        Ok(Some(ctx)) => Ok(Some(GpuBackend::new(ctx)?)),
        Ok(None) if kind == BackendKind::Gpu => {
            anyhow::bail!("no GPU adapter found (use --backend cpu)")
        }
        Ok(None) => Ok(None),
        // `auto` runs on the CPU where the GPU cannot serve, as `diagnose` does, but says why
        // (a `WGPU_BACKEND` that selects nothing, a device that does not open).
        Err(e) if kind == BackendKind::Auto => {
            eprintln!("epicycle: warning: GPU unavailable, using the CPU: {e}");
            Ok(None)
        }
        Err(e) => Err(e.into()),
    }
}

/// Why the GPU backend ran none of the bench's records on the device.
fn why_not_on_device(samples: usize) -> String {
    if !samples.is_power_of_two() {
        format!(
            "the record length {samples} is not a power of two: the device's FFT takes \
             powers of two only, so the GPU backend ran every record on the CPU"
        )
    } else {
        "the GPU backend handed every record to the CPU".into()
    }
}

/// Seconds `f` takes; its result is kept from the optimiser.
fn timed_sum(f: impl FnOnce() -> f64) -> f64 {
    let t = Instant::now();
    std::hint::black_box(f());
    t.elapsed().as_secs_f64()
}

/// The floor any batch analyzer pays: an f32 Hann window and a forward real FFT of each record
/// (realfft), spread over all threads, each with its own buffers.
struct FftFloor {
    window: Vec<f32>,
    fft: Arc<dyn RealToComplex<f32>>,
}

impl FftFloor {
    fn new(n: usize) -> Self {
        let window = (0..n)
            .map(|k| (0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()) as f32)
            .collect();
        let fft = RealFftPlanner::<f32>::new().plan_fft_forward(n);
        FftFloor { window, fft }
    }

    fn run(&self, records: &[Vec<f32>]) -> f64 {
        records
            .par_iter()
            .map_init(
                || {
                    (
                        self.fft.make_input_vec(),
                        self.fft.make_output_vec(),
                        self.fft.make_scratch_vec(),
                    )
                },
                |(input, output, scratch), record| {
                    for ((x, &s), &w) in input.iter_mut().zip(record).zip(&self.window) {
                        *x = s * w;
                    }
                    // Lengths come from the plan: the transform cannot fail.
                    let _ = self.fft.process_with_scratch(input, output, scratch);
                    output[1].re as f64
                },
            )
            .sum()
    }
}

/// Stage: the record's amplitude spectrum up to the highest bin the plan reads (as `prepare`
/// takes it at the given speed, before the speed is refined).
fn run_spectrum(plan: &Plan, analyzer: &SpectrumAnalyzer, signal: &[f32], input_rpm: f64) -> f64 {
    let margin = plan.config.speed.tolerance + plan.config.tracking.max_variation;
    let fc = input_rpm / 60.0;
    let max_bin = (plan.max_order * fc * (1.0 + margin) / analyzer.df()).ceil() as usize + 2;
    analyzer.analyze(signal, max_bin).magnitude[1]
}

/// Stage: the envelope witness of one record at the given speed.
/// (The record's transform, then the witness from its bins.)
fn run_envelope(plan: &Plan, analyzer: &SpectrumAnalyzer, signal: &[f32], input_rpm: f64) -> f64 {
    analyzer.with_transform(signal, |bins| {
        let lines = plan
            .envelope
            .measure(bins, analyzer.df(), input_rpm / 60.0, &plan.config.comb);
        lines.iter().map(|l| l.magnitude).sum()
    })
}

/// The GPU section of the report: where each stage ran, the time per stage, the measured
/// host-to-device bandwidth, records/s end to end and the fraction of the transfer bound.
fn gpu_report(args: &BenchArgs, g: &GpuStages) -> serde_json::Value {
    let t = &g.stages;
    let s = |d: std::time::Duration| d.as_secs_f64();
    let n = args.records as f64;
    let records_per_s = n / g.end_to_end;
    let bytes_per_record = (args.samples * args.dtype.size()) as f64;
    // What the device did: nothing to report where it took no record (null, not zeros or
    // the CPU's rate under the device's name).
    let on_device = t.device_records > 0;
    let device = |v: serde_json::Value| {
        if on_device {
            v
        } else {
            serde_json::Value::Null
        }
    };
    serde_json::json!({
        // Stages name where they ran only if the device took any record.
        "device_stages": if on_device { &DEVICE_STAGES[..] } else { &[][..] },
        "host_stages": HOST_STAGES,
        "not_on_device": (!on_device).then(|| why_not_on_device(args.samples)),
        "fft_passes": device(fft_passes(args.samples).into()),
        "stage_timing": "a second, timed run: wall time of each stage's submit to its completion (no timestamp queries); end_to_end_s is the double-buffered run",
        "device_s": device(serde_json::json!({
            "upload": s(t.upload), "fft": s(t.fft), "spectrum": s(t.spectrum),
            "floors": s(t.floors), "smear_test+speed": s(t.speed),
            "band_search": s(t.band_search), "alr": s(t.alr),
            "envelope": s(t.envelope), "readback": s(t.readback),
        })),
        "host_s": {
            "bands": s(t.host_bands),
            "cpu_records": s(t.cpu_records_time),
        },
        "device_records": t.device_records, "cpu_records": t.cpu_records,
        "bytes_up": t.bytes_up, "bytes_down": t.bytes_down,
        "bytes_down_envelope": t.bytes_down_envelope,
        "end_to_end_s": g.end_to_end, "records_per_s": records_per_s,
        "h2d_bytes_per_s": g.bandwidth, "bytes_per_record": bytes_per_record,
        "dtype": format!("{:?}", args.dtype).to_lowercase(),
        // Measured: what the timed run sent up per device record (samples, means, uniforms).
        "bytes_up_per_record": device((t.bytes_up as f64 / t.device_records.max(1) as f64).into()),
        "pcie_fraction": device((records_per_s * bytes_per_record / g.bandwidth).into()),
    })
}

/// The plan `diagnose` builds against `baseline` at the default settings, as the JSON that
/// `benches/numpy_reference.py` reads: comb lines in the flat layout, the hypotheses' ranges
/// in it, the regions, the speed's reference lines and the comb settings.
fn dump_plan(baseline: &Path) -> Result<Outcome> {
    let options = SourceOptions {
        chunk_records: 64,
        ..SourceOptions::default()
    };
    let source = Source::open(baseline, &options)?;
    let plan = plan_for(DiagnosisConfig::default(), &source, &[])?;
    let comb = &plan.config.comb;
    let lines: Vec<serde_json::Value> = plan
        .lines()
        .map(|l| {
            serde_json::json!({
                "order": l.order, "max_half_width_orders": l.max_half_width_orders,
                "region": l.region,
            })
        })
        .collect();
    let ranges: Vec<[usize; 2]> = plan
        .fault_ranges()
        .iter()
        .map(|r| [r.start, r.end])
        .collect();
    println!(
        "{}",
        serde_json::json!({
            "harmonics": plan.harmonics(), "resolution_hz": plan.resolution_hz,
            "tolerance": plan.config.speed.tolerance,
            "max_variation": plan.config.tracking.max_variation, "max_order": plan.max_order,
            "regions": plan.regions, "reference_lines": plan.reference_lines,
            "comb": {
                "min_half_width_bins": comb.min_half_width_bins, "floor_gate": comb.floor_gate,
                "floor_quantile": comb.floor_quantile, "kurtosis_rise": comb.kurtosis_rise,
            },
            "lines": lines, "fault_ranges": ranges,
        })
    );
    Ok(Outcome::Clean)
}

fn run_prepare(
    plan: &Plan,
    analyzer: &SpectrumAnalyzer,
    signals: &[Vec<f32>],
    input_rpm: f64,
) -> Result<Vec<RecordBands>> {
    signals
        .par_iter()
        .map(|s| prepare(plan, analyzer, s, input_rpm).map(|p| p.bands))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| anyhow::anyhow!(e))
}

fn report(args: &BenchArgs, plan: &Plan, name: &str, st: &Stages) {
    let n = args.records as f64;
    let read_per_record = st.read / st.read_records as f64;
    let read_worker_per_record = st.read_worker.map(|w| w / st.read_records as f64);
    let read_kept_per_record = st.read_kept_worker.map(|w| w / st.read_records as f64);
    let pipeline = st.prepare + st.band + st.alr + st.transfer;
    // What `prepare` does besides the spectrum and the witness: floors, speed, bands.
    let rest = (st.prepare - st.spectrum - st.envelope).max(0.0);
    let threads = rayon::current_num_threads();
    let gpu = st.gpu.as_ref().map(|g| gpu_report(args, g));
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "gpu": gpu,
                "backend": name, "threads": threads, "records": args.records,
                "samples": args.samples, "lines": plan.n_lines(), "bytes_to_device": st.bytes_up,
                "plan_cold_s": st.plan_cold, "plan_cached_s": st.plan_cached,
                "read_s_per_record": read_per_record,
                "read_worker_s_per_record": read_worker_per_record,
                "read_worker_over_in_process": read_worker_per_record.map(|w| w / read_per_record),
                "read_kept_worker_s_per_record": read_kept_per_record,
                "read_kept_worker_over_in_process": read_kept_per_record.map(|w| w / read_per_record),
                "floor_f32_fft_s": st.floor, "floor_records_per_s": n / st.floor,
                "fft_only_s": st.fft, "spectrum_s": st.spectrum, "envelope_s": st.envelope,
                "screen_s": st.screen,
                "floors_speed_bands_s": rest,
                "spectrum_speed_s": st.prepare, "band_search_s": st.band, "alr_s": st.alr,
                "transfer_s": st.transfer, "pipeline_records_per_s": n / pipeline,
                "track_ridge_s_per_record": st.track_ridge, "track_full_s_per_record": st.track_full,
                "fft_one_thread_s_per_record": st.track_fft,
                "fft_only_records_per_s": n / st.fft, "pipeline_over_fft": pipeline / st.fft,
                "pipeline_over_floor": pipeline / st.floor,
            })
        );
        return;
    }
    println!(
        "epicycle bench: {} records × {} samples, {} comb lines, {} threads, backend {}",
        args.records,
        args.samples,
        plan.n_lines(),
        threads,
        name
    );
    println!(
        "  plan: {:.2} ms (templates evaluated), {:.3} ms (templates cached)",
        st.plan_cold * 1e3,
        st.plan_cached * 1e3
    );
    let row =
        |what: &str, s: f64| println!("  {what:<38} {:>9.3} s  {:>9.3} ms/record", s, s * 1e3 / n);
    println!(
        "  {:<38} {:>11}  {:>9.3} ms/record ({} records)",
        "read (HDF5, chunks of 16)",
        "",
        read_per_record * 1e3,
        st.read_records
    );
    if let Some(w) = read_worker_per_record {
        println!(
            "  {:<38} {:>11}  {:>9.3} ms/record ({:.0} % of in-process speed)",
            "read (worker process, chunks of 16)",
            "",
            w * 1e3,
            100.0 * read_per_record / w
        );
    }
    if let Some(w) = read_kept_per_record {
        println!(
            "  {:<38} {:>11}  {:>9.3} ms/record ({:.0} % of in-process speed)",
            "read (kept worker: files after the 1st)",
            "",
            w * 1e3,
            100.0 * read_per_record / w
        );
    }
    row("floor: f32 window + real FFT", st.floor);
    row("FFT only (f64 window + real FFT)", st.fft);
    row("  spectrum (mean, window, FFT, |V|)", st.spectrum);
    row("  envelope witness", st.envelope);
    row("  sample screen (sum, extremes, runs)", st.screen);
    row("  floors + speed + bands (the rest)", rest);
    row("spectrum + floors + speed + bands", st.prepare);
    row("band search (kurtosis, gate)", st.band);
    row("ALR", st.alr);
    row("transfers (pack, upload, readback)", st.transfer);
    if st.bytes_up > 0 {
        println!(
            "  {:.1} MB to the device ({:.0} KB/record)",
            st.bytes_up as f64 / 1e6,
            st.bytes_up as f64 / 1e3 / n
        );
    }
    if let Some(g) = &gpu {
        let (on, off) = (
            g["device_records"].as_u64().unwrap_or(0),
            g["cpu_records"].as_u64().unwrap_or(0),
        );
        match g["not_on_device"].as_str() {
            None => println!(
                "  gpu measure_records (raw samples in, measures out): {:.1} records/s, {on} \
                 of {} records on the device; host→device {:.2} GB/s measured, {:.1} % of \
                 that bound; stages (wall per submit): {}",
                g["records_per_s"].as_f64().unwrap_or(0.0),
                on + off,
                g["h2d_bytes_per_s"].as_f64().unwrap_or(0.0) / 1e9,
                100.0 * g["pcie_fraction"].as_f64().unwrap_or(0.0),
                g["device_s"]
            ),
            Some(why) => println!(
                "  gpu measure_records: 0 of {} records ran on the device ({why}); \
                 {:.1} records/s, all on the CPU",
                on + off,
                g["records_per_s"].as_f64().unwrap_or(0.0),
            ),
        }
    }
    println!(
        "  order tracking, one thread, ±3 % drift: ridge {:.2} ms, full {:.2} ms per record \
         (one FFT: {:.2} ms; {:.2}× and {:.2}× of it)",
        st.track_ridge * 1e3,
        st.track_full * 1e3,
        st.track_fft * 1e3,
        st.track_ridge / st.track_fft,
        st.track_full / st.track_fft
    );
    println!(
        "  pipeline {:.1} records/s, floor {:.1} records/s: pipeline / floor = {:.2} \
         (pipeline / f64 FFT = {:.2})",
        n / pipeline,
        n / st.floor,
        pipeline / st.floor,
        pipeline / st.fft
    );
}
