//! Test helpers shared by the fusiondepth crates: locating `../shared/fixtures`, reading the
//! fixtures' safetensors and `.npy` files, rebuilding COO arrays and comparing with tolerances.
//!
//! Fixture tests call [`fixture_dir`]; it returns `None` (after printing why) when the shared
//! folder is absent so a plain clone still passes, but panics under `CI=true`, where skipping
//! would hide a broken parity check.
#![warn(missing_docs)]

pub mod bench;
pub mod ranks;
pub mod spread;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The workspace root (two levels above this crate's manifest).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
}

/// The shared folder: `$FUSIONDEPTH_SHARED` if set, else `<workspace>/../shared`.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("FUSIONDEPTH_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("../shared"));
    dir.is_dir().then_some(dir)
}

/// `shared/fixtures/<name>` when present. When absent: `None` with a skip message, or a panic
/// when the `CI` environment variable is set.
pub fn fixture_dir(name: &str) -> Option<PathBuf> {
    let found = shared_dir()
        .map(|s| s.join("fixtures").join(name))
        .filter(|d| d.is_dir());
    if found.is_none() {
        let msg = format!(
            "fixture folder `shared/fixtures/{name}` not found (set FUSIONDEPTH_SHARED to the shared folder)"
        );
        if std::env::var_os("CI").is_some() {
            panic!("{msg}; CI must run the parity tests");
        }
        eprintln!("SKIPPED: {msg}");
    }
    found
}

/// A tensor read from a fixture file, widened to `f64` (exact for f16/f32/i32/u8/bool).
#[derive(Debug, Clone)]
pub struct Array {
    /// Shape, outermost first.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f64>,
}

impl Array {
    /// Values narrowed to `f32` (exact when the source was f32/f16).
    pub fn f32(&self) -> Vec<f32> {
        self.data.iter().map(|&v| v as f32).collect()
    }

    /// Values as `i64` (for index arrays).
    pub fn i64(&self) -> Vec<i64> {
        self.data.iter().map(|&v| v as i64).collect()
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True when there are no elements.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// All tensors of a safetensors file, by name.
pub fn read_safetensors(path: &Path) -> HashMap<String, Array> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        use safetensors::Dtype;
        let data: Vec<f64> = match view.dtype() {
            Dtype::F16 => raw
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f64())
                .collect(),
            Dtype::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            Dtype::F64 => raw
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            Dtype::I32 => raw
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            Dtype::I64 => raw
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")) as f64)
                .collect(),
            Dtype::U8 | Dtype::BOOL => raw.iter().map(|&b| b as f64).collect(),
            other => panic!(
                "{}: tensor {name}: unsupported dtype {other:?}",
                path.display()
            ),
        };
        out.insert(
            name.to_string(),
            Array {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    out
}

/// Reads a `.npy` file (f32, f64, i32, i64, u8 or bool) widened to `f64`.
pub fn read_npy(path: &Path) -> Array {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let descr = npy.dtype().descr();
    let data: Vec<f64> = match descr.as_str() {
        "'<f4'" => npy
            .into_vec::<f32>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "'<f8'" => npy.into_vec::<f64>(),
        "'<i4'" => npy
            .into_vec::<i32>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "'<i8'" => npy
            .into_vec::<i64>()
            .map(|v| v.into_iter().map(|x| x as f64).collect()),
        "'|u1'" => npy
            .into_vec::<u8>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "'|b1'" => npy
            .into_vec::<bool>()
            .map(|v| v.into_iter().map(|b| b as u8 as f64).collect()),
        other => panic!("{}: unsupported npy dtype {other}", path.display()),
    }
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Array { shape, data }
}

/// A dense row-major array of `len` elements from COO flat indices and values (0 elsewhere).
pub fn coo_dense(idx: &[i64], val: &[f64], len: usize) -> Vec<f64> {
    assert_eq!(idx.len(), val.len(), "COO index/value length mismatch");
    let mut out = vec![0.0; len];
    for (&i, &v) in idx.iter().zip(val) {
        out[i as usize] = v;
    }
    out
}

/// Asserts `|a - b| <= abs_tol` element-wise, reporting the worst element.
pub fn assert_close_abs(actual: &[f64], expected: &[f64], abs_tol: f64, what: &str) {
    assert_eq!(actual.len(), expected.len(), "{what}: length mismatch");
    let (mut worst, mut at) = (0.0f64, 0usize);
    for (i, (a, b)) in actual.iter().zip(expected).enumerate() {
        let d = (a - b).abs();
        if d.is_nan() || d > worst {
            worst = if d.is_nan() { f64::INFINITY } else { d };
            at = i;
        }
    }
    assert!(
        worst <= abs_tol,
        "{what}: max |diff| {worst:e} > {abs_tol:e} at element {at} (actual {}, expected {})",
        actual[at],
        expected[at]
    );
}

/// Asserts `|a - b| <= rel_tol * max(|b|, tiny)` for scalars.
pub fn assert_close_rel(actual: f64, expected: f64, rel_tol: f64, what: &str) {
    let d = (actual - expected).abs();
    let scale = expected.abs().max(1e-30);
    assert!(
        d <= rel_tol * scale,
        "{what}: actual {actual} vs expected {expected} (rel diff {:e} > {rel_tol:e})",
        d / scale
    );
}
