//! The crate's error type.

use std::path::PathBuf;

use crate::pth::PthError;

/// Errors from building, loading, saving and running the networks.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NnError {
    /// A libtorch error.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// A file could not be read or written.
    #[error("{}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A `.pth` file could not be decoded.
    #[error("{}: not a readable PyTorch checkpoint", .path.display())]
    Pth {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: PthError,
    },
    /// A safetensors file could not be decoded or written.
    #[error("{}: safetensors: {reason}", .path.display())]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The network has parameters the file does not provide.
    #[error("{}: {} missing key(s) for `{stem}`: {}", .file.display(), .keys.len(), preview(.keys))]
    MissingKeys {
        /// The file.
        file: PathBuf,
        /// Checkpoint stem (e.g. `encoder`).
        stem: String,
        /// Keys without the stem.
        keys: Vec<String>,
    },
    /// The file has entries the network does not use (and that are not allowlisted).
    #[error("{}: {} unexpected key(s) for `{stem}`: {}", .file.display(), .keys.len(), preview(.keys))]
    UnexpectedKeys {
        /// The file.
        file: PathBuf,
        /// Checkpoint stem.
        stem: String,
        /// Keys without the stem.
        keys: Vec<String>,
    },
    /// A tensor's shape differs from the parameter's.
    #[error("{}: `{key}` has shape {found:?}, the network expects {expected:?}", .file.display())]
    ShapeMismatch {
        /// The file.
        file: PathBuf,
        /// Full parameter name.
        key: String,
        /// Shape in the file.
        found: Vec<i64>,
        /// Shape of the parameter.
        expected: Vec<i64>,
    },
    /// A tensor has a dtype that cannot become an f32 parameter.
    #[error("{}: `{key}` has dtype {dtype}, expected floating point", .file.display())]
    NotFloat {
        /// The file.
        file: PathBuf,
        /// Key.
        key: String,
        /// Its dtype.
        dtype: crate::raw::DType,
    },
    /// A checkpoint folder lacks a required file.
    #[error("{}: missing `{file}` ({why})", .dir.display())]
    MissingFile {
        /// The folder.
        dir: PathBuf,
        /// File name.
        file: String,
        /// Why it is needed.
        why: String,
    },
    /// Checkpoint metadata could not be parsed or is inconsistent.
    #[error("{}: {reason}", .path.display())]
    Meta {
        /// The metadata file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A device string that is not `cpu`, `cuda` or `cuda:N`, or a CUDA device that is absent.
    #[error("device `{spec}`: {reason}")]
    Device {
        /// What the user asked for.
        spec: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// Network inputs of the wrong shape or missing.
    #[error("invalid network input: {0}")]
    InvalidInput(String),
}

fn preview(keys: &[String]) -> String {
    const SHOWN: usize = 8;
    let mut s = keys
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if keys.len() > SHOWN {
        s.push_str(&format!(", … ({} more)", keys.len() - SHOWN));
    }
    s
}
