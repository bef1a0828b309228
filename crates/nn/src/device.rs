//! `--device` parsing: CPU by default, `cuda` / `cuda:N` when libtorch sees that GPU.
//!
//! No symbol of libtorch_cuda is referenced by Rust code, so the linker (`--as-needed`) leaves
//! it out of every binary and libtorch starts without a CUDA backend: `device_count()` is 0 even
//! on a GPU machine. The first request for a CUDA device therefore loads libtorch_cuda.so
//! (whose static initialisers register the backend), as `import torch` does in Python; CPU runs
//! never pay for loading the CUDA libraries.

use std::sync::OnceLock;

use tch::Device;

use crate::NnError;

/// Parses `cpu`, `cuda` (= `cuda:0`) or `cuda:N`, checking that the CUDA device exists.
pub fn parse_device(spec: &str) -> Result<Device, NnError> {
    let err = |reason: String| NnError::Device {
        spec: spec.to_owned(),
        reason,
    };
    let s = spec.trim().to_ascii_lowercase();
    let index = match s.as_str() {
        "cpu" => return Ok(Device::Cpu),
        "cuda" | "gpu" => 0,
        _ => match s.strip_prefix("cuda:") {
            Some(n) => n
                .parse::<usize>()
                .map_err(|_| err("expected cpu, cuda or cuda:N".into()))?,
            None => return Err(err("expected cpu, cuda or cuda:N".into())),
        },
    };
    load_cuda_backend().map_err(|e| err(e.to_string()))?;
    let available = tch::Cuda::device_count();
    let available = usize::try_from(available).unwrap_or(0);
    if index >= available {
        return Err(err(if available == 0 {
            "no CUDA device is available to libtorch".into()
        } else {
            format!("only {available} CUDA device(s) are available")
        }));
    }
    Ok(Device::Cuda(index))
}

/// Why libtorch's CUDA backend is not there.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CudaBackendError {
    /// The library loaded, yet libtorch reports no CUDA runtime.
    #[error("{library} loaded but libtorch still has no CUDA backend")]
    NoBackendAfterLoad {
        /// The library that was loaded.
        library: String,
    },
    /// No candidate library could be loaded (a CPU-only torch, or missing CUDA libraries).
    #[error(
        "this libtorch has no CUDA backend (libtorch_cuda.so could not be loaded: {}); install a CUDA build of torch",
        .loader_messages.join("; ")
    )]
    NotLoadable {
        /// What the dynamic loader said for each candidate.
        loader_messages: Vec<String>,
    },
    /// This platform's libtorch has no CUDA runtime.
    #[error("this libtorch has no CUDA backend")]
    CpuOnly,
}

/// Loads libtorch's CUDA backend once (module docs); the error says why it cannot be loaded.
pub fn load_cuda_backend() -> Result<(), CudaBackendError> {
    static LOADED: OnceLock<Result<(), CudaBackendError>> = OnceLock::new();
    LOADED.get_or_init(load_cuda_library).clone()
}

#[cfg(unix)]
fn load_cuda_library() -> Result<(), CudaBackendError> {
    // No query before the load: libtorch creates its CUDA hooks once, on the first query, and
    // a query made before libtorch_cuda is loaded would disable CUDA for the whole process.
    // The libtorch this crate was built against first, then the loader's search path (the
    // binaries' rpath names the same folder).
    let built = option_env!("FD_NN_LIBTORCH_LIB").map(|d| format!("{d}/libtorch_cuda.so"));
    let candidates: Vec<String> = built
        .into_iter()
        .filter(|p| std::path::Path::new(p).is_file())
        .chain(["libtorch_cuda.so".to_owned()])
        .collect();
    let mut why = Vec::new();
    for name in &candidates {
        let Ok(c_name) = std::ffi::CString::new(name.as_str()) else {
            continue;
        };
        // SAFETY: dlopen with a valid NUL-terminated path; the handle is deliberately never
        // closed, as the backend must stay registered for the life of the process.
        let handle = unsafe { libc::dlopen(c_name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
        if !handle.is_null() {
            return if tch::utils::has_cudart() {
                Ok(())
            } else {
                Err(CudaBackendError::NoBackendAfterLoad {
                    library: name.clone(),
                })
            };
        }
        // SAFETY: dlerror returns NULL or a NUL-terminated message owned by the loader.
        let msg = unsafe {
            let e = libc::dlerror();
            if e.is_null() {
                "unknown error".to_owned()
            } else {
                std::ffi::CStr::from_ptr(e).to_string_lossy().into_owned()
            }
        };
        why.push(msg);
    }
    Err(CudaBackendError::NotLoadable {
        loader_messages: why,
    })
}

#[cfg(not(unix))]
fn load_cuda_library() -> Result<(), CudaBackendError> {
    if tch::utils::has_cudart() {
        Ok(())
    } else {
        Err(CudaBackendError::CpuOnly)
    }
}

/// The device tests and benchmarks use: `FUSIONDEPTH_DEVICE` if set (e.g. `cuda`), else CPU.
pub fn device_from_env() -> Result<Device, NnError> {
    match std::env::var("FUSIONDEPTH_DEVICE") {
        Ok(s) if !s.is_empty() => parse_device(&s),
        _ => Ok(Device::Cpu),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Set in the child process of the CUDA-loading test.
    const CUDA_CHILD_ENV: &str = "FD_NN_CUDA_LOAD_CHILD";

    #[test]
    fn asking_for_cuda_loads_the_cuda_backend_of_a_cuda_libtorch() {
        // Other tests of this binary query libtorch (seeds, device counts) in parallel, which
        // fixes its CUDA hooks for the process: check in a fresh child running only this test.
        if std::env::var_os(CUDA_CHILD_ENV).is_none() {
            let exe = std::env::current_exe().unwrap();
            let out = std::process::Command::new(&exe)
                .args([
                    "device::tests::asking_for_cuda_loads_the_cuda_backend_of_a_cuda_libtorch",
                    "--exact",
                    "--nocapture",
                ])
                .env(CUDA_CHILD_ENV, "1")
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr);
            assert!(
                out.status.success() && text.contains("1 passed"),
                "child: {text}"
            );
            return;
        }
        let lib = option_env!("FD_NN_LIBTORCH_LIB").map(std::path::PathBuf::from);
        let cuda_build = lib.is_some_and(|d| d.join("libtorch_cuda.so").is_file());
        // With or without a GPU the request answers clearly; it never panics.
        let answer = parse_device("cuda");
        if cuda_build {
            assert!(
                tch::utils::has_cudart(),
                "libtorch_cuda.so was not loaded: {answer:?}"
            );
            if tch::Cuda::device_count() == 0 {
                let msg = answer.unwrap_err().to_string();
                assert!(msg.contains("no CUDA device is available"), "{msg}");
            }
        } else {
            let msg = answer.unwrap_err().to_string();
            assert!(msg.contains("CUDA"), "{msg}");
        }
    }

    #[test]
    fn parses_cpu_and_rejects_garbage() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert_eq!(parse_device(" CPU ").unwrap(), Device::Cpu);
        for bad in ["", "tpu", "cuda:x", "cuda:-1"] {
            assert!(
                matches!(parse_device(bad), Err(NnError::Device { .. })),
                "{bad}"
            );
        }
        let _ = load_cuda_backend();
        let n = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
        let beyond = format!("cuda:{n}");
        assert!(parse_device(&beyond).is_err());
        if n > 0 {
            assert_eq!(parse_device("cuda").unwrap(), Device::Cuda(0));
        }
    }
}
