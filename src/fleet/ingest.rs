//! Reading archives in a worker process, so that a crash of the HDF5 C library on a malformed
//! file costs that file (or its records not yet read), not the run.
//!
//! The binary re-executes itself as `epicycle __read-worker FILE LAYOUT_JSON`; the worker opens
//! the file with [`ArchiveReader`] and answers over its stdout in frames: one tag byte, a u64
//! little-endian payload length, then the payload. It sends the per-record speeds (`P`, f64
//! LE), then the metadata (`M`, JSON) or an error (`E`, UTF-8); then, for every request read
//! from its stdin (a kind byte, u64 LE start, u64 LE count): for `R` the rows (`D`: u64 start,
//! u64 count, then count × n_samples samples LE of the type the metadata names, f32 or int16
//! counts, as read), for `W` the same into its scratch file (`S`), for `A` where the records
//! lie in the file (`A`: u64 offsets, empty when they are not stored as plain bytes), for `U`
//! the records the file does not store in full (`U`: JSON pairs of record and reason), or an
//! error (`E`). A request `O` (start: the file name's length, count: the layout's, then both)
//! makes it serve another file, answered with `P` and `M` (or `E`) as at its start: a
//! [`WorkerPool`] keeps workers from file to file. The parent reads with [`Reader::Worker`]; a
//! worker that dies (signal, non-zero exit) or sends a torn frame becomes an [`Error::Archive`]
//! that says so, for the open or for the records not yet received.
//!
//! [`Reader`] is what [`crate::fleet::source::Source`] reads from: in-process ([`Reader::Local`],
//! for library users and tests) or in a worker ([`Reader::Worker`], what `diagnose` uses).

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::backend::SampleSlice;
use crate::error::{Error, Result};
use crate::fleet::archive::mapped::mapped_block;
use crate::fleet::archive::{read_records_at, ArchiveReader, Layout, RecordMeta};
use crate::fleet::samples::{Block, BlockPool, SampleType, Samples};
use crate::method::geometry::GearboxSpec;

/// The hidden subcommand the binary answers as a worker.
pub const WORKER_SUBCOMMAND: &str = "__read-worker";

/// Test hook: `EPICYCLE_TEST_WORKER_CRASH=NAME` makes the worker crash (SIGSEGV) when opening a
/// file whose name is NAME; `NAME@K` when asked for a chunk that holds record K; several
/// separated by commas.
pub const CRASH_HOOK_ENV: &str = "EPICYCLE_TEST_WORKER_CRASH";

/// Test hook: as [`CRASH_HOOK_ENV`], but the worker hangs (sleeps for good) instead of
/// crashing, as the HDF5 library can on a malformed file.
pub const HANG_HOOK_ENV: &str = "EPICYCLE_TEST_WORKER_HANG";

/// Test hook: `EPICYCLE_TEST_WORKER_DIE=NAME@K` makes the worker asked for a chunk that holds
/// record K of the file NAME close its input, answer, and then die of SIGKILL: a worker killed
/// from outside (the OOM killer, an admin) between two requests, whose pipe the parent's next
/// request then finds broken.
pub const DIE_HOOK_ENV: &str = "EPICYCLE_TEST_WORKER_DIE";

/// Test hook: `EPICYCLE_TEST_WORKER_STOP=NAME@K` makes the worker asked for a chunk that holds
/// record K of NAME wait 0.2 s (the parent is then waiting on it), stop its parent and itself
/// (SIGSTOP, as a suspended job), and answer once continued (SIGCONT).
pub const STOP_HOOK_ENV: &str = "EPICYCLE_TEST_WORKER_STOP";

/// How long the parent waits for any answer from a worker before it stops it (seconds,
/// default 600): a read that hangs costs that file (or its records not yet received), never
/// the run.
pub const READ_TIMEOUT_ENV: &str = "EPICYCLE_READ_TIMEOUT_S";
const DEFAULT_READ_TIMEOUT_S: f64 = 600.0;

/// The largest frame the parent accepts beyond what it asked for (metadata: ids, labels).
const MAX_META_BYTES: u64 = 1 << 30;

/// An archive being read, in this process or in a worker.
#[derive(Debug)]
pub enum Reader {
    Local(ArchiveReader),
    Worker(WorkerReader),
}

impl Reader {
    /// Opens `path` in-process, or in a worker run from `worker_exe`.
    pub fn open(path: &Path, layout: &Layout, worker_exe: Option<&Path>) -> Result<Self> {
        Self::open_with(path, layout, worker_exe, false, None)
    }

    /// [`Reader::open`] for a file whose records are read next: the worker that read the
    /// metadata stays to read them (one process start, not two). It ends after the last
    /// chunk, as any reading worker does, or at [`Reader::release`].
    pub fn open_to_read(path: &Path, layout: &Layout, worker_exe: Option<&Path>) -> Result<Self> {
        Self::open_with(path, layout, worker_exe, true, None)
    }

    /// [`Reader::open_to_read`] when `to_read`, else [`Reader::open`]. A worker comes from
    /// `pool` when it keeps one, and goes back to it once this file is read.
    pub fn open_with(
        path: &Path,
        layout: &Layout,
        worker_exe: Option<&Path>,
        to_read: bool,
        pool: Option<&Arc<WorkerPool>>,
    ) -> Result<Self> {
        // Before a worker starts: one opening a FIFO would wait out its read timeout. A file
        // that cannot be looked at is left to the reader, which says why.
        if let Err(e @ Error::Archive { .. }) = crate::fleet::archive::check_regular_file(path) {
            return Err(e);
        }
        match worker_exe {
            None => ArchiveReader::open(path, layout).map(Reader::Local),
            Some(exe) => {
                WorkerReader::spawn(exe, path, layout, to_read, pool.cloned()).map(Reader::Worker)
            }
        }
    }

    /// Lets this file's worker go, if one runs (back to its pool, if it has one; a later read
    /// starts a fresh one).
    pub fn release(&self) {
        if let Reader::Worker(w) = self {
            let proc = w.live.lock().unwrap_or_else(|p| p.into_inner()).proc.take();
            w.let_go(proc);
        }
    }

    pub fn path(&self) -> &Path {
        match self {
            Reader::Local(r) => r.path(),
            Reader::Worker(w) => &w.path,
        }
    }

    pub fn n_records(&self) -> usize {
        match self {
            Reader::Local(r) => r.n_records(),
            Reader::Worker(w) => w.meta.n_records,
        }
    }

    pub fn n_samples(&self) -> usize {
        match self {
            Reader::Local(r) => r.n_samples(),
            Reader::Worker(w) => w.meta.n_samples,
        }
    }

    /// See [`ArchiveReader::sample_rate_hz`].
    pub fn sample_rate_hz(&self) -> Result<Option<f64>> {
        match self {
            Reader::Local(r) => r.sample_rate_hz(),
            Reader::Worker(w) => w.meta.sample_rate_hz.clone().map_err(|e| w.err(e)),
        }
    }

    /// See [`ArchiveReader::gearbox`].
    pub fn gearbox(&self) -> Result<Option<GearboxSpec>> {
        match self {
            Reader::Local(r) => r.gearbox(),
            Reader::Worker(w) => w.meta.gearbox.clone().map_err(|e| w.err(e)),
        }
    }

    pub fn meta(&self, record: usize) -> RecordMeta {
        match self {
            Reader::Local(r) => r.meta(record),
            Reader::Worker(w) => RecordMeta {
                id: w.meta.ids.as_ref().and_then(|v| v.get(record).cloned()),
                label: w.meta.labels.as_ref().and_then(|v| v.get(record).cloned()),
                input_rpm: w.input_rpm.as_ref().and_then(|v| v.get(record).copied()),
            },
        }
    }

    pub fn ids(&self) -> Option<&[String]> {
        match self {
            Reader::Local(r) => r.ids(),
            Reader::Worker(w) => w.meta.ids.as_deref(),
        }
    }

    pub fn labels(&self) -> Option<&[String]> {
        match self {
            Reader::Local(r) => r.labels(),
            Reader::Worker(w) => w.meta.labels.as_deref(),
        }
    }

    pub fn input_rpm(&self) -> Option<&[f64]> {
        match self {
            Reader::Local(r) => r.input_rpm(),
            Reader::Worker(w) => w.input_rpm.as_deref(),
        }
    }

    /// True when later reads of this file cannot succeed: its worker was given up (it hung,
    /// or crashed [`MAX_CRASHES_IN_A_ROW`] times in a row). A chunk that failed otherwise may
    /// be read again record by record, to keep the records that are readable.
    pub fn given_up(&self) -> bool {
        match self {
            Reader::Local(_) => false,
            Reader::Worker(w) => w
                .live
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .dead
                .is_some(),
        }
    }

    /// True when a worker process reads this file, whose death may not be the file's fault.
    pub fn is_isolated(&self) -> bool {
        matches!(self, Reader::Worker(_))
    }

    /// See [`ArchiveReader::fully_stored`].
    pub fn fully_stored(&self) -> bool {
        match self {
            Reader::Local(r) => r.fully_stored(),
            Reader::Worker(w) => w.meta.fully_stored,
        }
    }

    /// See [`ArchiveReader::unwritten`].
    pub fn unwritten(&self, start: usize, count: usize) -> Result<Vec<(usize, String)>> {
        match self {
            Reader::Local(r) => r.unwritten(start, count),
            Reader::Worker(w) if w.meta.fully_stored => Ok(Vec::new()),
            Reader::Worker(w) => w.unwritten(start, count),
        }
    }

    /// See [`ArchiveReader::read_block`]: a chunk in one block, which a worker reads into
    /// shared memory that this process reads in place.
    pub fn read_block(&self, start: usize, count: usize) -> Result<Vec<Samples>> {
        match self {
            Reader::Local(r) => r.read_block(start, count),
            Reader::Worker(w) => w.read_block(start, count),
        }
    }

    /// See [`ArchiveReader::read_records`]: one Vec per record (a copy of the block).
    pub fn read_records(&self, start: usize, count: usize) -> Result<Vec<Vec<f32>>> {
        match self {
            Reader::Local(r) => r.read_records(start, count),
            Reader::Worker(w) => Ok(w
                .read_block(start, count)?
                .iter()
                .map(|r| r.to_f32().into_owned())
                .collect()),
        }
    }
}

/// What the worker sends after opening (the speeds travel separately: JSON has no NaN).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct WorkerMeta {
    n_records: usize,
    n_samples: usize,
    sample_rate_hz: std::result::Result<Option<f64>, String>,
    gearbox: std::result::Result<Option<GearboxSpec>, String>,
    has_rpm: bool,
    fully_stored: bool,
    ids: Option<Vec<String>>,
    labels: Option<Vec<String>>,
    /// The type the records come in (int16 counts travel as stored, half the bytes).
    #[serde(default)]
    sample_type: SampleType,
    /// The file stores the records as plain bytes the parent can read itself, once the worker
    /// has placed them (request `A`).
    #[serde(default)]
    raw_reads: bool,
}

/// An archive read by a worker process. A worker runs only while records are being read: the
/// one that read the metadata ends at once (or, opened to read, stays for the records), a new
/// one starts at the first chunk otherwise, and it ends after the last, so a run over
/// thousands of files holds a few processes, not one per file.
#[derive(Debug)]
pub struct WorkerReader {
    path: PathBuf,
    exe: PathBuf,
    layout_json: String,
    meta: WorkerMeta,
    input_rpm: Option<Vec<f64>>,
    live: Mutex<Live>,
    /// The file, read here at the offsets the worker gives, when it stores the records as
    /// plain bytes (see `archive::raw`): one copy from the page cache, none between processes.
    raw_file: Option<std::fs::File>,
    /// Buffers of blocks read here, reused for the next chunks.
    blocks: Arc<BlockPool>,
    /// Where this file's workers come from and go back to, when the run keeps workers.
    pool: Option<Arc<WorkerPool>>,
}

impl Drop for WorkerReader {
    fn drop(&mut self) {
        let proc = self
            .live
            .get_mut()
            .unwrap_or_else(|p| p.into_inner())
            .proc
            .take();
        self.let_go(proc);
    }
}

/// Workers that finished a file, kept to open the next one instead of ending: a worker's
/// start costs a few ms (about 15 where the binary links Debian's shared libhdf5 and its 37
/// libraries, see build.rs), as much as reading a file of a few records. The files of one run
/// share a pool ([`crate::fleet::source::SourceOptions::workers`]); the workers it keeps end
/// with it. A worker that died or hung is never kept, so a crash still costs only the file it
/// read.
#[derive(Default)]
pub struct WorkerPool {
    idle: Mutex<Vec<(PathBuf, WorkerProc)>>,
    started: std::sync::atomic::AtomicUsize,
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerPool")
            .field("started", &self.workers_started())
            .finish_non_exhaustive()
    }
}

impl WorkerPool {
    /// Workers kept at most: the reader opens one file at a time, and a baseline may be read
    /// beside it.
    const KEEP: usize = 2;

    pub fn new() -> Arc<Self> {
        Arc::default()
    }

    /// Worker processes started for this pool's files so far.
    pub fn workers_started(&self) -> usize {
        self.started.load(std::sync::atomic::Ordering::Relaxed)
    }

    fn take(&self, exe: &Path) -> Option<WorkerProc> {
        let mut idle = self.idle.lock().unwrap_or_else(|p| p.into_inner());
        let i = idle.iter().position(|(e, _)| e == exe)?;
        Some(idle.swap_remove(i).1)
    }

    /// Keeps a healthy worker for the next file; one that is not kept ends (outside the lock:
    /// an ending worker is waited for).
    fn keep(&self, exe: &Path, proc: WorkerProc) {
        if proc.dead.is_some() {
            return;
        }
        let refused = {
            let mut idle = self.idle.lock().unwrap_or_else(|p| p.into_inner());
            if idle.len() < Self::KEEP {
                idle.push((exe.to_path_buf(), proc));
                None
            } else {
                Some(proc)
            }
        };
        drop(refused);
    }
}

impl Drop for WorkerPool {
    /// Every kept worker is told to end before any is waited for, so that they end side by
    /// side (each takes a few ms), not one after the other at the end of every run.
    fn drop(&mut self) {
        let mut idle = std::mem::take(self.idle.get_mut().unwrap_or_else(|p| p.into_inner()));
        for (_, proc) in &mut idle {
            close_input(&mut proc.stdin);
        }
        drop(idle);
    }
}

#[derive(Debug, Default)]
struct Live {
    proc: Option<WorkerProc>,
    /// Why the file is given up; every later read gets this reason.
    dead: Option<String>,
    /// Workers that died in a row on this file. A crash may be one damaged record, so a later
    /// read starts a fresh worker, up to [`MAX_CRASHES_IN_A_ROW`].
    crashes: u32,
    /// Reads of this file that did not finish within the timeout.
    hangs: u32,
}

/// Worker deaths in a row after which a file is given up.
const MAX_CRASHES_IN_A_ROW: u32 = 3;

/// Reads that did not finish after which a file is given up: a hang is tried once more by a
/// fresh worker, but each try waits the whole timeout.
const MAX_HANGS: u32 = 2;

#[derive(Debug)]
struct WorkerProc {
    child: Child,
    /// The records come through this file, which the worker reads them into, when there is
    /// one; the pipe then carries only the frames that say so.
    scratch: Option<ScratchPool>,
    stdin: Option<BufWriter<ChildStdin>>,
    stdout: BufReader<ChildStdout>,
    stderr_tail: Arc<Mutex<Vec<u8>>>,
    /// Set once the worker is gone; every later read gets this reason.
    dead: Option<String>,
    watchdog: Watchdog,
}

/// Stops a worker that leaves a read unanswered for longer than the timeout. Armed only
/// while the parent waits on the worker's stdout, so an idle worker between requests (the
/// parent is computing) is never stopped.
struct Watchdog {
    shared: Arc<(Mutex<WatchState>, std::sync::Condvar)>,
    timeout: std::time::Duration,
}

#[derive(Default)]
struct WatchState {
    deadline: Option<std::time::Instant>,
    fired: bool,
    done: bool,
}

impl Watchdog {
    /// Watches the process `pid` on its own thread.
    fn start(pid: u32, timeout: std::time::Duration) -> Self {
        let shared = Arc::new((Mutex::new(WatchState::default()), std::sync::Condvar::new()));
        let watched = shared.clone();
        std::thread::spawn(move || {
            let (lock, cv) = &*watched;
            let tick = (timeout / 4).min(std::time::Duration::from_secs(1));
            let mut st = lock.lock().unwrap_or_else(|p| p.into_inner());
            while !st.done {
                let now = std::time::Instant::now();
                st = match st.deadline {
                    Some(d) if now >= d => {
                        stop_process(pid);
                        st.fired = true;
                        st.deadline = None;
                        st
                    }
                    Some(d) => {
                        // Woken at least every tick: a wake much later than asked means this
                        // process was stopped (SIGSTOP, a suspended job) or starved, and that
                        // time is not the worker's: the deadline moves by it.
                        let wait = (d - now).min(tick);
                        let mut st = cv
                            .wait_timeout(st, wait)
                            .map_or_else(|p| p.into_inner().0, |r| r.0);
                        let late = std::time::Instant::now().saturating_duration_since(now + wait);
                        if late > WATCHDOG_SLACK {
                            if let Some(d) = st.deadline.as_mut() {
                                *d += late;
                            }
                        }
                        st
                    }
                    None => cv.wait(st).unwrap_or_else(|p| p.into_inner()),
                };
            }
        });
        Watchdog { shared, timeout }
    }

    fn set(&self, f: impl FnOnce(&mut WatchState)) {
        let (lock, cv) = &*self.shared;
        f(&mut lock.lock().unwrap_or_else(|p| p.into_inner()));
        cv.notify_all();
    }

    fn arm(&self) {
        let deadline = std::time::Instant::now() + self.timeout;
        self.set(|st| st.deadline = Some(deadline));
    }

    fn disarm(&self) {
        self.set(|st| st.deadline = None);
    }

    fn fired(&self) -> bool {
        let (lock, _) = &*self.shared;
        lock.lock().unwrap_or_else(|p| p.into_inner()).fired
    }
}

/// How much later than asked the watchdog may wake before the difference is taken for time
/// this process spent stopped, not counted against the worker.
const WATCHDOG_SLACK: std::time::Duration = std::time::Duration::from_millis(100);

impl std::fmt::Debug for Watchdog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Watchdog")
            .field("timeout", &self.timeout)
            .finish_non_exhaustive()
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.set(|st| {
            st.deadline = None;
            st.done = true;
        });
    }
}

/// SIGKILL to `pid`, which the watchdog only sends while the parent is blocked reading from
/// that child (not yet reaped, so the pid is still its own).
fn stop_process(pid: u32) {
    #[cfg(unix)]
    // SAFETY: kill(2) with a pid and a signal number has no memory effects.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGKILL);
    }
    #[cfg(not(unix))]
    let _ = pid;
}

/// The read timeout from [`READ_TIMEOUT_ENV`].
fn read_timeout() -> std::time::Duration {
    let s = std::env::var(READ_TIMEOUT_ENV)
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(DEFAULT_READ_TIMEOUT_S);
    std::time::Duration::from_secs_f64(s)
}

/// The reason of an error, without the file name the parent puts back in front.
fn reason_of(e: &Error) -> String {
    match e {
        Error::Archive { reason, .. } | Error::Record { reason, .. } => reason.clone(),
        Error::Io { error, .. } => error.to_string(),
        other => other.to_string(),
    }
}

impl WorkerReader {
    fn err(&self, reason: String) -> Error {
        Error::archive(&self.path, reason)
    }

    /// Starts `exe __read-worker path layout` and reads what it says about the file. `keep`:
    /// that worker stays for the reads to come; otherwise it goes at once.
    pub fn spawn(
        exe: &Path,
        path: &Path,
        layout: &Layout,
        keep: bool,
        pool: Option<Arc<WorkerPool>>,
    ) -> Result<Self> {
        let layout_json = serde_json::to_string(layout).expect("a layout serializes");
        let (proc, meta, rpm) = start_worker(exe, path, &layout_json, pool.as_deref())
            .map_err(|e| Error::archive(path, e))?;
        let raw_file = meta
            .raw_reads
            .then(|| std::fs::File::open(path).ok())
            .flatten();
        // The worker that read the metadata stays for the reads to come, or goes at once.
        let (kept, spare) = if keep {
            (Some(proc), None)
        } else {
            (None, Some(proc))
        };
        let reader = WorkerReader {
            path: path.to_path_buf(),
            exe: exe.to_path_buf(),
            layout_json,
            input_rpm: meta.has_rpm.then_some(rpm),
            meta,
            raw_file,
            blocks: Arc::default(),
            live: Mutex::new(Live {
                proc: kept,
                ..Live::default()
            }),
            pool,
        };
        reader.let_go(spare);
        Ok(reader)
    }

    /// A worker this file no longer needs: back to the pool, or it ends.
    fn let_go(&self, proc: Option<WorkerProc>) {
        if let (Some(pool), Some(proc)) = (&self.pool, proc) {
            pool.keep(&self.exe, proc);
        }
    }

    fn read_block(&self, start: usize, count: usize) -> Result<Vec<Samples>> {
        let n = self.meta.n_records;
        let end = start.saturating_add(count).min(n);
        if start >= end {
            return Ok(Vec::new());
        }
        let m = self.meta.n_samples;
        let count = end - start;
        let dtype = self.meta.sample_type;
        let bulk = (count as u64)
            .saturating_mul(m as u64)
            .saturating_mul(dtype.size() as u64);
        // The last chunk lets the worker go.
        self.with_worker(end == n, |proc| {
            if let Some(block) = self.read_raw(proc, start as u64, count as u64)? {
                return Ok(block.records(count));
            }
            let region = match proc.scratch.as_mut().map(|pool| pool.region(bulk)) {
                Some(Ok(region)) => Some(region),
                // No room for it: the pipe from now on.
                Some(Err(_)) => {
                    proc.scratch = None;
                    None
                }
                None => None,
            };
            let (start, count) = (start as u64, count as u64);
            let Some((offset, map)) = region else {
                let len = proc.request(b'R', start, count, &[], b'D', u64::MAX)?;
                if len != bulk.saturating_add(16) {
                    return Err(proc.kill(format!(
                        "the reader process answered records {start}..{end} with {len} bytes, \
                         not {}",
                        bulk.saturating_add(16)
                    )));
                }
                proc.check_chunk_header(start, count)?;
                // Straight into the block: no copy of the bulk data.
                let block = match dtype {
                    SampleType::F32 => {
                        let mut values = vec![0.0f32; count as usize * m];
                        proc.payload(bytemuck::cast_slice_mut(&mut values))?;
                        if cfg!(target_endian = "big") {
                            values
                                .iter_mut()
                                .for_each(|v| *v = f32::from_bits(u32::from_le(v.to_bits())));
                        }
                        Block::heap(values, m)
                    }
                    SampleType::I16 => {
                        let mut values = vec![0i16; count as usize * m];
                        proc.payload(bytemuck::cast_slice_mut(&mut values))?;
                        values.iter_mut().for_each(|v| *v = i16::from_le(*v));
                        Block::heap_i16(values, m)
                    }
                };
                return Ok(block.records(count as usize));
            };
            let len = proc.request(b'W', start, count, &offset.to_le_bytes(), b'S', 16)?;
            if len != 16 {
                return Err(proc.kill(format!(
                    "the reader process answered records {start}..{end} with a {len}-byte frame"
                )));
            }
            proc.check_chunk_header(start, count)?;
            let block = Block::mapped(map, m, dtype).ok_or_else(|| {
                proc.kill(format!("the scratch mapping is not aligned for {dtype:?}"))
            })?;
            Ok(block.records(count as usize))
        })
    }

    /// Records `start..start+count` read here at the offsets the worker places them at, when
    /// the file stores them as plain bytes; None when it does not (or a read here fails: the
    /// worker's own read then reports why).
    fn read_raw(
        &self,
        proc: &mut WorkerProc,
        start: u64,
        count: u64,
    ) -> std::result::Result<Option<Block>, String> {
        let Some(file) = &self.raw_file else {
            return Ok(None);
        };
        let len = proc.request(b'A', start, count, &[], b'A', count.saturating_mul(8))?;
        let mut bytes = vec![0u8; len as usize];
        proc.payload(&mut bytes)?;
        let offsets: Vec<u64> = bytes
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect();
        if offsets.len() as u64 != count {
            return Ok(None);
        }
        let m = self.meta.n_samples;
        if let Some(block) = mapped_block(file, &offsets, m, self.meta.sample_type) {
            return Ok(Some(block));
        }
        let record_bytes = (m * self.meta.sample_type.size()) as u64;
        let n = count as usize * m;
        let pool = &self.blocks;
        let read = |bytes: &mut [u8]| read_records_at(file, &offsets, record_bytes, bytes).is_ok();
        Ok(match self.meta.sample_type {
            SampleType::F32 => {
                let mut values = pool.take(n);
                read(bytemuck::cast_slice_mut(&mut values))
                    .then(|| Block::pooled(values, m, pool.clone()))
            }
            SampleType::I16 => {
                let mut values = pool.take_i16(n);
                read(bytemuck::cast_slice_mut(&mut values))
                    .then(|| Block::pooled_i16(values, m, pool.clone()))
            }
        })
    }

    fn unwritten(&self, start: usize, count: usize) -> Result<Vec<(usize, String)>> {
        if start >= self.meta.n_records {
            return Ok(Vec::new());
        }
        self.with_worker(false, |proc| {
            let len = proc.request(b'U', start as u64, count as u64, &[], b'U', MAX_META_BYTES)?;
            let mut list = vec![0u8; len as usize];
            proc.payload(&mut list)?;
            serde_json::from_slice(&list).map_err(|e| {
                proc.kill(format!(
                    "the reader process sent a bad list of unwritten records: {e}"
                ))
            })
        })
    }

    /// Runs `ask` on this file's worker, starting one if none runs; a worker that dies costs
    /// this answer, and the file once it hung or crashed too often. `last`: the worker is not
    /// needed after this answer.
    fn with_worker<T>(
        &self,
        last: bool,
        ask: impl FnOnce(&mut WorkerProc) -> std::result::Result<T, String>,
    ) -> Result<T> {
        let (n, m) = (self.meta.n_records, self.meta.n_samples);
        let mut live = self.live.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(why) = &live.dead {
            return Err(self.err(why.clone()));
        }
        if live.proc.is_none() {
            match start_worker(
                &self.exe,
                &self.path,
                &self.layout_json,
                self.pool.as_deref(),
            ) {
                Ok((_, meta, _)) if (meta.n_records, meta.n_samples) != (n, m) => {
                    let why = "the file changed while it was being read".to_string();
                    live.dead = Some(why.clone());
                    return Err(self.err(why));
                }
                Ok((proc, ..)) => live.proc = Some(proc),
                Err(why) => {
                    live.dead = Some(why.clone());
                    return Err(self.err(why));
                }
            }
        }
        let proc = live.proc.as_mut().expect("started above");
        let answer = ask(proc);
        if let Some(why) = &proc.dead {
            let hung = proc.watchdog.fired();
            let why = why.clone();
            live.proc = None;
            live.crashes += 1;
            if hung {
                // Once more by a fresh worker (the read may have been slow, not hung); a
                // second hang gives the file up, as each try waits the whole timeout.
                live.hangs += 1;
                if live.hangs >= MAX_HANGS {
                    live.dead = Some(format!(
                        "{why}; the file was given up after {MAX_HANGS} reads that did not \
                         finish"
                    ));
                }
            } else if live.crashes >= MAX_CRASHES_IN_A_ROW {
                live.dead = Some(format!(
                    "{why}; the file was given up after {MAX_CRASHES_IN_A_ROW} reader crashes \
                     in a row"
                ));
            }
        } else if answer.is_ok() {
            live.crashes = 0;
        }
        if live.dead.is_none() && last {
            let proc = live.proc.take();
            self.let_go(proc);
        }
        answer.map_err(|reason| self.err(reason))
    }
}

/// A worker on `path`, with its speeds and metadata: one from `pool`, asked to open the file
/// (request `O`), or a fresh one.
fn start_worker(
    exe: &Path,
    path: &Path,
    layout_json: &str,
    pool: Option<&WorkerPool>,
) -> std::result::Result<(WorkerProc, WorkerMeta, Vec<f64>), String> {
    if let (Some(pool), Some(name)) = (pool, path.to_str()) {
        if let Some(mut proc) = pool.take(exe) {
            match proc.open(name, layout_json) {
                Ok((meta, rpm)) => return Ok((proc, meta, rpm)),
                // The file's own fault: the worker serves the next one.
                Err(why) if proc.dead.is_none() => {
                    pool.keep(exe, proc);
                    return Err(why);
                }
                // A hang would only hang again, after another whole timeout.
                Err(why) if proc.watchdog.fired() => return Err(why),
                // It crashed (on this file, or from one before it): a fresh one tries.
                Err(_) => {}
            }
        }
        pool.started
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
    let scratch = scratch_file();
    let mut command = Command::new(exe);
    command.arg(WORKER_SUBCOMMAND).arg(path).arg(layout_json);
    if let Some(s) = &scratch {
        command.arg("--scratch").arg(s.path());
    }
    let mut child = command
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start the reader process {}: {e}", exe.display()))?;
    let stdin = child.stdin.take().map(BufWriter::new);
    let stdout = child.stdout.take().expect("piped stdout");
    widen_pipe(&stdout);
    let stdout = BufReader::new(stdout);
    let stderr = child.stderr.take().expect("piped stderr");
    let stderr_tail = Arc::new(Mutex::new(Vec::new()));
    let tail = stderr_tail.clone();
    // Drained on a thread so a chatty worker never blocks on a full pipe.
    std::thread::spawn(move || {
        let mut stderr = stderr;
        let mut buf = [0u8; 4096];
        while let Ok(n) = stderr.read(&mut buf) {
            if n == 0 {
                break;
            }
            let mut t = tail.lock().unwrap_or_else(|p| p.into_inner());
            t.extend_from_slice(&buf[..n]);
            let excess = t.len().saturating_sub(2048);
            t.drain(..excess);
        }
    });
    let watchdog = Watchdog::start(child.id(), read_timeout());
    let mut proc = WorkerProc {
        child,
        scratch: None,
        stdin,
        stdout,
        stderr_tail,
        dead: None,
        watchdog,
    };
    let rpm = f64s(&proc.expect_frame(b'P', MAX_META_BYTES)?);
    // The worker has opened the scratch file before its first frame: its name can go, so
    // nothing is left in /dev/shm whatever becomes of either process.
    proc.scratch = scratch.and_then(|s| s.reopen().ok()).map(ScratchPool::new);
    let meta = proc.opened(&rpm)?;
    Ok((proc, meta, rpm))
}

/// `1`: the records come through the worker's pipe, not a scratch file (tests, and systems
/// where neither /dev/shm nor the temporary directory can hold one).
pub const PIPE_ONLY_ENV: &str = "EPICYCLE_WORKER_PIPE_ONLY";

/// A scratch file for a worker's records, in shared memory where there is some: a chunk then
/// crosses in one write and one read, not through a pipe a megabyte at a time (2-3× faster
/// here). None: the records come through the pipe.
fn scratch_file() -> Option<tempfile::NamedTempFile> {
    if std::env::var_os(PIPE_ONLY_ENV).is_some_and(|v| v == "1") {
        return None;
    }
    let shm = Path::new("/dev/shm");
    let dir = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    // Once a run: the names a run killed as it started a worker left (its name goes once
    // the worker has opened it), when that run is gone.
    static CLEANED: std::sync::Once = std::sync::Once::new();
    CLEANED.call_once(|| remove_stale_scratch(&dir));
    tempfile::Builder::new()
        .prefix(&format!("{SCRATCH_PREFIX}{}-", std::process::id()))
        .tempfile_in(dir)
        .ok()
}

/// Scratch files are `.epicycle-worker-PID-XXXXXX`, PID the run's that made it.
const SCRATCH_PREFIX: &str = ".epicycle-worker-";

/// Removes the scratch files in `dir` whose run (the PID in the name) no longer lives on
/// this machine. Names without a PID (older versions) cannot be told apart and are left.
fn remove_stale_scratch(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(SCRATCH_PREFIX))
            .and_then(|rest| rest.split_once('-'))
            .filter(|(pid, _)| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|(pid, _)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        let mine = e
            .metadata()
            .is_ok_and(|m| m.is_file() && owned_by_this_user(&m));
        if mine && pid != std::process::id() && !crate::fleet::atomic::process_alive(pid) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Whether this user owns the file (another user's scratch file is not ours to remove, and
/// its PID may be of another PID namespace).
fn owned_by_this_user(m: &std::fs::Metadata) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        // SAFETY: geteuid has no arguments and cannot fail.
        m.uid() == unsafe { libc::geteuid() }
    }
    #[cfg(not(unix))]
    {
        let _ = m;
        true
    }
}

/// Regions of the scratch file start on this boundary (a multiple of any page size).
const REGION_ALIGN: u64 = 2 << 20;

/// The parent's side of the scratch file: regions, each mapped once here. A chunk is read into
/// a region no record still uses (only the pool holds its mapping), so the worker never
/// writes under a record being computed; a run holds as many regions as chunks alive at once
/// (two or three).
#[derive(Debug)]
struct ScratchPool {
    file: std::fs::File,
    regions: Vec<(u64, Arc<memmap2::Mmap>)>,
    end: u64,
}

impl ScratchPool {
    fn new(file: std::fs::File) -> Self {
        ScratchPool {
            file,
            regions: Vec::new(),
            end: 0,
        }
    }

    /// A free region of at least `bytes`: its offset in the file and its mapping. An error
    /// when the file cannot grow (its space is reserved here, so the worker never faults on
    /// a full /dev/shm).
    fn region(&mut self, bytes: u64) -> std::io::Result<(u64, Arc<memmap2::Mmap>)> {
        let free = self
            .regions
            .iter()
            .find(|(_, map)| Arc::strong_count(map) == 1 && map.len() as u64 >= bytes);
        if let Some((offset, map)) = free {
            return Ok((*offset, map.clone()));
        }
        let offset = self.end;
        let len = bytes.max(1).div_ceil(REGION_ALIGN) * REGION_ALIGN;
        reserve(&self.file, offset, len)?;
        // SAFETY: the file is this run's own scratch file (its name is gone); the worker
        // writes a region only when asked, and only a region no record maps (see above).
        let map = unsafe {
            memmap2::MmapOptions::new()
                .offset(offset)
                .len(len as usize)
                .map(&self.file)?
        };
        let map = Arc::new(map);
        self.end = offset + len;
        self.regions.push((offset, map.clone()));
        Ok((offset, map))
    }
}

/// Grows `file` to hold `[offset, offset+len)`, with the space allocated where the system can.
fn reserve(file: &std::fs::File, offset: u64, len: u64) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        // SAFETY: fallocate on a file this process owns; it only sizes the file.
        let status = unsafe {
            libc::posix_fallocate(file.as_raw_fd(), offset as libc::off_t, len as libc::off_t)
        };
        if status == 0 {
            return Ok(());
        }
        if status != libc::EOPNOTSUPP && status != libc::EINVAL {
            return Err(std::io::Error::from_raw_os_error(status));
        }
    }
    file.set_len(offset + len)
}

/// The worker's side: its mappings of the regions the parent names, each made once.
#[derive(Default)]
struct WorkerRegions {
    maps: Vec<(u64, memmap2::MmapMut)>,
}

impl WorkerRegions {
    /// The `bytes` at `offset` of `file`, mapped for writing.
    fn at(
        &mut self,
        file: &std::fs::File,
        offset: u64,
        bytes: usize,
    ) -> std::io::Result<&mut [u8]> {
        let known = self
            .maps
            .iter()
            .position(|(o, m)| *o == offset && m.len() >= bytes);
        let i = match known {
            Some(i) => i,
            None => {
                self.maps.retain(|(o, _)| *o != offset);
                // SAFETY: the parent's scratch file; the parent reads a region only after
                // this process has answered for it.
                let map = unsafe {
                    memmap2::MmapOptions::new()
                        .offset(offset)
                        .len(bytes.max(1))
                        .map_mut(file)?
                };
                self.maps.push((offset, map));
                self.maps.len() - 1
            }
        };
        Ok(&mut self.maps[i].1[..bytes])
    }
}

/// A 1 MiB pipe for the records (Linux; 64 KiB by default): a record then crosses in a few
/// writes instead of dozens, with as many fewer switches between the processes.
fn widen_pipe(pipe: &ChildStdout) {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        // SAFETY: fcntl on a pipe this process owns; a refusal leaves the pipe as it was.
        unsafe {
            libc::fcntl(pipe.as_raw_fd(), libc::F_SETPIPE_SZ, 1 << 20);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = pipe;
}

impl WorkerProc {
    /// Asks a kept worker to serve `path` (with `layout_json`) from now on: its speeds and
    /// metadata, as a fresh worker sends them.
    fn open(
        &mut self,
        path: &str,
        layout_json: &str,
    ) -> std::result::Result<(WorkerMeta, Vec<f64>), String> {
        let names = [path.as_bytes(), layout_json.as_bytes()].concat();
        let (p, l) = (path.len() as u64, layout_json.len() as u64);
        let len = self.request(b'O', p, l, &names, b'P', MAX_META_BYTES)?;
        let mut rpm = vec![0u8; len as usize];
        self.payload(&mut rpm)?;
        let rpm = f64s(&rpm);
        Ok((self.opened(&rpm)?, rpm))
    }

    /// The metadata frame that follows the speeds of a file opened, checked against them.
    fn opened(&mut self, rpm: &[f64]) -> std::result::Result<WorkerMeta, String> {
        let meta: WorkerMeta = serde_json::from_slice(&self.expect_frame(b'M', MAX_META_BYTES)?)
            .map_err(|e| format!("the reader process sent bad metadata: {e}"))?;
        if meta.has_rpm && rpm.len() != meta.n_records {
            return Err(format!(
                "the reader process sent {} speeds for {} records",
                rpm.len(),
                meta.n_records
            ));
        }
        Ok(meta)
    }

    /// Sends a request of `kind` and reads the head of the `answer` frame (of at most `limit`
    /// bytes) that answers it: its length.
    fn request(
        &mut self,
        kind: u8,
        start: u64,
        count: u64,
        extra: &[u8],
        answer: u8,
        limit: u64,
    ) -> std::result::Result<u64, String> {
        if let Some(why) = &self.dead {
            return Err(why.clone());
        }
        // A worker that died (killed from outside, between two requests) has closed its end:
        // the write gets EPIPE, and the worker's death is then told as any other.
        let sent = without_sigpipe(|| match self.stdin.as_mut() {
            Some(w) => w
                .write_all(&[kind])
                .and_then(|_| w.write_all(&start.to_le_bytes()))
                .and_then(|_| w.write_all(&count.to_le_bytes()))
                .and_then(|_| w.write_all(extra))
                .and_then(|_| w.flush()),
            None => Err(std::io::ErrorKind::BrokenPipe.into()),
        });
        if sent.is_err() {
            return Err(self.died(None));
        }
        self.frame_head(answer, limit)
    }

    /// Reads a frame's head; its length if it is of kind `tag`, the text of an `E` frame or
    /// why the worker is gone as Err.
    fn frame_head(&mut self, tag: u8, limit: u64) -> std::result::Result<u64, String> {
        if let Some(why) = &self.dead {
            return Err(why.clone());
        }
        let mut head = [0u8; 9];
        if let Err(e) = self.read_watched(&mut head) {
            return Err(self.died(Some(e)));
        }
        let len = u64::from_le_bytes(head[1..].try_into().unwrap());
        let limit = if head[0] == b'E' { 1 << 20 } else { limit };
        if (head[0] != tag && head[0] != b'E') || len > limit {
            let why = format!(
                "the reader process sent a malformed frame (tag {:#04x}, {len} bytes)",
                head[0]
            );
            return Err(self.kill(why));
        }
        if head[0] == b'E' {
            let mut text = vec![0u8; len as usize];
            self.payload(&mut text)?;
            return Err(String::from_utf8_lossy(&text).into_owned());
        }
        Ok(len)
    }

    /// Reads a records frame's 16-byte head and checks it names the records asked for.
    fn check_chunk_header(&mut self, start: u64, count: u64) -> std::result::Result<(), String> {
        let mut head = [0u8; 16];
        self.payload(&mut head)?;
        if head != chunk_header(start, count) {
            return Err(self.kill("the reader process sent the wrong records".into()));
        }
        Ok(())
    }

    /// Fills `buf` from the current frame's payload.
    fn payload(&mut self, buf: &mut [u8]) -> std::result::Result<(), String> {
        self.read_watched(buf).map_err(|e| self.died(Some(e)))
    }

    /// `read_exact` from the worker with the watchdog armed.
    fn read_watched(&mut self, buf: &mut [u8]) -> std::io::Result<()> {
        self.watchdog.arm();
        let r = self.stdout.read_exact(buf);
        self.watchdog.disarm();
        r
    }

    /// Reads a whole frame of kind `tag` of at most `limit` bytes.
    fn expect_frame(&mut self, tag: u8, limit: u64) -> std::result::Result<Vec<u8>, String> {
        let len = self.frame_head(tag, limit)?;
        let mut payload = vec![0u8; len as usize];
        self.payload(&mut payload)?;
        Ok(payload)
    }

    /// The worker stopped talking: wait for it and say how it ended.
    fn died(&mut self, io: Option<std::io::Error>) -> String {
        close_input(&mut self.stdin);
        let status = self.child.wait();
        // Let the stderr thread catch the last words.
        std::thread::sleep(std::time::Duration::from_millis(20));
        let tail = {
            let t = self.stderr_tail.lock().unwrap_or_else(|p| p.into_inner());
            String::from_utf8_lossy(&t).trim().to_string()
        };
        let mut why = match status {
            _ if self.watchdog.fired() => format!(
                "reading this file did not finish: the reader process gave no answer for {} s \
                 and was stopped (a hung HDF5 read?; {READ_TIMEOUT_ENV} sets the limit)",
                self.watchdog.timeout.as_secs_f64()
            ),
            Ok(s) => describe_exit(s),
            Err(e) => format!("the reader process was lost ({e})"),
        };
        if let Some(e) = io.filter(|e| e.kind() != std::io::ErrorKind::UnexpectedEof) {
            why.push_str(&format!(" ({e})"));
        }
        if let Some(last) = tail.lines().last().filter(|l| !l.is_empty()) {
            why.push_str(&format!("; its last message: {last}"));
        }
        self.dead = Some(why.clone());
        why
    }

    fn kill(&mut self, why: String) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        close_input(&mut self.stdin);
        self.dead = Some(why.clone());
        why
    }
}

impl Drop for WorkerProc {
    fn drop(&mut self) {
        // Closing stdin ends a healthy worker; one that is stuck is killed.
        close_input(&mut self.stdin);
        if self.dead.is_none() {
            match self.child.try_wait() {
                Ok(Some(_)) => {}
                _ => {
                    // A healthy worker exits within a millisecond or so of its stdin closing:
                    // look again soon, then less often (a flat 5 ms cost each file 5 ms twice).
                    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
                    let mut pause = std::time::Duration::from_micros(50);
                    while std::time::Instant::now() < deadline {
                        if let Ok(Some(_)) = self.child.try_wait() {
                            return;
                        }
                        std::thread::sleep(pause);
                        pause = (pause * 2).min(std::time::Duration::from_millis(5));
                    }
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                }
            }
        }
    }
}

/// Closes the parent's end of a worker's input without writing what is left in its buffer
/// (a request cut short by a dead worker): nothing is written to a pipe that may be broken.
fn close_input(stdin: &mut Option<BufWriter<ChildStdin>>) {
    if let Some(w) = stdin.take() {
        drop(w.into_parts());
    }
}

/// Runs `write` (to a worker's pipe) with SIGPIPE blocked in this thread, so that writing to a
/// worker that died gives EPIPE instead of the signal, whose default action (which `main`
/// keeps, for `epicycle model | head`) would end this process with no word. A SIGPIPE the
/// write raised is taken before the mask is restored; other threads are untouched.
fn without_sigpipe<T>(write: impl FnOnce() -> T) -> T {
    #[cfg(target_os = "linux")]
    // SAFETY: sigset_t is plain data the sig* calls fill in; pthread_sigmask changes only this
    // thread's mask, restored below; sigtimedwait with a zero timeout only takes a pending
    // SIGPIPE of this thread (or the process) and never blocks.
    unsafe {
        let mut pipe: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut pipe);
        libc::sigaddset(&mut pipe, libc::SIGPIPE);
        let mut old: libc::sigset_t = std::mem::zeroed();
        if libc::pthread_sigmask(libc::SIG_BLOCK, &pipe, &mut old) != 0 {
            return write();
        }
        let result = write();
        if libc::sigismember(&old, libc::SIGPIPE) == 0 {
            let mut pending: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut pending);
            if libc::sigpending(&mut pending) == 0
                && libc::sigismember(&pending, libc::SIGPIPE) == 1
            {
                let zero = libc::timespec {
                    tv_sec: 0,
                    tv_nsec: 0,
                };
                libc::sigtimedwait(&pipe, std::ptr::null_mut(), &zero);
            }
            libc::pthread_sigmask(libc::SIG_SETMASK, &old, std::ptr::null_mut());
        }
        result
    }
    #[cfg(not(target_os = "linux"))]
    write()
}

/// How a worker ended, in words.
fn describe_exit(status: ExitStatus) -> String {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(sig) = status.signal() {
            // Not a crash of the library: the kernel's out-of-memory killer, a cgroup limit
            // or an admin ended it.
            if sig == libc::SIGKILL {
                return "the reader process was killed (signal 9 SIGKILL: out of memory, or \
                        stopped from outside)"
                    .into();
            }
            let name = match sig {
                libc::SIGSEGV => " SIGSEGV",
                libc::SIGABRT => " SIGABRT",
                libc::SIGBUS => " SIGBUS",
                libc::SIGFPE => " SIGFPE",
                libc::SIGILL => " SIGILL",
                libc::SIGKILL => " SIGKILL",
                _ => "",
            };
            return format!("the HDF5 library crashed reading this file (signal {sig}{name})");
        }
    }
    match status.code() {
        Some(0) => "the reader process ended before answering".into(),
        // Rust's exit status after a panic: our bug, not the file's.
        Some(101) => "the reader process panicked reading this file (exit status 101)".into(),
        Some(c) => format!("the reader process failed reading this file (exit status {c})"),
        None => format!("the reader process ended abnormally ({status})"),
    }
}

fn f64s(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn write_frame(out: &mut impl Write, tag: u8, parts: &[&[u8]]) -> std::io::Result<()> {
    let len: usize = parts.iter().map(|p| p.len()).sum();
    out.write_all(&[tag])?;
    out.write_all(&(len as u64).to_le_bytes())?;
    for p in parts {
        out.write_all(p)?;
    }
    out.flush()
}

fn u64_bytes(v: &[u64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f64_bytes(v: impl IntoIterator<Item = f64>) -> Vec<u8> {
    v.into_iter().flat_map(f64::to_le_bytes).collect()
}

/// What a test hook (`env`) asks for this file: every entry naming it, `None` for the open,
/// `Some(k)` for a chunk holding record k.
fn test_hook(env: &str, path: &Path) -> Vec<Option<u64>> {
    let (Ok(spec), Some(file)) = (
        std::env::var(env),
        path.file_name().and_then(|f| f.to_str()),
    ) else {
        return Vec::new();
    };
    spec.split(',')
        .filter_map(|one| match one.split_once('@') {
            Some((n, k)) if n == file => Some(Some(k.parse().ok()?)),
            None if one == file => Some(None),
            _ => None,
        })
        .collect()
}

/// Caps the worker's address space (default 4 GiB, `EPICYCLE_WORKER_MEMORY_MB` overrides): a
/// malformed file can make the HDF5 library allocate without bound (the fuzz target found one
/// that took 23 GB); with the cap the allocation fails in the worker, not the machine.
fn limit_memory() {
    let mb: u64 = std::env::var("EPICYCLE_WORKER_MEMORY_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4 << 10);
    #[cfg(unix)]
    {
        let bytes = (mb << 20) as libc::rlim_t;
        let lim = libc::rlimit {
            rlim_cur: bytes,
            rlim_max: bytes,
        };
        // SAFETY: setrlimit reads the struct we pass; failure leaves the limit as it was.
        unsafe {
            libc::setrlimit(libc::RLIMIT_AS, &lim);
        }
    }
}

/// Closes what this process inherited past stdio: every descriptor without close-on-exec,
/// since this process opens all of its own with it (Rust's standard library, and Python's
/// since PEP 446). The HDF5 library opens archives without it, so a worker would otherwise
/// hold the parent's open archives, and their file locks, for as long as it lives. Done here,
/// not between fork and exec: a `pre_exec` makes the standard library fork instead of
/// `posix_spawn`, which tripled a worker's start (BENCHMARKS, twenty-first pass).
fn close_inherited_descriptors() {
    #[cfg(target_os = "linux")]
    {
        let Ok(dir) = std::fs::read_dir("/proc/self/fd") else {
            return;
        };
        let fds: Vec<libc::c_int> = dir
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
            .collect();
        for fd in fds.into_iter().filter(|&fd| fd > 2) {
            // SAFETY: F_GETFD only reads the descriptor's flags (the directory's own, closed
            // by now, answers EBADF); a descriptor without close-on-exec was inherited, and
            // nothing in this process reads or writes it.
            unsafe {
                let flags = libc::fcntl(fd, libc::F_GETFD);
                if flags >= 0 && flags & libc::FD_CLOEXEC == 0 {
                    libc::close(fd);
                }
            }
        }
    }
}

fn hang_forever() -> ! {
    loop {
        std::thread::sleep(std::time::Duration::from_secs(3600));
    }
}

/// [`DIE_HOOK_ENV`]: the end of a worker killed from outside.
fn die_killed() -> ! {
    #[cfg(unix)]
    // SAFETY: raising SIGKILL ends this process.
    unsafe {
        libc::raise(libc::SIGKILL);
    }
    std::process::abort()
}

/// [`DIE_HOOK_ENV`]: closes this process's stdin, so that the parent's next request finds no
/// reader (EPIPE) whatever the timing.
fn close_own_input() {
    #[cfg(unix)]
    // SAFETY: closing fd 0, which this process reads no more (it dies after its answer).
    unsafe {
        libc::close(0);
    }
}

/// [`STOP_HOOK_ENV`]: this process and its parent stopped, as a suspended job.
fn stop_with_parent() {
    std::thread::sleep(std::time::Duration::from_millis(200));
    #[cfg(unix)]
    // SAFETY: kill(2) and raise(3) with signal numbers have no memory effects.
    unsafe {
        libc::kill(libc::getppid(), libc::SIGSTOP);
        libc::raise(libc::SIGSTOP);
    }
}

fn crash() -> ! {
    #[cfg(unix)]
    // SAFETY: restoring the default action and raising the signal ends this process, as a
    // segfault in the C library would.
    unsafe {
        libc::signal(libc::SIGSEGV, libc::SIG_DFL);
        libc::raise(libc::SIGSEGV);
    }
    std::process::abort()
}

/// The worker's side: opens `path`, sends the metadata, then answers requests from `input`
/// until it closes; a request `O` names the next file to serve instead. Returns Err only when
/// the parent went away.
pub fn serve(
    path: &Path,
    layout_json: &str,
    scratch: Option<&Path>,
    input: &mut impl Read,
    output: &mut impl Write,
) -> std::io::Result<()> {
    close_inherited_descriptors();
    limit_memory();
    crate::fleet::archive::mapped::forbid_in_this_process();
    // Opened before the first frame: the parent removes its name after that frame.
    let scratch = match scratch {
        Some(p) => Some(std::fs::OpenOptions::new().read(true).write(true).open(p)?),
        None => None,
    };
    let mut file = (path.to_path_buf(), layout_json.to_string());
    while let Some(next) = serve_file(&file.0, &file.1, scratch.as_ref(), input, output)? {
        file = next;
    }
    Ok(())
}

/// The longest file name or layout a request `O` may carry.
const MAX_NAME_BYTES: u64 = 1 << 20;

/// [`serve`] for one file: the next file asked for, or None when the input closed.
fn serve_file(
    path: &Path,
    layout_json: &str,
    scratch: Option<&std::fs::File>,
    input: &mut impl Read,
    output: &mut impl Write,
) -> std::io::Result<Option<(PathBuf, String)>> {
    let hook = test_hook(CRASH_HOOK_ENV, path);
    let hang = test_hook(HANG_HOOK_ENV, path);
    let die = test_hook(DIE_HOOK_ENV, path);
    let stop = test_hook(STOP_HOOK_ENV, path);
    if hook.contains(&None) {
        crash();
    }
    if hang.contains(&None) {
        hang_forever();
    }
    let opened = serde_json::from_str::<Layout>(layout_json)
        .map_err(|e| Error::archive(path, format!("bad layout given to the reader process: {e}")))
        .and_then(|layout| ArchiveReader::open(path, &layout));
    let reader = match opened {
        Ok(r) => r,
        Err(e) => {
            write_frame(output, b'P', &[])?;
            write_frame(output, b'E', &[reason_of(&e).as_bytes()])?;
            // Ready for another file; anything else is refused.
            loop {
                match next_request(input)? {
                    Request::End => return Ok(None),
                    Request::Open(next) => return Ok(Some(next)),
                    Request::Records { .. } => {
                        write_frame(output, b'E', &[b"no file is open"])?;
                    }
                }
            }
        }
    };
    let rpm = reader.input_rpm();
    write_frame(
        output,
        b'P',
        &[&f64_bytes(rpm.unwrap_or(&[]).iter().copied())],
    )?;
    let meta = WorkerMeta {
        n_records: reader.n_records(),
        n_samples: reader.n_samples(),
        sample_rate_hz: reader.sample_rate_hz().map_err(|e| reason_of(&e)),
        gearbox: reader.gearbox().map_err(|e| reason_of(&e)),
        has_rpm: rpm.is_some(),
        fully_stored: reader.fully_stored(),
        ids: reader.ids().map(<[String]>::to_vec),
        labels: reader.labels().map(<[String]>::to_vec),
        sample_type: reader.sample_type(),
        raw_reads: reader.raw_offsets(0, 1).is_some(),
    };
    let json = serde_json::to_vec(&meta).expect("metadata serializes");
    write_frame(output, b'M', &[&json])?;
    let mut regions = WorkerRegions::default();
    let mut die_now = false;
    loop {
        if die_now {
            die_killed();
        }
        let (kind, start, count, offset) = match next_request(input)? {
            Request::End => return Ok(None),
            Request::Open(next) => return Ok(Some(next)),
            Request::Records {
                kind,
                start,
                count,
                offset,
            } => (kind, start, count, offset),
        };
        if kind == b'U' {
            match reader.unwritten(start as usize, count as usize) {
                Ok(list) => {
                    let json = serde_json::to_vec(&list).expect("a list serializes");
                    write_frame(output, b'U', &[&json])?;
                }
                Err(e) => write_frame(output, b'E', &[reason_of(&e).as_bytes()])?,
            }
            continue;
        }
        let asked = |h: &[Option<u64>]| {
            h.iter()
                .flatten()
                .any(|k| (start..start.saturating_add(count)).contains(k))
        };
        if asked(&hook) {
            crash();
        }
        if asked(&hang) {
            hang_forever();
        }
        if asked(&die) {
            close_own_input();
            die_now = true;
        }
        if asked(&stop) {
            stop_with_parent();
        }
        if kind == b'A' {
            let offsets = reader
                .raw_offsets(start as usize, count as usize)
                .filter(|o| o.len() as u64 == count)
                .unwrap_or_default();
            write_frame(output, b'A', &[&u64_bytes(&offsets)])?;
            continue;
        }
        if kind == b'W' {
            let Some(file) = scratch else {
                write_frame(
                    output,
                    b'E',
                    &[b"records asked into a scratch file never given"],
                )?;
                continue;
            };
            let (first, n) = (start as usize, count as usize);
            let dtype = reader.sample_type();
            let bytes = n
                .saturating_mul(reader.n_samples())
                .saturating_mul(dtype.size());
            let read = regions
                .at(file, offset, bytes)
                .map_err(|e| format!("cannot map the scratch file: {e}"))
                .and_then(|out| {
                    let misaligned = |e| format!("the scratch region is misaligned: {e:?}");
                    match dtype {
                        SampleType::F32 => bytemuck::try_cast_slice_mut(out)
                            .map_err(misaligned)
                            .and_then(|out| {
                                reader.read_into(first, n, out).map_err(|e| reason_of(&e))
                            }),
                        SampleType::I16 => bytemuck::try_cast_slice_mut(out)
                            .map_err(misaligned)
                            .and_then(|out| {
                                reader
                                    .read_i16_into(first, n, out)
                                    .map_err(|e| reason_of(&e))
                            }),
                    }
                });
            match read {
                Ok(()) => write_frame(output, b'S', &[&chunk_header(start, count)])?,
                Err(reason) => write_frame(output, b'E', &[reason.as_bytes()])?,
            }
            continue;
        }
        match reader.read_block(start as usize, count as usize) {
            Ok(rows) => {
                let head = chunk_header(start, rows.len() as u64);
                let mut parts: Vec<std::borrow::Cow<[u8]>> = vec![head[..].into()];
                parts.extend(rows.iter().map(|r| le_bytes(r.slice())));
                let parts: Vec<&[u8]> = parts.iter().map(|p| p.as_ref()).collect();
                write_frame(output, b'D', &parts)?;
            }
            Err(e) => write_frame(output, b'E', &[reason_of(&e).as_bytes()])?,
        }
    }
}

/// A record's samples as little-endian bytes, borrowed where the machine is little-endian.
fn le_bytes(row: SampleSlice<'_>) -> std::borrow::Cow<'_, [u8]> {
    match row {
        SampleSlice::F32(row) if cfg!(target_endian = "little") => bytemuck::cast_slice(row).into(),
        SampleSlice::I16(row) if cfg!(target_endian = "little") => bytemuck::cast_slice(row).into(),
        SampleSlice::F32(row) => row
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
            .into(),
        SampleSlice::I16(row) => row
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
            .into(),
    }
}

/// A request from the parent, as [`next_request`] reads it.
enum Request {
    /// The input closed: the parent is done.
    End,
    /// Serve this file (and layout, as JSON) from now on.
    Open((PathBuf, String)),
    /// Records `start..start+count`: `R` rows, `W` into the scratch file at `offset`, `A`
    /// their places in the file, `U` those not stored.
    Records {
        kind: u8,
        start: u64,
        count: u64,
        offset: u64,
    },
}

fn next_request(input: &mut impl Read) -> std::io::Result<Request> {
    let mut req = [0u8; 17];
    match input.read_exact(&mut req) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(Request::End),
        Err(e) => return Err(e),
    }
    let start = u64::from_le_bytes(req[1..9].try_into().expect("8 bytes"));
    let count = u64::from_le_bytes(req[9..].try_into().expect("8 bytes"));
    let bad = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_string());
    match req[0] {
        b'O' => {
            if start > MAX_NAME_BYTES || count > MAX_NAME_BYTES {
                return Err(bad("a file name or layout too long to be real"));
            }
            let mut names = vec![0u8; (start + count) as usize];
            input.read_exact(&mut names)?;
            let layout = names.split_off(start as usize);
            let (Ok(path), Ok(layout)) = (String::from_utf8(names), String::from_utf8(layout))
            else {
                return Err(bad("a file name or layout that is not UTF-8"));
            };
            Ok(Request::Open((PathBuf::from(path), layout)))
        }
        kind => {
            // `W` carries the offset in the scratch file to read the records into.
            let mut offset = [0u8; 8];
            if kind == b'W' {
                input.read_exact(&mut offset)?;
            }
            Ok(Request::Records {
                kind,
                start,
                count,
                offset: u64::from_le_bytes(offset),
            })
        }
    }
}

fn chunk_header(start: u64, count: u64) -> [u8; 16] {
    let mut h = [0u8; 16];
    h[..8].copy_from_slice(&start.to_le_bytes());
    h[8..].copy_from_slice(&count.to_le_bytes());
    h
}

/// Opens an archive as `diagnose` does and touches everything it would read: metadata,
/// attributes, and every record in chunks; in this process (`worker_exe` None: what the fuzz
/// target drives) or in a worker (what the stable fallback test drives, since the HDF5 library
/// itself can crash on such files). It must return, never panic. Ok holds the records read.
#[doc(hidden)]
pub fn exercise(path: &Path, layout: &Layout, worker_exe: Option<&Path>) -> Result<usize> {
    let reader = Reader::open(path, layout, worker_exe)?;
    let _ = reader.sample_rate_hz();
    let _ = reader.gearbox();
    let _ = reader.meta(0);
    // A mutated header can claim any size; read only what a real run would allow.
    if reader.n_samples() > 1 << 20 {
        return Ok(0);
    }
    let mut read = 0;
    let mut start = 0;
    while start < reader.n_records().min(1 << 12) {
        read += reader.read_records(start, 8)?.len();
        start += 8;
    }
    Ok(read)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        let mut buf = Vec::new();
        write_frame(
            &mut buf,
            b'D',
            &[&chunk_header(3, 1), &f64_bytes([1.5, -2.0])],
        )
        .unwrap();
        assert_eq!(buf[0], b'D');
        assert_eq!(u64::from_le_bytes(buf[1..9].try_into().unwrap()), 32);
        assert_eq!(f64s(&buf[25..]), [1.5, -2.0]);
    }

    /// Scratch files of runs that are gone are removed; those of live runs, and names that
    /// carry no PID, stay.
    #[test]
    fn stale_scratch_files_of_dead_runs_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let max: u32 = std::fs::read_to_string("/proc/sys/kernel/pid_max")
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(4_194_304);
        let dead = max + 1;
        let parent = std::os::unix::process::parent_id();
        let gone = format!("{SCRATCH_PREFIX}{dead}-aB3xYz");
        let keep = [
            format!("{SCRATCH_PREFIX}{parent}-aB3xYz"),
            format!("{SCRATCH_PREFIX}{}-q1w2e3", std::process::id()),
            format!("{SCRATCH_PREFIX}Ab12Cd"),
            format!("other-{dead}-x"),
        ];
        for n in keep.iter().chain([&gone]) {
            std::fs::write(d.join(n), b"").unwrap();
        }
        remove_stale_scratch(d);
        assert!(!d.join(&gone).exists());
        for n in &keep {
            assert!(d.join(n).exists(), "{n} removed");
        }
    }

    #[test]
    fn exit_statuses_are_described() {
        use std::os::unix::process::ExitStatusExt;
        let s = describe_exit(ExitStatus::from_raw(libc::SIGSEGV));
        assert_eq!(
            s,
            "the HDF5 library crashed reading this file (signal 11 SIGSEGV)"
        );
        let s = describe_exit(ExitStatus::from_raw(libc::SIGKILL));
        assert!(
            s.contains("killed (signal 9 SIGKILL") && !s.contains("crashed"),
            "{s}"
        );
        let s = describe_exit(ExitStatus::from_raw(3 << 8));
        assert!(s.contains("exit status 3"), "{s}");
    }
}
