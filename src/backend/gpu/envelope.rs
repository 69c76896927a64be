//! The envelope witness on the device (issue #14): per record and demodulation band, the
//! band's bins are gathered from the device-resident record transform, inverse transformed
//! (`envelope_gather` + the Stockham `fft_pass`), turned into the mean-free windowed envelope
//! (`envelope_center`), forward transformed as a real FFT (`fft_pass` + `fft_post` at half
//! length), taken to amplitudes (`spectrum_magnitude`), its floor selected (`floor_select`)
//! and its lines measured (`envelope_lines`). Only the lines come back. The host decides,
//! from the refined carrier alone, the bands' bins and which orders each band can carry,
//! exactly as [`crate::method::envelope::EnvelopePlan::measure`] does. The lengths are the
//! CPU's, 2^k or 3·2^k points: a 3·2^k-point transform splits each row in thirds
//! (`fft_split3`), transforms them by the power-of-two passes and combines them
//! (`fft_radix3`).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use super::records::{
    shared_split, twiddles, FftParams, MagnitudeParams, RecordTimings, SelectItem, SelectParams,
};
use super::{grid_of, pods, GpuBackend, MeasureGpu};
use crate::error::Result;
use crate::method::comb::LineMeasure;
use crate::method::plan::Plan;
use crate::method::spectrum::{periodic_hann, HANN_ENBW};

pub const ENVELOPE_GATHER_WGSL: &str = include_str!("../../../shaders/envelope_gather.wgsl");
pub const ENVELOPE_CENTER_WGSL: &str = include_str!("../../../shaders/envelope_center.wgsl");
pub const ENVELOPE_LINES_WGSL: &str = include_str!("../../../shaders/envelope_lines.wgsl");
pub const FFT_SPLIT3_WGSL: &str = concat!(
    include_str!("../../../shaders/fft_common.wgsl"),
    include_str!("../../../shaders/fft_split3.wgsl")
);
pub const FFT_RADIX3_WGSL: &str = concat!(
    include_str!("../../../shaders/fft_common.wgsl"),
    include_str!("../../../shaders/fft_radix3.wgsl")
);

/// Bytes one work buffer of a batch of bands may take.
const BATCH_BYTES: u64 = 128 << 20;

/// Uniforms of `envelope_gather`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GatherParams {
    pub n_items: u32,
    pub m: u32,
    pub row_stride: u32,
    pub _pad: u32,
}

/// One band of `envelope_gather`: its first bin in the record transforms, and its bins.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GatherItem {
    pub src: u32,
    pub len: u32,
}

/// Uniforms of `envelope_center`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CenterParams {
    pub n_items: u32,
    pub m: u32,
    pub groups_x: u32,
    pub _pad: u32,
}

/// Uniforms of `envelope_lines`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LinesParams {
    pub n_slots: u32,
    pub n_orders: u32,
    pub row_stride: u32,
    pub row: u32,
    pub floor_scale: f32,
    pub floor_gate: f32,
    pub enbw: f32,
    pub _pad: u32,
}

/// The envelope kernels' pipelines and the tables of the lengths used.
pub(super) struct EnvelopePipelines {
    gather: wgpu::ComputePipeline,
    center: wgpu::ComputePipeline,
    lines: wgpu::ComputePipeline,
    split3: wgpu::ComputePipeline,
    radix3: wgpu::ComputePipeline,
    tables: Mutex<Vec<Arc<EnvelopeTables>>>,
}

impl EnvelopePipelines {
    pub(super) fn new(pipeline: &impl Fn(&str, &str) -> wgpu::ComputePipeline) -> Self {
        EnvelopePipelines {
            gather: pipeline("envelope_gather", ENVELOPE_GATHER_WGSL),
            center: pipeline("envelope_center", ENVELOPE_CENTER_WGSL),
            lines: pipeline("envelope_lines", ENVELOPE_LINES_WGSL),
            split3: pipeline("fft_split3", FFT_SPLIT3_WGSL),
            radix3: pipeline("fft_radix3", FFT_RADIX3_WGSL),
            tables: Mutex::new(Vec::new()),
        }
    }
}

/// Twiddles of a batched complex FFT of `half` points: those of a 2·`half`-point real FFT,
/// and for `half` = 3·2^k those of its 2^k-point sub-transforms too.
pub(super) struct FftTwiddles {
    full: wgpu::Buffer,
    sub: Option<wgpu::Buffer>,
}

/// Tables of one envelope length m (2^k or 3·2^k): the twiddles of the complex m-point
/// transform, of the real m-point FFT's m/2-point one, and the periodic Hann window of
/// length m.
struct EnvelopeTables {
    m: usize,
    complex: FftTwiddles,
    real: FftTwiddles,
    window: wgpu::Buffer,
}

/// The power-of-two length of the sub-transforms of a `half`-point FFT of 3·2^k points
/// (k ≥ 1); None for a power of two.
pub(super) fn three_split(half: usize) -> Option<usize> {
    (half.is_multiple_of(3) && (half / 3).is_power_of_two() && half >= 6).then_some(half / 3)
}

/// What the host decided for one band of one record, as the CPU's `measure` does.
struct BandPlan {
    /// First bin and bins of the band in the record's transform.
    lo: usize,
    len: usize,
    m: usize,
    /// Envelope amplitudes the band's lines and floor read.
    spectrum_len: usize,
    /// The floor's run of the envelope spectrum.
    floor_from: usize,
    floor_count: usize,
    /// Per order, the centre bin (0: absent).
    centres: Vec<u32>,
}

fn band_plan(
    plan: &Plan,
    band: &crate::method::envelope::EnvelopeBand,
    carrier_hz: f64,
    df: f64,
    n_bins: usize,
) -> Option<BandPlan> {
    let bin_of = |order: f64| order * carrier_hz / df;
    let bins = band.bins(carrier_hz, df, n_bins)?;
    let (lo, len) = (*bins.start(), bins.end() - bins.start() + 1);
    let m = crate::method::envelope::envelope_length(len);
    let wanted = band.wanted_bins(carrier_hz, df);
    let spectrum_len = wanted.min(m / 2);
    let top = (bin_of(band.reach).floor() as usize).min(spectrum_len - 2);
    let from = (bin_of(plan.envelope.floor_from_order).ceil() as usize).max(1);
    let end = top.max(from);
    let floor_count = if end <= spectrum_len { end - from } else { 0 };
    let centres = plan
        .envelope
        .orders
        .iter()
        .map(|o| {
            let centre = bin_of(o.order).round() as usize;
            let absent = o.order > band.reach || centre < 1 || centre + 1 > top || floor_count == 0;
            if absent {
                0
            } else {
                centre as u32
            }
        })
        .collect();
    Some(BandPlan {
        lo,
        len,
        m,
        spectrum_len,
        floor_from: from,
        floor_count,
        centres,
    })
}

/// A batch of bands of one length on the device, and where each band's lines are.
struct Batch {
    measures: wgpu::Buffer,
    slots: usize,
}

/// The envelope run of one chunk: the batches' line buffers, and per record and band the
/// (batch, band in batch) whose lines it has, or none (all its lines absent).
pub(super) struct EnvelopeRun {
    batches: Vec<Batch>,
    bands: Vec<Vec<Option<(usize, usize)>>>,
    n_orders: usize,
}

impl EnvelopeRun {
    /// The readback copies of every batch's lines, appended in batch order.
    pub(super) fn copies(&self) -> Vec<(&wgpu::Buffer, u64, u64)> {
        self.batches
            .iter()
            .map(|b| {
                let size = b.slots * std::mem::size_of::<MeasureGpu>();
                (&b.measures, 0, size as u64)
            })
            .collect()
    }

    /// Each record's lines (`bands × orders`) from the bytes of [`Self::copies`].
    pub(super) fn lines(&self, bytes: &[u8]) -> Vec<Vec<LineMeasure>> {
        let absent = LineMeasure {
            magnitude: 0.0,
            limit: 0.0,
            half_width: 0,
        };
        let mut starts = Vec::with_capacity(self.batches.len());
        let mut at = 0;
        for b in &self.batches {
            starts.push(at);
            at += b.slots * std::mem::size_of::<MeasureGpu>();
        }
        let size = std::mem::size_of::<MeasureGpu>() * self.n_orders;
        self.bands
            .iter()
            .map(|bands| {
                let mut out = Vec::with_capacity(bands.len() * self.n_orders);
                for band in bands {
                    match band {
                        Some((batch, item)) => {
                            let from = starts[*batch] + item * size;
                            out.extend(
                                pods::<MeasureGpu>(&bytes[from..from + size])
                                    .iter()
                                    .map(super::from_gpu),
                            );
                        }
                        None => out.extend(std::iter::repeat_n(absent, self.n_orders)),
                    }
                }
                out
            })
            .collect()
    }
}

impl GpuBackend {
    /// Twiddles for [`Self::stockham`] of `half` points.
    fn fft_twiddles(&self, half: usize) -> FftTwiddles {
        FftTwiddles {
            full: self.storage(
                "envelope twiddles",
                bytemuck::cast_slice(&twiddles(2 * half)),
            ),
            sub: three_split(half).map(|sub| {
                self.storage(
                    "envelope twiddles",
                    bytemuck::cast_slice(&twiddles(2 * sub)),
                )
            }),
        }
    }

    /// Encodes a batched complex FFT of `half` points per row from `work.0`; true when the
    /// result ends in `work.1`. For `half` = 3·2^k: the rows' thirds split apart
    /// (`fft_split3`), their 2^k-point transforms, and the radix-3 combination
    /// (`fft_radix3`).
    fn stockham<'a>(
        &'a self,
        rows: usize,
        half: usize,
        twiddles: &FftTwiddles,
        work: (&wgpu::Buffer, &wgpu::Buffer),
        groups: &mut Vec<wgpu::BindGroup>,
        steps: &mut Vec<(&'a wgpu::ComputePipeline, (u32, u32))>,
    ) -> bool {
        let (Some(sub), Some(sub_twiddles)) = (three_split(half), &twiddles.sub) else {
            return self.stockham_pow2(rows, half, &twiddles.full, work, groups, steps);
        };
        let pipes = &self.record.envelope;
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let (gx, gy, stride) = grid_of((rows * half) as u32, 256, max_dim);
        let p = self.uniform(&FftParams {
            n_records: rows as u32,
            half: half as u32,
            stage: 0,
            row_stride: stride,
        });
        groups.push(self.bind(&pipes.split3, &[&p, work.0, work.1]));
        steps.push((&pipes.split3, (gx, gy)));
        let in_first =
            self.stockham_pow2(3 * rows, sub, sub_twiddles, (work.1, work.0), groups, steps);
        let (y, x) = if in_first {
            (work.0, work.1)
        } else {
            (work.1, work.0)
        };
        groups.push(self.bind(&pipes.radix3, &[&p, &twiddles.full, y, x]));
        steps.push((&pipes.radix3, (gx, gy)));
        std::ptr::eq(x, work.1)
    }

    /// [`Self::stockham`] of a power of two (twiddles of a 2·`half`-point real FFT): in
    /// workgroup memory (`fft_sub`) up to 2^22 points, else radix-2 Stockham passes
    /// (`fft_pass`) ping-ponging.
    fn stockham_pow2<'a>(
        &'a self,
        rows: usize,
        half: usize,
        twiddles: &wgpu::Buffer,
        work: (&wgpu::Buffer, &wgpu::Buffer),
        groups: &mut Vec<wgpu::BindGroup>,
        steps: &mut Vec<(&'a wgpu::ComputePipeline, (u32, u32))>,
    ) -> bool {
        if let Some(split) = shared_split(half) {
            let (passes, z) = self.fft_shared_passes(rows, split, twiddles, None, work.0, work.1);
            for (pipeline, group, dims) in passes {
                groups.push(group);
                steps.push((pipeline, dims));
            }
            return std::ptr::eq(z, work.1);
        }
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let stages = half.trailing_zeros();
        let (bx, by, stride) = grid_of((rows * half / 2) as u32, 256, max_dim);
        for s in 0..stages {
            let p = self.uniform(&FftParams {
                n_records: rows as u32,
                half: half as u32,
                stage: s,
                row_stride: stride,
            });
            let (from, to) = if s.is_multiple_of(2) {
                work
            } else {
                (work.1, work.0)
            };
            groups.push(self.bind(&self.record.pass, &[&p, twiddles, from, to]));
            steps.push((&self.record.pass, (bx, by)));
        }
        !stages.is_multiple_of(2)
    }

    fn envelope_tables(&self, m: usize) -> Arc<EnvelopeTables> {
        let mut cached = self
            .record
            .envelope
            .tables
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(t) = cached.iter().find(|t| t.m == m) {
            return t.clone();
        }
        let t = Arc::new(EnvelopeTables {
            m,
            complex: self.fft_twiddles(m),
            real: self.fft_twiddles(m / 2),
            window: self.storage("envelope window", bytemuck::cast_slice(&periodic_hann(m))),
        });
        cached.push(t.clone());
        t
    }

    /// Encodes and runs the envelope of every `(row, carrier_hz)` record whose transform is
    /// row `row` of `bins` (rows of `n_bins`, bin spacing `df`); the lines stay on the device
    /// for the caller's readback.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn envelope(
        &self,
        plan: &Plan,
        bins: &wgpu::Buffer,
        n_bins: usize,
        df: f64,
        records: &[(usize, f64)],
        wait: bool,
        t: &mut RecordTimings,
    ) -> Result<EnvelopeRun> {
        let n_orders = plan.envelope.orders.len();
        let mut run = EnvelopeRun {
            batches: Vec::new(),
            bands: vec![vec![None; plan.envelope.bands.len()]; records.len()],
            n_orders,
        };
        if n_orders == 0 {
            run.bands.iter_mut().for_each(|b| b.clear());
            return Ok(run);
        }
        // Bands grouped by length, then cut into batches that fit a work buffer.
        let mut by_length: BTreeMap<usize, Vec<(usize, usize, BandPlan)>> = BTreeMap::new();
        for (k, &(_, carrier_hz)) in records.iter().enumerate() {
            for (b, band) in plan.envelope.bands.iter().enumerate() {
                if let Some(p) = band_plan(plan, band, carrier_hz, df, n_bins) {
                    by_length.entry(p.m).or_default().push((k, b, p));
                }
            }
        }
        let limit = BATCH_BYTES.min(self.ctx.max_binding());
        let comb = &plan.config.comb;
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let pipes = &self.record.envelope;
        let record = &self.record;
        // Every batch's buffers and bind groups, kept until the one submit.
        let mut keep: Vec<(wgpu::Buffer, wgpu::Buffer, Vec<wgpu::BindGroup>)> = Vec::new();
        let mut dispatches: Vec<(usize, usize, &wgpu::ComputePipeline, (u32, u32))> = Vec::new();
        for (m, bands) in &by_length {
            let m = *m;
            let tables = self.envelope_tables(m);
            let per_batch = ((limit / (m as u64 * 8)) as usize).max(1);
            for batch in bands.chunks(per_batch) {
                let items = batch.len();
                let row = batch.iter().map(|b| b.2.spectrum_len).max().unwrap_or(1);
                let a = self.output("envelope work", (items * m * 8) as u64);
                let b = self.output("envelope work", (items * m * 8) as u64);
                let gather_items: Vec<GatherItem> = batch
                    .iter()
                    .map(|(k, _, p)| GatherItem {
                        src: (records[*k].0 * n_bins + p.lo) as u32,
                        len: p.len as u32,
                    })
                    .collect();
                let select_items: Vec<SelectItem> = batch
                    .iter()
                    .enumerate()
                    .map(|(i, (_, _, p))| SelectItem {
                        base: (i * row + p.floor_from) as u32,
                        count: p.floor_count as u32,
                        step: 1,
                        rank: (p.floor_count.saturating_sub(1) as f64 * comb.floor_quantile).round()
                            as u32,
                    })
                    .collect();
                let centres: Vec<u32> = batch
                    .iter()
                    .flat_map(|(_, _, p)| p.centres.iter().copied())
                    .collect();
                let means = self.output("envelope means", (items * 4) as u64);
                let spectrum = self.output("envelope spectrum", (items * row * 4) as u64);
                let nonzero = self.output("envelope nonzero", (items * 4) as u64);
                let selected = self.output("envelope floors", (items * 4) as u64);
                let slots = items * n_orders;
                let measures = self.output(
                    "envelope lines",
                    (slots * std::mem::size_of::<MeasureGpu>()) as u64,
                );
                let gather_buf =
                    self.storage("envelope bands", bytemuck::cast_slice(&gather_items));
                let select_buf =
                    self.storage("envelope floors", bytemuck::cast_slice(&select_items));
                let centres_buf = self.storage("envelope centres", bytemuck::cast_slice(&centres));
                t.bytes_up += (items * 8 + items * 16 + centres.len() * 4) as u64;

                let mut groups = Vec::new();
                let mut steps: Vec<(&wgpu::ComputePipeline, (u32, u32))> = Vec::new();
                let (gx, gy, g_stride) = grid_of((items * m) as u32, 256, max_dim);
                let p = self.uniform(&GatherParams {
                    n_items: items as u32,
                    m: m as u32,
                    row_stride: g_stride,
                    _pad: 0,
                });
                groups.push(self.bind(&pipes.gather, &[&p, bins, &gather_buf, &a]));
                steps.push((&pipes.gather, (gx, gy)));
                // The band's inverse transform (of its conjugate, forward), m points.
                let in_b =
                    self.stockham(items, m, &tables.complex, (&a, &b), &mut groups, &mut steps);
                let (z, env) = if in_b { (&b, &a) } else { (&a, &b) };
                let (cx, cy, _) = grid_of(items as u32, 1, max_dim);
                let p = self.uniform(&CenterParams {
                    n_items: items as u32,
                    m: m as u32,
                    groups_x: cx,
                    _pad: 0,
                });
                groups.push(self.bind(&pipes.center, &[&p, z, &tables.window, &means, env]));
                steps.push((&pipes.center, (cx, cy)));
                // The envelope's real FFT: m/2 complex points, then the post-twiddle.
                let in_z = self.stockham(
                    items,
                    m / 2,
                    &tables.real,
                    (env, z),
                    &mut groups,
                    &mut steps,
                );
                let (half_out, spectrum_bins) = if in_z { (z, env) } else { (env, z) };
                let (px, py, p_stride) = grid_of((items * (m / 2 + 1)) as u32, 256, max_dim);
                let p = self.uniform(&FftParams {
                    n_records: items as u32,
                    half: (m / 2) as u32,
                    stage: 0,
                    row_stride: p_stride,
                });
                groups.push(self.bind(
                    &record.post,
                    &[&p, &tables.real.full, half_out, spectrum_bins],
                ));
                steps.push((&record.post, (px, py)));
                let (mx, my, m_stride) = grid_of((items * row) as u32, 256, max_dim);
                let p = self.uniform(&MagnitudeParams {
                    n_records: items as u32,
                    bins_row: (m / 2 + 1) as u32,
                    len: row as u32,
                    row_stride: m_stride,
                    scale: (2.0 / (m as f64 / 2.0)) as f32,
                    _pad: [0; 3],
                });
                groups
                    .push(self.bind(&record.magnitude, &[&p, spectrum_bins, &spectrum, &nonzero]));
                steps.push((&record.magnitude, (mx, my)));
                let (sx, sy, _) = grid_of(items as u32, 1, max_dim);
                let p = self.uniform(&SelectParams {
                    n_items: items as u32,
                    groups_x: sx,
                    _pad: [0; 2],
                });
                groups.push(self.bind(&record.select, &[&p, &spectrum, &select_buf, &selected]));
                steps.push((&record.select, (sx, sy)));
                let (lx, ly, l_stride) = grid_of(slots as u32, 64, max_dim);
                let p = self.uniform(&LinesParams {
                    n_slots: slots as u32,
                    n_orders: n_orders as u32,
                    row_stride: l_stride,
                    row: row as u32,
                    floor_scale: comb.floor_power_from_quantile(1.0) as f32,
                    floor_gate: comb.floor_gate as f32,
                    enbw: HANN_ENBW as f32,
                    _pad: 0,
                });
                groups.push(self.bind(
                    &pipes.lines,
                    &[&p, &spectrum, &selected, &means, &centres_buf, &measures],
                ));
                steps.push((&pipes.lines, (lx, ly)));

                let index = keep.len();
                for (i, (pipeline, dims)) in steps.into_iter().enumerate() {
                    dispatches.push((index, i, pipeline, dims));
                }
                for (i, (k, band, _)) in batch.iter().enumerate() {
                    run.bands[*k][*band] = Some((run.batches.len(), i));
                }
                run.batches.push(Batch { measures, slots });
                keep.push((a, b, groups));
            }
        }
        if !dispatches.is_empty() {
            let passes: Vec<_> = dispatches
                .iter()
                .map(|&(batch, i, pipeline, dims)| (pipeline, &keep[batch].2[i], dims))
                .collect();
            self.submit_passes(&passes, wait, |_| {})?;
        }
        Ok(run)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rustfft::num_complex::Complex32;

    impl GpuBackend {
        /// The forward transform of each row (all of one length) by [`GpuBackend::stockham`].
        fn complex_fft_on(&self, rows: &[Vec<Complex32>]) -> Vec<Vec<Complex32>> {
            let half = rows[0].len();
            let flat: Vec<[f32; 2]> = rows.iter().flatten().map(|c| [c.re, c.im]).collect();
            let a = self.storage("test rows", bytemuck::cast_slice(&flat));
            let b = self.output("test work", (flat.len() * 8) as u64);
            let twiddles = self.fft_twiddles(half);
            let (mut groups, mut steps) = (Vec::new(), Vec::new());
            let in_b = self.stockham(
                rows.len(),
                half,
                &twiddles,
                (&a, &b),
                &mut groups,
                &mut steps,
            );
            let passes: Vec<_> = steps
                .iter()
                .zip(&groups)
                .map(|(&(pipeline, dims), group)| (pipeline, group, dims))
                .collect();
            self.submit_passes(&passes, true, |_| {}).unwrap();
            let out = if in_b { &b } else { &a };
            let bytes = self
                .read_copies(&[(out, 0, (flat.len() * 8) as u64)])
                .unwrap();
            pods::<[f32; 2]>(&bytes)
                .chunks(half)
                .map(|row| row.iter().map(|v| Complex32::new(v[0], v[1])).collect())
                .collect()
        }
    }

    /// The envelope's transforms of 3·2^k points (split in thirds, power-of-two passes in
    /// workgroup memory of one and two steps, the radix-3 combination) and of powers of two
    /// give rustfft's within 1e-5 of the largest bin.
    #[test]
    fn three_times_power_of_two_ffts_match_rustfft() {
        let Some(gpu) = super::super::records::tests::test_gpu() else {
            return;
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut planner = rustfft::FftPlanner::<f32>::new();
        for half in [6, 48, 3 << 10, 3 << 12, 3 << 15, 1 << 12] {
            assert_eq!(three_split(half).is_some(), !half.is_power_of_two());
            let rows: Vec<Vec<Complex32>> = (0..3)
                .map(|_| {
                    (0..half)
                        .map(|_| Complex32::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)))
                        .collect()
                })
                .collect();
            let fft = planner.plan_fft_forward(half);
            for (row, dev) in rows.iter().zip(gpu.complex_fft_on(&rows)) {
                let mut want = row.clone();
                fft.process(&mut want);
                let peak = want.iter().map(|c| c.norm()).fold(0.0, f32::max);
                let worst = want
                    .iter()
                    .zip(&dev)
                    .map(|(a, b)| (a - b).norm())
                    .fold(0.0, f32::max);
                assert!(
                    worst <= 1e-5 * peak,
                    "{half} points: {worst} of peak {peak}"
                );
            }
        }
    }
}
