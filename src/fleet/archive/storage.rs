//! What the library would not say about how a signal is stored, checked before any read: an
//! unfiltered chunk stored at another size than a chunk's bytes (the library reads past what
//! it stored, into memory never written, or crashes), the source files of a virtual dataset
//! (a missing one reads as the fill value, without any error).

use std::ffi::{c_char, CStr};
use std::path::{Path, PathBuf};

use hdf5::Dataset;

/// Bytes of one chunk of `signal` when it is chunked and unfiltered, so that every stored
/// chunk must hold exactly that many; None for a filtered signal (a compressed chunk is
/// rightly smaller) and any other layout.
pub(super) fn unfiltered_chunk_bytes(signal: &Dataset) -> Option<u64> {
    if signal.layout() != hdf5::dataset::Layout::Chunked {
        return None;
    }
    let dcpl = signal.dcpl().ok()?;
    // SAFETY: a live property list id, under the library lock.
    let n = hdf5::sync::sync(|| unsafe { hdf5_sys::h5p::H5Pget_nfilters(dcpl.id()) });
    if n != 0 {
        return None;
    }
    let chunk = signal.chunk()?;
    let size = signal.dtype().ok()?.size() as u64;
    chunk
        .iter()
        .try_fold(size, |bytes, &c| bytes.checked_mul(c as u64))
}

/// True when the chunks the file stores of an unfiltered `signal` do not add up to whole
/// chunks: one (or more) is stored shorter or longer than `chunk_bytes`, and each must be
/// looked up before it is read.
pub(super) fn chunk_sizes_disagree(signal: &Dataset, chunk_bytes: u64) -> bool {
    let Some(written) = signal.num_chunks() else {
        return false;
    };
    (written as u128) * (chunk_bytes as u128) != signal.storage_size() as u128
}

/// Why a stored chunk of `size` bytes, where `chunk_bytes` are due, is not read.
pub(super) fn short_chunk(
    row: usize,
    sample: Option<usize>,
    size: u64,
    chunk_bytes: u64,
) -> String {
    let at = match sample {
        Some(s) => format!("chunk at row {row}, sample {s}"),
        None => format!("chunk at row {row}"),
    };
    format!(
        "{at} stores {size} of {chunk_bytes} bytes (damaged, or written short by its writer); \
         not read, as the library would read memory the file never filled"
    )
}

/// One mapping of a virtual dataset: which rows of it come from which source.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct VirtualSource {
    /// The source file as the mapping names it ("." for the virtual dataset's own file).
    pub(crate) file: String,
    pub(crate) dataset: String,
    /// The first and last (inclusive) index along `axis` of the virtual dataset it fills.
    pub(crate) rows: (usize, usize),
    /// Why its data cannot be read (the source file is missing or cannot be opened), or None.
    pub(crate) missing: Option<String>,
    /// The same, short: "is missing", "cannot be opened (...)", for `inspect`'s listing.
    pub(crate) why: Option<String>,
}

/// The mappings of a virtual `ds` (of the file at `path`), their extent along `axis`, each with
/// whether its source file exists; empty for any other layout. Names with printf-style
/// patterns (`%b`) are not checked.
pub(crate) fn virtual_sources(ds: &Dataset, path: &Path, axis: usize) -> Vec<VirtualSource> {
    if ds.layout() != hdf5::dataset::Layout::Virtual {
        return Vec::new();
    }
    let Ok(dcpl) = ds.dcpl() else {
        return Vec::new();
    };
    let id = dcpl.id();
    let mut count = 0usize;
    // SAFETY: a live dcpl id and an out-pointer to a local, under the library lock.
    let rc = hdf5::sync::sync(|| unsafe { hdf5_sys::h5p::H5Pget_virtual_count(id, &mut count) });
    if rc < 0 {
        return Vec::new();
    }
    let rank = ds.ndim();
    let folder = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut out = Vec::with_capacity(count);
    // Each source file and dataset is tried once, however many mappings name it.
    let mut opened: std::collections::HashMap<(String, String), Option<String>> =
        std::collections::HashMap::new();
    for i in 0..count {
        let name = |get: unsafe extern "C" fn(i64, usize, *mut c_char, usize) -> isize| {
            hdf5::sync::sync(|| {
                // SAFETY: the first call asks for the length; the second fills a buffer of
                // that length plus the terminator.
                let len = unsafe { get(id, i, std::ptr::null_mut(), 0) };
                if len < 0 {
                    return None;
                }
                let mut buf = vec![0 as c_char; len as usize + 1];
                let got = unsafe { get(id, i, buf.as_mut_ptr(), buf.len()) };
                (got >= 0).then(|| {
                    // SAFETY: the library wrote a NUL-terminated string into `buf`.
                    unsafe { CStr::from_ptr(buf.as_ptr()) }
                        .to_string_lossy()
                        .into_owned()
                })
            })
        };
        let (Some(file), Some(dataset)) = (
            name(hdf5_sys::h5p::H5Pget_virtual_filename),
            name(hdf5_sys::h5p::H5Pget_virtual_dsetname),
        ) else {
            continue;
        };
        let Some(rows) = virtual_rows(id, i, rank, axis) else {
            continue;
        };
        let checkable = file != "." && !file.contains('%');
        let why = if checkable {
            opened
                .entry((file.clone(), dataset.clone()))
                .or_insert_with(|| source_unreadable(&file, &dataset, &folder))
                .clone()
        } else {
            None
        };
        let missing = why.as_ref().map(|why| {
            format!(
                "its source file `{file}` (of virtual dataset `{}`) {why}, so the library would \
                 read it as the fill value",
                ds.name()
            )
        });
        out.push(VirtualSource {
            file,
            dataset,
            rows,
            missing,
            why,
        });
    }
    out
}

/// The bounds along `axis` of mapping `i`'s selection in the virtual dataset.
fn virtual_rows(dcpl: i64, i: usize, rank: usize, axis: usize) -> Option<(usize, usize)> {
    if axis >= rank {
        return None;
    }
    hdf5::sync::sync(|| {
        // SAFETY: a live dcpl id; the space id returned is closed below; the bound arrays
        // have the dataset's rank.
        unsafe {
            let space = hdf5_sys::h5p::H5Pget_virtual_vspace(dcpl, i);
            if space < 0 {
                return None;
            }
            let (mut lo, mut hi) = (vec![0u64; rank], vec![0u64; rank]);
            let rc = hdf5_sys::h5s::H5Sget_select_bounds(space, lo.as_mut_ptr(), hi.as_mut_ptr());
            hdf5_sys::h5s::H5Sclose(space);
            (rc >= 0).then(|| (lo[axis] as usize, hi[axis] as usize))
        }
    })
}

/// Why the library could not read source dataset `dataset` of file `name` (it would read the
/// fill value without a word): missing, not openable (another process holding it locked, no
/// permission, not HDF5), or without that dataset. None when it can be read.
fn source_unreadable(name: &str, dataset: &str, folder: &Path) -> Option<String> {
    let Some(found) = find_source(name, folder) else {
        return Some("is missing".into());
    };
    match hdf5::File::open(&found) {
        Err(e) => Some(format!("cannot be opened ({e})")),
        Ok(f) if f.dataset(dataset).is_err() => Some(format!("holds no dataset `{dataset}`")),
        Ok(_) => None,
    }
}

/// Where the library would find a source file named `name`: under `HDF5_VDS_PREFIX`, relative
/// to the virtual dataset's folder, or as given (absolute, or relative to the working
/// directory).
fn find_source(name: &str, folder: &Path) -> Option<PathBuf> {
    let given = PathBuf::from(name);
    if given.is_absolute() {
        return given.is_file().then_some(given);
    }
    let prefix = std::env::var_os("HDF5_VDS_PREFIX").map(|p| PathBuf::from(p).join(&given));
    prefix
        .into_iter()
        .chain([folder.join(&given), given])
        .find(|p| p.is_file())
}

/// An error naming each filter of `signal`'s pipeline that this process cannot apply: the
/// library would fail every read of it with its own words, naming no filter id nor plugin.
pub(super) fn unavailable_filters(signal: &Dataset, sig_path: &str) -> Result<(), String> {
    let Ok(dcpl) = signal.dcpl() else {
        return Ok(());
    };
    let id = dcpl.id();
    // SAFETY: a live property list id, under the library lock.
    let n = hdf5::sync::sync(|| unsafe { hdf5_sys::h5p::H5Pget_nfilters(id) });
    for i in 0..n.max(0) as u32 {
        let mut name = [0 as c_char; 256];
        let (mut flags, mut n_values, mut config) = (0u32, 0usize, 0u32);
        // SAFETY: no client data asked for (0 values), a name buffer of its stated length.
        let filter = hdf5::sync::sync(|| unsafe {
            hdf5_sys::h5p::H5Pget_filter2(
                id,
                i,
                &mut flags,
                &mut n_values,
                std::ptr::null_mut(),
                name.len(),
                name.as_mut_ptr(),
                &mut config,
            )
        });
        if filter < 0 {
            continue;
        }
        // SAFETY: a live filter id; the call may load a plugin, as a read would.
        let available = hdf5::sync::sync(|| unsafe { hdf5_sys::h5z::H5Zfilter_avail(filter) });
        // An optional filter the writer lacked too is skipped, chunk by chunk (the chunk's
        // mask says so): the first stored chunk tells whether reads need it.
        if available > 0 || !first_chunk_needs(signal, i) {
            continue;
        }
        name[name.len() - 1] = 0;
        // SAFETY: NUL-terminated just above.
        let name = unsafe { CStr::from_ptr(name.as_ptr()) }.to_string_lossy();
        let named = match name.trim() {
            "" => String::new(),
            n => format!(" ('{n}')"),
        };
        let plugin_path = match std::env::var_os("HDF5_PLUGIN_PATH") {
            Some(p) => format!("HDF5_PLUGIN_PATH is {}", Path::new(&p).display()),
            None => "HDF5_PLUGIN_PATH is not set".to_string(),
        };
        return Err(format!(
            "`{sig_path}` is compressed with HDF5 filter {filter}{named}, which is not \
             available: install its HDF5 plugin, or set HDF5_PLUGIN_PATH to the folder that \
             holds it ({plugin_path})"
        ));
    }
    Ok(())
}

/// Whether the first chunk the file stores of `signal` was written through filter `index` of
/// its pipeline (false when it stores none, or skipped that filter).
fn first_chunk_needs(signal: &Dataset, index: u32) -> bool {
    let (mut mask, mut addr, mut size) = (0u32, 0u64, 0u64);
    let mut offset = vec![0u64; signal.ndim().max(1)];
    let Ok(space) = signal.space() else {
        return false;
    };
    // SAFETY: live dataset and dataspace ids, an offset of the dataset's rank, out-pointers
    // to locals.
    let rc = hdf5::sync::sync(|| unsafe {
        hdf5_sys::h5d::H5Dget_chunk_info(
            signal.id(),
            space.id(),
            0,
            offset.as_mut_ptr(),
            &mut mask,
            &mut addr,
            &mut size,
        )
    });
    rc >= 0 && addr != hdf5_sys::h5::HADDR_UNDEF && mask & (1 << index) == 0
}

/// An error naming the first external raw-data file of `signal` that does not exist: the
/// library would say only "unable to open external raw data file" on every read.
pub(super) fn missing_external_file(
    signal: &Dataset,
    sig_path: &str,
    path: &Path,
) -> Result<(), String> {
    let Ok(dcpl) = signal.dcpl() else {
        return Ok(());
    };
    let folder = path.parent().map(Path::to_path_buf).unwrap_or_default();
    for external in dcpl.external() {
        let name = PathBuf::from(&external.name);
        let prefix = std::env::var_os("HDF5_EXTFILE_PREFIX").map(|p| PathBuf::from(p).join(&name));
        let found = prefix
            .into_iter()
            .chain([name.clone(), folder.join(&name)])
            .any(|p| p.is_file());
        if !found {
            return Err(format!(
                "`{sig_path}` keeps its samples in the external raw-data file `{}`, which does \
                 not exist",
                external.name
            ));
        }
    }
    Ok(())
}

/// The soft or external link on the way to `path` (from `loc`) that does not resolve (its
/// target is missing, or the links loop), as (the link, what it is): "a soft link to `/x`,
/// which does not resolve". None when every link on the way resolves, or the path is absent.
pub(crate) fn unresolved_link(loc: &hdf5::Group, path: &str) -> Option<(String, String)> {
    use hdf5_sys::h5l::H5L_type_t;
    use hdf5_sys::h5p::H5P_DEFAULT;
    let absolute = path.starts_with('/');
    let mut prefix = String::new();
    for part in path.split('/').filter(|p| !p.is_empty()) {
        if absolute || !prefix.is_empty() {
            prefix.push('/');
        }
        prefix.push_str(part);
        let c = std::ffi::CString::new(prefix.as_str()).ok()?;
        let id = loc.id();
        #[allow(deprecated)]
        let info = hdf5::sync::sync(|| {
            // SAFETY: a live location id, a NUL-terminated name, an out-struct of ours.
            unsafe {
                if hdf5_sys::h5l::H5Lexists(id, c.as_ptr(), H5P_DEFAULT) <= 0 {
                    return None;
                }
                let mut info = hdf5_sys::h5l::H5L_info1_t::default();
                (hdf5_sys::h5l::H5Lget_info1(id, c.as_ptr(), &mut info, H5P_DEFAULT) >= 0)
                    .then_some(info)
            }
        })?;
        let soft = info.type_ == H5L_type_t::H5L_TYPE_SOFT;
        let external = info.type_ == H5L_type_t::H5L_TYPE_EXTERNAL;
        // SAFETY: as above.
        let resolves = hdf5::sync::sync(|| unsafe {
            hdf5_sys::h5o::H5Oexists_by_name(id, c.as_ptr(), H5P_DEFAULT) > 0
        });
        if resolves {
            continue;
        }
        if !(soft || external) {
            return None;
        }
        let mut info = info;
        // SAFETY: the union holds the value's size for soft and external links.
        let size = unsafe { *info.u.val_size() };
        let mut value = vec![0u8; size + 1];
        // SAFETY: a buffer of the value's size (plus a NUL).
        let rc = hdf5::sync::sync(|| unsafe {
            hdf5_sys::h5l::H5Lget_val(id, c.as_ptr(), value.as_mut_ptr().cast(), size, H5P_DEFAULT)
        });
        let target = if rc < 0 {
            "an unreadable target".to_string()
        } else if soft {
            let end = value.iter().position(|&b| b == 0).unwrap_or(size);
            format!("`{}`", String::from_utf8_lossy(&value[..end]))
        } else {
            let (mut flags, mut file, mut object) = (0u32, std::ptr::null(), std::ptr::null());
            // SAFETY: the link's value as the library gave it; the out-pointers point into it.
            let rc = unsafe {
                hdf5_sys::h5l::H5Lunpack_elink_val(
                    value.as_ptr().cast(),
                    size,
                    &mut flags,
                    &mut file,
                    &mut object,
                )
            };
            if rc < 0 || file.is_null() || object.is_null() {
                "an unreadable target".to_string()
            } else {
                // SAFETY: NUL-terminated strings inside `value`.
                let (file, object) = unsafe {
                    (
                        CStr::from_ptr(file).to_string_lossy(),
                        CStr::from_ptr(object).to_string_lossy(),
                    )
                };
                format!("`{file}:{object}`")
            }
        };
        let kind = if soft { "a soft" } else { "an external" };
        return Some((
            prefix,
            format!(
                "{kind} link to {target}, which does not resolve (its target is missing, or \
                 the links loop)"
            ),
        ));
    }
    None
}
