//! The whole record on the device (issue #14): raw f32 samples go up once; the windowed real
//! FFT, the amplitude spectrum, the regional noise floors, the band search, the ALR and the
//! envelope witness (`gpu::envelope`) run in WGSL. The host reads back only what its own
//! stages need: a few bins around the speed reference lines and the floors (smear test and
//! speed refinement, then the bands), and then the measures: lines, ALRs, envelope lines.
//!
//! Records the device does not take go to the CPU oracle, whole: lengths that are not powers
//! of two (no Bluestein path), records the plan wants order tracked (`tracking = on`, or a
//! smeared line under `auto`), and records whose speed, samples or length `prepare` refuses,
//! the screen's clipped and dropped-out records among them (so that their reasons are the
//! CPU's own).

use rayon::prelude::*;
use rustfft::num_complex::Complex32;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::envelope::{EnvelopePipelines, EnvelopeRun};
use super::{
    backend_error, grid, grid_of, pods, to_gpu, AlrGpu, AlrParams, BandGpu, CombParams, GpuBackend,
    MeasureGpu, PendingRead,
};
use crate::backend::cpu::{analyzer, line_bands, speed_not_found, CpuBackend};
use crate::backend::{refuse_unfinite, Backend, Measured, RawRecord, RecordMeasures, SampleSlice};
use crate::error::Result;
use crate::method::comb::{Band, LineMeasure};
use crate::method::indicator::Alr;
use crate::method::plan::Plan;
use crate::method::screen::sum_and_screen;
use crate::method::spectrum::{
    carrier_from_peaks, parabolic_peak, Spectrum, SpeedEstimate, SpeedSearch, Transform, HANN_ENBW,
    SCORE_FLOOR_MIN,
};
use crate::method::track::{TrackInfo, TrackingMode};

pub const FFT_LOAD_WGSL: &str = concat!(
    include_str!("../../../shaders/fft_common.wgsl"),
    include_str!("../../../shaders/fft_load.wgsl")
);
pub const FFT_PASS_WGSL: &str = concat!(
    include_str!("../../../shaders/fft_common.wgsl"),
    include_str!("../../../shaders/fft_pass.wgsl")
);
pub const FFT_SUB_WGSL: &str = include_str!("../../../shaders/fft_sub.wgsl");
pub const FFT_POST_WGSL: &str = concat!(
    include_str!("../../../shaders/fft_common.wgsl"),
    include_str!("../../../shaders/fft_post.wgsl")
);
pub const SPECTRUM_MAGNITUDE_WGSL: &str = include_str!("../../../shaders/spectrum_magnitude.wgsl");
pub const FLOOR_SELECT_WGSL: &str = include_str!("../../../shaders/floor_select.wgsl");
pub const SPEED_REFINE_WGSL: &str = include_str!("../../../shaders/speed_refine.wgsl");

/// Stages that run on the device for every record it takes.
pub const DEVICE_STAGES: [&str; 9] = [
    "upload",
    "fft",
    "spectrum",
    "floors",
    "smear_test+speed",
    "band_search",
    "alr",
    "envelope",
    "readback",
];
/// Stages that stay on the host: the bands, from the refined speed and the floors read back
/// (and the speed's last step, the peaks' interpolation and weighting in f64), and the
/// records the device does not take.
pub const HOST_STAGES: [&str; 2] = ["bands", "cpu_records"];

/// Usage of the buffers the record kernels work in.
const WORK_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);

/// Invocations per workgroup of the record kernels.
const RECORD_WORKGROUP: u32 = 256;
/// Shortest record the device takes (a magnitude row must hold ≥ 64 bins).
const MIN_DEVICE_SAMPLES: usize = 256;
/// Device memory one chunk of records may hold (samples, FFT work, bins, spectra).
const CHUNK_BYTES: u64 = 512 << 20;

/// Uniforms of `fft_load`, `fft_pass` and `fft_post`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FftParams {
    pub n_records: u32,
    pub half: u32,
    pub stage: u32,
    pub row_stride: u32,
}

/// Uniforms of `fft_sub`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FftSubParams {
    pub n_records: u32,
    pub half: u32,
    pub log2_len: u32,
    pub columns: u32,
    pub n_cols: u32,
    pub in_col: u32,
    pub in_elem: u32,
    pub out_col: u32,
    pub out_elem: u32,
    pub load: u32,
    pub twiddle: u32,
    pub groups_x: u32,
}

/// Points one `fft_sub` workgroup holds (16 KiB of `vec2<f32>`, WebGPU's guaranteed
/// workgroup memory).
const SHARED_POINTS: usize = 2048;

/// One dispatch of an FFT: pipeline, bindings, workgroups.
pub(super) type FftPass<'a> = (&'a wgpu::ComputePipeline, wgpu::BindGroup, (u32, u32));

/// The four-step split M = N1·N2 of a half-length complex FFT of M points in workgroup
/// memory (N1 ≤ N2 ≤ 2048), or `None` past 2^22 points (the global passes take those).
/// Up to 2048 points it is one sub-transform (N2 = 1).
pub(super) fn shared_split(half: usize) -> Option<(usize, usize)> {
    if !half.is_power_of_two() || half < 2 {
        return None;
    }
    if half <= SHARED_POINTS {
        return Some((half, 1));
    }
    let n1 = 1usize << (half.trailing_zeros() / 2);
    let n2 = half / n1;
    (n2 <= SHARED_POINTS).then_some((n1, n2))
}

/// Passes over global memory of the device's real FFT of `n` samples: `fft_sub`'s one or
/// two steps, or the global radix-2 passes, then the post-twiddle.
pub fn fft_passes(n: usize) -> usize {
    match shared_split(n / 2) {
        Some((_, 1)) => 2,
        Some(_) => 3,
        None => (n / 2).trailing_zeros() as usize + 1,
    }
}

/// Uniforms of `spectrum_magnitude`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct MagnitudeParams {
    pub n_records: u32,
    pub bins_row: u32,
    pub len: u32,
    pub row_stride: u32,
    pub scale: f32,
    pub _pad: [u32; 3],
}

/// Uniforms of `floor_select`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SelectParams {
    pub n_items: u32,
    pub groups_x: u32,
    pub _pad: [u32; 2],
}

/// Uniforms of `speed_refine`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SpeedParams {
    pub n_records: u32,
    pub groups_x: u32,
    pub n_lines: u32,
    pub n_strong: u32,
    pub n_regions: u32,
    pub floor_scale: f32,
    pub floor_min: f32,
    pub _pad: u32,
}

/// A magnitude row of `speed_refine`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SpeedRecordGpu {
    pub base: u32,
    pub len: u32,
    pub n_steps: u32,
    pub _pad: u32,
}

/// A line of `speed_refine`: its bin at step i is whole + frac + i·(d_hi + d_lo).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SpeedLineGpu {
    pub whole: i32,
    pub frac: f32,
    pub d_hi: f32,
    pub d_lo: f32,
    pub smear_lo: i32,
    pub smear_hi: i32,
    pub _pad: [u32; 2],
}

/// One strided run of magnitudes whose `rank`-th smallest `floor_select` finds.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SelectItem {
    pub base: u32,
    pub count: u32,
    pub step: u32,
    pub rank: u32,
}

/// The record kernels' pipelines, built with the backend.
pub(super) struct RecordPipelines {
    load: wgpu::ComputePipeline,
    pub(super) pass: wgpu::ComputePipeline,
    pub(super) post: wgpu::ComputePipeline,
    sub: wgpu::ComputePipeline,
    pub(super) magnitude: wgpu::ComputePipeline,
    pub(super) select: wgpu::ComputePipeline,
    speed: wgpu::ComputePipeline,
    pub(super) envelope: EnvelopePipelines,
    /// Window and twiddles of the last record length, kept for the next call.
    tables: Mutex<Option<Arc<LengthTables>>>,
}

impl RecordPipelines {
    pub(super) fn new(pipeline: impl Fn(&str, &str) -> wgpu::ComputePipeline) -> Self {
        RecordPipelines {
            load: pipeline("fft_load", FFT_LOAD_WGSL),
            pass: pipeline("fft_pass", FFT_PASS_WGSL),
            post: pipeline("fft_post", FFT_POST_WGSL),
            sub: pipeline("fft_sub", FFT_SUB_WGSL),
            magnitude: pipeline("spectrum_magnitude", SPECTRUM_MAGNITUDE_WGSL),
            select: pipeline("floor_select", FLOOR_SELECT_WGSL),
            speed: pipeline("speed_refine", SPEED_REFINE_WGSL),
            envelope: EnvelopePipelines::new(&pipeline),
            tables: Mutex::new(None),
        }
    }
}

/// The periodic Hann window (as the CPU's analyzer makes it, f64 rounded to f32) and the
/// twiddles exp(-2πik/n), k < n/2, of one record length.
struct LengthTables {
    n: usize,
    window: wgpu::Buffer,
    twiddles: wgpu::Buffer,
}

/// Time per stage of `measure_records_timed`: wall time of each stage's submit to its
/// completion (the device is asked for no timestamp queries), and the host's stages.
#[derive(Clone, Copy, Debug, Default)]
pub struct RecordTimings {
    pub upload: Duration,
    pub fft: Duration,
    pub spectrum: Duration,
    pub floors: Duration,
    pub band_search: Duration,
    pub alr: Duration,
    pub readback: Duration,
    /// The smear test and the speed refinement on the device.
    pub speed: Duration,
    /// The bands on the host, from the speeds and floors read back.
    pub host_bands: Duration,
    /// The envelope witness: its bands' inverse FFTs, envelopes, real FFTs, floors and
    /// lines on the device (and the host's choice of bins and orders, from the carrier).
    pub envelope: Duration,
    /// Records the device did not take, measured by the CPU backend.
    pub cpu_records_time: Duration,
    pub cpu_records: usize,
    pub device_records: usize,
    pub bytes_up: u64,
    pub bytes_down: u64,
    /// Of `bytes_down`, the envelope lines.
    pub bytes_down_envelope: u64,
}

impl RecordTimings {
    /// Sums another call's timings into these.
    pub fn add(&mut self, o: &RecordTimings) {
        self.upload += o.upload;
        self.fft += o.fft;
        self.spectrum += o.spectrum;
        self.floors += o.floors;
        self.band_search += o.band_search;
        self.alr += o.alr;
        self.readback += o.readback;
        self.speed += o.speed;
        self.host_bands += o.host_bands;
        self.envelope += o.envelope;
        self.cpu_records_time += o.cpu_records_time;
        self.cpu_records += o.cpu_records;
        self.device_records += o.device_records;
        self.bytes_up += o.bytes_up;
        self.bytes_down += o.bytes_down;
        self.bytes_down_envelope += o.bytes_down_envelope;
    }
}

/// A record on the device: its index in the call and what the host knows of it.
struct DeviceRecord {
    index: usize,
    mean: f32,
    fc_given: f64,
    /// Last bin of its spectrum (as the CPU's `Spectrum::from_bins` clamps it).
    top: usize,
}

/// How [`GpuBackend::measure_records_with`] submits the device's work.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Submission {
    /// Each stage waited for, one chunk at a time: its wall time is its device time.
    Timed,
    /// Pipelined chunks, each in its own buffers: while the host copies chunk k up, the
    /// device works through chunk k − 1's first stages and chunk k − 2's measures; the
    /// host waits only for readbacks, each for its own submission.
    Overlapped,
}

/// A chunk on the device, up to its first readback.
struct Launched {
    bins: wgpu::Buffer,
    magnitude: wgpu::Buffer,
    read: PendingRead,
    half: usize,
    row_len: usize,
    /// Floor selections (records × regions).
    n_items: usize,
    speed_words: usize,
}

/// A chunk on the device past its first readback, until its measures are back.
struct Measuring {
    after: Vec<AfterSpectrum>,
    read: PendingRead,
    envelope: EnvelopeRun,
    measure_bytes: usize,
    alr_bytes: usize,
    /// Lines per measured record.
    n_lines: usize,
}

/// What the host made of a record after the first readback.
enum AfterSpectrum {
    Done(Measured),
    ToCpu,
    Measure {
        bands: Vec<Band>,
        carrier_hz: f64,
        tracking: TrackInfo,
    },
}

fn cpu_needed(plan: &Plan, sample_rate_hz: f64, r: &RawRecord) -> Option<f32> {
    let n = r.samples.len();
    if !n.is_power_of_two()
        || n < MIN_DEVICE_SAMPLES
        || plan.config.tracking.mode == TrackingMode::On
        || !(r.input_rpm.is_finite() && r.input_rpm > 0.0)
    {
        return None;
    }
    // A record the screen refuses goes to the CPU, which gives the reason.
    let (total, screened) = match r.samples {
        SampleSlice::F32(s) => sum_and_screen(&plan.config.screen, s),
        SampleSlice::I16(s) => sum_and_screen(&plan.config.screen, s),
    };
    if !total.is_finite()
        || screened.is_err()
        || plan
            .check_record(n, sample_rate_hz, r.input_rpm / 60.0)
            .is_err()
    {
        return None;
    }
    // The CPU's mean: the f64 sum over n, rounded to f32 where it is removed.
    Some((total / n as f64) as f32)
}

impl GpuBackend {
    /// [`Backend::measure_records`] with the time of each stage: every stage is waited for
    /// (no overlap), so that its wall time is its device time.
    pub fn measure_records_timed(
        &self,
        plan: &Plan,
        sample_rate_hz: f64,
        records: &[RawRecord],
        baseline: Option<&[LineMeasure]>,
    ) -> Result<(Vec<Measured>, RecordTimings)> {
        self.measure_records_with(
            plan,
            sample_rate_hz,
            records,
            baseline,
            Submission::Timed,
            None,
        )
    }

    /// [`Backend::measure_records`], submitted as `submission` asks, in chunks of at most
    /// `chunk_records` records (and of what fits the device's chunk budget).
    pub fn measure_records_with(
        &self,
        plan: &Plan,
        sample_rate_hz: f64,
        records: &[RawRecord],
        baseline: Option<&[LineMeasure]>,
        submission: Submission,
        chunk_records: Option<usize>,
    ) -> Result<(Vec<Measured>, RecordTimings)> {
        let wait = submission == Submission::Timed;
        let mut t = RecordTimings::default();
        let mut out: Vec<Option<Measured>> = vec![None; records.len()];
        let means: Vec<Option<f32>> = records
            .par_iter()
            .map(|r| cpu_needed(plan, sample_rate_hz, r))
            .collect();
        let mut to_cpu: Vec<usize> = (0..records.len()).filter(|&i| means[i].is_none()).collect();
        // Records of one length share the device's tables; a batch normally has one.
        let mut lengths: Vec<usize> = records
            .iter()
            .zip(&means)
            .filter(|(_, m)| m.is_some())
            .map(|(r, _)| r.samples.len())
            .collect();
        lengths.sort_unstable();
        lengths.dedup();
        for n in lengths {
            let a = analyzer(n, sample_rate_hz);
            let df = a.df();
            let tol = plan.config.speed.tolerance;
            let margin = tol + plan.config.tracking.max_variation;
            let on_device: Vec<DeviceRecord> = (0..records.len())
                .filter(|&i| records[i].samples.len() == n)
                .filter_map(|i| {
                    let fc_given = records[i].input_rpm / 60.0;
                    let max_bin =
                        (plan.max_order * fc_given * (1.0 + margin) / df).ceil() as usize + 2;
                    Some(DeviceRecord {
                        index: i,
                        mean: means[i]?,
                        fc_given,
                        top: max_bin.min(n / 2),
                    })
                })
                .collect();
            let tables = self.tables(n)?;
            let per_record = self.bytes_per_record(n, &on_device);
            // Three chunks are on the device at once when they overlap.
            let budget = CHUNK_BYTES / if wait { 1 } else { 3 };
            let limit = (budget.min(self.ctx.max_binding()) / per_record).max(1) as usize;
            let limit = limit.min(chunk_records.unwrap_or(usize::MAX)).max(1);
            // Overlapped, each step launches chunk k (its upload's copy runs on the host
            // while the device works through chunks k − 1 and k − 2), sends chunk k − 1 on
            // from its first readback, and collects chunk k − 2's measures.
            let mut launched: Option<(&[DeviceRecord], Launched)> = None;
            let mut measuring: Option<(&[DeviceRecord], Measuring)> = None;
            for chunk in on_device.chunks(limit).map(Some).chain([None, None]) {
                let done = self.guarded(|| {
                    let new = match chunk {
                        Some(c) => {
                            Some((c, self.launch(plan, &a, &tables, records, c, wait, &mut t)?))
                        }
                        None => None,
                    };
                    let ready = if wait {
                        new
                    } else {
                        std::mem::replace(&mut launched, new)
                    };
                    let next = match ready {
                        Some((c, l)) => Some((
                            c,
                            self.measure_chunk(plan, df, records, c, l, baseline, wait, &mut t)?,
                        )),
                        None => None,
                    };
                    let finished = if wait {
                        next
                    } else {
                        std::mem::replace(&mut measuring, next)
                    };
                    match finished {
                        Some((c, m)) => self.collect(c, m, baseline, &mut t),
                        None => Ok(Vec::new()),
                    }
                })?;
                for (i, m) in done {
                    match m {
                        Some(m) => out[i] = Some(m),
                        None => to_cpu.push(i),
                    }
                }
                t.device_records += chunk.map_or(0, |c| c.len());
            }
        }
        if !to_cpu.is_empty() {
            let t0 = Instant::now();
            to_cpu.sort_unstable();
            let raw: Vec<RawRecord> = to_cpu.iter().map(|&i| records[i]).collect();
            let measured = CpuBackend.measure_records(plan, sample_rate_hz, &raw, baseline)?;
            for (&i, m) in to_cpu.iter().zip(measured) {
                out[i] = Some(m);
            }
            t.cpu_records = to_cpu.len();
            t.device_records -= to_cpu.iter().filter(|&&i| means[i].is_some()).count();
            t.cpu_records_time += t0.elapsed();
        }
        let out = out
            .into_iter()
            .zip(records)
            .map(|(m, r)| {
                m.map(|m| refuse_unfinite(m, &r.samples))
                    .ok_or_else(|| self.fail("a record was left unmeasured"))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((out, t))
    }

    /// Device bytes per record of length `n`: samples (reused as FFT work), FFT work, bins,
    /// and a magnitude row.
    fn bytes_per_record(&self, n: usize, records: &[DeviceRecord]) -> u64 {
        let row = records.iter().map(|r| r.top + 1).max().unwrap_or(1);
        (n * 4 + n * 4 + (n / 2 + 1) * 8 + row * 4) as u64
    }

    /// Runs `f` inside validation and out-of-memory scopes: a device error is the call's.
    fn guarded<T>(&self, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let device = &self.ctx.device;
        let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let result = f();
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = v.or(o) {
            return Err(self.fail(format!("dispatch failed: {e}")));
        }
        result
    }

    fn tables(&self, n: usize) -> Result<Arc<LengthTables>> {
        let mut cached = self.record.tables.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = cached.as_ref().filter(|t| t.n == n) {
            return Ok(t.clone());
        }
        let hann = |k: usize| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos();
        let window: Vec<f32> = (0..n).map(|k| hann(k) as f32).collect();
        let t = Arc::new(LengthTables {
            n,
            window: self.storage("window", bytemuck::cast_slice(&window)),
            twiddles: self.storage("twiddles", bytemuck::cast_slice(&twiddles(n))),
        });
        *cached = Some(t.clone());
        Ok(t)
    }

    /// An uninitialised device buffer of `size` bytes (16 at least: bindings cannot be
    /// empty).
    fn work_buffer(&self, label: &str, size: usize, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (size as u64).max(16),
            usage,
            mapped_at_creation: false,
        })
    }

    pub(super) fn uniform<T: bytemuck::Pod>(&self, value: &T) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        self.ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::bytes_of(value),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// Encodes one dispatch per pipeline over `(x, y)` workgroups, submits and waits: the
    /// wall time of the submit is the stage's.
    pub(super) fn submit_passes(
        &self,
        passes: &[(&wgpu::ComputePipeline, &wgpu::BindGroup, (u32, u32))],
        wait: bool,
        before: impl FnOnce(&mut wgpu::CommandEncoder),
    ) -> Result<Duration> {
        let t0 = Instant::now();
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        before(&mut encoder);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
            for (pipeline, group, (x, y)) in passes {
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, *group, &[]);
                pass.dispatch_workgroups(*x, *y, 1);
            }
        }
        self.ctx.queue.submit([encoder.finish()]);
        if wait {
            self.wait()?;
        }
        Ok(t0.elapsed())
    }

    /// The `rank`-th smallest magnitude of each item's strided run (as f32 bits), one
    /// workgroup per item.
    fn select(
        &self,
        magnitude: &wgpu::Buffer,
        items: &[SelectItem],
        wait: bool,
        t: &mut RecordTimings,
    ) -> Result<wgpu::Buffer> {
        let selected = self.output("selected", (items.len() * 4) as u64);
        if !items.is_empty() {
            let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
            let items_buf = self.storage("select items", bytemuck::cast_slice(items));
            let (sx, sy, _) = grid_of(items.len() as u32, 1, max_dim);
            let params = self.uniform(&SelectParams {
                n_items: items.len() as u32,
                groups_x: sx,
                _pad: [0; 2],
            });
            let group = self.bind(
                &self.record.select,
                &[&params, magnitude, &items_buf, &selected],
            );
            t.floors +=
                self.submit_passes(&[(&self.record.select, &group, (sx, sy))], wait, |_| {})?;
        }
        Ok(selected)
    }

    /// The device's windowed real FFT (mean removed, periodic Hann, unscaled) of records
    /// of one power-of-two length: bins 0..=n/2 of each, as the CPU's analyzer gives them.
    pub fn transform(&self, records: &[&[f32]]) -> Result<Vec<Vec<Complex32>>> {
        let records: Vec<SampleSlice> = records.iter().map(|&r| r.into()).collect();
        self.transform_on(&records, false)
    }

    /// [`Self::transform`] of records as stored (int16 counts go up as they are).
    pub fn transform_samples(&self, records: &[SampleSlice]) -> Result<Vec<Vec<Complex32>>> {
        self.transform_on(records, false)
    }

    /// [`Self::transform`] in workgroup memory, or (`global`) in global-memory passes.
    fn transform_on(&self, records: &[SampleSlice], global: bool) -> Result<Vec<Vec<Complex32>>> {
        let Some(n) = records.first().map(|r| r.len()) else {
            return Ok(Vec::new());
        };
        if !n.is_power_of_two() || n < 4 || records.iter().any(|r| r.len() != n) {
            return Err(self.fail(format!(
                "the device FFT takes one power-of-two length, not {n}"
            )));
        }
        let tables = self.tables(n)?;
        let inputs: Vec<(SampleSlice, f32)> = records
            .iter()
            .map(|r| (*r, (r.sum() / n as f64) as f32))
            .collect();
        let bins = self.guarded(|| {
            self.fft_rows(
                &tables,
                &inputs,
                global,
                true,
                &mut RecordTimings::default(),
            )
        })?;
        let size = (records.len() * (n / 2 + 1) * 8) as u64;
        let bytes = self.read_copies(&[(&bins, 0, size)])?;
        Ok(pods::<[f32; 2]>(&bytes)
            .chunks(n / 2 + 1)
            .map(|row| row.iter().map(|v| Complex32::new(v[0], v[1])).collect())
            .collect())
    }

    /// Uploads records of the tables' length (samples, mean) and runs their windowed real
    /// FFT: bins 0..=n/2 of each, rows of n/2 + 1 complex values.
    fn fft_rows(
        &self,
        tables: &LengthTables,
        inputs: &[(SampleSlice, f32)],
        global: bool,
        wait: bool,
        t: &mut RecordTimings,
    ) -> Result<wgpu::Buffer> {
        let queue = &self.ctx.queue;
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let n = tables.n;
        let half = n / 2;
        let rows = inputs.len();
        if rows * (half + 1) * 8 > self.ctx.max_binding() as usize
            || rows * (half + 1) > u32::MAX as usize / 2
        {
            return Err(self.fail(format!(
                "{rows} records of {n} samples do not fit one binding"
            )));
        }
        let buffer = |label: &str, size: usize| self.work_buffer(label, size, WORK_USAGE);

        // Upload: the raw samples, once and as stored, into the buffer the FFT then works in:
        // int16 counts two to a word when every record holds counts (the load converts them).
        let t0 = Instant::now();
        let packed = inputs.iter().all(|(s, _)| matches!(s, SampleSlice::I16(_)));
        let row_bytes = if packed { n * 2 } else { n * 4 };
        let work_a = buffer("samples / fft work", rows * n * 4);
        for (row, (samples, _)) in inputs.iter().enumerate() {
            let at = (row * row_bytes) as u64;
            match samples {
                SampleSlice::I16(s) if packed => {
                    queue.write_buffer(&work_a, at, bytemuck::cast_slice(s))
                }
                SampleSlice::F32(s) => queue.write_buffer(&work_a, at, bytemuck::cast_slice(s)),
                // Counts in a chunk that also holds f32 records go up as f32.
                SampleSlice::I16(_) => {
                    queue.write_buffer(&work_a, at, bytemuck::cast_slice(&samples.to_f32()))
                }
            }
        }
        let means: Vec<f32> = inputs.iter().map(|r| r.1).collect();
        let means = self.storage("means", bytemuck::cast_slice(&means));
        queue.submit([]);
        if wait {
            self.wait()?;
        }
        t.upload += t0.elapsed();
        t.bytes_up += (rows * row_bytes + rows * 4) as u64;

        let bins = buffer("bins", rows * (half + 1) * 8);
        let work_b = buffer("fft work", rows * half * 8);
        let (mut passes, z) = match shared_split(half).filter(|_| !global) {
            Some(split) => self.fft_shared_passes(
                rows,
                split,
                &tables.twiddles,
                Some((&tables.window, &means, packed)),
                &work_a,
                &work_b,
            ),
            None => self.fft_global_passes(tables, rows, (&work_a, packed), &means, &work_b),
        };
        // The post-twiddle, from the complex FFT in natural order to the bins.
        let n_bins = (rows * (half + 1)) as u32;
        let (px, py, p_stride) = grid_of(n_bins, RECORD_WORKGROUP, max_dim);
        let post_params = self.uniform(&FftParams {
            n_records: rows as u32,
            half: half as u32,
            stage: 0,
            row_stride: p_stride,
        });
        let post_group = self.bind(
            &self.record.post,
            &[&post_params, &tables.twiddles, z, &bins],
        );
        passes.push((&self.record.post, post_group, (px, py)));
        let passes: Vec<_> = passes.iter().map(|(p, g, d)| (*p, g, *d)).collect();
        t.fft += self.submit_passes(&passes, wait, |_| {})?;
        Ok(bins)
    }

    /// A batched complex FFT of `n1·n2` points per row in workgroup memory (`fft_sub`),
    /// `twiddles` those of a real FFT of twice that: step A (N1-point sub-transforms, with
    /// the twiddles and, given `load` = (window, means, packed), the load from real samples
    /// fused in, f32 or (`packed`) int16 counts two to a word) and, past 2048 points, step B
    /// (N2-point sub-transforms). From `work_a`; returns the buffer the result lands in.
    pub(super) fn fft_shared_passes<'s, 'b>(
        &'s self,
        rows: usize,
        (n1, n2): (usize, usize),
        twiddles: &'b wgpu::Buffer,
        load: Option<(&'b wgpu::Buffer, &'b wgpu::Buffer, bool)>,
        work_a: &'b wgpu::Buffer,
        work_b: &'b wgpu::Buffer,
    ) -> (Vec<FftPass<'s>>, &'b wgpu::Buffer) {
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let half = n1 * n2;
        // Without a load the kernel reads neither window nor means: any buffer binds.
        let (window, means, packed) = load.unwrap_or((twiddles, twiddles, false));
        // `fft_sub`'s load: 0 none, 1 from f32, 2 from packed int16.
        let load_kind = match (load.is_some(), packed) {
            (false, _) => 0,
            (true, false) => 1,
            (true, true) => 2,
        };
        let step = |len: usize, n_cols: usize, strides: [usize; 4], first: bool, from, to| {
            let columns = (SHARED_POINTS / len).max(1);
            let groups = (rows * n_cols).div_ceil(columns) as u32;
            let (gx, gy, _) = grid_of(groups, 1, max_dim);
            let params = self.uniform(&FftSubParams {
                n_records: rows as u32,
                half: half as u32,
                log2_len: len.trailing_zeros(),
                columns: columns as u32,
                n_cols: n_cols as u32,
                in_col: strides[0] as u32,
                in_elem: strides[1] as u32,
                out_col: strides[2] as u32,
                out_elem: strides[3] as u32,
                load: if first { load_kind } else { 0 },
                twiddle: (first && n2 > 1) as u32,
                groups_x: gx,
            });
            let group = self.bind(
                &self.record.sub,
                &[&params, from, window, means, twiddles, to],
            );
            (&self.record.sub, group, (gx, gy))
        };
        if n2 == 1 {
            // One sub-transform per record, element i at i.
            let a = step(n1, 1, [0, 1, 0, 1], true, work_a, work_b);
            return (vec![a], work_b);
        }
        // Step A: column j2, element j1 at N2·j1 + j2, out Y[k1·N2 + j2]; step B: column k1,
        // element j2 at k1·N2 + j2, out X[k1 + N1·k2].
        let a = step(n1, n2, [1, n2, 1, n2], true, work_a, work_b);
        let b = step(n2, n1, [n2, 1, 1, n1], false, work_b, work_a);
        (vec![a, b], work_a)
    }

    /// The half-length complex FFT as radix-2 Stockham passes in global memory (records of
    /// more than 2^22 points): the fused load and first pass, then log2(M) − 1 passes. The
    /// samples in `work_a` are f32, or int16 counts two to a word when `packed`.
    fn fft_global_passes<'a>(
        &'a self,
        tables: &'a LengthTables,
        rows: usize,
        (work_a, packed): (&'a wgpu::Buffer, bool),
        means: &'a wgpu::Buffer,
        work_b: &'a wgpu::Buffer,
    ) -> (Vec<FftPass<'a>>, &'a wgpu::Buffer) {
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let half = tables.n / 2;
        let stages = half.trailing_zeros();
        let butterflies = (rows * half / 2) as u32;
        let (bx, by, b_stride) = grid_of(butterflies, RECORD_WORKGROUP, max_dim);
        let params = |stage: u32| {
            self.uniform(&FftParams {
                n_records: rows as u32,
                half: half as u32,
                stage,
                row_stride: b_stride,
            })
        };
        let load = self.bind(
            &self.record.load,
            // `fft_load` reads `stage` as its sample type: 1 for packed int16.
            &[
                &params(packed as u32),
                work_a,
                &tables.window,
                means,
                &tables.twiddles,
                work_b,
            ],
        );
        let mut passes = vec![(&self.record.load, load, (bx, by))];
        for s in 1..stages {
            let (src, dst) = if !s.is_multiple_of(2) {
                (work_b, work_a)
            } else {
                (work_a, work_b)
            };
            let group = self.bind(&self.record.pass, &[&params(s), &tables.twiddles, src, dst]);
            passes.push((&self.record.pass, group, (bx, by)));
        }
        // Stage t writes B when t is even: the last, stages - 1, ends in B for odd stages.
        let z = if stages.is_multiple_of(2) {
            work_a
        } else {
            work_b
        };
        (passes, z)
    }

    /// Sends one chunk of records of one length up and through the device's stages to the
    /// speeds, and asks for their first readback; waits for nothing unless `wait`.
    #[allow(clippy::too_many_arguments)]
    fn launch(
        &self,
        plan: &Plan,
        analyzer: &crate::method::spectrum::SpectrumAnalyzer,
        tables: &LengthTables,
        records: &[RawRecord],
        chunk: &[DeviceRecord],
        wait: bool,
        t: &mut RecordTimings,
    ) -> Result<Launched> {
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let n = tables.n;
        let half = n / 2;
        let rows = chunk.len();
        let row_len = chunk.iter().map(|r| r.top + 1).max().unwrap_or(1);
        let df = analyzer.df();
        let work_usage = WORK_USAGE;
        let buffer = |label: &str, size: usize, usage| self.work_buffer(label, size, usage);
        let inputs: Vec<(SampleSlice, f32)> = chunk
            .iter()
            .map(|r| (records[r.index].samples, r.mean))
            .collect();
        let bins = self.fft_rows(tables, &inputs, false, wait, t)?;

        // The amplitude spectrum, and whether each record has any vibration.
        let magnitude = buffer(
            "magnitude",
            rows * row_len * 4,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        );
        let nonzero = buffer("nonzero", rows * 4, work_usage);
        let n_mags = (rows * row_len) as u32;
        let (mx, my, m_stride) = grid_of(n_mags, RECORD_WORKGROUP, max_dim);
        let mag_params = self.uniform(&MagnitudeParams {
            n_records: rows as u32,
            bins_row: (half + 1) as u32,
            len: row_len as u32,
            row_stride: m_stride,
            scale: analyzer.scale() as f32,
            _pad: [0; 3],
        });
        let mag_group = self.bind(
            &self.record.magnitude,
            &[&mag_params, &bins, &magnitude, &nonzero],
        );
        t.spectrum += self.submit_passes(
            &[(&self.record.magnitude, &mag_group, (mx, my))],
            wait,
            |e| e.clear_buffer(&nonzero, 0, None),
        )?;

        // Floors: per record and region, the quantile of the (subsampled) region's power.
        let comb = &plan.config.comb;
        let n_regions = plan.regions.len();
        let mut items = Vec::with_capacity(rows * n_regions);
        for (row, r) in chunk.iter().enumerate() {
            for region in &plan.regions {
                let span = region.floor_bins(r.fc_given, df, r.top + 1);
                let count = span.0.len().div_ceil(span.1);
                items.push(SelectItem {
                    base: (row * row_len + span.0.start) as u32,
                    count: count as u32,
                    step: span.1 as u32,
                    rank: (count.saturating_sub(1) as f64 * comb.floor_quantile).round() as u32,
                });
            }
        }
        let selected = self.select(&magnitude, &items, wait, t)?;

        // The smear test and the speed refinement, on the magnitude rows.
        let speed_rows: Vec<SpeedRow> = chunk
            .iter()
            .enumerate()
            .map(|(row, r)| SpeedRow {
                base: row * row_len,
                len: r.top + 1,
                fc_given: r.fc_given,
            })
            .collect();
        let (speeds, speed_words) =
            self.refine_speeds(plan, df, &magnitude, &selected, &speed_rows, wait, t)?;

        // Readback 1, asked for: flags, floors and speeds, a few words per record.
        let read = self.start_read(&[
            (&nonzero, 0, (rows * 4) as u64),
            (&selected, 0, (items.len() * 4) as u64),
            (&speeds, 0, (rows * speed_words * 4) as u64),
        ])?;
        Ok(Launched {
            bins,
            magnitude,
            read,
            half,
            row_len,
            n_items: items.len(),
            speed_words,
        })
    }

    /// Sends a launched chunk on: its first readback, the host's bands, then the band
    /// search, the ALR and the envelope on the device, and asks for the measures' readback.
    #[allow(clippy::too_many_arguments)]
    fn measure_chunk(
        &self,
        plan: &Plan,
        df: f64,
        records: &[RawRecord],
        chunk: &[DeviceRecord],
        launched: Launched,
        baseline: Option<&[LineMeasure]>,
        wait: bool,
        t: &mut RecordTimings,
    ) -> Result<Measuring> {
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let rows = chunk.len();
        let Launched {
            bins,
            magnitude,
            read,
            half,
            row_len,
            n_items: n_floor_items,
            speed_words,
        } = launched;
        let comb = &plan.config.comb;
        let n_regions = plan.regions.len();
        let work_usage = WORK_USAGE;
        let buffer = |label: &str, size: usize, usage| self.work_buffer(label, size, usage);
        let t0 = Instant::now();
        let bytes = self.finish_read(read)?;
        t.readback += t0.elapsed();
        t.bytes_down += bytes.len() as u64;
        let flags: Vec<u32> = pods(&bytes[..rows * 4]);
        let kth: Vec<f32> = pods(&bytes[rows * 4..rows * 4 + n_floor_items * 4]);
        let words: Vec<u32> = pods(&bytes[rows * 4 + n_floor_items * 4..]);

        // Host: the speed's last step and the bands, from the floors and the speeds.
        let t0 = Instant::now();
        let after: Vec<AfterSpectrum> = chunk
            .iter()
            .enumerate()
            .map(|(row, r)| {
                if flags[row] == 0 {
                    return AfterSpectrum::Done(
                        Err("the record is constant (no vibration)".into()),
                    );
                }
                let floors: Vec<f64> = kth[row * n_regions..(row + 1) * n_regions]
                    .iter()
                    .map(|&m| comb.floor_power_from_quantile(m as f64 * m as f64))
                    .collect();
                let found = DeviceSpeed::decode(
                    plan,
                    df,
                    r.fc_given,
                    &words[row * speed_words..(row + 1) * speed_words],
                    &floors,
                );
                let record = &records[r.index];
                let too_large = || record.samples.too_large_for_f32();
                after_spectrum(
                    plan,
                    found,
                    &floors,
                    df,
                    r.top,
                    record.input_rpm,
                    &too_large,
                )
            })
            .collect();
        t.host_bands += t0.elapsed();

        // Band search and ALR on the device, over the magnitude rows still there.
        let measured: Vec<usize> = (0..rows)
            .filter(|&row| matches!(after[row], AfterSpectrum::Measure { .. }))
            .collect();
        let lines = plan.n_lines();
        let mut bands_gpu = Vec::with_capacity(measured.len() * lines);
        for &row in &measured {
            let AfterSpectrum::Measure { bands, .. } = &after[row] else {
                continue;
            };
            let last = chunk[row].top;
            for b in bands {
                let hmax = b.max_half_width.min(b.centre).min(last - b.centre);
                bands_gpu.push(BandGpu {
                    centre: (row * row_len + b.centre) as u32,
                    min_half_width: b.min_half_width.min(hmax) as u32,
                    max_half_width: hmax as u32,
                    floor_power: b.floor_power as f32,
                });
            }
        }
        let n_items = bands_gpu.len();
        let measures = buffer(
            "measures",
            n_items * std::mem::size_of::<MeasureGpu>(),
            work_usage,
        );
        let alrs = buffer(
            "alrs",
            measured.len() * 3 * std::mem::size_of::<AlrGpu>(),
            work_usage,
        );
        if n_items > 0 {
            let (cx, cy, c_stride) = grid(n_items as u32, max_dim);
            let params = self.uniform(&CombParams {
                n_items: n_items as u32,
                row_stride: c_stride,
                floor_gate: comb.floor_gate as f32,
                kurtosis_rise: comb.kurtosis_rise as f32,
                enbw: HANN_ENBW as f32,
                _pad: [0; 3],
            });
            let bands_buf = self.storage("bands", bytemuck::cast_slice(&bands_gpu));
            t.bytes_up += (n_items * std::mem::size_of::<BandGpu>()) as u64;
            let group = self.bind(&self.comb, &[&params, &magnitude, &bands_buf, &measures]);
            t.band_search += self.submit_passes(&[(&self.comb, &group, (cx, cy))], wait, |_| {})?;
            if let Some(baseline) = baseline {
                let ranges = plan.fault_ranges();
                let n = (measured.len() * 3) as u32;
                let (ax, ay, a_stride) = grid(n, max_dim);
                let edge = |i: usize, end: bool| {
                    if i < 3 {
                        (if end { ranges[i].end } else { ranges[i].start }) as u32
                    } else {
                        0
                    }
                };
                let params = self.uniform(&AlrParams {
                    n_records: measured.len() as u32,
                    n_lines: lines as u32,
                    row_stride: a_stride,
                    _pad: 0,
                    starts: std::array::from_fn(|i| edge(i, false)),
                    ends: std::array::from_fn(|i| edge(i, true)),
                });
                let base: Vec<MeasureGpu> = baseline.iter().map(to_gpu).collect();
                let base = self.storage("baseline", bytemuck::cast_slice(&base));
                let group = self.bind(&self.alr, &[&params, &measures, &base, &alrs]);
                t.alr += self.submit_passes(&[(&self.alr, &group, (ax, ay))], wait, |_| {})?;
            }
        }

        // The envelope witness, from the record transforms still on the device.
        let t0 = Instant::now();
        let carriers: Vec<(usize, f64)> = measured
            .iter()
            .filter_map(|&row| match &after[row] {
                AfterSpectrum::Measure { carrier_hz, .. } => Some((row, *carrier_hz)),
                _ => None,
            })
            .collect();
        let envelope = self.envelope(plan, &bins, half + 1, df, &carriers, wait, t)?;
        t.envelope += t0.elapsed();

        // Readback 2, asked for: the measures, the ALRs and the envelope lines.
        let measure_bytes = n_items * std::mem::size_of::<MeasureGpu>();
        let alr_bytes = if baseline.is_some() {
            measured.len() * 3 * std::mem::size_of::<AlrGpu>()
        } else {
            0
        };
        let mut copies: Vec<(&wgpu::Buffer, u64, u64)> = vec![
            (&measures, 0, measure_bytes as u64),
            (&alrs, 0, alr_bytes as u64),
        ];
        let envelope_copies = envelope.copies();
        t.bytes_down_envelope += envelope_copies.iter().map(|c| c.2).sum::<u64>();
        copies.extend(envelope_copies);
        let read = self.start_read(&copies)?;
        drop(copies);
        Ok(Measuring {
            after,
            read,
            envelope,
            measure_bytes,
            alr_bytes,
            n_lines: lines,
        })
    }

    /// A chunk's measures, from its second readback. `(index, None)` sends a record to the
    /// CPU.
    fn collect(
        &self,
        chunk: &[DeviceRecord],
        measuring: Measuring,
        baseline: Option<&[LineMeasure]>,
        t: &mut RecordTimings,
    ) -> Result<Vec<(usize, Option<Measured>)>> {
        let Measuring {
            after,
            read,
            envelope,
            measure_bytes,
            alr_bytes,
            n_lines: lines,
        } = measuring;
        let rows = chunk.len();
        let t0 = Instant::now();
        let bytes = self.finish_read(read)?;
        t.readback += t0.elapsed();
        t.bytes_down += bytes.len() as u64;
        let lines_back: Vec<LineMeasure> = pods::<MeasureGpu>(&bytes[..measure_bytes])
            .iter()
            .map(super::from_gpu)
            .collect();
        let alrs_back: Vec<AlrGpu> = pods(&bytes[measure_bytes..measure_bytes + alr_bytes]);
        let envelopes = envelope.lines(&bytes[measure_bytes + alr_bytes..]);

        let mut done = Vec::with_capacity(rows);
        let mut k = 0;
        let mut envelopes = envelopes.into_iter();
        for (row, a) in after.into_iter().enumerate() {
            let index = chunk[row].index;
            let m = match a {
                AfterSpectrum::Done(m) => Some(m),
                AfterSpectrum::ToCpu => None,
                AfterSpectrum::Measure {
                    carrier_hz,
                    tracking,
                    ..
                } => {
                    let lines_of = lines_back[k * lines..(k + 1) * lines].to_vec();
                    let alr = baseline.map(|_| -> [Alr; 3] {
                        std::array::from_fn(|h| Alr {
                            value: alrs_back[k * 3 + h].value as f64,
                            lines: alrs_back[k * 3 + h].lines as usize,
                        })
                    });
                    k += 1;
                    Some(Ok(RecordMeasures {
                        lines: lines_of,
                        alr,
                        envelope: envelopes.next().unwrap_or_default(),
                        carrier_hz,
                        tracking,
                    }))
                }
            };
            done.push((index, m));
        }
        Ok(done)
    }
}

/// The twiddles exp(-2πik/n), k < n/2, of a real FFT of n points (those of its half-length
/// complex FFT's passes, and of its post-twiddle).
pub(super) fn twiddles(n: usize) -> Vec<[f32; 2]> {
    (0..n / 2)
        .map(|k| {
            let a = -2.0 * std::f64::consts::PI * k as f64 / n as f64;
            [a.cos() as f32, a.sin() as f32]
        })
        .collect()
}

fn tol(plan: &Plan) -> f64 {
    plan.config.speed.tolerance
}

/// What the device found of one record's speed: the smear test's verdict and, unless no
/// reference line stood out, the refined speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeviceSpeed {
    pub smeared: bool,
    pub speed: Option<SpeedEstimate>,
}

impl DeviceSpeed {
    /// The CPU's `refine_carrier_hz` and `line_is_smeared` from `speed_refine`'s words: the
    /// device chose the scale and each line's peak bin; the host interpolates and weighs
    /// the peaks in f64, as the CPU does, and compares the smear energies.
    fn decode(plan: &Plan, df: f64, fc_given: f64, words: &[u32], floors: &[f64]) -> Self {
        let (lobes, windows) = (
            f32::from_bits(words[1]) as f64,
            f32::from_bits(words[2]) as f64,
        );
        let smeared = windows > 0.0 && lobes < 0.7 * windows;
        let floor = floors.iter().cloned().fold(f64::INFINITY, f64::min).sqrt();
        let reference = &plan.reference_lines;
        let speed = SpeedSearch::new(reference, fc_given, tol(plan), df, &plan.speed_fault_lines)
            .and_then(|_| {
                let peaks = words[4..].chunks_exact(4).map(|w| {
                    (w[0] != u32::MAX).then(|| {
                        let [a, b, c] = [w[1], w[2], w[3]].map(|v| f32::from_bits(v) as f64);
                        (parabolic_peak(w[0] as usize, a, b, c), b)
                    })
                });
                carrier_from_peaks(reference, peaks, df, floor)
            });
        DeviceSpeed { smeared, speed }
    }
}

/// A magnitude row for `speed_refine`: where it starts, its length and the given speed.
pub(super) struct SpeedRow {
    base: usize,
    len: usize,
    fc_given: f64,
}

/// A region's floor amplitude per unit of its k-th magnitude: the quantile's power over
/// `-ln(1 − q)` (`CombConfig::floor_power_from_quantile`), as an amplitude.
fn floor_scale(plan: &Plan) -> f64 {
    plan.config.comb.floor_power_from_quantile(1.0).sqrt()
}

/// `d` rounded down to `bits` significant bits (so that i·d is exact in f32 for |i| <
/// 2^(24 − bits)), and the rest.
fn split_step(d: f64, bits: u32) -> (f32, f32) {
    if d <= 0.0 || !d.is_finite() {
        return (0.0, d as f32);
    }
    let quantum = 2f64.powi(d.log2().floor() as i32 - bits as i32 + 1);
    let hi = (d / quantum).floor() * quantum;
    (hi as f32, (d - hi) as f32)
}

impl GpuBackend {
    /// Runs `speed_refine` over magnitude rows, each with its regions' floors as
    /// `floor_select` finds them (`floors`: per row, per region, the k-th magnitude): a
    /// buffer of `words` u32 per row.
    #[allow(clippy::too_many_arguments)]
    fn refine_speeds(
        &self,
        plan: &Plan,
        df: f64,
        magnitude: &wgpu::Buffer,
        floors: &wgpu::Buffer,
        rows: &[SpeedRow],
        wait: bool,
        t: &mut RecordTimings,
    ) -> Result<(wgpu::Buffer, usize)> {
        let reference = &plan.reference_lines;
        let words = 4 + 4 * reference.len();
        let speeds = self.output("speeds", (rows.len() * words * 4) as u64);
        let tol = tol(plan);
        let mut records = Vec::with_capacity(rows.len());
        let mut lines = Vec::new();
        let mut n_strong = 0;
        for r in rows {
            let search = SpeedSearch::new(reference, r.fc_given, tol, df, &plan.speed_fault_lines);
            let n_steps = search.as_ref().map_or(0, |s| s.n_steps.max(0) as u64);
            records.push(SpeedRecordGpu {
                base: r.base as u32,
                len: r.len as u32,
                n_steps: n_steps as u32,
                _pad: 0,
            });
            let bits = 24u32.saturating_sub(64 - n_steps.leading_zeros()).max(1);
            let strongest = search.as_ref().map_or(&[][..], |s| &s.strongest[..]);
            n_strong = strongest.len();
            let step = search.as_ref().map_or(0.0, |s| s.step);
            for (i, &(order, _)) in reference.iter().chain(strongest).enumerate() {
                let b0 = order * r.fc_given / df;
                let (d_hi, d_lo) = split_step(order * r.fc_given * step / df, bits);
                let (mut smear_lo, mut smear_hi) = (0, -1);
                if i < reference.len() {
                    let centre = b0.round() as i32;
                    let reach = (tol * b0).ceil() as i32 + 2;
                    (smear_lo, smear_hi) = (centre - reach, centre + reach);
                }
                lines.push(SpeedLineGpu {
                    whole: b0.floor() as i32,
                    frac: (b0 - b0.floor()) as f32,
                    d_hi,
                    d_lo,
                    smear_lo,
                    smear_hi,
                    _pad: [0; 2],
                });
            }
        }
        if rows.is_empty() {
            return Ok((speeds, words));
        }
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let (gx, gy, _) = grid_of(rows.len() as u32, 1, max_dim);
        let params = self.uniform(&SpeedParams {
            n_records: rows.len() as u32,
            groups_x: gx,
            n_lines: reference.len() as u32,
            n_strong: n_strong as u32,
            n_regions: plan.regions.len() as u32,
            floor_scale: floor_scale(plan) as f32,
            floor_min: SCORE_FLOOR_MIN as f32,
            _pad: 0,
        });
        let records = self.storage("speed rows", bytemuck::cast_slice(&records));
        let lines_buf = self.storage("speed lines", bytemuck::cast_slice(&lines));
        t.bytes_up += (rows.len() * std::mem::size_of::<SpeedRecordGpu>()
            + lines.len() * std::mem::size_of::<SpeedLineGpu>()) as u64;
        let group = self.bind(
            &self.record.speed,
            &[&params, magnitude, &records, &lines_buf, &speeds, floors],
        );
        t.speed += self.submit_passes(&[(&self.record.speed, &group, (gx, gy))], wait, |_| {})?;
        Ok((speeds, words))
    }

    /// The device's smear test and speed refinement of amplitude spectra (f32 on the
    /// device) at their given carrier speeds, each against the floors of its regions.
    pub fn device_speeds(
        &self,
        plan: &Plan,
        spectra: &[(&Spectrum, f64, &[f64])],
    ) -> Result<Vec<DeviceSpeed>> {
        let Some(df) = spectra.first().map(|s| s.0.df) else {
            return Ok(Vec::new());
        };
        let mut flat = Vec::new();
        let rows: Vec<SpeedRow> = spectra
            .iter()
            .map(|(s, fc_given, _)| {
                let base = flat.len();
                flat.extend(s.magnitude.iter().map(|&m| m as f32));
                SpeedRow {
                    base,
                    len: s.magnitude.len(),
                    fc_given: *fc_given,
                }
            })
            .collect();
        let magnitude = self.storage("magnitude", bytemuck::cast_slice(&flat));
        // The host's floors (powers) as the k-th magnitudes `floor_select` would give.
        let scale = floor_scale(plan);
        let n_regions = plan.regions.len();
        let kth: Vec<f32> = spectra
            .iter()
            .flat_map(|(_, _, floors)| {
                (0..n_regions).map(move |k| {
                    floors
                        .get(k)
                        .map_or(f32::MAX, |&p| (p.max(0.0).sqrt() / scale) as f32)
                })
            })
            .collect();
        let floors = self.storage("speed floors", bytemuck::cast_slice(&kth));
        let mut t = RecordTimings::default();
        let (speeds, words) = self
            .guarded(|| self.refine_speeds(plan, df, &magnitude, &floors, &rows, true, &mut t))?;
        let back: Vec<u32> =
            pods(&self.read_copies(&[(&speeds, 0, (rows.len() * words * 4) as u64)])?);
        Ok(spectra
            .iter()
            .zip(back.chunks_exact(words))
            .map(|((_, fc_given, floors), w)| DeviceSpeed::decode(plan, df, *fc_given, w, floors))
            .collect())
    }
}

/// Steps 1 to 4 of the CPU's `prepare` for an untracked record, after the device's smear
/// test and speed: the bands, or the CPU for a smeared record under `auto`.
fn after_spectrum(
    plan: &Plan,
    found: DeviceSpeed,
    floors: &[f64],
    df: f64,
    top: usize,
    input_rpm: f64,
    too_large: &dyn Fn() -> Option<String>,
) -> AfterSpectrum {
    if plan.config.tracking.mode == TrackingMode::Auto && found.smeared {
        return AfterSpectrum::ToCpu;
    }
    let Some(speed) = found.speed.filter(|s| s.carrier_hz.is_finite()) else {
        return AfterSpectrum::Done(Err(speed_not_found(plan, input_rpm, too_large())));
    };
    let fc = speed.carrier_hz;
    let bands = line_bands(plan, fc, df, top, floors);
    AfterSpectrum::Measure {
        bands,
        carrier_hz: fc,
        tracking: TrackInfo {
            applied: false,
            rpm_min: fc * 60.0,
            rpm_max: fc * 60.0,
            rpm_mean: fc * 60.0,
            confidence: 0.0,
            note: None,
        },
    }
}

/// The host-to-device bandwidth of `queue.write_buffer` + submit, in bytes/s, over `bytes`.
pub fn upload_bandwidth(backend: &GpuBackend, bytes: usize) -> Result<f64> {
    let device = &backend.ctx.device;
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("bandwidth"),
        size: bytes as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let data = vec![1u8; bytes];
    // Once to page everything in, then timed.
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t0 = Instant::now();
        backend.ctx.queue.write_buffer(&buffer, 0, &data);
        backend.ctx.queue.submit([]);
        backend.wait()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    if !best.is_finite() || best <= 0.0 {
        return Err(backend_error(
            &backend.ctx.info,
            "bandwidth not measurable".into(),
        ));
    }
    Ok(bytes as f64 / best)
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::backend::gpu::{AdapterChoice, GpuContext};
    use crate::method::spectrum;
    use rand::{Rng, SeedableRng};

    /// The backend on any adapter (lavapipe in CI), or none, said so.
    pub(in crate::backend::gpu) fn test_gpu() -> Option<GpuBackend> {
        let Ok(Some(ctx)) = GpuContext::new(AdapterChoice::Any) else {
            crate::fleet::archive::tests::require::missing(
                "gpu",
                "no GPU adapter (install mesa-vulkan-drivers for lavapipe)",
            );
            return None;
        };
        Some(GpuBackend::new(ctx).unwrap())
    }

    /// The FFT in workgroup memory (one step up to 2048 points, two beyond) and the global
    /// radix-2 passes both give realfft's bins within 1e-5 of the record's peak.
    #[test]
    fn shared_and_global_ffts_match_realfft() {
        let Some(gpu) = test_gpu() else { return };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for log2 in [2, 3, 9, 12, 13, 15] {
            let n = 1usize << log2;
            let records: Vec<Vec<f32>> = (0..3)
                .map(|_| {
                    let f: f32 = rng.gen_range(0.0..n as f32 / 2.0);
                    (0..n)
                        .map(|k| {
                            1.5 + (f * k as f32 / n as f32 * std::f32::consts::TAU).sin()
                                + rng.gen_range(-1.0..1.0)
                        })
                        .collect()
                })
                .collect();
            let slices: Vec<SampleSlice> = records.iter().map(|r| r.into()).collect();
            let analyzer = spectrum::SpectrumAnalyzer::new(n, 1000.0);
            for global in [false, true] {
                let dev = gpu.transform_on(&slices, global).unwrap();
                for (r, d) in records.iter().zip(&dev) {
                    analyzer.with_transform(r, |c| {
                        let peak = c.iter().map(|b| b.norm()).fold(0.0, f32::max);
                        let worst = c
                            .iter()
                            .zip(d)
                            .map(|(a, b)| (a - b).norm())
                            .fold(0.0, f32::max);
                        assert!(
                            worst <= 1e-5 * peak,
                            "n = 2^{log2}, global {global}: {worst} of peak {peak}"
                        );
                    });
                }
            }
        }
        assert_eq!(fft_passes(1 << 20), 3);
        assert_eq!(fft_passes(1 << 12), 2);
        assert_eq!(fft_passes(1 << 24), 24);
    }

    /// int16 counts uploaded two to a word give exactly the bins of the same counts uploaded
    /// as f32 (the load converts them exactly), in both FFT paths, the extreme counts included.
    #[test]
    fn int16_counts_transform_as_their_f32_values() {
        let Some(gpu) = test_gpu() else { return };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for log2 in [3, 12, 13] {
            let n = 1usize << log2;
            let counts: Vec<Vec<i16>> = (0..3)
                .map(|_| (0..n).map(|_| rng.gen_range(i16::MIN..=i16::MAX)).collect())
                .collect();
            let floats: Vec<Vec<f32>> = counts
                .iter()
                .map(|r| r.iter().map(|&v| f32::from(v)).collect())
                .collect();
            let as_i16: Vec<SampleSlice> = counts.iter().map(|r| r.as_slice().into()).collect();
            let as_f32: Vec<SampleSlice> = floats.iter().map(|r| r.into()).collect();
            for global in [false, true] {
                let from_i16 = gpu.transform_on(&as_i16, global).unwrap();
                let from_f32 = gpu.transform_on(&as_f32, global).unwrap();
                assert_eq!(from_i16, from_f32, "n = 2^{log2}, global {global}");
            }
        }
    }

    /// The device's floor selection gives exactly the CPU's quantile of the same strided runs
    /// (subsampled, tied, empty and one-element runs included).
    #[test]
    fn floor_selection_is_the_cpu_quantile() {
        let Some(gpu) = test_gpu() else { return };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Rayleigh-like magnitudes over six decades, with runs of repeated values.
        let magnitude: Vec<f32> = (0..200_000)
            .map(|i| {
                if i % 97 < 5 {
                    0.5
                } else {
                    rng.gen_range(1e-6f32..1.0).powi(3)
                }
            })
            .collect();
        let mut items = Vec::new();
        let mut want = Vec::new();
        for (lo, hi, q) in [
            (0, 200_000, 0.5),
            (10, 50_000, 0.25),
            (1_000, 1_001, 0.5),
            (7, 7, 0.5),
            (123, 180_000, 0.9),
            (0, 33_000, 0.0),
        ] {
            let (span, step) = (lo..hi, ((hi - lo) / 16_384).max(1));
            let run: Vec<f64> = magnitude[span.clone()]
                .iter()
                .step_by(step)
                .map(|&m| m as f64 * m as f64)
                .collect();
            want.push(spectrum::quantile(&run, q));
            let count = span.len().div_ceil(step);
            items.push(SelectItem {
                base: lo as u32,
                count: count as u32,
                step: step as u32,
                rank: (count.saturating_sub(1) as f64 * q).round() as u32,
            });
        }
        let buffer = gpu.storage("magnitude", bytemuck::cast_slice(&magnitude));
        let selected = gpu
            .select(&buffer, &items, true, &mut RecordTimings::default())
            .unwrap();
        let got: Vec<f32> = pods(
            &gpu.read_copies(&[(&selected, 0, items.len() as u64 * 4)])
                .unwrap(),
        );
        let got: Vec<f64> = got.iter().map(|&m| m as f64 * m as f64).collect();
        assert_eq!(got, want);
    }
}
