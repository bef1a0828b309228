//! Reads PyTorch `.pth` checkpoints written by `torch.save(dict_or_state_dict, path)` without
//! Python: the zip format of torch ≥ 1.6 (`<root>/data.pkl` + `<root>/data/<key>` storages) and
//! the legacy non-zip format of older torch (a sequence of pickles followed by raw storages),
//! which is how monodepth2's released checkpoints were saved.
//!
//! The top-level object must be a dict; its tensor values are materialised as contiguous
//! [`RawTensor`]s and everything else (e.g. `height`, `width`, `use_stereo` in monodepth2's
//! `encoder.pth`) is kept as a pickle [`Value`].

pub mod pickle;

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use std::rc::Rc;

pub use pickle::{PickleError, StorageRef, TensorRef, Value};

use crate::raw::{gather_strided, RawTensor};

/// One top-level entry of a checkpoint dict.
#[derive(Debug, Clone, PartialEq)]
pub enum PthEntry {
    /// A tensor, materialised.
    Tensor(RawTensor),
    /// Any other value.
    Other(Value),
}

/// The top-level dict of a `.pth` file, in its stored order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PthFile {
    /// `(key, value)` pairs.
    pub entries: Vec<(String, PthEntry)>,
}

impl PthFile {
    /// The tensor entries.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &RawTensor)> {
        self.entries.iter().filter_map(|(k, e)| match e {
            PthEntry::Tensor(t) => Some((k.as_str(), t)),
            PthEntry::Other(_) => None,
        })
    }

    /// The non-tensor entries.
    pub fn others(&self) -> impl Iterator<Item = (&str, &Value)> {
        self.entries.iter().filter_map(|(k, e)| match e {
            PthEntry::Other(v) => Some((k.as_str(), v)),
            PthEntry::Tensor(_) => None,
        })
    }

    /// The entry named `key`.
    pub fn get(&self, key: &str) -> Option<&PthEntry> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, e)| e)
    }
}

/// What went wrong while reading a `.pth` file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PthError {
    /// The file could not be read.
    #[error("reading the file")]
    Io(#[from] std::io::Error),
    /// Neither a zip archive nor a legacy torch pickle stream.
    #[error("not a PyTorch checkpoint (no zip header and no legacy torch magic number)")]
    NotPth,
    /// The zip container is broken or uses a compression method we do not read.
    #[error("zip container: {0}")]
    Zip(#[from] zip::result::ZipError),
    /// The archive has no `*/data.pkl` record.
    #[error("zip archive has no `<root>/data.pkl` record")]
    NoDataPkl,
    /// The archive says its storages are big-endian.
    #[error("big-endian checkpoints are not supported")]
    BigEndian,
    /// The pickle stream is malformed or uses something unsupported.
    #[error("pickle `{record}`")]
    Pickle {
        /// Which pickle (e.g. `data.pkl`, `legacy storage keys`).
        record: String,
        /// The error.
        #[source]
        source: PickleError,
    },
    /// The legacy header is not what torch writes.
    #[error("legacy torch header: {0}")]
    LegacyHeader(String),
    /// The top-level object is not a dict with string keys.
    #[error("top-level object is {0}, expected a dict with string keys")]
    NotADict(String),
    /// A tensor refers to a storage record that is absent.
    #[error("tensor `{tensor}` refers to storage `{key}`, which the file does not contain")]
    MissingStorage {
        /// Tensor key.
        tensor: String,
        /// Storage key.
        key: String,
    },
    /// A tensor's view reaches outside its storage.
    #[error("tensor `{tensor}` (shape {shape:?}, stride {stride:?}, offset {offset}) reaches outside its storage of {storage_bytes} B")]
    ViewOutOfBounds {
        /// Tensor key.
        tensor: String,
        /// Shape.
        shape: Vec<usize>,
        /// Stride.
        stride: Vec<usize>,
        /// Offset in elements.
        offset: usize,
        /// Storage size.
        storage_bytes: usize,
    },
}

/// Reads a `.pth` file.
pub fn read_pth(path: &Path) -> Result<PthFile, PthError> {
    let bytes = std::fs::read(path)?;
    read_pth_bytes(&bytes)
}

/// Reads a `.pth` file already in memory.
pub fn read_pth_bytes(bytes: &[u8]) -> Result<PthFile, PthError> {
    if bytes.starts_with(b"PK\x03\x04") {
        read_zip(bytes)
    } else if bytes.starts_with(&[0x80]) {
        read_legacy(bytes)
    } else {
        Err(PthError::NotPth)
    }
}

/// The bytes of record `name`, or `None` when the archive has no such record.
fn zip_record<R: Read + std::io::Seek>(
    archive: &mut zip::ZipArchive<R>,
    name: &str,
) -> Result<Option<Vec<u8>>, PthError> {
    match archive.by_name(name) {
        Ok(mut f) => {
            let mut buf = Vec::with_capacity(usize::try_from(f.size()).unwrap_or(0));
            f.read_to_end(&mut buf)?;
            Ok(Some(buf))
        }
        Err(zip::result::ZipError::FileNotFound) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

fn read_zip(bytes: &[u8]) -> Result<PthFile, PthError> {
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes))?;
    // The root folder is named after the file stem at save time, so find it from data.pkl.
    let pkl_name = archive
        .file_names()
        .filter(|n| *n == "data.pkl" || n.ends_with("/data.pkl"))
        .min_by_key(|n| n.len())
        .map(str::to_owned)
        .ok_or(PthError::NoDataPkl)?;
    let root = &pkl_name[..pkl_name.len() - "data.pkl".len()];
    if let Some(order) = zip_record(&mut archive, &format!("{root}byteorder"))? {
        if order.trim_ascii() == b"big" {
            return Err(PthError::BigEndian);
        }
    }
    let pkl = zip_record(&mut archive, &pkl_name)?.ok_or(PthError::NoDataPkl)?;
    let (value, _) = pickle::read(&pkl).map_err(|source| PthError::Pickle {
        record: pkl_name.clone(),
        source,
    })?;
    let mut storages: HashMap<String, Rc<Vec<u8>>> = HashMap::new();
    materialise(value, |key| {
        if let Some(s) = storages.get(key) {
            return Ok(Some(Rc::clone(s)));
        }
        let data = zip_record(&mut archive, &format!("{root}data/{key}"))?.map(Rc::new);
        if let Some(d) = &data {
            storages.insert(key.to_owned(), Rc::clone(d));
        }
        Ok(data)
    })
}

/// torch's legacy magic number 0x1950a86a20f9469cfc6c, as pickle LONG1 little-endian bytes.
const LEGACY_MAGIC: [u8; 10] = [0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19];
const LEGACY_PROTOCOL: i64 = 1001;

fn read_legacy(bytes: &[u8]) -> Result<PthFile, PthError> {
    let mut pos = 0;
    let mut next = |record: &str| -> Result<Value, PthError> {
        let (v, used) = pickle::read(&bytes[pos..]).map_err(|source| PthError::Pickle {
            record: record.to_owned(),
            source,
        })?;
        pos += used;
        Ok(v)
    };
    match next("legacy magic number") {
        Ok(Value::BigInt(b)) if b == LEGACY_MAGIC => {}
        Ok(_) | Err(PthError::Pickle { .. }) => return Err(PthError::NotPth),
        Err(e) => return Err(e),
    }
    match next("legacy protocol version")? {
        Value::Int(LEGACY_PROTOCOL) => {}
        other => {
            return Err(PthError::LegacyHeader(format!(
                "protocol version {other:?}, expected {LEGACY_PROTOCOL}"
            )))
        }
    }
    if let Value::Dict(info) = next("legacy sys_info")? {
        let little = info
            .iter()
            .find(|(k, _)| k.as_str() == Some("little_endian"))
            .map(|(_, v)| v);
        if little == Some(&Value::Bool(false)) {
            return Err(PthError::BigEndian);
        }
    }
    let value = next("legacy data")?;
    let keys = match next("legacy storage keys")? {
        Value::List(keys) => keys
            .into_iter()
            .map(|k| match k {
                Value::Str(s) => Ok(s),
                other => Err(PthError::LegacyHeader(format!("storage key {other:?}"))),
            })
            .collect::<Result<Vec<_>, _>>()?,
        other => {
            return Err(PthError::LegacyHeader(format!(
                "storage key list is {other:?}"
            )))
        }
    };
    // The element size of each storage comes from the storage records in the data pickle.
    let mut elem_bytes: HashMap<String, usize> = HashMap::new();
    collect_storages(&value, &mut |s: &StorageRef| {
        elem_bytes.insert(s.key.clone(), s.dtype.size_bytes());
    });
    let mut storages: HashMap<String, Rc<Vec<u8>>> = HashMap::new();
    for key in keys {
        let head = bytes
            .get(pos..pos + 8)
            .ok_or_else(|| PthError::LegacyHeader(format!("storage `{key}` is truncated")))?;
        let numel = u64::from_le_bytes(head.try_into().unwrap_or([0; 8])) as usize;
        pos += 8;
        let elem = *elem_bytes.get(&key).ok_or_else(|| {
            PthError::LegacyHeader(format!("storage `{key}` is not used by any tensor"))
        })?;
        let n = numel
            .checked_mul(elem)
            .filter(|n| pos + n <= bytes.len())
            .ok_or_else(|| PthError::LegacyHeader(format!("storage `{key}` is truncated")))?;
        storages.insert(key, Rc::new(bytes[pos..pos + n].to_vec()));
        pos += n;
    }
    materialise(value, |key| Ok(storages.get(key).map(Rc::clone)))
}

fn collect_storages(v: &Value, f: &mut impl FnMut(&StorageRef)) {
    match v {
        Value::Storage(s) => f(s),
        Value::Tensor(t) => f(&t.storage),
        Value::Tuple(items) | Value::List(items) => {
            items.iter().for_each(|i| collect_storages(i, f))
        }
        Value::Dict(kv) => kv.iter().for_each(|(k, v)| {
            collect_storages(k, f);
            collect_storages(v, f);
        }),
        Value::Object { args, state, .. } => {
            args.iter().for_each(|i| collect_storages(i, f));
            if let Some(s) = state {
                collect_storages(s, f);
            }
        }
        _ => {}
    }
}

fn materialise(
    value: Value,
    mut storage: impl FnMut(&str) -> Result<Option<Rc<Vec<u8>>>, PthError>,
) -> Result<PthFile, PthError> {
    let entries = match value {
        Value::Dict(kv) => kv,
        other => return Err(PthError::NotADict(describe(&other))),
    };
    let mut out = Vec::with_capacity(entries.len());
    for (k, v) in entries {
        let key = match k {
            Value::Str(s) => s,
            other => return Err(PthError::NotADict(format!("a dict with key {other:?}"))),
        };
        let entry = match v {
            Value::Tensor(t) => {
                let data = storage(&t.storage.key)?.ok_or_else(|| PthError::MissingStorage {
                    tensor: key.clone(),
                    key: t.storage.key.clone(),
                })?;
                let elem = t.storage.dtype.size_bytes();
                // A legacy storage view starts `view offset` elements into its root storage.
                let base = t.storage.view.as_ref().map_or(0, |(_, off, _)| *off);
                let gathered = gather_strided(&data, elem, base + t.offset, &t.shape, &t.stride)
                    .ok_or_else(|| PthError::ViewOutOfBounds {
                        tensor: key.clone(),
                        shape: t.shape.clone(),
                        stride: t.stride.clone(),
                        offset: t.offset,
                        storage_bytes: data.len(),
                    })?;
                PthEntry::Tensor(RawTensor {
                    dtype: t.storage.dtype,
                    shape: t.shape,
                    data: gathered,
                })
            }
            other => PthEntry::Other(other),
        };
        out.push((key, entry));
    }
    Ok(PthFile { entries: out })
}

fn describe(v: &Value) -> String {
    match v {
        Value::Object { callable, .. } => format!("an object built by {callable:?}"),
        Value::List(_) => "a list".into(),
        Value::Tuple(_) => "a tuple".into(),
        Value::Tensor(_) => "a single tensor".into(),
        other => format!("{other:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_files_that_are_not_checkpoints() {
        assert!(matches!(read_pth_bytes(b"hello"), Err(PthError::NotPth)));
        assert!(matches!(
            read_pth_bytes(b"\x80\x02K\x01."),
            Err(PthError::NotPth)
        ));
        assert!(matches!(
            read_pth_bytes(b"PK\x03\x04junk"),
            Err(PthError::Zip(_))
        ));
    }

    #[test]
    fn legacy_stream_round_trip() {
        // magic, protocol, sys_info, {'a': tensor(storage '7', f32, numel 2)[1:2]}, ['7'], storage.
        let mut b = vec![0x80, 2, 0x8a, 10];
        b.extend(LEGACY_MAGIC);
        b.push(b'.');
        b.extend(b"\x80\x02M\xe9\x03.");
        b.extend(b"\x80\x02}.");
        b.extend(b"\x80\x02}X\x01\x00\x00\x00actorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagectorch\nFloatStorage\nX\x01\x00\x00\x007X\x03\x00\x00\x00cpuK\x02NtQK\x01K\x01\x85K\x01\x85\x89}tRs.");
        b.extend(b"\x80\x02]X\x01\x00\x00\x007a.");
        b.extend(2u64.to_le_bytes());
        b.extend(1.0f32.to_le_bytes());
        b.extend(2.5f32.to_le_bytes());
        let f = read_pth_bytes(&b).unwrap();
        let (k, t) = f.tensors().next().unwrap();
        assert_eq!(k, "a");
        assert_eq!(t.shape, vec![1]);
        assert_eq!(t.to_f64_vec(), vec![2.5]);
        // Cut inside the storage: a clear error, not a panic.
        let cut = &b[..b.len() - 3];
        assert!(matches!(
            read_pth_bytes(cut),
            Err(PthError::LegacyHeader(_))
        ));
    }
}
