//! Records read as the bytes the file stores: one positioned read per record and no call into
//! the HDF5 library, where the file keeps the signal so (issue #13, reading at memory speed).
//! That is record after record, unfiltered, in contiguous storage or in chunks of whole
//! records, of the type the records are read in and in this machine's byte order. The
//! library still says where the records are (in a worker, it is the only part that can
//! crash on a malformed file); a check at open compares a read each way, so a placement the
//! library reports differently from how the bytes lie is never used.

use hdf5::Dataset;
use ndarray::s;

use crate::fleet::samples::SampleType;

/// Where the records lie in the file, as found at open.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct RawPlacement {
    storage: Storage,
    /// Bytes of one record.
    record_bytes: u64,
    /// Added to the library's addresses (0, or the file's user block where the library gives
    /// addresses after it: the check at open tells which).
    shift: u64,
}

#[derive(Clone, Debug, PartialEq)]
enum Storage {
    /// Record r at `address + r × record_bytes`.
    Contiguous { address: u64 },
    /// Chunks of `rows` whole records, each looked up by the library.
    Chunked { rows: usize },
}

/// Samples each way the check at open compares, at the head of the first record and the
/// tail of the last.
const CHECKED_SAMPLES: usize = 64;

impl RawPlacement {
    /// The placement of `signal` (`[n_records, n_samples]`, record-major, every chunk
    /// written) when its records can be read as plain bytes of `dtype`, checked against the
    /// library's own read; None otherwise.
    pub(super) fn find(
        signal: &Dataset,
        file: &std::fs::File,
        file_userblock: u64,
        (n_records, n_samples): (usize, usize),
        dtype: SampleType,
    ) -> Option<Self> {
        use hdf5::dataset::Layout as Layout5;
        if n_records == 0 || n_samples == 0 {
            return None;
        }
        let native = match dtype {
            SampleType::F32 => hdf5::Datatype::from_type::<f32>(),
            SampleType::I16 => hdf5::Datatype::from_type::<i16>(),
        }
        .ok()?;
        if signal.dtype().ok()? != native {
            return None;
        }
        let dcpl = signal.dcpl().ok()?;
        if !dcpl.filters().is_empty() || !dcpl.external().is_empty() {
            return None;
        }
        let record_bytes = (n_samples * dtype.size()) as u64;
        let storage = match signal.layout() {
            Layout5::Contiguous => Storage::Contiguous {
                address: signal.offset()?,
            },
            Layout5::Chunked => match signal.chunk()?.as_slice() {
                &[rows, along] if rows >= 1 && along == n_samples => Storage::Chunked { rows },
                _ => return None,
            },
            _ => return None,
        };
        let shifts = if file_userblock > 0 {
            vec![0, file_userblock]
        } else {
            vec![0]
        };
        shifts.into_iter().find_map(|shift| {
            let placement = RawPlacement {
                storage: storage.clone(),
                record_bytes,
                shift,
            };
            placement
                .agrees_with_library(signal, file, n_records, n_samples, dtype)
                .then_some(placement)
        })
    }

    /// Bytes of one record.
    pub(super) fn record_bytes(&self) -> u64 {
        self.record_bytes
    }

    /// The file offset of each record of `start..end`; None when the library cannot say
    /// (a chunk it does not find, or stores at another size than its records').
    pub(super) fn offsets(&self, signal: &Dataset, start: usize, end: usize) -> Option<Vec<u64>> {
        let mut out = Vec::with_capacity(end.saturating_sub(start));
        match self.storage {
            Storage::Contiguous { address } => {
                for r in start..end {
                    let at = address.checked_add((r as u64).checked_mul(self.record_bytes)?)?;
                    out.push(at.checked_add(self.shift)?);
                }
            }
            Storage::Chunked { rows } => {
                let chunk_bytes = self.record_bytes.checked_mul(rows as u64)?;
                let mut chunk: Option<(usize, u64)> = None;
                for r in start..end {
                    let first = r / rows * rows;
                    let address = match chunk {
                        Some((f, a)) if f == first => a,
                        _ => {
                            let a = chunk_address(signal, first, chunk_bytes)?;
                            chunk = Some((first, a));
                            a
                        }
                    };
                    let within = ((r - first) as u64).checked_mul(self.record_bytes)?;
                    out.push(address.checked_add(within)?.checked_add(self.shift)?);
                }
            }
        }
        Some(out)
    }

    /// Whether the bytes at this placement are the library's values: the head of the first
    /// record and the tail of the last, read each way.
    fn agrees_with_library(
        &self,
        signal: &Dataset,
        file: &std::fs::File,
        n_records: usize,
        n_samples: usize,
        dtype: SampleType,
    ) -> bool {
        let k = CHECKED_SAMPLES.min(n_samples);
        let size = dtype.size();
        let probes = [(0, 0), (n_records - 1, n_samples - k)];
        probes.iter().all(|&(record, from)| {
            let Some(at) = self.offsets(signal, record, record + 1) else {
                return false;
            };
            let mut raw = vec![0u8; k * size];
            if read_at(file, at[0] + (from * size) as u64, &mut raw).is_err() {
                return false;
            }
            let library: Option<Vec<u8>> = match dtype {
                SampleType::F32 => signal
                    .read_slice_1d::<f32, _>(s![record, from..from + k])
                    .ok()
                    .map(|v| v.iter().flat_map(|x| x.to_ne_bytes()).collect()),
                SampleType::I16 => signal
                    .read_slice_1d::<i16, _>(s![record, from..from + k])
                    .ok()
                    .map(|v| v.iter().flat_map(|x| x.to_ne_bytes()).collect()),
            };
            library.is_some_and(|l| l == raw)
        })
    }
}

/// The library's address of the chunk whose first record is `first`, when it is stored whole
/// at `chunk_bytes`.
fn chunk_address(signal: &Dataset, first: usize, chunk_bytes: u64) -> Option<u64> {
    stored_chunk(signal, [first as u64, 0])
        .ok()
        .flatten()
        .filter(|&(_, size)| size == chunk_bytes)
        .map(|(addr, _)| addr)
}

/// Where the file stores `signal`'s chunk at `offset` (a 2-D chunk origin), as (address,
/// bytes); None when it stores none there; Err when the library cannot look it up.
pub(super) fn stored_chunk(signal: &Dataset, offset: [u64; 2]) -> Result<Option<(u64, u64)>, ()> {
    let (mut mask, mut addr, mut size) = (0, 0, 0);
    // SAFETY: a live dataset id, an offset of the dataset's rank (2), and out-pointers to
    // locals; under the hdf5 crate's library lock.
    let rc = hdf5::sync::sync(|| unsafe {
        hdf5_sys::h5d::H5Dget_chunk_info_by_coord(
            signal.id(),
            offset.as_ptr(),
            &mut mask,
            &mut addr,
            &mut size,
        )
    });
    if rc < 0 {
        return Err(());
    }
    Ok((addr != hdf5_sys::h5::HADDR_UNDEF && size > 0).then_some((addr, size)))
}

/// Fills `out` from `file` at `offset`; an error for a file that ends first.
pub(crate) fn read_at(file: &std::fs::File, offset: u64, out: &mut [u8]) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileExt;
        file.read_exact_at(out, offset)
    }
    #[cfg(windows)]
    {
        use std::os::windows::fs::FileExt;
        let mut done = 0;
        while done < out.len() {
            match file.seek_read(&mut out[done..], offset + done as u64)? {
                0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
                n => done += n,
            }
        }
        Ok(())
    }
}

/// Reads the records at `offsets` (each `record_bytes` long) into `out`, one after another.
pub(crate) fn read_records_at(
    file: &std::fs::File,
    offsets: &[u64],
    record_bytes: u64,
    out: &mut [u8],
) -> std::io::Result<()> {
    let rb = record_bytes as usize;
    if out.len() != offsets.len() * rb {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "room and records differ in size",
        ));
    }
    for (o, chunk) in offsets.iter().zip(out.chunks_exact_mut(rb.max(1))) {
        read_at(file, *o, chunk)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The check at open tells a wrong placement from the right one: in a file with a user
    /// block, exactly one of the library's address and that address past the block holds the
    /// records.
    #[test]
    fn the_check_at_open_rejects_a_placement_off_by_the_user_block() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("userblock.h5");
        let values = ndarray::Array2::from_shape_fn((3, 200), |(r, i)| (r * 1000 + i) as f32);
        let file = hdf5::File::with_options()
            .with_fcpl(|p| p.userblock(1024))
            .create(&path)
            .unwrap();
        for (name, chunked) in [("contiguous", false), ("rows", true)] {
            let b = file.new_dataset_builder().with_data(&values);
            if chunked {
                b.chunk((1, 200)).create(name).unwrap();
            } else {
                b.create(name).unwrap();
            }
        }
        drop(file);
        let file = hdf5::File::open(&path).unwrap();
        let raw = std::fs::File::open(&path).unwrap();
        for name in ["contiguous", "rows"] {
            let signal = file.dataset(name).unwrap();
            let found = RawPlacement::find(&signal, &raw, 1024, (3, 200), SampleType::F32).unwrap();
            let wrong = RawPlacement {
                shift: 1024 - found.shift,
                ..found.clone()
            };
            assert!(!wrong.agrees_with_library(&signal, &raw, 3, 200, SampleType::F32));
            let at = found.offsets(&signal, 2, 3).unwrap();
            let mut bytes = vec![0u8; 800];
            read_at(&raw, at[0], &mut bytes).unwrap();
            let got: Vec<f32> = bytemuck::cast_slice(&bytes).to_vec();
            assert_eq!(got, values.row(2).to_vec(), "{name}");
            // Read as another type, the same bytes are not taken.
            assert!(RawPlacement::find(&signal, &raw, 1024, (3, 200), SampleType::I16).is_none());
        }
    }
}
