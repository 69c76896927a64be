//! Records as read: a chunk's samples in one contiguous f32 block, on the heap (reading
//! in-process, or through the worker's pipe) or in a mapping of the scratch file the worker
//! process read them into, so that no copy is made between the processes. A [`Samples`] is
//! one record of a block and derefs to its `&[f32]`; the block lives while any record of it
//! does.

use std::fmt;
use std::ops::Deref;
use std::sync::{Arc, Mutex};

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
/// a quarter of a record's FFT). Holds as many as [`BlockPool::KEEP`].
#[derive(Debug, Default)]
pub(crate) struct BlockPool {
    free: Mutex<Vec<Vec<f32>>>,
}

impl BlockPool {
    const KEEP: usize = 3;

    /// A buffer of `len` values (their contents are whatever a former block left).
    pub(crate) fn take(&self, len: usize) -> Vec<f32> {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        match free.iter().position(|v| v.capacity() >= len) {
            Some(i) => {
                let mut v = free.swap_remove(i);
                if v.len() >= len {
                    v.truncate(len);
                } else {
                    v.resize(len, 0.0);
                }
                v
            }
            // Zeroed pages come fresh from the allocator: no pass over them.
            None => vec![0.0f32; len],
        }
    }

    fn give_back(&self, v: Vec<f32>) {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        if free.len() < Self::KEEP {
            free.push(v);
        }
    }
}

impl Drop for Block {
    fn drop(&mut self) {
        if let (Some(pool), Storage::Heap(v)) = (&self.pool, &mut self.storage) {
            pool.give_back(std::mem::take(v));
        }
    }
}

enum Storage {
    Heap(Vec<f32>),
    Mapped(Arc<memmap2::Mmap>),
}

impl Block {
    /// A block of `values.len() / n_samples` records (a partial last record is dropped).
    pub(crate) fn heap(values: Vec<f32>, n_samples: usize) -> Self {
        Block {
            storage: Storage::Heap(values),
            n_samples,
            pool: None,
        }
    }

    /// As [`Block::heap`], the buffer going back to `pool` when the block is dropped.
    pub(crate) fn pooled(values: Vec<f32>, n_samples: usize, pool: Arc<BlockPool>) -> Self {
        Block {
            storage: Storage::Heap(values),
            n_samples,
            pool: Some(pool),
        }
    }

    /// A block over a mapping that holds the records' f32 samples in native byte order, from
    /// its start. `None` if the mapping is not f32-aligned.
    pub(crate) fn mapped(map: Arc<memmap2::Mmap>, n_samples: usize) -> Option<Self> {
        bytemuck::try_cast_slice::<u8, f32>(&map[..map.len() / 4 * 4]).ok()?;
        Some(Block {
            storage: Storage::Mapped(map),
            n_samples,
            pool: None,
        })
    }

    fn values(&self) -> &[f32] {
        match &self.storage {
            Storage::Heap(v) => v,
            // Alignment checked in `mapped`.
            Storage::Mapped(m) => bytemuck::cast_slice(&m[..m.len() / 4 * 4]),
        }
    }

    fn n_records(&self) -> usize {
        self.values().len().checked_div(self.n_samples).unwrap_or(0)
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
}

impl Deref for Samples {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        let n = self.block.n_samples;
        &self.block.values()[self.index * n..(self.index + 1) * n]
    }
}

impl AsRef<[f32]> for Samples {
    fn as_ref(&self) -> &[f32] {
        self
    }
}

impl fmt::Debug for Samples {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl PartialEq for Samples {
    fn eq(&self, other: &Samples) -> bool {
        **self == **other
    }
}

impl PartialEq<Vec<f32>> for Samples {
    fn eq(&self, other: &Vec<f32>) -> bool {
        **self == other[..]
    }
}

impl<const N: usize> PartialEq<[f32; N]> for Samples {
    fn eq(&self, other: &[f32; N]) -> bool {
        **self == other[..]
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
        let rows = Block::mapped(Arc::new(map), 4).unwrap().records(2);
        assert_eq!(rows[1], values[4..].to_vec());
        // The block outlives the other records and the file handle.
        drop(file);
        let last = rows.into_iter().nth(1).unwrap();
        assert_eq!(last[3], 3.5);
    }
}
