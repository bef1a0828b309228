//! `--device` parsing: CPU by default, `cuda` / `cuda:N` when libtorch sees that GPU.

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
        let n = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
        let beyond = format!("cuda:{n}");
        assert!(parse_device(&beyond).is_err());
        if n > 0 {
            assert_eq!(parse_device("cuda").unwrap(), Device::Cuda(0));
        }
    }
}
