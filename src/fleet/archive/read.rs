//! Reading archives: the layout checked at open, records read in chunks, `.mat` variables and
//! `inspect`'s listing.

use std::path::{Path, PathBuf};

use hdf5::types::{
    FixedAscii, FixedUnicode, FloatSize, IntSize, TypeDescriptor, VarLenAscii, VarLenUnicode,
};
use hdf5::{Attribute, Dataset, File, Group, Location};
use ndarray::s;

use crate::error::{Error, Result};
use crate::method::geometry::GearboxSpec;

use super::mapped::mapped_block;
use super::raw::{read_records_at, stored_chunk, RawPlacement};
use super::storage;
use super::{open_unlocked, Layout};
use crate::fleet::samples::{Block, BlockPool, SampleType, Samples};

/// The small per-record metadata of an archive.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordMeta {
    pub id: Option<String>,
    pub label: Option<String>,
    pub input_rpm: Option<f64>,
}

/// An open archive: the layout has been checked, metadata read, the signal left on disk.
#[derive(Debug)]
pub struct ArchiveReader {
    path: PathBuf,
    file: File,
    signal: Dataset,
    layout: Layout,
    n_records: usize,
    n_samples: usize,
    input_rpm: Option<Vec<f64>>,
    ids: Option<Vec<String>>,
    labels: Option<Vec<String>>,
    /// The signal's chunk shape when only some of its chunks were written, or (unfiltered)
    /// some are stored at another size than a chunk's bytes: records are then looked up
    /// before they are read. None when the file stores all of the signal, whole.
    partial: Option<Vec<usize>>,
    /// Bytes of one chunk of an unfiltered chunked signal, which each stored chunk must hold.
    chunk_bytes: Option<u64>,
    /// Rows of a virtual signal whose source file is missing (first, last, why), in order.
    missing_sources: Vec<(usize, usize, String)>,
    /// CF packing of the signal (`scale_factor`, `add_offset`): samples are stored × scale +
    /// offset, applied on read. None without either attribute.
    packing: Option<(f64, f64)>,
    /// The file as opened and its length then: the library reads what a file lost since as
    /// zeros, so each read is followed by a look at its length.
    watch: Option<(std::fs::File, u64)>,
    /// Buffers of chunks read before, reused for the next ones.
    blocks: std::sync::Arc<BlockPool>,
    /// Where the records lie as plain bytes, when they do, and the file to read them from
    /// (see [`super::raw`]).
    raw: Option<(RawPlacement, std::fs::File)>,
}

/// A signal that claims more than this (bytes) cannot be a real archive, whatever its records'
/// sizes: 1 TB.
pub const MAX_CLAIMED_BYTES: u128 = 1_000_000_000_000;

/// `0`: records are always read through the HDF5 library, never as the plain bytes the file
/// stores (see [`super::raw`]); for tests that compare the two.
pub const RAW_READS_ENV: &str = "EPICYCLE_RAW_READS";

/// Why a record whose chunks the file never stored is not read.
pub const NEVER_WRITTEN: &str = "never written (the file stores no data for this record)";

impl ArchiveReader {
    /// Opens and checks the layout: the signal dataset exists, is 2-D, numeric; optional datasets,
    /// when present, have `n_records` entries (else an [`Error::Archive`] naming the dataset and
    /// both counts). Metadata (rpm, ids, labels) are read eagerly; the signal is not read here.
    pub fn open(path: &Path, layout: &Layout) -> Result<Self> {
        let err = |reason: String| Error::archive(path, reason);
        let file = open_unlocked(path)?;

        let sig_path = layout.signal.as_str();
        let signal = match open_dataset(&file, sig_path).map_err(err)? {
            Some(d) => d,
            None => {
                let hint = mat_hint(path, &file);
                return Err(err(format!("`{sig_path}` is missing{hint}")));
            }
        };
        numeric_matlab_class(&signal, sig_path, "matrix").map_err(err)?;
        // Refused once here, naming what is missing, rather than on every record's read.
        storage::unavailable_filters(&signal, sig_path).map_err(err)?;
        storage::missing_external_file(&signal, sig_path, path).map_err(err)?;
        let shape = signal.shape();
        let (rows, cols) = if layout.transposed {
            ("n_samples", "n_records")
        } else {
            ("n_records", "n_samples")
        };
        if shape.len() != 2 {
            return Err(err(format!(
                "`{sig_path}` has rank {}, expected 2 ([{rows}, {cols}])",
                shape.len()
            )));
        }
        // float16 and long doubles have no descriptor, and the library converts them: read
        // as f32 like any type not read as stored.
        let odd_float = signal.dtype().ok().as_ref().and_then(odd_float_size);
        let desc = match odd_float {
            Some(_) => TypeDescriptor::Float(FloatSize::U4),
            None => descriptor(signal.dtype(), sig_path).map_err(err)?,
        };
        if !is_numeric(&desc) {
            return Err(err(format!(
                "`{sig_path}` holds {}, expected floats",
                describe(&desc)
            )));
        }
        let (n_records, n_samples) = if layout.transposed {
            (shape[1], shape[0])
        } else {
            (shape[0], shape[1])
        };
        if n_samples == 0 && n_records > 0 {
            return Err(err(format!("`{sig_path}` has no samples per record")));
        }
        // Metadata is read whole: refuse counts no archive can have before allocating.
        if n_records > MAX_RECORDS {
            return Err(err(format!(
                "`{sig_path}` claims {n_records} records, more than the {MAX_RECORDS} supported"
            )));
        }
        let sample_bytes = signal.dtype().map(|t| t.size()).unwrap_or(8);
        let claimed = n_records as u128 * n_samples as u128 * sample_bytes as u128;
        if claimed > MAX_CLAIMED_BYTES {
            return Err(err(format!(
                "`{sig_path}` claims {n_samples} samples per record × {n_records} records of \
                 {sample_bytes} bytes ({}), more than the {} an archive can sensibly hold",
                in_bytes(claimed),
                in_bytes(MAX_CLAIMED_BYTES)
            )));
        }
        let partial = stored_part(&signal, &shape).map_err(|stored| {
            err(format!(
                "`{sig_path}` was never written: it claims {n_records} records × {n_samples} \
                 samples ({}) and the file stores {stored} bytes of them",
                in_bytes(claimed)
            ))
        })?;
        // Every chunk is looked up before it is read when some unfiltered chunk is stored at
        // another size: the library would read memory the file never filled.
        let chunk_bytes = storage::unfiltered_chunk_bytes(&signal);
        let partial = match (partial, chunk_bytes) {
            (None, Some(bytes)) if storage::chunk_sizes_disagree(&signal, bytes) => {
                signal.chunk().filter(|c| c.len() == 2)
            }
            (partial, _) => partial,
        };
        let record_axis = usize::from(layout.transposed);
        let mut missing_sources: Vec<(usize, usize, String)> =
            storage::virtual_sources(&signal, path, record_axis)
                .into_iter()
                .filter_map(|v| Some((v.rows.0, v.rows.1, v.missing?)))
                .collect();
        missing_sources.sort_by_key(|m| m.0);

        let check_len = |name: &str, len: usize| -> Result<()> {
            if len != n_records {
                return Err(err(format!(
                    "`{name}` has {len} entries but `{sig_path}` has {n_records} records"
                )));
            }
            Ok(())
        };
        let open_meta = |name: &str| -> Result<Option<Dataset>> {
            let ds = open_1d(&file, name, layout.transposed).map_err(err)?;
            if let Some(ds) = &ds {
                check_len(name, ds.size())?;
            }
            Ok(ds)
        };
        let input_rpm = match open_meta(&layout.input_rpm)? {
            None => None,
            Some(ds) => {
                let name = layout.input_rpm.as_str();
                numeric_matlab_class(&ds, name, "vector").map_err(err)?;
                let desc = descriptor(ds.dtype(), name).map_err(err)?;
                if !is_numeric(&desc) {
                    return Err(err(format!(
                        "`{name}` holds {}, expected floats",
                        describe(&desc)
                    )));
                }
                let v: Vec<f64> = ds
                    .read_raw()
                    .map_err(|e| err(format!("cannot read `{name}`: {e}")))?;
                check_len(name, v.len())?;
                Some(v)
            }
        };
        let strings = |name: &str| -> Result<Option<Vec<String>>> {
            match open_meta(name)? {
                None => Ok(None),
                Some(ds) => {
                    let v = read_strings(&ds, name).map_err(err)?;
                    check_len(name, v.len())?;
                    Ok(Some(v))
                }
            }
        };
        let ids = strings(&layout.id)?;
        let labels = strings(&layout.label)?;
        let packing = packing(&signal, sig_path).map_err(err)?;
        let raw_allowed = std::env::var_os(RAW_READS_ENV).is_none_or(|v| v != "0");
        let raw = if raw_allowed
            && partial.is_none()
            && missing_sources.is_empty()
            && packing.is_none()
            && !layout.transposed
        {
            std::fs::File::open(path).ok().and_then(|f| {
                let dtype = stored_sample_type(&signal, layout, packing);
                RawPlacement::find(&signal, &f, file.userblock(), (n_records, n_samples), dtype)
                    .map(|p| (p, f))
            })
        } else {
            None
        };

        Ok(ArchiveReader {
            path: path.to_path_buf(),
            file,
            signal,
            layout: layout.clone(),
            n_records,
            n_samples,
            input_rpm,
            ids,
            labels,
            partial,
            chunk_bytes,
            missing_sources,
            packing,
            watch: std::fs::File::open(path)
                .ok()
                .and_then(|f| Some((f.metadata().ok()?.len(), f)))
                .map(|(len, f)| (f, len)),
            blocks: Default::default(),
            raw,
        })
    }

    /// False when some of the signal's chunks were never written: [`Self::unwritten`] then
    /// tells which records.
    pub fn fully_stored(&self) -> bool {
        self.partial.is_none() && self.missing_sources.is_empty()
    }

    /// The records of `start..start+count` the file does not store in full, with why. HDF5
    /// reads a chunk never written, and the part of a virtual dataset whose source file is
    /// missing, as the fill value, which is no measurement, so these are not read; nor is a
    /// record in an unfiltered chunk stored short (see [`Self::read_block`]). One chunk lookup
    /// per chunk of the records, as a read of them would make.
    pub fn unwritten(&self, start: usize, count: usize) -> Result<Vec<(usize, String)>> {
        Ok(self
            .not_stored(start, count)?
            .into_iter()
            .map(|(r, why, _)| (r, why))
            .collect())
    }

    /// As [`Self::unwritten`], each with whether reading it is unsafe (not merely fill).
    fn not_stored(&self, start: usize, count: usize) -> Result<Vec<(usize, String, bool)>> {
        let end = start.saturating_add(count).min(self.n_records);
        let mut out = Vec::new();
        if let Some(chunk) = &self.partial {
            self.chunks_not_stored(chunk, start, end, &mut out)?;
        }
        if !self.missing_sources.is_empty() {
            let mut listed: std::collections::HashSet<usize> = out.iter().map(|o| o.0).collect();
            for (first, last, why) in &self.missing_sources {
                for record in (*first).max(start)..(last.saturating_add(1)).min(end) {
                    if listed.insert(record) {
                        out.push((record, why.clone(), false));
                    }
                }
            }
            out.sort_by_key(|o| o.0);
        }
        Ok(out)
    }

    fn chunks_not_stored(
        &self,
        chunk: &[usize],
        start: usize,
        end: usize,
        out: &mut Vec<(usize, String, bool)>,
    ) -> Result<()> {
        let (record_axis, sample_axis) = if self.layout.transposed {
            (1, 0)
        } else {
            (0, 1)
        };
        let (per_record, along) = (chunk[record_axis].max(1), chunk[sample_axis].max(1));
        let spans = self.n_samples.div_ceil(along);
        // Records that share a chunk row share the answer.
        let mut row: Option<(usize, Option<(String, bool)>)> = None;
        for record in start..end {
            let first = record / per_record * per_record;
            let why = match &row {
                Some((r, why)) if *r == first => why.clone(),
                _ => {
                    let mut stored = 0;
                    let mut short = None;
                    for k in 0..spans {
                        let mut offset = [0u64; 2];
                        offset[record_axis] = first as u64;
                        offset[sample_axis] = (k * along) as u64;
                        let Some((_, size)) = self.chunk_at(offset)? else {
                            continue;
                        };
                        stored += 1;
                        match self.chunk_bytes {
                            Some(bytes) if size != bytes && short.is_none() => {
                                let sample = (spans > 1).then_some(k * along);
                                short = Some(storage::short_chunk(first, sample, size, bytes));
                            }
                            _ => {}
                        }
                    }
                    let why = if let Some(short) = short {
                        Some((short, true))
                    } else if stored == 0 {
                        Some((NEVER_WRITTEN.to_string(), false))
                    } else if stored < spans {
                        Some((
                            format!(
                                "partly never written (the file stores {stored} of the {spans} \
                                 chunks that hold this record)"
                            ),
                            false,
                        ))
                    } else {
                        None
                    };
                    row = Some((first, why.clone()));
                    why
                }
            };
            if let Some((why, unsafe_read)) = why {
                out.push((record, why, unsafe_read));
            }
        }
        Ok(())
    }

    /// An error unless records `start..end` can be read without reading memory the file never
    /// filled (an unfiltered chunk stored short) or a missing source as fill.
    fn refuse_unreadable(&self, start: usize, end: usize) -> Result<()> {
        if self.fully_stored() {
            return Ok(());
        }
        let bad = self
            .not_stored(start, end.saturating_sub(start))?
            .into_iter()
            .find(|(r, _, unsafe_read)| {
                *unsafe_read || self.missing_sources.iter().any(|m| (m.0..=m.1).contains(r))
            });
        match bad {
            Some((record, why, _)) => Err(Error::archive(
                &self.path,
                format!("record {record} of `{}`: {why}", self.layout.signal),
            )),
            None => Ok(()),
        }
    }

    /// An error when the file is shorter now than when it was opened: what was just read of
    /// records `start..end` may be zeros the library gave for bytes no longer there.
    fn check_unchanged(&self, start: usize, end: usize) -> Result<()> {
        let Some((file, len)) = &self.watch else {
            return Ok(());
        };
        match file.metadata() {
            Ok(now) if now.len() < *len => Err(Error::archive(
                &self.path,
                format!(
                    "records {start}..{end} of `{}`: the file changed while it was read (it \
                     shrank from {len} to {} bytes since it was opened)",
                    self.layout.signal,
                    now.len()
                ),
            )),
            _ => Ok(()),
        }
    }

    /// Where the file stores the signal's chunk at `offset` (address, bytes), if it does.
    fn chunk_at(&self, offset: [u64; 2]) -> Result<Option<(u64, u64)>> {
        stored_chunk(&self.signal, offset).map_err(|()| {
            Error::archive(
                &self.path,
                format!(
                    "cannot look up the chunk of `{}` at {offset:?}",
                    self.layout.signal
                ),
            )
        })
    }

    /// The file this reader was opened on.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The layout this reader was opened with.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Number of records (rows of the signal).
    pub fn n_records(&self) -> usize {
        self.n_records
    }

    /// Samples per record (columns of the signal).
    pub fn n_samples(&self) -> usize {
        self.n_samples
    }

    /// `sample_rate_hz` attribute of the signal dataset, if present (Err if present but not a
    /// finite positive number).
    pub fn sample_rate_hz(&self) -> Result<Option<f64>> {
        let err = |reason: String| Error::archive(&self.path, reason);
        let what = format!("attribute `sample_rate_hz` of `{}`", self.layout.signal);
        let v = match open_attr(&self.signal, "sample_rate_hz").map_err(err)? {
            Some(attr) => read_numeric_attr(&attr, &what, "one number").map_err(err)?,
            None => {
                let name = self.layout.sample_rate.as_str();
                if name.is_empty() {
                    return Ok(None);
                }
                // Named (--mat-fs-variable) but absent: said so, not "no sample rate".
                let Some(ds) = open_dataset(&self.file, name).map_err(err)? else {
                    return Err(err(format!(
                        "`{name}`, named to hold the sample rate, is missing"
                    )));
                };
                let what = format!("`{name}`");
                // char is stored as UTF-16 codes: "1" would read as 49 Hz.
                numeric_matlab_class(&ds, name, "scalar").map_err(err)?;
                let desc = descriptor(ds.dtype(), name).map_err(err)?;
                if !is_numeric(&desc) {
                    return Err(err(format!(
                        "{what} holds {}, expected a number",
                        describe(&desc)
                    )));
                }
                let expected = "one number";
                let size = value_count(&ds, &what, expected).map_err(err)?;
                if size != 1 {
                    return Err(err(format!(
                        "{what} has {size} values, expected {expected}"
                    )));
                }
                let v: Vec<f64> = ds
                    .read_raw()
                    .map_err(|e| err(format!("cannot read {what}: {e}")))?;
                let rate = one(&v, &what, expected).map_err(err)?;
                return check_rate(rate, &what).map(Some).map_err(err);
            }
        };
        let rate = one(&v, &what, "one number").map_err(err)?;
        check_rate(rate, &what).map(Some).map_err(err)
    }

    /// The gearbox group's attributes; `Ok(None)` if the group is absent; [`Error::Archive`] naming
    /// the attribute if one is missing, not an integer, not positive, or too large for u32, or
    /// if a planet angle is not finite.
    pub fn gearbox(&self) -> Result<Option<GearboxSpec>> {
        let err = |reason: String| Error::archive(&self.path, reason);
        let gpath = self.layout.gearbox.as_str();
        if !exists(&self.file, gpath) {
            return Ok(None);
        }
        let group = self
            .file
            .group(gpath)
            .map_err(|_| err(format!("`{gpath}` is not a group")))?;
        let count = |name: &str| read_count(&group, gpath, name).map_err(err);
        let ring_teeth = count("ring_teeth")?;
        let sun_teeth = count("sun_teeth")?;
        let planet_teeth = count("planet_teeth")?;
        let planets = count("planets")?;
        let planet_angles_deg = match open_attr(&group, "planet_angles_deg").map_err(err)? {
            None => None,
            Some(attr) => {
                let what = format!("attribute `planet_angles_deg` of `{gpath}`");
                let angles =
                    read_numeric_attr(&attr, &what, "one angle per planet").map_err(err)?;
                // Refused here, where the file is named: a NaN would otherwise surface later
                // as a geometry error, or as a metadata frame the reading worker cannot send.
                if let Some((i, a)) = angles.iter().enumerate().find(|(_, a)| !a.is_finite()) {
                    return Err(err(format!(
                        "{what} holds {a} at index {i}, expected finite angles"
                    )));
                }
                Some(angles)
            }
        };
        Ok(Some(GearboxSpec {
            ring_teeth,
            sun_teeth,
            planet_teeth,
            planets,
            planet_angles_deg,
        }))
    }

    /// Metadata of one record; fields are `None` where the archive has no such dataset or the
    /// record is out of range.
    pub fn meta(&self, record: usize) -> RecordMeta {
        RecordMeta {
            id: self.ids.as_ref().and_then(|v| v.get(record).cloned()),
            label: self.labels.as_ref().and_then(|v| v.get(record).cloned()),
            input_rpm: self.input_rpm.as_ref().and_then(|v| v.get(record).copied()),
        }
    }

    /// All record ids, if the archive has them.
    pub fn ids(&self) -> Option<&[String]> {
        self.ids.as_deref()
    }

    /// All record labels, if the archive has them.
    pub fn labels(&self) -> Option<&[String]> {
        self.labels.as_deref()
    }

    /// All input speeds, if the archive has them.
    pub fn input_rpm(&self) -> Option<&[f64]> {
        self.input_rpm.as_deref()
    }

    /// Reads rows `[start, start+count)` as f32, one Vec per record. The stored samples are
    /// read as they are stored (float32 without any conversion) and converted here; records
    /// that own their chunks are read straight into their own buffers. `count` is clamped at
    /// the end; a `start` at or past the end gives an empty Vec. [`Error::Archive`] if the read
    /// fails.
    pub fn read_records(&self, start: usize, count: usize) -> Result<Vec<Vec<f32>>> {
        let end = start.saturating_add(count).min(self.n_records);
        if start >= end {
            return Ok(Vec::new());
        }
        self.refuse_unreadable(start, end)?;
        let p = self.packing;
        let read = match self.signal.dtype().and_then(|t| t.to_descriptor()) {
            Ok(TypeDescriptor::Float(FloatSize::U4)) => self.read_as::<f32>(start, end, p),
            Ok(TypeDescriptor::Float(FloatSize::U8)) => self.read_as::<f64>(start, end, p),
            Ok(TypeDescriptor::Integer(IntSize::U1)) => self.read_as::<i8>(start, end, p),
            Ok(TypeDescriptor::Integer(IntSize::U2)) => self.read_as::<i16>(start, end, p),
            Ok(TypeDescriptor::Integer(IntSize::U4)) => self.read_as::<i32>(start, end, p),
            Ok(TypeDescriptor::Integer(IntSize::U8)) => self.read_as::<i64>(start, end, p),
            Ok(TypeDescriptor::Unsigned(IntSize::U1)) => self.read_as::<u8>(start, end, p),
            Ok(TypeDescriptor::Unsigned(IntSize::U2)) => self.read_as::<u16>(start, end, p),
            Ok(TypeDescriptor::Unsigned(IntSize::U4)) => self.read_as::<u32>(start, end, p),
            Ok(TypeDescriptor::Unsigned(IntSize::U8)) => self.read_as::<u64>(start, end, p),
            // Anything else numeric (half floats): the library converts.
            _ => self.read_as::<f32>(start, end, p),
        };
        let rows = read.map_err(|e| {
            Error::archive(
                &self.path,
                format!(
                    "cannot read records {start}..{end} of `{}`: {e}",
                    self.layout.signal
                ),
            )
        })?;
        self.check_unchanged(start, end)?;
        Ok(rows)
    }

    /// The type [`Self::read_block`] gives records in: int16 counts for an int16 signal stored
    /// record-major (read as stored, one `H5Dread`), f32 for everything else.
    pub fn sample_type(&self) -> SampleType {
        stored_sample_type(&self.signal, &self.layout, self.packing)
    }

    /// The byte offset in the file of each record of `start..start+count` (clamped at the
    /// end), when the file stores them as plain bytes of [`Self::sample_type`] in this
    /// machine's byte order and the library can place them; None otherwise.
    pub fn raw_offsets(&self, start: usize, count: usize) -> Option<Vec<u64>> {
        let end = start.saturating_add(count).min(self.n_records);
        let (placement, _) = self.raw.as_ref()?;
        placement.offsets(&self.signal, start.min(end), end)
    }

    /// Records `start..start+count` read as plain bytes into `out` (room for exactly them),
    /// when [`Self::raw_offsets`] places them. False when it does not, or a read fails (the
    /// library's read then reports why).
    fn read_raw_into(&self, start: usize, count: usize, out: &mut [u8]) -> bool {
        let (Some((placement, file)), Some(offsets)) = (&self.raw, self.raw_offsets(start, count))
        else {
            return false;
        };
        offsets.len() == count
            && read_records_at(file, &offsets, placement.record_bytes(), out).is_ok()
    }

    /// Rows `[start, start+count)` in one block (`count` clamped at the end; empty past it),
    /// of [`Self::sample_type`]: read as [`Self::read_into`] or [`Self::read_i16_into`] reads
    /// them.
    pub fn read_block(&self, start: usize, count: usize) -> Result<Vec<Samples>> {
        let end = start.saturating_add(count).min(self.n_records);
        if start >= end {
            return Ok(Vec::new());
        }
        self.refuse_unreadable(start, end)?;
        if let (Some((_, file)), Some(offsets)) = (&self.raw, self.raw_offsets(start, end - start))
        {
            let block = (offsets.len() == end - start)
                .then(|| mapped_block(file, &offsets, self.n_samples, self.sample_type()))
                .flatten();
            if let Some(block) = block {
                return Ok(block.records(end - start));
            }
        }
        if self.sample_type() == SampleType::I16 {
            let mut values = self.blocks.take_i16((end - start) * self.n_samples);
            self.read_i16_into(start, end - start, &mut values)?;
            return Ok(
                Block::pooled_i16(values, self.n_samples, self.blocks.clone()).records(end - start),
            );
        }
        let mut values = self.blocks.take((end - start) * self.n_samples);
        self.read_into(start, end - start, &mut values)?;
        Ok(Block::pooled(values, self.n_samples, self.blocks.clone()).records(end - start))
    }

    /// Reads rows `[start, start+count)` into `out`, record after record (`out` holds
    /// `count × n_samples` values). float32 rows stored record-major are read by the HDF5
    /// library straight into `out`, with no conversion and no copy; any other dtype or layout
    /// is read as [`Self::read_records`] does and copied in.
    pub fn read_into(&self, start: usize, count: usize, out: &mut [f32]) -> Result<()> {
        let end = start.saturating_add(count);
        self.check_room(start, count, out.len())?;
        if count == 0 {
            return Ok(());
        }
        self.refuse_unreadable(start, end)?;
        let stored_f32 = matches!(
            self.signal.dtype().and_then(|t| t.to_descriptor()),
            Ok(TypeDescriptor::Float(FloatSize::U4))
        );
        // On a failure the library path below reads again and reports its own reason.
        if self.sample_type() == SampleType::F32
            && self.read_raw_into(start, count, bytemuck::cast_slice_mut(out))
        {
            return Ok(());
        }
        if stored_f32
            && self.packing.is_none()
            && !self.layout.transposed
            && self.read_native_into(start, end, out).is_ok()
        {
            return self.check_unchanged(start, end);
        }
        let rows = self.read_records(start, count)?;
        for (into, row) in out.chunks_exact_mut(self.n_samples).zip(&rows) {
            into.copy_from_slice(row);
        }
        Ok(())
    }

    /// Reads rows `[start, start+count)` of an int16 signal stored record-major into `out` as
    /// the counts stored, in one `H5Dread` ([`Self::sample_type`] says when it applies).
    pub fn read_i16_into(&self, start: usize, count: usize, out: &mut [i16]) -> Result<()> {
        let end = start.saturating_add(count);
        self.check_room(start, count, out.len())?;
        if self.sample_type() != SampleType::I16 {
            return Err(Error::archive(
                &self.path,
                format!(
                    "`{}` is not int16 stored record after record: its records read as f32",
                    self.layout.signal
                ),
            ));
        }
        if count == 0 {
            return Ok(());
        }
        self.refuse_unreadable(start, end)?;
        if self.read_raw_into(start, count, bytemuck::cast_slice_mut(out)) {
            return Ok(());
        }
        self.read_native_into(start, end, out).map_err(|e| {
            Error::archive(
                &self.path,
                format!(
                    "cannot read records {start}..{end} of `{}`: {e}",
                    self.layout.signal
                ),
            )
        })?;
        self.check_unchanged(start, end)
    }

    /// An error unless `[start, start+count)` are records of the file and `room` holds them.
    fn check_room(&self, start: usize, count: usize, room: usize) -> Result<()> {
        let end = start.saturating_add(count);
        if end > self.n_records || Some(room) != count.checked_mul(self.n_samples) {
            return Err(Error::archive(
                &self.path,
                format!(
                    "records {start}..{end} of {} asked into room for {room} samples",
                    self.n_records
                ),
            ));
        }
        Ok(())
    }

    /// Rows `start..end` of the signal into `out` (row after row), as native `T` (the library
    /// converts if the stored type differs).
    fn read_native_into<T: hdf5::H5Type>(
        &self,
        start: usize,
        end: usize,
        out: &mut [T],
    ) -> hdf5::Result<()> {
        self.read_window(start..end, 0..self.n_samples, out)
    }

    /// The stored window `rows × cols` of the signal's dataset into `out` (row-major), as
    /// native `T`: one `H5Dread`, or one per [`read_pieces`] piece where the window crosses
    /// more chunks than [`MAX_CHUNKS_PER_READ`].
    fn read_window<T: hdf5::H5Type>(
        &self,
        rows: std::ops::Range<usize>,
        cols: std::ops::Range<usize>,
        out: &mut [T],
    ) -> hdf5::Result<()> {
        use hdf5_sys::{h5d::H5Dread, h5p::H5P_DEFAULT};
        let shape = [rows.len(), cols.len()];
        if shape[0] * shape[1] != out.len() {
            return Err("selection and buffer differ in size".into());
        }
        let memory_type = hdf5::Datatype::from_type::<T>()?;
        let chunk = self.signal.chunk().filter(|c| c.len() == 2);
        let chunk = chunk.map_or([usize::MAX, usize::MAX], |c| [c[0], c[1]]);
        for (r, c) in read_pieces(rows.clone(), cols.clone(), chunk) {
            let in_memory = s![
                r.start - rows.start..r.end - rows.start,
                c.start - cols.start..c.end - cols.start
            ];
            let in_file: hdf5::Selection = s![r, c].try_into()?;
            let in_memory: hdf5::Selection = in_memory.try_into()?;
            let file_space = self.signal.space()?.select(in_file)?;
            let memory_space = hdf5::Dataspace::try_new(shape)?.select(in_memory)?;
            if file_space.selection_size() != memory_space.selection_size() {
                return Err("selection and buffer differ in size".into());
            }
            // SAFETY: `out` holds rows × cols native T, which is the memory type and the
            // memory space's extent; every id lives until the call returns.
            let status = hdf5::sync::sync(|| unsafe {
                H5Dread(
                    self.signal.id(),
                    memory_type.id(),
                    memory_space.id(),
                    file_space.id(),
                    H5P_DEFAULT,
                    out.as_mut_ptr().cast(),
                )
            });
            hdf5::h5check(status)?;
        }
        Ok(())
    }

    /// Rows `start..end` read as `T` and converted to f32.
    fn read_as<T: Sample>(
        &self,
        start: usize,
        end: usize,
        packing: Option<(f64, f64)>,
    ) -> hdf5::Result<Vec<Vec<f32>>> {
        if let Some((scale, offset)) = packing {
            let unpack = |v: T| (v.to_f64() * scale + offset) as f32;
            return self.read_converted(start, end, unpack);
        }
        self.read_converted_with(start, end, T::to_f32, T::into_f32s)
    }

    /// Rows `start..end` read as `T`, each value converted by `convert`.
    fn read_converted<T: Sample>(
        &self,
        start: usize,
        end: usize,
        convert: impl Fn(T) -> f32 + Copy,
    ) -> hdf5::Result<Vec<Vec<f32>>> {
        self.read_converted_with(start, end, convert, move |v: Vec<T>| {
            v.into_iter().map(convert).collect()
        })
    }

    /// Rows `start..end` read as `T`: `convert` for one value, `whole` for a record read
    /// into its own buffer.
    fn read_converted_with<T: Sample>(
        &self,
        start: usize,
        end: usize,
        convert: impl Fn(T) -> f32 + Copy,
        whole: impl Fn(Vec<T>) -> Vec<f32>,
    ) -> hdf5::Result<Vec<Vec<f32>>> {
        if self.layout.transposed {
            // Stored [n_samples, n_records]: the records are columns of the window.
            let count = end - start;
            let mut block = vec![T::default(); self.n_samples * count];
            self.read_window(0..self.n_samples, start..end, &mut block)?;
            return Ok((0..count)
                .map(|j| {
                    block
                        .iter()
                        .skip(j)
                        .step_by(count)
                        .map(|&v| convert(v))
                        .collect()
                })
                .collect());
        }
        // A record whose chunks hold no other record is read alone, into its own buffer;
        // chunks shared by several records are read once for all of them (a compressed chunk
        // would otherwise be decompressed once per record).
        let own_chunks = self.signal.chunk().is_none_or(|c| c.first() == Some(&1));
        let n = self.n_samples;
        if own_chunks {
            return (start..end)
                .map(|r| {
                    let mut row = vec![T::default(); n];
                    self.read_native_into(r, r + 1, &mut row)?;
                    Ok(whole(row))
                })
                .collect();
        }
        let mut block = vec![T::default(); (end - start) * n];
        self.read_native_into(start, end, &mut block)?;
        Ok(block
            .chunks_exact(n.max(1))
            .map(|r| r.iter().map(|&v| convert(v)).collect())
            .collect())
    }
}

/// A stored sample type, read as stored and converted to f32 here.
trait Sample: hdf5::H5Type + Copy + Default {
    fn to_f32(self) -> f32;

    /// For unpacking: exact for every integer up to 2^53.
    fn to_f64(self) -> f64;

    fn into_f32s(values: Vec<Self>) -> Vec<f32> {
        values.iter().map(|v| v.to_f32()).collect()
    }
}

impl Sample for f32 {
    fn to_f32(self) -> f32 {
        self
    }

    fn to_f64(self) -> f64 {
        f64::from(self)
    }

    fn into_f32s(values: Vec<f32>) -> Vec<f32> {
        values
    }
}

macro_rules! samples_as_f32 {
    ($($t:ty),*) => {$(
        impl Sample for $t {
            fn to_f32(self) -> f32 {
                self as f32
            }

            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    )*};
}
samples_as_f32!(f64, i8, i16, i32, i64, u8, u16, u32, u64);

/// See [`ArchiveReader::sample_type`].
fn stored_sample_type(
    signal: &Dataset,
    layout: &Layout,
    packing: Option<(f64, f64)>,
) -> SampleType {
    let stored_i16 = matches!(
        signal.dtype().and_then(|t| t.to_descriptor()),
        Ok(TypeDescriptor::Integer(IntSize::U2))
    );
    if stored_i16 && !layout.transposed && packing.is_none() {
        SampleType::I16
    } else {
        SampleType::F32
    }
}

/// The CF packing attributes of the signal, `scale_factor` (default 1) and `add_offset`
/// (default 0), as netCDF-4 and xarray apply them: None when it has neither; an error when
/// one is not a single finite number (or the scale is 0).
fn packing(signal: &Dataset, sig_path: &str) -> std::result::Result<Option<(f64, f64)>, String> {
    let mut values = [None, None];
    for (value, name) in values.iter_mut().zip(["scale_factor", "add_offset"]) {
        let Some(attr) = open_attr(signal, name)? else {
            continue;
        };
        let what = format!("attribute `{name}` of `{sig_path}`");
        let v = read_numeric_attr(&attr, &what, "one number")?;
        let v = one(&v, &what, "one number")?;
        if !v.is_finite() || (name == "scale_factor" && v == 0.0) {
            return Err(format!(
                "{what} is {v}, expected a finite{} number (the samples are stored × \
                 scale_factor + add_offset)",
                if name == "scale_factor" {
                    ", non-zero"
                } else {
                    ""
                }
            ));
        }
        *value = Some(v);
    }
    Ok(match values {
        [None, None] => None,
        [scale, offset] => Some((scale.unwrap_or(1.0), offset.unwrap_or(0.0))),
    })
}

/// Records per archive beyond which the metadata (speeds, ids) could not be held.
const MAX_RECORDS: usize = 1 << 28;

/// What the file stores of a signal that claims samples: Ok(None) all of it (or a layout whose
/// storage tells nothing: compact, external files, virtual); Ok(Some(chunk shape)) a chunked
/// signal only some of whose chunks were written; Err(bytes stored) when it stores nothing.
/// Judged by allocation, not by size: compressed chunks are rightly smaller than their data.
fn stored_part(signal: &Dataset, shape: &[usize]) -> std::result::Result<Option<Vec<usize>>, u64> {
    use hdf5::dataset::Layout as Storage;
    if shape.iter().product::<usize>() == 0 {
        return Ok(None);
    }
    match signal.layout() {
        Storage::Contiguous => {
            let external = signal.dcpl().map_or(true, |p| !p.external().is_empty());
            match signal.storage_size() {
                0 if !external => Err(0),
                _ => Ok(None),
            }
        }
        Storage::Chunked => {
            let (Some(chunk), Some(written)) = (signal.chunk(), signal.num_chunks()) else {
                return Ok(None);
            };
            if written == 0 {
                return Err(signal.storage_size());
            }
            let all: u128 = shape
                .iter()
                .zip(&chunk)
                .map(|(&n, &c)| n.div_ceil(c.max(1)) as u128)
                .product();
            Ok((chunk.len() == 2 && (written as u128) < all).then_some(chunk))
        }
        _ => Ok(None),
    }
}

/// The most chunks one `H5Dread` of records may cross. The library holds a selection of a
/// few kB per chunk crossed until the read returns: 66 records of 65 536 samples stored in
/// chunks of 64 samples, read at once, took 309 MB.
pub(super) const MAX_CHUNKS_PER_READ: usize = 4096;

/// The window `rows × cols` of a dataset in chunks of `chunk` (rows, columns), as pieces that
/// follow the chunk grid and cross at most [`MAX_CHUNKS_PER_READ`] chunks each: bands of
/// rows, each band in column ranges where one band alone crosses more. One piece when the
/// window crosses few.
pub(super) fn read_pieces(
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    chunk: [usize; 2],
) -> Vec<(std::ops::Range<usize>, std::ops::Range<usize>)> {
    let [chunk_rows, chunk_cols] = chunk.map(|c| c.max(1));
    // Chunks a range crosses, and the next edge of the grid after `at`, `k` chunks on.
    let crossed = |r: &std::ops::Range<usize>, c: usize| r.end.div_ceil(c) - r.start / c;
    let edge = |at: usize, k: usize, c: usize| (at / c).saturating_add(k).saturating_mul(c);
    let per_band = crossed(&cols, chunk_cols).max(1);
    let bands_per_piece = (MAX_CHUNKS_PER_READ / per_band).max(1);
    let chunks_per_piece = MAX_CHUNKS_PER_READ.min(per_band);
    let mut pieces = Vec::new();
    let mut r = rows.start;
    while r < rows.end {
        let r_end = edge(r, bands_per_piece, chunk_rows).min(rows.end);
        let mut c = cols.start;
        while c < cols.end {
            let c_end = edge(c, chunks_per_piece, chunk_cols).min(cols.end);
            pieces.push((r..r_end, c..c_end));
            c = c_end;
        }
        r = r_end;
    }
    pieces
}

/// A byte count in decimal units, as disks are sold.
pub(super) fn in_bytes(n: u128) -> String {
    const UNITS: [&str; 6] = ["bytes", "kB", "MB", "GB", "TB", "PB"];
    let mut v = n as f64;
    let mut unit = 0;
    while v >= 1000.0 && unit + 1 < UNITS.len() {
        v /= 1000.0;
        unit += 1;
    }
    if unit == 0 {
        return format!("{n} bytes");
    }
    // Three significant digits, without trailing zeros: 40 TB, 262 MB, 1.5 GB.
    let decimals = if v >= 100.0 {
        0
    } else if v >= 10.0 {
        1
    } else {
        2
    };
    let text = format!("{v:.decimals$}");
    let text = match text.contains('.') {
        true => text.trim_end_matches('0').trim_end_matches('.'),
        false => &text,
    };
    format!("{text} {}", UNITS[unit])
}

fn check_rate(rate: f64, what: &str) -> std::result::Result<f64, String> {
    if !(rate.is_finite() && rate > 0.0) {
        return Err(format!("{what} is {rate}, expected a positive number"));
    }
    Ok(rate)
}

/// MATLAB classes a signal may have.
const MATLAB_NUMERIC: [&str; 10] = [
    "double", "single", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
];

/// Refuses a MATLAB variable whose class is not numeric (char, logical, cell, struct...): its
/// stored numbers are no measurement. `shape` says what was expected ("matrix", "scalar").
fn numeric_matlab_class(ds: &Dataset, path: &str, shape: &str) -> std::result::Result<(), String> {
    match matlab_class(ds) {
        Some(class) if !MATLAB_NUMERIC.contains(&class.as_str()) => Err(format!(
            "MATLAB variable `{}` is of class {class}, expected a numeric {shape}",
            path.trim_start_matches('/')
        )),
        _ => Ok(()),
    }
}

/// The `MATLAB_class` attribute of a MATLAB v7.3 variable, if any.
fn matlab_class(ds: &Dataset) -> Option<String> {
    let attr = open_attr(ds, "MATLAB_class").ok()??;
    read_string_attr(&attr)
}

/// A scalar string attribute of any HDF5 string type (None for other types, and for an
/// attribute that holds no value).
fn read_string_attr(attr: &Attribute) -> Option<String> {
    // A null dataspace has rank 0 too: reading it as a scalar would leave the value unset.
    if !attr.space().ok()?.is_scalar() {
        return None;
    }
    match attr.dtype().ok()?.to_descriptor().ok()? {
        TypeDescriptor::VarLenUnicode => attr
            .read_scalar::<VarLenUnicode>()
            .ok()
            .map(|s| text(s.as_bytes())),
        TypeDescriptor::VarLenAscii => attr
            .read_scalar::<VarLenAscii>()
            .ok()
            .map(|s| text(s.as_bytes())),
        TypeDescriptor::FixedAscii(n) if n <= 64 => attr
            .read_scalar::<FixedAscii<64>>()
            .ok()
            .map(|s| text(s.as_bytes())),
        _ => None,
    }
}

/// Stored string bytes as text. The crate's `as_str` assumes valid UTF-8 unchecked, and files
/// hold whatever bytes their writer was given: bad bytes become U+FFFD.
fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// True if the file starts with MATLAB's v7.3 text header (in HDF5's user block). False for
/// anything but a regular file, which is not opened.
pub fn is_mat_file(path: &Path) -> bool {
    let mut head = [0u8; 19];
    std::fs::metadata(path).is_ok_and(|m| m.is_file())
        && std::fs::File::open(path)
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
            .is_ok()
        && &head == b"MATLAB 7.3 MAT-file"
}

/// A MATLAB variable at the root of a v7.3 file.
#[derive(Clone, Debug, PartialEq)]
pub struct MatVariable {
    pub name: String,
    /// `MATLAB_class` (double, single, char, cell, ...), or "" without one.
    pub class: String,
    /// As MATLAB shows it (rows × columns): HDF5's shape reversed.
    pub matlab_shape: Vec<usize>,
}

/// The root datasets of a MATLAB v7.3 file (at most 200).
pub fn mat_variables(path: &Path) -> Result<Vec<MatVariable>> {
    let file = open_unlocked(path)?;
    Ok(mat_variables_of(&file))
}

fn mat_variables_of(file: &File) -> Vec<MatVariable> {
    let mut names = file.member_names().unwrap_or_default();
    names.sort();
    names
        .into_iter()
        .filter(|n| !n.starts_with('#'))
        .take(200)
        .filter_map(|name| {
            let ds = file.dataset(&name).ok()?;
            let mut matlab_shape = ds.shape();
            matlab_shape.reverse();
            Some(MatVariable {
                class: matlab_class(&ds).unwrap_or_default(),
                name,
                matlab_shape,
            })
        })
        .collect()
}

/// For a missing signal in a `.mat` file: which variables could be named instead.
fn mat_hint(path: &Path, file: &File) -> String {
    if !is_mat_file(path) {
        return String::new();
    }
    let vars: Vec<String> = mat_variables_of(file)
        .iter()
        .filter(|v| MATLAB_NUMERIC.contains(&v.class.as_str()) && v.matlab_shape.len() == 2)
        .map(|v| format!("{} ({}×{})", v.name, v.matlab_shape[0], v.matlab_shape[1]))
        .collect();
    format!(
        " (a MATLAB v7.3 file: name the records' variable with --mat-variable; numeric \
         matrices: {})",
        if vars.is_empty() {
            "none".to_string()
        } else {
            vars.join(", ")
        }
    )
}

/// True if every component of the absolute or relative `path` exists; an empty path is
/// absent (the layout's way of saying "none").
fn exists(file: &File, path: &str) -> bool {
    let trimmed = path.trim_matches('/');
    if trimmed.is_empty() {
        return path == "/";
    }
    let mut prefix = String::new();
    for part in trimmed.split('/').filter(|p| !p.is_empty()) {
        prefix.push('/');
        prefix.push_str(part);
        if !file.link_exists(&prefix) {
            return false;
        }
    }
    true
}

fn open_dataset(file: &File, path: &str) -> std::result::Result<Option<Dataset>, String> {
    let dangling = || {
        storage::unresolved_link(file, path).map(|(link, what)| match link == path {
            true => format!("`{path}` is {what}"),
            false => format!("`{path}` cannot be reached: `{link}` is {what}"),
        })
    };
    if !exists(file, path) {
        return dangling().map_or(Ok(None), Err);
    }
    file.dataset(path)
        .map(Some)
        .map_err(|_| dangling().unwrap_or_else(|| format!("`{path}` is not a dataset")))
}

/// A 1-D dataset; with `vector_ok`, also a 2-D one with a single row or column (a MATLAB
/// vector).
fn open_1d(
    file: &File,
    path: &str,
    vector_ok: bool,
) -> std::result::Result<Option<Dataset>, String> {
    let Some(ds) = open_dataset(file, path)? else {
        return Ok(None);
    };
    let ndim = ds.ndim();
    let shape = ds.shape();
    let vector = ndim == 2 && shape.contains(&1);
    if ndim != 1 && !(vector_ok && vector) {
        return Err(format!(
            "`{path}` has rank {ndim}, expected 1 ([n_records])"
        ));
    }
    Ok(Some(ds))
}

fn open_attr(loc: &Location, name: &str) -> std::result::Result<Option<Attribute>, String> {
    let names = loc
        .attr_names()
        .map_err(|e| format!("cannot list attributes of `{}`: {e}", loc.name()))?;
    if !names.iter().any(|n| n == name) {
        return Ok(None);
    }
    loc.attr(name)
        .map(Some)
        .map_err(|e| format!("cannot open attribute `{name}` of `{}`: {e}", loc.name()))
}

fn descriptor(
    dtype: hdf5::Result<hdf5::Datatype>,
    what: &str,
) -> std::result::Result<TypeDescriptor, String> {
    // A dataset's path is quoted here; an attribute's description quotes its own names.
    let what = match what.contains('`') {
        true => what.to_string(),
        false => format!("`{what}`"),
    };
    let dtype = dtype.map_err(|e| format!("{what} has an unsupported element type: {e}"))?;
    dtype
        .to_descriptor()
        .map_err(|e| match odd_float_size(&dtype) {
            Some(2) => format!(
                "{what} holds float16 (2-byte floats), which is not supported here; store float32"
            ),
            Some(n) => format!(
                "{what} holds {n}-byte floats, which are not supported here; store float32 or \
             float64"
            ),
            None => format!("{what} has an unsupported element type: {e}"),
        })
}

/// The size of a floating-point type the crate has no descriptor for (float16, long double),
/// which the library still converts to f32 on read; None for any other type.
fn odd_float_size(dtype: &hdf5::Datatype) -> Option<usize> {
    // SAFETY: a live datatype id, under the library lock.
    let class = hdf5::sync::sync(|| unsafe { hdf5_sys::h5t::H5Tget_class(dtype.id()) });
    (class == hdf5_sys::h5t::H5T_class_t::H5T_FLOAT && dtype.to_descriptor().is_err())
        .then(|| dtype.size())
}

fn is_numeric(desc: &TypeDescriptor) -> bool {
    matches!(
        desc,
        TypeDescriptor::Float(_) | TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_)
    )
}

fn is_integer(desc: &TypeDescriptor) -> bool {
    matches!(
        desc,
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_)
    )
}

/// One object of an HDF5 file, for `epicycle inspect`.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub path: String,
    /// "group", or the dataset's element type in plain words.
    pub kind: String,
    /// Dataset shape (empty for groups and scalars).
    pub shape: Vec<usize>,
    /// Attribute names.
    pub attributes: Vec<String>,
}

/// Every group and dataset of the file, depth first in name order (at most `limit`).
pub fn contents(path: &Path, limit: usize) -> Result<Vec<Entry>> {
    let file = open_unlocked(path)?;
    let mut out = Vec::new();
    fn walk(group: &Group, prefix: &str, out: &mut Vec<Entry>, limit: usize, path: &Path) {
        let mut names = group.member_names().unwrap_or_default();
        names.sort();
        for name in names {
            if out.len() >= limit {
                return;
            }
            let full = format!("{prefix}/{name}");
            if let Ok(g) = group.group(&name) {
                out.push(Entry {
                    path: full.clone(),
                    kind: "group".into(),
                    shape: Vec::new(),
                    attributes: g.attr_names().unwrap_or_default(),
                });
                walk(&g, &full, out, limit, path);
            } else if let Ok(d) = group.dataset(&name) {
                let kind = d
                    .dtype()
                    .and_then(|t| t.to_descriptor())
                    .map(|t| describe(&t).to_string())
                    .unwrap_or_else(|_| "unknown type".into());
                let kind = kind + &storage_notes(&d, path);
                out.push(Entry {
                    path: full,
                    kind,
                    shape: d.shape(),
                    attributes: d.attr_names().unwrap_or_default(),
                });
            } else if let Some((_, what)) = storage::unresolved_link(group, &name) {
                out.push(Entry {
                    path: full,
                    kind: what,
                    shape: Vec::new(),
                    attributes: Vec::new(),
                });
            }
        }
    }
    let root: &Group = &file;
    out.push(Entry {
        path: "/".into(),
        kind: "group".into(),
        shape: Vec::new(),
        attributes: root.attr_names().unwrap_or_default(),
    });
    walk(root, "", &mut out, limit, path);
    Ok(out)
}

/// What `inspect` should say of how a dataset is stored, beside its type: a virtual dataset
/// and its missing source files, unfiltered chunks stored at another size.
fn storage_notes(d: &Dataset, path: &Path) -> String {
    let mut notes = String::new();
    let sources = storage::virtual_sources(d, path, 0);
    if !sources.is_empty() {
        let missing: Vec<String> = sources
            .iter()
            .filter_map(|v| {
                let why = v.why.as_ref()?;
                let rows = match v.rows {
                    (a, b) if a == b => format!("row {a}"),
                    (a, b) => format!("rows {a}..={b}"),
                };
                Some(format!("source file `{}` ({rows}) {why}", v.file))
            })
            .collect();
        notes.push_str(&format!(
            " (virtual, {} source mapping{}",
            sources.len(),
            if sources.len() == 1 { "" } else { "s" }
        ));
        if !missing.is_empty() {
            notes.push_str(&format!(
                "; {}: those rows would read as fill and are not diagnosed",
                missing.join(", ")
            ));
        }
        notes.push(')');
    }
    if let Some(bytes) = storage::unfiltered_chunk_bytes(d) {
        if storage::chunk_sizes_disagree(d, bytes) {
            notes.push_str(&format!(
                " (damaged: some chunks are not stored at the {bytes} bytes of a chunk; the \
                 records in them are not read)"
            ));
        }
    }
    notes
}

/// Plain words for an element type, for error messages.
fn describe(desc: &TypeDescriptor) -> &'static str {
    use TypeDescriptor as T;
    match desc {
        T::Integer(_) | T::Unsigned(_) => "integers",
        T::Float(_) => "floats",
        T::Boolean => "booleans",
        T::Enum(_) => "enum values",
        T::Compound(_) => "compound records",
        T::FixedArray(..) | T::VarLenArray(_) => "arrays",
        T::FixedAscii(_) | T::FixedUnicode(_) | T::VarLenAscii | T::VarLenUnicode => "strings",
        T::Reference(_) => "references",
    }
}

/// Any numeric attribute (scalar or array) as f64 values, at least one; `expected` says what
/// it should hold, for the error when it holds nothing.
fn read_numeric_attr(
    attr: &Attribute,
    what: &str,
    expected: &str,
) -> std::result::Result<Vec<f64>, String> {
    let desc = descriptor(attr.dtype(), what)?;
    if !is_numeric(&desc) {
        return Err(format!(
            "{what} holds {}, expected numbers",
            describe(&desc)
        ));
    }
    value_count(attr, what, expected)?;
    let v = attr
        .read_raw::<f64>()
        .map_err(|e| format!("cannot read {what}: {e}"))?;
    match v.is_empty() {
        true => Err(format!("{what} is empty, expected {expected}")),
        false => Ok(v),
    }
}

/// How many values the attribute or dataset holds, refusing none. The crate counts a null
/// dataspace (h5py's `Empty`) as one value, of rank 0 like a scalar; the library reads none.
fn value_count(
    c: &hdf5::Container,
    what: &str,
    expected: &str,
) -> std::result::Result<usize, String> {
    let space = c
        .space()
        .map_err(|e| format!("cannot read the shape of {what}: {e}"))?;
    match space.size() {
        0 => Err(format!("{what} is empty, expected {expected}")),
        n => Ok(n),
    }
}

/// The only value of `values`, as read: none is said to be empty.
fn one<T: Copy>(values: &[T], what: &str, expected: &str) -> std::result::Result<T, String> {
    match values {
        [v] => Ok(*v),
        [] => Err(format!("{what} is empty, expected {expected}")),
        _ => Err(format!(
            "{what} has {} values, expected {expected}",
            values.len()
        )),
    }
}

/// A positive integer attribute that fits in u32, of any integer type.
fn read_count(group: &Group, gpath: &str, name: &str) -> std::result::Result<u32, String> {
    let what = format!("attribute `{name}` of `{gpath}`");
    let attr = open_attr(group, name)?.ok_or_else(|| format!("{what} is missing"))?;
    let desc = descriptor(attr.dtype(), &what)?;
    let float = matches!(desc, TypeDescriptor::Float(_));
    if !is_integer(&desc) && !float {
        return Err(format!(
            "{what} holds {}, expected an integer",
            describe(&desc)
        ));
    }
    let expected = "one integer";
    let size = value_count(&attr, &what, expected)?;
    if size != 1 {
        return Err(format!("{what} has {size} values, expected {expected}"));
    }
    let read = |e| format!("cannot read {what}: {e}");
    // A whole number stored as a float (100.0, as MATLAB and numpy float arrays write it).
    let values: Vec<i128> = if float {
        let v = attr.read_raw::<f64>().map_err(read)?;
        let v = one(&v, &what, expected)?;
        if !(v.is_finite() && v.fract() == 0.0 && v.abs() < 1e15) {
            return Err(format!("{what} is {v}, expected an integer"));
        }
        vec![v as i128]
    } else if matches!(desc, TypeDescriptor::Unsigned(_)) {
        let v = attr.read_raw::<u64>().map_err(read)?;
        v.into_iter().map(i128::from).collect()
    } else {
        let v = attr.read_raw::<i64>().map_err(read)?;
        v.into_iter().map(i128::from).collect()
    };
    let value = one(&values, &what, expected)?;
    if value <= 0 {
        return Err(format!("{what} is {value}, expected a positive integer"));
    }
    u32::try_from(value).map_err(|_| format!("{what} is {value}, too large (at most {})", u32::MAX))
}

/// An enum dataset's values as their members' names (a value no member has, in decimal).
fn read_enum_names(
    ds: &Dataset,
    desc: &TypeDescriptor,
    e: &hdf5::types::EnumType,
) -> hdf5::Result<Vec<String>> {
    use hdf5_sys::{h5d::H5Dread, h5p::H5P_DEFAULT, h5s::H5S_ALL};
    let size = e.size as usize;
    let memory_type = hdf5::Datatype::from_descriptor(desc)?;
    let mut bytes = vec![0u8; ds.size() * size];
    // SAFETY: `bytes` holds every element of the dataset at the memory type's size; the ids
    // live until the call returns.
    let status = hdf5::sync::sync(|| unsafe {
        H5Dread(
            ds.id(),
            memory_type.id(),
            H5S_ALL,
            H5S_ALL,
            H5P_DEFAULT,
            bytes.as_mut_ptr().cast(),
        )
    });
    hdf5::h5check(status)?;
    Ok(bytes
        .chunks_exact(size.max(1))
        .map(|b| {
            // Members' values are stored as this machine's integers of `size` bytes.
            let mut v = [0u8; 8];
            v[..size].copy_from_slice(b);
            let raw = u64::from_ne_bytes(v);
            match e.members.iter().find(|m| m.value == raw) {
                Some(m) => m.name.clone(),
                None if e.signed => {
                    let shift = 64 - 8 * size as u32;
                    (((raw << shift) as i64) >> shift).to_string()
                }
                None => raw.to_string(),
            }
        })
        .collect())
}

/// A 1-D string dataset: variable-length (as h5py writes) or fixed-length, ASCII or UTF-8;
/// integers are read as their decimal text, enum values as their names.
fn read_strings(ds: &Dataset, name: &str) -> std::result::Result<Vec<String>, String> {
    let desc = descriptor(ds.dtype(), name)?;
    let rd = |e: hdf5::Error| format!("cannot read `{name}`: {e}");
    macro_rules! fixed {
        ($ty:ident, $n:expr, $($cap:literal),+) => {{
            $(
                if $n <= $cap {
                    return Ok(ds
                        .read_raw::<$ty<$cap>>()
                        .map_err(rd)?
                        .iter()
                        .map(|s| text(s.as_bytes()))
                        .collect());
                }
            )+
            Err(format!(
                "`{name}` holds fixed-length strings of {} bytes, longer than the 4096 supported",
                $n
            ))
        }};
    }
    match desc {
        TypeDescriptor::VarLenUnicode => Ok(ds
            .read_raw::<VarLenUnicode>()
            .map_err(rd)?
            .iter()
            .map(|s| text(s.as_bytes()))
            .collect()),
        TypeDescriptor::VarLenAscii => Ok(ds
            .read_raw::<VarLenAscii>()
            .map_err(rd)?
            .iter()
            .map(|s| text(s.as_bytes()))
            .collect()),
        TypeDescriptor::FixedAscii(n) => fixed!(FixedAscii, n, 16, 64, 256, 4096),
        TypeDescriptor::FixedUnicode(n) => fixed!(FixedUnicode, n, 16, 64, 256, 4096),
        // Integer ids and labels (as h5py writes `np.arange`) in decimal.
        TypeDescriptor::Integer(_) => Ok(ds
            .read_raw::<i64>()
            .map_err(rd)?
            .iter()
            .map(i64::to_string)
            .collect()),
        TypeDescriptor::Unsigned(_) => Ok(ds
            .read_raw::<u64>()
            .map_err(rd)?
            .iter()
            .map(u64::to_string)
            .collect()),
        TypeDescriptor::Enum(ref e) => read_enum_names(ds, &desc, e).map_err(rd),
        other => Err(format!(
            "`{name}` holds {}, expected strings",
            describe(&other)
        )),
    }
}
