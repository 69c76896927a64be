//! Records as read: a chunk's samples in one contiguous block of their stored type (f32, or
//! int16 ADC counts at half the bytes), on the heap (reading in-process, or through the
//! worker's pipe) or in a mapping of the scratch file the worker process read them into, so
//! that no copy is made between the processes. A [`Samples`] is one record of a block and
//! gives its [`SampleSlice`]; the block lives while any record of it does.

use std::borrow::Cow;
use std::fmt;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::backend::SampleSlice;
use crate::fleet::archive::mapped::MappedRecords;

/// How a block holds its samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum SampleType {
    #[default]
    F32,
    /// int16 counts as stored, converted where a backend loads them.
    I16,
}

impl SampleType {
    pub fn size(self) -> usize {
        match self {
            SampleType::F32 => 4,
            SampleType::I16 => 2,
        }
    }
}

/// One record's samples, a view into its chunk's block.
#[derive(Clone)]
pub struct Samples {
    block: Arc<Block>,
    index: usize,
}

/// The samples of several records of one length, record after record.
pub(crate) struct Block {
    storage: Storage,
    n_samples: usize,
    /// Where a heap block's buffer goes back once no record uses it.
    pool: Option<Arc<BlockPool>>,
}

/// Buffers of blocks no record uses any more, for the next chunks: a reader reuses them
/// instead of taking fresh pages from the system (a page fault and a zeroed page per 4 KiB,
/// a quarter of a record's FFT). Holds as many as [`BlockPool::KEEP`] of each type.
#[derive(Debug, Default)]
pub(crate) struct BlockPool {
    free: Mutex<Vec<Vec<f32>>>,
    free_i16: Mutex<Vec<Vec<i16>>>,
}

/// A buffer of `len` values from `free` (contents whatever a former block left), or fresh.
fn take_from<T: Copy + Default>(free: &Mutex<Vec<Vec<T>>>, len: usize) -> Vec<T> {
    let mut free = free.lock().unwrap_or_else(|e| e.into_inner());
    match free.iter().position(|v| v.capacity() >= len) {
        Some(i) => {
            let mut v = free.swap_remove(i);
            if v.len() >= len {
                v.truncate(len);
            } else {
                v.resize(len, T::default());
            }
            v
        }
        // Zeroed pages come fresh from the allocator: no pass over them.
        None => vec![T::default(); len],
    }
}

fn give_back_to<T>(free: &Mutex<Vec<Vec<T>>>, v: Vec<T>) {
    let mut free = free.lock().unwrap_or_else(|e| e.into_inner());
    if free.len() < BlockPool::KEEP {
        free.push(v);
    }
}

impl BlockPool {
    const KEEP: usize = 3;

    /// A buffer of `len` f32 (their contents are whatever a former block left).
    pub(crate) fn take(&self, len: usize) -> Vec<f32> {
        take_from(&self.free, len)
    }

    /// As [`Self::take`], of int16 counts.
    pub(crate) fn take_i16(&self, len: usize) -> Vec<i16> {
        take_from(&self.free_i16, len)
    }
}

impl Drop for Block {
    fn drop(&mut self) {
        match (&self.pool, &mut self.storage) {
            (Some(pool), Storage::F32(v)) => give_back_to(&pool.free, std::mem::take(v)),
            (Some(pool), Storage::I16(v)) => give_back_to(&pool.free_i16, std::mem::take(v)),
            _ => {}
        }
    }
}

enum Storage {
    F32(Vec<f32>),
    I16(Vec<i16>),
    Mapped(Arc<memmap2::Mmap>, SampleType),
    /// Records of a mapping of the archive itself, at these sample indices.
    Placed(Arc<MappedRecords>, Vec<usize>, SampleType),
}

impl Block {
    /// A block of `values.len() / n_samples` records (a partial last record is dropped).
    pub(crate) fn heap(values: Vec<f32>, n_samples: usize) -> Self {
        Block {
            storage: Storage::F32(values),
            n_samples,
            pool: None,
        }
    }

    /// As [`Block::heap`], of int16 counts.
    pub(crate) fn heap_i16(values: Vec<i16>, n_samples: usize) -> Self {
        Block {
            storage: Storage::I16(values),
            n_samples,
            pool: None,
        }
    }

    /// As [`Block::heap`], the buffer going back to `pool` when the block is dropped.
    pub(crate) fn pooled(values: Vec<f32>, n_samples: usize, pool: Arc<BlockPool>) -> Self {
        Block {
            storage: Storage::F32(values),
            n_samples,
            pool: Some(pool),
        }
    }

    /// As [`Block::pooled`], of int16 counts.
    pub(crate) fn pooled_i16(values: Vec<i16>, n_samples: usize, pool: Arc<BlockPool>) -> Self {
        Block {
            storage: Storage::I16(values),
            n_samples,
            pool: Some(pool),
        }
    }

    /// A block over a mapping that holds the records' samples of type `dtype` in native byte
    /// order, from its start. `None` if the mapping is not aligned for the type.
    pub(crate) fn mapped(
        map: Arc<memmap2::Mmap>,
        n_samples: usize,
        dtype: SampleType,
    ) -> Option<Self> {
        let whole = &map[..map.len() / dtype.size() * dtype.size()];
        let aligned = match dtype {
            SampleType::F32 => bytemuck::try_cast_slice::<u8, f32>(whole).is_ok(),
            SampleType::I16 => bytemuck::try_cast_slice::<u8, i16>(whole).is_ok(),
        };
        aligned.then_some(Block {
            storage: Storage::Mapped(map, dtype),
            n_samples,
            pool: None,
        })
    }

    /// A block of the records at byte `offsets` of `map`, each `n_samples` of `dtype`. `None`
    /// if one lies outside the mapping or is not aligned for the type.
    pub(crate) fn placed(
        map: Arc<MappedRecords>,
        offsets: &[usize],
        n_samples: usize,
        dtype: SampleType,
    ) -> Option<Self> {
        let size = dtype.size();
        let whole = map.bytes();
        // The mapping starts on a page, so an offset aligned for the type is a sample index.
        let starts: Option<Vec<usize>> = offsets
            .iter()
            .map(|&o| {
                let fits = (whole.as_ptr() as usize).wrapping_add(o) % size == 0
                    && o.checked_add(n_samples.checked_mul(size)?)? <= whole.len();
                fits.then_some(o / size)
            })
            .collect();
        Some(Block {
            storage: Storage::Placed(map, starts?, dtype),
            n_samples,
            pool: None,
        })
    }

    /// Record `index`'s samples.
    fn record(&self, index: usize) -> SampleSlice<'_> {
        let n = self.n_samples;
        let start = match &self.storage {
            Storage::Placed(_, starts, _) => starts[index],
            _ => index * n,
        };
        match self.values() {
            SampleSlice::F32(v) => SampleSlice::F32(&v[start..start + n]),
            SampleSlice::I16(v) => SampleSlice::I16(&v[start..start + n]),
        }
    }

    fn values(&self) -> SampleSlice<'_> {
        // Alignment checked in `mapped` and `placed`.
        fn cast(bytes: &[u8], dtype: SampleType) -> SampleSlice<'_> {
            let whole = &bytes[..bytes.len() / dtype.size() * dtype.size()];
            match dtype {
                SampleType::F32 => SampleSlice::F32(bytemuck::cast_slice(whole)),
                SampleType::I16 => SampleSlice::I16(bytemuck::cast_slice(whole)),
            }
        }
        match &self.storage {
            Storage::F32(v) => SampleSlice::F32(v),
            Storage::I16(v) => SampleSlice::I16(v),
            Storage::Mapped(m, dtype) => cast(m, *dtype),
            Storage::Placed(m, _, dtype) => cast(m.bytes(), *dtype),
        }
    }

    fn n_records(&self) -> usize {
        match &self.storage {
            Storage::Placed(_, starts, _) => starts.len(),
            _ => self.values().len().checked_div(self.n_samples).unwrap_or(0),
        }
    }

    /// The first `count` records of the block (fewer if it holds fewer).
    pub(crate) fn records(self, count: usize) -> Vec<Samples> {
        let count = count.min(self.n_records());
        let block = Arc::new(self);
        (0..count)
            .map(|index| Samples {
                block: block.clone(),
                index,
            })
            .collect()
    }
}

impl Samples {
    /// One record that owns its samples.
    pub fn from_vec(values: Vec<f32>) -> Self {
        let n = values.len();
        Samples {
            block: Arc::new(Block::heap(values, n)),
            index: 0,
        }
    }

    /// The record's samples as stored.
    pub fn slice(&self) -> SampleSlice<'_> {
        self.block.record(self.index)
    }

    /// The record's samples as f32 (converted when stored as counts).
    pub fn to_f32(&self) -> Cow<'_, [f32]> {
        self.slice().to_f32()
    }

    pub fn len(&self) -> usize {
        self.block.n_samples
    }

    /// False when the samples were read from a mapping of a file that shrank or failed to
    /// read meanwhile (see [`crate::fleet::archive::mapped`]): they may hold zeros.
    pub fn intact(&self) -> bool {
        match &self.block.storage {
            Storage::Placed(map, ..) => map.intact(),
            _ => true,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl fmt::Debug for Samples {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.to_f32().iter()).finish()
    }
}

/// Records are equal when their values are, whatever type holds them.
impl PartialEq for Samples {
    fn eq(&self, other: &Samples) -> bool {
        self.to_f32() == other.to_f32()
    }
}

impl PartialEq<Vec<f32>> for Samples {
    fn eq(&self, other: &Vec<f32>) -> bool {
        *self.to_f32() == other[..]
    }
}

impl<const N: usize> PartialEq<[f32; N]> for Samples {
    fn eq(&self, other: &[f32; N]) -> bool {
        *self.to_f32() == other[..]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_of_a_block_are_its_consecutive_rows() {
        let rows = Block::heap((0..10).map(|v| v as f32).collect(), 3).records(9);
        // 10 values of 3-sample records: 3 whole records, the partial fourth dropped.
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[0], [0.0, 1.0, 2.0]);
        assert_eq!(rows[2], [6.0, 7.0, 8.0]);
        assert_eq!(Block::heap(vec![1.0; 6], 3).records(1).len(), 1);
    }

    #[test]
    fn a_pooled_buffer_is_reused_once_its_records_are_gone() {
        let pool = Arc::new(BlockPool::default());
        let v = pool.take(8);
        let first = v.as_ptr();
        let rows = Block::pooled(v, 4, pool.clone()).records(2);
        // Still in use: a second take gets another buffer.
        let other = pool.take(8);
        assert_ne!(other.as_ptr(), first);
        drop(other);
        drop(rows);
        let again = pool.take(6);
        assert_eq!(again.as_ptr(), first);
        assert_eq!(again.len(), 6);
        // A longer request than any free buffer holds gets a fresh one.
        assert_eq!(pool.take(100).len(), 100);
    }

    #[test]
    fn a_mapped_block_reads_the_mapping() {
        use std::io::Write;
        let mut file = tempfile::tempfile().unwrap();
        let values: Vec<f32> = (0..8).map(|v| v as f32 * 0.5).collect();
        file.write_all(bytemuck::cast_slice(&values)).unwrap();
        // SAFETY: a private temporary file nothing else writes.
        let map = unsafe { memmap2::Mmap::map(&file) }.unwrap();
        let rows = Block::mapped(Arc::new(map), 4, SampleType::F32)
            .unwrap()
            .records(2);
        assert_eq!(rows[1], values[4..].to_vec());
        // The block outlives the other records and the file handle.
        drop(file);
        let last = rows.into_iter().nth(1).unwrap();
        assert_eq!(last.to_f32()[3], 3.5);
    }

    #[test]
    fn an_int16_block_keeps_its_counts() {
        use std::io::Write;
        let counts: Vec<i16> = vec![-32768, -1, 0, 1, 7, 32767];
        let rows = Block::heap_i16(counts.clone(), 3).records(2);
        assert_eq!(rows[1].slice(), SampleSlice::I16(&counts[3..]));
        assert_eq!(rows[0], [-32768.0, -1.0, 0.0]);
        let mut file = tempfile::tempfile().unwrap();
        file.write_all(bytemuck::cast_slice(&counts)).unwrap();
        // SAFETY: a private temporary file nothing else writes.
        let map = unsafe { memmap2::Mmap::map(&file) }.unwrap();
        let mapped = Block::mapped(Arc::new(map), 3, SampleType::I16)
            .unwrap()
            .records(2);
        assert_eq!(mapped[1].slice(), SampleSlice::I16(&counts[3..]));
        // A pooled int16 buffer is reused as an f32 one is.
        let pool = Arc::new(BlockPool::default());
        let v = pool.take_i16(6);
        let first = v.as_ptr();
        drop(Block::pooled_i16(v, 3, pool.clone()).records(2));
        let again = pool.take_i16(4);
        assert_eq!(again.as_ptr(), first);
    }
}
