//! The wgpu backend. `measure_records` takes raw f32 records to measures with the FFT, the
//! spectrum, the floors, the band search, the ALR (`gpu::records`) and the envelope witness
//! (`gpu::envelope`) in WGSL; the lower entry points run the comb band search and the ALR
//! over spectra made elsewhere. The CPU backend
//! is the oracle; this one agrees with it to f32 accuracy (see [`ALR_TOLERANCE`]), except
//! where a band's kurtosis or power sits within f32 rounding of a decision threshold (a
//! documented tie: the two may then pick neighbouring half-widths).
//!
//! For spectra made elsewhere, only the bins the bands need travel to the GPU when that is
//! less than the spectrum, and batches are split to fit the adapter's buffer limits.

use bytemuck::{Pod, Zeroable};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use wgpu::util::DeviceExt;

mod envelope;
mod records;

pub use records::{
    fft_passes, upload_bandwidth, DeviceSpeed, FftParams, FftSubParams, MagnitudeParams,
    RecordTimings, SelectItem, SelectParams, SpeedLineGpu, SpeedParams, SpeedRecordGpu, Submission,
    DEVICE_STAGES, HOST_STAGES,
};

use super::{Backend, Measured, RawRecord, RecordBands};
use crate::error::{Error, Result};
use crate::method::comb::{CombConfig, LineMeasure};
use crate::method::indicator::Alr;
use crate::method::plan::Plan;
use crate::method::spectrum::HANN_ENBW;

/// Relative agreement of GPU and CPU ALR values when no band decision is tied.
pub const ALR_TOLERANCE: f64 = 1e-4;

const WORKGROUP: u32 = 64;

/// Uniforms of `shaders/comb_search.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct CombParams {
    pub n_items: u32,
    pub row_stride: u32,
    pub floor_gate: f32,
    pub kurtosis_rise: f32,
    pub enbw: f32,
    pub _pad: [u32; 3],
}

/// One band of one record, as the shader reads it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct BandGpu {
    pub centre: u32,
    pub min_half_width: u32,
    pub max_half_width: u32,
    pub floor_power: f32,
}

/// One band's result, as the shader writes it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct MeasureGpu {
    pub magnitude: f32,
    pub limit: f32,
    pub half_width: u32,
    pub _pad: u32,
}

/// Uniforms of `shaders/alr.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct AlrParams {
    pub n_records: u32,
    pub n_lines: u32,
    pub row_stride: u32,
    pub _pad: u32,
    pub starts: [u32; 4],
    pub ends: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct AlrGpu {
    pub value: f32,
    pub lines: u32,
}

/// Which adapters are acceptable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// A real GPU only (integrated, discrete or virtual), never a CPU rasteriser.
    Hardware,
    /// Any adapter, CPU ones such as Mesa's lavapipe included (hardware preferred).
    Any,
}

/// Whether a hardware GPU could be present, from the device nodes its drivers create under
/// `dev` (`/dev`): DRM (`dri/`), NVIDIA's (`nvidia*`), WSL's (`dxg`) and the Android and
/// embedded ones (`kgsl*`, `mali*`, `nvhost*`). Without any of them only a CPU adapter can
/// exist. Other systems keep no such nodes, so there the answer is always yes.
pub fn hardware_gpu_possible(dev: &Path) -> bool {
    if !cfg!(any(target_os = "linux", target_os = "android")) {
        return true;
    }
    let Ok(entries) = std::fs::read_dir(dev) else {
        return true; // cannot tell: probe
    };
    entries.flatten().any(|e| {
        let name = e.file_name();
        let name = name.to_string_lossy();
        let is_dri =
            name == "dri" && std::fs::read_dir(e.path()).is_ok_and(|mut d| d.next().is_some());
        is_dri
            || ["nvidia", "dxg", "kgsl", "mali", "nvhost"]
                .iter()
                .any(|p| name.starts_with(p))
    })
}

/// The device, requested in one place and shared by everything that runs on it.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    lost: Arc<AtomicBool>,
}

impl GpuContext {
    /// The best acceptable adapter and a device on it with the adapter's own limits.
    /// `Ok(None)` when no adapter is acceptable; an error naming `WGPU_BACKEND` when it is
    /// set and names no backend, or none with an adapter (the user asked for those).
    pub fn new(choice: AdapterChoice) -> Result<Option<Arc<GpuContext>>> {
        // Vulkan, Metal or DX12 (WGPU_BACKEND overrides); GL's compute is rarely worth it and
        // its probing is noisy on headless machines. The instance starts only these: one
        // with every backend would also load EGL and Mesa's GL drivers. A variable that
        // names no backend is refused before anything is probed: wgpu would probe nothing
        // and the error would blame the drivers.
        let from_env = std::env::var_os(WGPU_BACKEND).map(|v| v.to_string_lossy().into_owned());
        let backends = match &from_env {
            Some(value) => backends_named(value).map_err(|reason| Error::Backend {
                backend: "gpu".into(),
                reason: format!("no GPU adapter found: {reason}"),
            })?,
            None => wgpu::Backends::PRIMARY,
        };
        if let Some(value) = &from_env {
            if let Some(reason) =
                unbuilt_backends(value, backends, wgpu::Instance::enabled_backend_features())
            {
                return Err(Error::Backend {
                    backend: "gpu".into(),
                    reason: format!("no GPU adapter found: {reason}"),
                });
            }
        }
        // Probing loads every installed driver (Mesa's lavapipe brings LLVM): about 0.1 s,
        // a quarter of a small run, spent for nothing where no GPU device exists.
        if choice == AdapterChoice::Hardware && !hardware_gpu_possible(Path::new("/dev")) {
            return Ok(None);
        }
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        if let (Some(value), true) = (&from_env, adapters.is_empty()) {
            return Err(Error::Backend {
                backend: "gpu".into(),
                reason: format!(
                    "no GPU adapter found: {WGPU_BACKEND}={value:?}: wgpu found no adapter on \
                     {} (unset {WGPU_BACKEND} to probe Vulkan, Metal and DX12, or use \
                     --backend cpu)",
                    if backends.bits().count_ones() == 1 {
                        "that backend"
                    } else {
                        "those backends"
                    }
                ),
            });
        }
        let rank = |a: &wgpu::Adapter| match a.get_info().device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            wgpu::DeviceType::Other => 3,
            wgpu::DeviceType::Cpu => 4,
        };
        let adapter = adapters
            .into_iter()
            .filter(|a| {
                choice == AdapterChoice::Any || a.get_info().device_type != wgpu::DeviceType::Cpu
            })
            .filter(|a| {
                a.get_downlevel_capabilities()
                    .flags
                    .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
            })
            .min_by_key(rank);
        let Some(adapter) = adapter else {
            return Ok(None);
        };
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("epicycle"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| backend_error(&info, format!("cannot open the device: {e}")))?;
        let lost = Arc::new(AtomicBool::new(false));
        let flag = lost.clone();
        device.set_device_lost_callback(move |_, _| flag.store(true, Ordering::SeqCst));
        Ok(Some(Arc::new(GpuContext {
            device,
            queue,
            info,
            limits,
            lost,
        })))
    }

    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}, driver {})",
            self.info.name, self.info.device_type, self.info.backend, self.info.driver
        )
    }

    pub fn is_cpu_adapter(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Largest storage buffer one binding may hold, in bytes.
    fn max_binding(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }
}

/// The variable through which a user picks wgpu's backends.
pub const WGPU_BACKEND: &str = "WGPU_BACKEND";

/// wgpu's backends with the names `WGPU_BACKEND` takes for each, as wgpu reads them: the
/// first is the one messages use.
const BACKEND_NAMES: [(wgpu::Backends, &[&str]); 6] = [
    (wgpu::Backends::VULKAN, &["vulkan", "vk"]),
    (wgpu::Backends::METAL, &["metal", "mtl"]),
    (wgpu::Backends::DX12, &["dx12", "d3d12"]),
    (wgpu::Backends::GL, &["gl", "gles", "opengl"]),
    (wgpu::Backends::BROWSER_WEBGPU, &["webgpu"]),
    (wgpu::Backends::NOOP, &["noop"]),
];

/// The backends a `WGPU_BACKEND` value names, as wgpu reads it (a comma list, any case); the
/// reason, naming the variable and the valid names, when a part names none (wgpu skips such
/// parts and, with none left, probes nothing).
pub fn backends_named(value: &str) -> std::result::Result<wgpu::Backends, String> {
    // "vulkan (vk), metal (mtl), ..., webgpu, noop".
    let valid = BACKEND_NAMES
        .iter()
        .map(|(_, names)| match &names[1..] {
            [] => names[0].to_string(),
            aliases => format!("{} ({})", names[0], aliases.join(", ")),
        })
        .collect::<Vec<_>>()
        .join(", ");
    let mut backends = wgpu::Backends::empty();
    for part in value.split(',') {
        let name = part.trim();
        if name.is_empty() {
            return Err(format!(
                "{WGPU_BACKEND}={value:?} names no backend; set it to one or more of \
                 {valid}, comma-separated, or unset it"
            ));
        }
        let lower = name.to_lowercase();
        let Some((one, _)) = BACKEND_NAMES
            .iter()
            .find(|(_, names)| names.contains(&lower.as_str()))
        else {
            return Err(format!(
                "{WGPU_BACKEND}={value:?}: `{name}` is not a backend wgpu knows; valid \
                 names: {valid}"
            ));
        };
        backends |= *one;
    }
    Ok(backends)
}

/// Why a `WGPU_BACKEND` naming only backends this build lacks can find nothing (wgpu would
/// probe nothing and report no adapter); None when it names one the build has.
fn unbuilt_backends(
    value: &str,
    requested: wgpu::Backends,
    built: wgpu::Backends,
) -> Option<String> {
    if requested.intersects(built) {
        return None;
    }
    let names = BACKEND_NAMES
        .iter()
        .filter(|(flag, _)| built.contains(*flag))
        .map(|(_, names)| names[0])
        .collect::<Vec<_>>()
        .join(", ");
    Some(format!(
        "{WGPU_BACKEND}={value:?}: this build of epicycle has no such backend (it has \
         {names}); set {WGPU_BACKEND} to one of those, unset it, or use --backend cpu"
    ))
}

fn backend_error(info: &wgpu::AdapterInfo, reason: String) -> Error {
    Error::Backend {
        backend: format!("gpu ({})", info.name),
        reason,
    }
}

/// Time spent per stage by one GPU batch.
#[derive(Clone, Copy, Debug, Default)]
pub struct GpuTimings {
    /// Gathering and converting the bins the bands need (CPU).
    pub pack: Duration,
    /// Buffer creation and upload.
    pub upload: Duration,
    /// Band search dispatch, to completion.
    pub band_search: Duration,
    /// ALR dispatch, to completion.
    pub alr: Duration,
    /// Copy back and map.
    pub readback: Duration,
    /// Bytes sent to the device.
    pub bytes_up: u64,
}

impl GpuTimings {
    fn add(&mut self, o: &GpuTimings) {
        self.pack += o.pack;
        self.upload += o.upload;
        self.band_search += o.band_search;
        self.alr += o.alr;
        self.readback += o.readback;
        self.bytes_up += o.bytes_up;
    }
}

/// The comb and ALR kernels on one device.
pub struct GpuBackend {
    ctx: Arc<GpuContext>,
    comb: wgpu::ComputePipeline,
    alr: wgpu::ComputePipeline,
    record: records::RecordPipelines,
}

pub const COMB_SEARCH_WGSL: &str = include_str!("../../shaders/comb_search.wgsl");
pub const ALR_WGSL: &str = include_str!("../../shaders/alr.wgsl");

/// The answer to a staging buffer's `map_async`.
type MapAnswer = std::sync::mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>;

/// A readback submitted and asked to map: the staging buffer, its answer and its
/// submission (none for an empty read).
struct PendingRead(Option<(wgpu::Buffer, MapAnswer, wgpu::SubmissionIndex)>);

/// What a device run brings back: per-record line measures (when asked for) and ALRs.
type RunOutput = (Vec<Vec<LineMeasure>>, Vec<[Alr; 3]>);

/// A batch packed for the device: the bins, the bands, and where each record's lines start.
struct Packed {
    values: Vec<f32>,
    bands: Vec<BandGpu>,
}

/// Packs records: per record, either the spectrum up to its last needed bin or only the
/// windows around its bands, whichever is smaller.
fn pack(batch: &[RecordBands]) -> Packed {
    let mut values = Vec::new();
    let mut bands = Vec::new();
    for r in batch {
        let len = r.magnitude.len();
        let clamp = |b: &crate::method::comb::Band| {
            let hmax = b.max_half_width.min(b.centre).min(len - 1 - b.centre);
            (hmax, b.min_half_width.min(hmax))
        };
        let windows: usize = r.bands.iter().map(|b| 2 * clamp(b).0 + 1).sum();
        let top = r
            .bands
            .iter()
            .map(|b| b.centre + clamp(b).0)
            .max()
            .unwrap_or(0);
        let base = values.len();
        if windows < top + 1 {
            for b in &r.bands {
                let (hmax, hmin) = clamp(b);
                let start = values.len();
                values.extend(
                    r.magnitude[b.centre - hmax..=b.centre + hmax]
                        .iter()
                        .map(|&v| v as f32),
                );
                bands.push(BandGpu {
                    centre: (start + hmax) as u32,
                    min_half_width: hmin as u32,
                    max_half_width: hmax as u32,
                    floor_power: b.floor_power as f32,
                });
            }
        } else {
            values.extend(r.magnitude[..=top].iter().map(|&v| v as f32));
            for b in &r.bands {
                let (hmax, hmin) = clamp(b);
                bands.push(BandGpu {
                    centre: (base + b.centre) as u32,
                    min_half_width: hmin as u32,
                    max_half_width: hmax as u32,
                    floor_power: b.floor_power as f32,
                });
            }
        }
    }
    Packed { values, bands }
}

/// Workgroup grid for `n` items: x capped at the dispatch limit, y for the rest.
fn grid(n: u32, max_per_dim: u32) -> (u32, u32, u32) {
    grid_of(n, WORKGROUP, max_per_dim)
}

/// The same for workgroups of `size` invocations: (x, y, invocations per grid row).
fn grid_of(n: u32, size: u32, max_per_dim: u32) -> (u32, u32, u32) {
    let groups = n.div_ceil(size).max(1);
    let x = groups.min(max_per_dim);
    let y = groups.div_ceil(x);
    (x, y, x * size)
}

impl GpuBackend {
    pub fn new(ctx: Arc<GpuContext>) -> Result<Self> {
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = |label: &str, source: &str| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let comb = pipeline("comb_search", COMB_SEARCH_WGSL);
        let alr = pipeline("alr", ALR_WGSL);
        let record = records::RecordPipelines::new(pipeline);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(backend_error(&ctx.info, format!("shader rejected: {e}")));
        }
        Ok(GpuBackend {
            ctx,
            comb,
            alr,
            record,
        })
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    fn fail(&self, reason: impl Into<String>) -> Error {
        backend_error(&self.ctx.info, reason.into())
    }

    /// Records per chunk so that every buffer of the chunk fits one binding.
    fn chunks(&self, batch: &[RecordBands]) -> Vec<std::ops::Range<usize>> {
        let limit = self.ctx.max_binding() as usize;
        let mut out = Vec::new();
        let (mut start, mut values, mut items) = (0, 0usize, 0usize);
        for (i, r) in batch.iter().enumerate() {
            let v = r.magnitude.len() * 4;
            let b = r.bands.len() * std::mem::size_of::<BandGpu>();
            if i > start && (values + v > limit || items + b > limit) {
                out.push(start..i);
                (start, values, items) = (i, 0, 0);
            }
            values += v;
            items += b;
        }
        if start < batch.len() {
            out.push(start..batch.len());
        }
        out
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                // Storage bindings cannot be empty.
                contents: if bytes.is_empty() { &[0; 16] } else { bytes },
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            })
    }

    fn output(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(16),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    fn bind(&self, pipeline: &wgpu::ComputePipeline, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        self.ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            })
    }

    /// Submits one pass of `pipeline` over `n` items and waits for it.
    fn dispatch(
        &self,
        pipeline: &wgpu::ComputePipeline,
        group: &wgpu::BindGroup,
        n: u32,
    ) -> Result<()> {
        let (x, y, _) = grid(n, self.ctx.limits.max_compute_workgroups_per_dimension);
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, group, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.wait()
    }

    fn wait(&self) -> Result<()> {
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| self.fail(format!("waiting for the device: {e}")))?;
        if self.ctx.lost.load(Ordering::SeqCst) {
            return Err(self.fail("device lost"));
        }
        Ok(())
    }

    /// Copies `buffer` back to the host as `T`s.
    fn read<T: Pod>(&self, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
        let size = (count * std::mem::size_of::<T>()) as u64;
        if count == 0 {
            return Ok(Vec::new());
        }
        let bytes = self.read_copies(&[(buffer, 0, size)])?;
        Ok(pods(&bytes))
    }

    /// Copies byte ranges `(buffer, offset, size)` (multiples of 4) back to the host, one
    /// after the other, through one staging buffer and one submit.
    fn read_copies(&self, copies: &[(&wgpu::Buffer, u64, u64)]) -> Result<Vec<u8>> {
        let read = self.start_read(copies)?;
        self.finish_read(read)
    }

    /// Submits the copies of [`Self::read_copies`] and asks for their mapping, without
    /// waiting.
    fn start_read(&self, copies: &[(&wgpu::Buffer, u64, u64)]) -> Result<PendingRead> {
        let total: u64 = copies.iter().map(|c| c.2).sum();
        if total == 0 {
            return Ok(PendingRead(None));
        }
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: total,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        let mut at = 0;
        for &(buffer, offset, size) in copies {
            if size > 0 {
                encoder.copy_buffer_to_buffer(buffer, offset, &staging, at, size);
            }
            at += size;
        }
        let index = self.ctx.queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        Ok(PendingRead(Some((staging, rx, index))))
    }

    /// Waits for a read's own submission (not for work submitted after it) and copies it out.
    fn finish_read(&self, read: PendingRead) -> Result<Vec<u8>> {
        let Some((staging, rx, index)) = read.0 else {
            return Ok(Vec::new());
        };
        self.ctx
            .device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(index),
                timeout: None,
            })
            .map_err(|e| self.fail(format!("waiting for the device: {e}")))?;
        if self.ctx.lost.load(Ordering::SeqCst) {
            return Err(self.fail("device lost"));
        }
        rx.recv()
            .map_err(|_| self.fail("mapping was never answered"))?
            .map_err(|e| self.fail(format!("cannot map the results: {e}")))?;
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| self.fail(format!("cannot read the results: {e}")))?;
        let out = view.to_vec();
        drop(view);
        staging.unmap();
        Ok(out)
    }

    /// Runs one chunk: band search, then (with a baseline) the ALR, all on the device; reads
    /// back the measures and/or the ALRs.
    fn run_chunk(
        &self,
        config: &CombConfig,
        chunk: &[RecordBands],
        alr: Option<(&Plan, &[LineMeasure])>,
        want_measures: bool,
        t: &mut GpuTimings,
    ) -> Result<RunOutput> {
        let device = &self.ctx.device;
        let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let result = self.run_chunk_inner(config, chunk, alr, want_measures, t);
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = v.or(o) {
            return Err(self.fail(format!("dispatch failed: {e}")));
        }
        result
    }

    fn run_chunk_inner(
        &self,
        config: &CombConfig,
        chunk: &[RecordBands],
        alr: Option<(&Plan, &[LineMeasure])>,
        want_measures: bool,
        t: &mut GpuTimings,
    ) -> Result<RunOutput> {
        let lines = chunk.first().map_or(0, |r| r.bands.len());
        if chunk.iter().any(|r| r.bands.len() != lines) {
            return Err(self.fail("records of one batch must share the plan's lines"));
        }
        let n_items = chunk.len() * lines;
        if n_items > u32::MAX as usize / 2 {
            return Err(self.fail("batch too large"));
        }

        let device = &self.ctx.device;
        let t0 = Instant::now();
        let packed = pack(chunk);
        t.pack += t0.elapsed();

        let t0 = Instant::now();
        let max_dim = self.ctx.limits.max_compute_workgroups_per_dimension;
        let params = CombParams {
            n_items: n_items as u32,
            row_stride: grid(n_items as u32, max_dim).2,
            floor_gate: config.floor_gate as f32,
            kurtosis_rise: config.kurtosis_rise as f32,
            enbw: HANN_ENBW as f32,
            _pad: [0; 3],
        };
        let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("comb params"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let values = self.storage("values", bytemuck::cast_slice(&packed.values));
        let bands = self.storage("bands", bytemuck::cast_slice(&packed.bands));
        let measures = self.output(
            "measures",
            (n_items * std::mem::size_of::<MeasureGpu>()) as u64,
        );
        t.bytes_up += (packed.values.len() * 4 + packed.bands.len() * 16) as u64;
        self.wait()?;
        t.upload += t0.elapsed();

        let t0 = Instant::now();
        let group = self.bind(&self.comb, &[&uniform, &values, &bands, &measures]);
        self.dispatch(&self.comb, &group, n_items as u32)?;
        t.band_search += t0.elapsed();
        drop((values, bands));

        let mut alrs = Vec::new();
        if let Some((plan, baseline)) = alr {
            let t0 = Instant::now();
            let ranges = plan.fault_ranges();
            let n = (chunk.len() * 3) as u32;
            let params = AlrParams {
                n_records: chunk.len() as u32,
                n_lines: lines as u32,
                row_stride: grid(n, max_dim).2,
                _pad: 0,
                starts: [
                    ranges[0].start as u32,
                    ranges[1].start as u32,
                    ranges[2].start as u32,
                    0,
                ],
                ends: [
                    ranges[0].end as u32,
                    ranges[1].end as u32,
                    ranges[2].end as u32,
                    0,
                ],
            };
            let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("alr params"),
                contents: bytemuck::bytes_of(&params),
                usage: wgpu::BufferUsages::UNIFORM,
            });
            let base: Vec<MeasureGpu> = baseline.iter().map(to_gpu).collect();
            let base = self.storage("baseline", bytemuck::cast_slice(&base));
            let out = self.output("alrs", (n as usize * std::mem::size_of::<AlrGpu>()) as u64);
            let group = self.bind(&self.alr, &[&uniform, &measures, &base, &out]);
            self.dispatch(&self.alr, &group, n)?;
            t.alr += t0.elapsed();
            let t0 = Instant::now();
            let raw: Vec<AlrGpu> = self.read(&out, n as usize)?;
            alrs = raw
                .chunks_exact(3)
                .map(|c| {
                    std::array::from_fn(|i| Alr {
                        value: c[i].value as f64,
                        lines: c[i].lines as usize,
                    })
                })
                .collect();
            t.readback += t0.elapsed();
        }

        let mut measured = Vec::new();
        if want_measures {
            let t0 = Instant::now();
            let raw: Vec<MeasureGpu> = self.read(&measures, n_items)?;
            measured = raw
                .chunks(lines.max(1))
                .take(chunk.len())
                .map(|r| r.iter().map(from_gpu).collect())
                .collect();
            if lines == 0 {
                measured = vec![Vec::new(); chunk.len()];
            }
            t.readback += t0.elapsed();
        }
        Ok((measured, alrs))
    }

    /// Band search (and the ALR, with a baseline) over a batch, with stage timings.
    pub fn run_timed(
        &self,
        config: &CombConfig,
        batch: &[RecordBands],
        alr: Option<(&Plan, &[LineMeasure])>,
        want_measures: bool,
    ) -> Result<(RunOutput, GpuTimings)> {
        let mut timings = GpuTimings::default();
        let (mut measures, mut alrs) = (Vec::new(), Vec::new());
        for range in self.chunks(batch) {
            let mut t = GpuTimings::default();
            let (m, a) = self.run_chunk(config, &batch[range], alr, want_measures, &mut t)?;
            measures.extend(m);
            alrs.extend(a);
            timings.add(&t);
        }
        Ok(((measures, alrs), timings))
    }
}

/// Bytes read back as `T`s (the staging copy need not be aligned for `T`).
fn pods<T: Pod>(bytes: &[u8]) -> Vec<T> {
    bytes
        .chunks_exact(std::mem::size_of::<T>())
        .map(bytemuck::pod_read_unaligned)
        .collect()
}

fn to_gpu(m: &LineMeasure) -> MeasureGpu {
    MeasureGpu {
        magnitude: m.magnitude as f32,
        limit: m.limit as f32,
        half_width: m.half_width,
        _pad: 0,
    }
}

fn from_gpu(m: &MeasureGpu) -> LineMeasure {
    LineMeasure {
        magnitude: m.magnitude as f64,
        limit: m.limit as f64,
        half_width: m.half_width,
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> String {
        format!("gpu: {}", self.ctx.describe())
    }

    /// The whole record on the device where it can run there (see `gpu::records`): FFT,
    /// spectrum, floors, band search, ALR and the envelope witness (`gpu::envelope`); the
    /// host refines the speed from bins read back; records the device does not take go to
    /// the CPU.
    fn measure_records(
        &self,
        plan: &Plan,
        sample_rate_hz: f64,
        records: &[RawRecord],
        baseline: Option<&[LineMeasure]>,
    ) -> Result<Vec<Measured>> {
        let overlapped = Submission::Overlapped;
        Ok(self
            .measure_records_with(plan, sample_rate_hz, records, baseline, overlapped, None)?
            .0)
    }

    fn measure(&self, config: &CombConfig, batch: &[RecordBands]) -> Result<Vec<Vec<LineMeasure>>> {
        Ok(self.run_timed(config, batch, None, true)?.0 .0)
    }

    fn alr(
        &self,
        plan: &Plan,
        measures: &[Vec<LineMeasure>],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        // Measures already on the host: the ALR is a few flops per line, not worth a trip.
        super::cpu::CpuBackend.alr(plan, measures, baseline)
    }

    fn measure_and_alr(
        &self,
        plan: &Plan,
        batch: &[RecordBands],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        let ((_, alrs), _) =
            self.run_timed(&plan.config.comb, batch, Some((plan, baseline)), false)?;
        Ok(alrs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `auto` probes only where a GPU's device node exists; a directory it cannot read
    /// is no evidence either way, so it probes.
    #[test]
    fn a_hardware_gpu_needs_a_device_node() {
        let dev = tempfile::tempdir().unwrap();
        let p = dev.path();
        std::fs::write(p.join("null"), b"").unwrap();
        std::fs::create_dir(p.join("dri")).unwrap();
        let linux = cfg!(any(target_os = "linux", target_os = "android"));
        // An empty dri/ (a container that mounts it without a card) holds no GPU.
        assert_eq!(hardware_gpu_possible(p), !linux);
        std::fs::write(p.join("dri").join("renderD128"), b"").unwrap();
        assert!(hardware_gpu_possible(p));
        std::fs::remove_file(p.join("dri").join("renderD128")).unwrap();
        std::fs::write(p.join("nvidia0"), b"").unwrap();
        assert!(hardware_gpu_possible(p));
        std::fs::remove_file(p.join("nvidia0")).unwrap();
        std::fs::write(p.join("dxg"), b"").unwrap();
        assert!(hardware_gpu_possible(p));
        assert!(hardware_gpu_possible(&p.join("missing")));
    }

    /// `WGPU_BACKEND` is read as wgpu reads it, except that a name it does not know is an
    /// error naming the variable and the valid names, not a backend set with nothing in it.
    #[test]
    fn wgpu_backend_names_are_checked() {
        assert_eq!(backends_named("vulkan"), Ok(wgpu::Backends::VULKAN));
        assert_eq!(
            backends_named(" GL, vk "),
            Ok(wgpu::Backends::GL | wgpu::Backends::VULKAN)
        );
        for bad in ["vulcan", "vulkan,metl", ""] {
            let e = backends_named(bad).unwrap_err();
            assert!(e.starts_with("WGPU_BACKEND=\""), "{e}");
            assert!(e.contains("vulkan (vk), metal (mtl)"), "{e}");
        }
        assert!(backends_named("vulcan").unwrap_err().contains("`vulcan`"));
    }

    /// A `WGPU_BACKEND` naming only backends left out of the build says so and names those
    /// it has; one naming any built backend goes on to probe it.
    #[test]
    fn wgpu_backends_left_out_of_the_build_are_named() {
        use wgpu::Backends;
        let e = unbuilt_backends("gl", Backends::GL, Backends::VULKAN).unwrap();
        assert!(
            e.starts_with(
                "WGPU_BACKEND=\"gl\": this build of epicycle has no such backend (it has vulkan)"
            ),
            "{e}"
        );
        let e = unbuilt_backends(
            "metal,gl",
            Backends::METAL | Backends::GL,
            Backends::VULKAN | Backends::DX12,
        )
        .unwrap();
        assert!(e.contains("(it has vulkan, dx12)"), "{e}");
        assert_eq!(
            unbuilt_backends("gl,vk", Backends::GL | Backends::VULKAN, Backends::VULKAN),
            None
        );
        // This build: Vulkan off Apple systems, and never GL.
        let built = wgpu::Instance::enabled_backend_features();
        assert!(!built.contains(Backends::GL), "{built:?}");
        assert_eq!(
            built.contains(Backends::VULKAN),
            !cfg!(target_vendor = "apple"),
            "{built:?}"
        );
    }

    /// A Rust struct's size and the offsets of its named (non-padding) fields.
    macro_rules! rust_layout {
        ($t:ty { $($field:ident),* }) => {
            (
                std::mem::size_of::<$t>() as u32,
                vec![$((stringify!($field), std::mem::offset_of!($t, $field) as u32)),*],
            )
        };
    }

    /// Size, array stride and (name, offset) of the non-padding members of `name` in the
    /// WGSL module `src`, as naga lays it out.
    fn wgsl_layout(src: &str, name: &str) -> (u32, u32, Vec<(String, u32)>) {
        let module = naga::front::wgsl::parse_str(src).unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let (handle, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no struct {name}"));
        let naga::TypeInner::Struct { members, .. } = &ty.inner else {
            panic!("{name} is not a struct");
        };
        let fields = members
            .iter()
            .filter_map(|m| Some((m.name.clone()?, m.offset)))
            .filter(|(n, _)| !n.starts_with('_'))
            .collect();
        let layout = layouter[handle];
        (layout.size, layout.to_stride(), fields)
    }

    /// Each `#[repr(C)]` struct the shaders read or write has the size, array stride and
    /// field offsets that naga computes for its WGSL struct.
    #[test]
    fn uniform_and_storage_structs_match_their_wgsl_layout() {
        // Both shaders read or write the comb's measures.
        let measure = rust_layout!(MeasureGpu {
            magnitude,
            limit,
            half_width
        });
        // The FFT kernels share one uniform layout.
        let fft = rust_layout!(FftParams {
            n_records,
            half,
            stage,
            row_stride
        });
        let pairs = [
            (
                "comb_search",
                COMB_SEARCH_WGSL,
                "Params",
                rust_layout!(CombParams {
                    n_items,
                    row_stride,
                    floor_gate,
                    kurtosis_rise,
                    enbw
                }),
            ),
            (
                "comb_search",
                COMB_SEARCH_WGSL,
                "Band",
                rust_layout!(BandGpu {
                    centre,
                    min_half_width,
                    max_half_width,
                    floor_power
                }),
            ),
            ("comb_search", COMB_SEARCH_WGSL, "Measure", measure.clone()),
            (
                "alr",
                ALR_WGSL,
                "Params",
                rust_layout!(AlrParams {
                    n_records,
                    n_lines,
                    row_stride,
                    starts,
                    ends
                }),
            ),
            ("alr", ALR_WGSL, "Measure", measure.clone()),
            ("fft_load", records::FFT_LOAD_WGSL, "Params", fft.clone()),
            ("fft_pass", records::FFT_PASS_WGSL, "Params", fft.clone()),
            ("fft_post", records::FFT_POST_WGSL, "Params", fft.clone()),
            (
                "fft_split3",
                envelope::FFT_SPLIT3_WGSL,
                "Params",
                fft.clone(),
            ),
            (
                "fft_radix3",
                envelope::FFT_RADIX3_WGSL,
                "Params",
                fft.clone(),
            ),
            (
                "fft_sub",
                records::FFT_SUB_WGSL,
                "Params",
                rust_layout!(FftSubParams {
                    n_records,
                    half,
                    log2_len,
                    columns,
                    n_cols,
                    in_col,
                    in_elem,
                    out_col,
                    out_elem,
                    load,
                    twiddle,
                    groups_x
                }),
            ),
            (
                "spectrum_magnitude",
                records::SPECTRUM_MAGNITUDE_WGSL,
                "Params",
                rust_layout!(MagnitudeParams {
                    n_records,
                    bins_row,
                    len,
                    row_stride,
                    scale
                }),
            ),
            (
                "floor_select",
                records::FLOOR_SELECT_WGSL,
                "Params",
                rust_layout!(SelectParams { n_items, groups_x }),
            ),
            (
                "speed_refine",
                records::SPEED_REFINE_WGSL,
                "Params",
                rust_layout!(SpeedParams {
                    n_records,
                    groups_x,
                    n_lines,
                    n_strong,
                    n_regions,
                    floor_scale,
                    floor_min
                }),
            ),
            (
                "speed_refine",
                records::SPEED_REFINE_WGSL,
                "Record",
                rust_layout!(SpeedRecordGpu { base, len, n_steps }),
            ),
            (
                "speed_refine",
                records::SPEED_REFINE_WGSL,
                "Line",
                rust_layout!(SpeedLineGpu {
                    whole,
                    frac,
                    d_hi,
                    d_lo,
                    smear_lo,
                    smear_hi
                }),
            ),
            (
                "floor_select",
                records::FLOOR_SELECT_WGSL,
                "Item",
                rust_layout!(SelectItem {
                    base,
                    count,
                    step,
                    rank
                }),
            ),
            (
                "alr",
                ALR_WGSL,
                "Alr",
                rust_layout!(AlrGpu { value, lines }),
            ),
            (
                "envelope_gather",
                envelope::ENVELOPE_GATHER_WGSL,
                "Params",
                rust_layout!(envelope::GatherParams {
                    n_items,
                    m,
                    row_stride
                }),
            ),
            (
                "envelope_gather",
                envelope::ENVELOPE_GATHER_WGSL,
                "Item",
                rust_layout!(envelope::GatherItem { src, len }),
            ),
            (
                "envelope_center",
                envelope::ENVELOPE_CENTER_WGSL,
                "Params",
                rust_layout!(envelope::CenterParams {
                    n_items,
                    m,
                    groups_x
                }),
            ),
            (
                "envelope_lines",
                envelope::ENVELOPE_LINES_WGSL,
                "Params",
                rust_layout!(envelope::LinesParams {
                    n_slots,
                    n_orders,
                    row_stride,
                    row,
                    floor_scale,
                    floor_gate,
                    enbw
                }),
            ),
            (
                "envelope_lines",
                envelope::ENVELOPE_LINES_WGSL,
                "Measure",
                measure.clone(),
            ),
        ];
        for (shader, src, name, (rust_size, rust_fields)) in pairs {
            let (size, stride, fields) = wgsl_layout(src, name);
            let what = format!("{shader}.wgsl struct {name}");
            assert_eq!(size, rust_size, "{what}: size");
            // Storage arrays step by the stride; a Rust slice steps by the size.
            assert_eq!(stride, rust_size, "{what}: array stride");
            let rust_fields: Vec<(String, u32)> = rust_fields
                .into_iter()
                .map(|(n, o)| (n.to_string(), o))
                .collect();
            assert_eq!(fields, rust_fields, "{what}: (field, offset)");
        }
    }

    #[test]
    fn every_shader_validates_with_naga() {
        for (name, src) in [
            ("comb_search", COMB_SEARCH_WGSL),
            ("alr", ALR_WGSL),
            ("fft_load", records::FFT_LOAD_WGSL),
            ("fft_pass", records::FFT_PASS_WGSL),
            ("fft_post", records::FFT_POST_WGSL),
            ("fft_split3", envelope::FFT_SPLIT3_WGSL),
            ("fft_radix3", envelope::FFT_RADIX3_WGSL),
            ("fft_sub", records::FFT_SUB_WGSL),
            ("spectrum_magnitude", records::SPECTRUM_MAGNITUDE_WGSL),
            ("floor_select", records::FLOOR_SELECT_WGSL),
            ("speed_refine", records::SPEED_REFINE_WGSL),
            ("envelope_gather", envelope::ENVELOPE_GATHER_WGSL),
            ("envelope_center", envelope::ENVELOPE_CENTER_WGSL),
            ("envelope_lines", envelope::ENVELOPE_LINES_WGSL),
        ] {
            let module = naga::front::wgsl::parse_str(src)
                .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
            naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::empty(),
            )
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: {e:?}"));
        }
    }

    #[test]
    fn grid_covers_every_item() {
        for n in [1u32, 63, 64, 65, 1 << 20, 5_000_000] {
            let (x, y, stride) = grid(n, 65_535);
            assert!(x <= 65_535);
            assert!(x as u64 * y as u64 * WORKGROUP as u64 >= n as u64);
            assert_eq!(stride, x * WORKGROUP);
        }
    }

    #[test]
    fn packing_keeps_the_band_neighbourhoods() {
        use crate::method::comb::Band;
        let magnitude: Vec<f64> = (0..10_000).map(|i| i as f64).collect();
        let band = |centre| Band {
            centre,
            min_half_width: 2,
            max_half_width: 5,
            floor_power: 1.0,
        };
        // Two narrow bands in a long spectrum: windows only.
        let r = RecordBands {
            magnitude: magnitude.clone(),
            bands: vec![band(100), band(9_000)],
        };
        let p = pack(&[r.clone(), r]);
        assert_eq!(p.values.len(), 2 * 2 * 11);
        for b in &p.bands {
            let c = b.centre as usize;
            assert_eq!(p.values[c + 1] - p.values[c], 1.0);
        }
        assert_eq!(p.values[p.bands[1].centre as usize], 9_000.0);
        assert_eq!(p.values[p.bands[3].centre as usize], 9_000.0);
        // A band at the edge is clamped to the data.
        let r = RecordBands {
            magnitude: magnitude[..50].to_vec(),
            bands: vec![band(1), band(48)],
        };
        let p = pack(&[r]);
        assert_eq!(p.bands[0].max_half_width, 1);
        assert_eq!(p.bands[1].max_half_width, 1);
    }
}
