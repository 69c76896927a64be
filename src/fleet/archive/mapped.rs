//! Records read where they lie: a read-only mapping of the archive's bytes that hold a chunk's
//! records, so that the spectrum reads the page cache itself and no copy of the samples is
//! made (a copy of 4 MB records out of the page cache cost about a quarter of a `diagnose`'s
//! CPU; issue #13).
//!
//! A mapped file that another process truncates, or whose pages the disk cannot deliver, makes
//! the kernel send SIGBUS to whoever touches those pages; by default that ends the process. A
//! handler installed once turns such a fault inside one of these mappings into a page of zeros
//! and a mark on the mapping; the records read from a marked mapping are then reported as
//! failed ([`MappedRecords::intact`]), and the run goes on. A fault anywhere else goes to the
//! handler that was there before (Rust's own, which reports stack overflows) or to the default.
//! Linux only; elsewhere the records are read into buffers.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use crate::fleet::samples::{Block, SampleType};

/// `0`: chunks are read into buffers (one positioned read per record) instead of mapped.
pub const MAPPED_READS_ENV: &str = "EPICYCLE_MAPPED_READS";

static NOT_HERE: AtomicBool = AtomicBool::new(false);

/// No mapping in this process: the reader worker, whose records leave through a pipe or a
/// scratch file, where a faulted page would go unnoticed.
pub(crate) fn forbid_in_this_process() {
    NOT_HERE.store(true, Ordering::Relaxed);
}

/// A chunk's records, mapped. The guard is declared first so that it is dropped first: the
/// range stops being watched before it is unmapped.
pub(crate) struct MappedRecords {
    guard: Guard,
    map: memmap2::Mmap,
}

impl MappedRecords {
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.map
    }

    /// False once a read of the mapping faulted (the file shrank, or the disk failed): what
    /// was read from it since may be zeros.
    pub(crate) fn intact(&self) -> bool {
        !SLOTS[self.guard.slot].faulted.load(Ordering::SeqCst)
    }
}

/// Maps the records at `offsets` (each `record_bytes` long) of `file`: one mapping of the span
/// they cover, and each record's offset in it. None when mapping is off, the span is not in the
/// file, a record is not aligned for `align` bytes, or no watch slot is free (the caller then
/// reads the records into a buffer instead).
pub(crate) fn map_records(
    file: &std::fs::File,
    offsets: &[u64],
    record_bytes: u64,
    align: usize,
) -> Option<(Arc<MappedRecords>, Vec<usize>)> {
    if !cfg!(target_os = "linux")
        || NOT_HERE.load(Ordering::Relaxed)
        || std::env::var_os(MAPPED_READS_ENV).is_some_and(|v| v == "0")
    {
        return None;
    }
    let page = page_size()?;
    let first = *offsets.iter().min()?;
    let end = offsets
        .iter()
        .map(|o| o.checked_add(record_bytes))
        .try_fold(0u64, |m, e| e.map(|e| m.max(e)))?;
    if end > file.metadata().ok()?.len() {
        return None;
    }
    let base = first - first % page as u64;
    let len = usize::try_from(end - base).ok()?;
    let within: Vec<usize> = offsets.iter().map(|&o| (o - base) as usize).collect();
    if within.iter().any(|o| o % align.max(1) != 0) {
        return None;
    }
    // SAFETY: the mapping is read-only and private to this process. The file may still change
    // underneath it: a shrinking file's pages fault, which the guard below turns into zeros and
    // a failed record, and changed bytes are read as they are, as a read of the file would.
    let map = unsafe { memmap2::MmapOptions::new().offset(base).len(len).map(file) }.ok()?;
    let guard = Guard::watch(map.as_ptr() as usize, map.len())?;
    #[cfg(target_os = "linux")]
    prefault(&map);
    Some((Arc::new(MappedRecords { guard, map }), within))
}

/// The records at `offsets` of `file`, each `n_samples` of `dtype`, as one block over a
/// mapping of them; None when [`map_records`] does not map them.
pub(crate) fn mapped_block(
    file: &std::fs::File,
    offsets: &[u64],
    n_samples: usize,
    dtype: SampleType,
) -> Option<Block> {
    let record_bytes = (n_samples as u64).checked_mul(dtype.size() as u64)?;
    let (map, within) = map_records(file, offsets, record_bytes, dtype.size())?;
    Block::placed(map, &within, n_samples, dtype)
}

/// Reads the mapping's pages in now, on the reader's thread, as a read into a buffer would
/// have: the compute threads then find them mapped. Best effort (Linux 5.14 and later).
#[cfg(target_os = "linux")]
fn prefault(map: &memmap2::Mmap) {
    const MADV_POPULATE_READ: libc::c_int = 22;
    // SAFETY: advice on a live mapping of ours; a failure leaves the pages to fault later.
    unsafe {
        let p = map.as_ptr() as *mut libc::c_void;
        if libc::madvise(p, map.len(), MADV_POPULATE_READ) != 0 {
            libc::madvise(p, map.len(), libc::MADV_WILLNEED);
        }
    }
}

fn page_size() -> Option<usize> {
    static PAGE: OnceLock<usize> = OnceLock::new();
    let page = *PAGE.get_or_init(|| {
        #[cfg(unix)]
        // SAFETY: sysconf has no preconditions.
        let p = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
        #[cfg(not(unix))]
        let p = 0;
        usize::try_from(p).unwrap_or(0)
    });
    (page > 0).then_some(page)
}

/// The ranges being watched. A fixed table, so that the signal handler reads it without locks
/// or allocation; a chunk that finds it full is read into a buffer instead.
struct Slot {
    start: AtomicUsize,
    /// 0 when the slot is free.
    len: AtomicUsize,
    faulted: AtomicBool,
}

const N_SLOTS: usize = 64;

#[allow(clippy::declare_interior_mutable_const)]
const FREE: Slot = Slot {
    start: AtomicUsize::new(0),
    len: AtomicUsize::new(0),
    faulted: AtomicBool::new(false),
};

static SLOTS: [Slot; N_SLOTS] = [FREE; N_SLOTS];

/// A watched range; freed when dropped.
struct Guard {
    slot: usize,
}

impl Guard {
    fn watch(start: usize, len: usize) -> Option<Guard> {
        if len == 0 || !install_handler() {
            return None;
        }
        let slot = SLOTS.iter().position(|s| {
            s.len
                .compare_exchange(0, usize::MAX, Ordering::SeqCst, Ordering::SeqCst)
                .is_ok()
        })?;
        let s = &SLOTS[slot];
        s.faulted.store(false, Ordering::SeqCst);
        s.start.store(start, Ordering::SeqCst);
        // The length last: the handler matches a slot only once it is whole.
        s.len.store(len, Ordering::SeqCst);
        Some(Guard { slot })
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        SLOTS[self.slot].len.store(0, Ordering::SeqCst);
    }
}

#[cfg(target_os = "linux")]
mod handler {
    use super::*;

    static PREVIOUS: OnceLock<libc::sigaction> = OnceLock::new();
    static PAGE: AtomicUsize = AtomicUsize::new(0);

    /// Installs the SIGBUS handler once; false if it could not be.
    pub(super) fn install() -> bool {
        static INSTALLED: OnceLock<bool> = OnceLock::new();
        *INSTALLED.get_or_init(|| {
            let Some(page) = page_size() else {
                return false;
            };
            PAGE.store(page, Ordering::SeqCst);
            // SAFETY: plain sigaction calls on zeroed, then filled, structs; the previous
            // action is stored before ours can run, so the handler always finds it.
            unsafe {
                let mut previous: libc::sigaction = std::mem::zeroed();
                if libc::sigaction(libc::SIGBUS, std::ptr::null(), &mut previous) != 0 {
                    return false;
                }
                let _ = PREVIOUS.set(previous);
                let mut ours: libc::sigaction = std::mem::zeroed();
                ours.sa_sigaction = on_sigbus as *const () as usize;
                ours.sa_flags = libc::SA_SIGINFO | libc::SA_ONSTACK;
                libc::sigemptyset(&mut ours.sa_mask);
                libc::sigaction(libc::SIGBUS, &ours, std::ptr::null_mut()) == 0
            }
        })
    }

    /// Async-signal-safe: atomics, one `mmap` and, for a fault that is not ours, the previous
    /// handler or the default action.
    extern "C" fn on_sigbus(sig: libc::c_int, info: *mut libc::siginfo_t, ctx: *mut libc::c_void) {
        // SAFETY: the kernel passes a valid siginfo to an SA_SIGINFO handler.
        let addr = unsafe { (*info).si_addr() } as usize;
        let page = PAGE.load(Ordering::SeqCst);
        for s in &SLOTS {
            let len = s.len.load(Ordering::SeqCst);
            let start = s.start.load(Ordering::SeqCst);
            if len == 0 || len == usize::MAX || addr < start || addr - start >= len {
                continue;
            }
            let at = addr - addr % page;
            // SAFETY: replaces one page of our own read-only mapping with zeros; the faulting
            // read is then retried and finds them.
            let zeros = unsafe {
                libc::mmap(
                    at as *mut libc::c_void,
                    page,
                    libc::PROT_READ,
                    libc::MAP_PRIVATE | libc::MAP_ANONYMOUS | libc::MAP_FIXED,
                    -1,
                    0,
                )
            };
            if zeros != libc::MAP_FAILED {
                s.faulted.store(true, Ordering::SeqCst);
                return;
            }
        }
        // Not ours: what would have happened without us.
        // SAFETY: the previous action as the system gave it; SIG_DFL is restored and the
        // fault recurs on return, as it would have with no handler.
        unsafe {
            match PREVIOUS.get() {
                Some(p) if p.sa_sigaction != libc::SIG_DFL && p.sa_sigaction != libc::SIG_IGN => {
                    if p.sa_flags & libc::SA_SIGINFO != 0 {
                        let f: extern "C" fn(libc::c_int, *mut libc::siginfo_t, *mut libc::c_void) =
                            std::mem::transmute(p.sa_sigaction);
                        f(sig, info, ctx);
                    } else {
                        let f: extern "C" fn(libc::c_int) = std::mem::transmute(p.sa_sigaction);
                        f(sig);
                    }
                }
                _ => {
                    let mut default: libc::sigaction = std::mem::zeroed();
                    default.sa_sigaction = libc::SIG_DFL;
                    libc::sigaction(libc::SIGBUS, &default, std::ptr::null_mut());
                }
            }
        }
    }
}

#[cfg(target_os = "linux")]
fn install_handler() -> bool {
    handler::install()
}

#[cfg(not(target_os = "linux"))]
fn install_handler() -> bool {
    false
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;
    use std::io::Write;

    fn file_of(values: &[f32]) -> (tempfile::NamedTempFile, std::fs::File) {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(bytemuck::cast_slice(values)).unwrap();
        f.flush().unwrap();
        let read = std::fs::File::open(f.path()).unwrap();
        (f, read)
    }

    #[test]
    fn records_are_mapped_where_they_lie() {
        let values: Vec<f32> = (0..3 * 4096).map(|v| v as f32).collect();
        let (_keep, file) = file_of(&values);
        // Records 2 and 0 of 4096 samples, out of order: the span covers both.
        let (map, at) = map_records(&file, &[2 * 16384, 0], 16384, 4).unwrap();
        let record =
            |i: usize| -> &[f32] { bytemuck::cast_slice(&map.bytes()[at[i]..at[i] + 16384]) };
        assert_eq!(record(0), &values[2 * 4096..]);
        assert_eq!(record(1), &values[..4096]);
        assert!(map.intact());
        // A record past the end of the file, or misaligned for its type, is not mapped.
        assert!(map_records(&file, &[3 * 16384], 16384, 4).is_none());
        assert!(map_records(&file, &[2], 16, 4).is_none());
    }

    /// The file shrinks under its mapping: the read that faults finds zeros, the mapping is
    /// marked, and the process lives on.
    #[test]
    fn a_file_that_shrinks_under_its_mapping_marks_it_instead_of_ending_the_process() {
        let page = page_size().unwrap();
        let n = 4 * page / 4;
        let values: Vec<f32> = (0..n).map(|v| v as f32 + 1.0).collect();
        let (keep, file) = file_of(&values);
        let (map, at) = map_records(&file, &[0], (n * 4) as u64, 4).unwrap();
        let other = map_records(&file, &[0], page as u64, 4).unwrap();
        std::fs::OpenOptions::new()
            .write(true)
            .open(keep.path())
            .unwrap()
            .set_len(page as u64)
            .unwrap();
        let samples: &[f32] = bytemuck::cast_slice(&map.bytes()[at[0]..]);
        // Volatile reads: the compiler must not assume the page is what it was.
        let last = unsafe { std::ptr::read_volatile(&samples[n - 1]) };
        let first = unsafe { std::ptr::read_volatile(&samples[0]) };
        assert_eq!(last, 0.0);
        assert_eq!(first, 1.0);
        assert!(!map.intact());
        // Another mapping of the same file, not read past the end, stays intact.
        assert!(other.0.intact());
        drop(map);
        // The slot is free again, and a new mapping of it starts intact.
        let again = map_records(&file, &[0], page as u64, 4).unwrap();
        assert!(again.0.intact());
    }
}
