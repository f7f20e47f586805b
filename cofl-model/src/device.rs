//! The device the trainers and the frozen SigLIP feature extractor run on.
//!
//! `COFL_DEVICE` names it: `cpu`, `cuda` (the first GPU) or `cuda:N`. Unset, a build with the
//! `cuda` feature takes the first GPU when one is present and the CPU otherwise; a build without
//! it always takes the CPU. The predictors (deployment next to a robot) stay on the CPU, where
//! the fused inference kernels run.

use candle_core::{Device, Result};

/// The environment variable that names the device.
pub const DEVICE_ENV: &str = "COFL_DEVICE";

/// The device named by [`DEVICE_ENV`] (see the module docs).
pub fn select() -> Result<Device> {
    from_name(std::env::var(DEVICE_ENV).ok().as_deref())
}

/// The device `name` stands for (`None` or empty: the default of the module docs).
pub fn from_name(name: Option<&str>) -> Result<Device> {
    let name = name.map(str::trim).unwrap_or("");
    if name.is_empty() {
        if candle_core::utils::cuda_is_available() {
            // A CUDA build whose driver finds no usable GPU still trains, on the CPU. (Candle
            // links the driver library itself: without it such a build does not start.)
            return Ok(Device::new_cuda(0).unwrap_or(Device::Cpu));
        }
        return Ok(Device::Cpu);
    }
    if name == "cpu" {
        return Ok(Device::Cpu);
    }
    let ordinal = match name.strip_prefix("cuda") {
        Some("") => 0,
        Some(rest) => match rest.strip_prefix(':').map(str::parse::<usize>) {
            Some(Ok(n)) => n,
            _ => candle_core::bail!("{DEVICE_ENV}={name}: expected cpu, cuda or cuda:N"),
        },
        None => candle_core::bail!("{DEVICE_ENV}={name}: expected cpu, cuda or cuda:N"),
    };
    if !candle_core::utils::cuda_is_available() {
        candle_core::bail!(
            "{DEVICE_ENV}={name}: this build has no CUDA support (build with `--features cuda`)"
        );
    }
    Device::new_cuda(ordinal)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_map_to_devices_or_one_clear_error() {
        assert!(from_name(Some("cpu")).unwrap().is_cpu());
        assert!(from_name(Some(" cpu ")).unwrap().is_cpu());
        for bad in ["gpu", "cuda:x", "cuda0", "cuda:-1"] {
            let e = from_name(Some(bad)).unwrap_err().to_string();
            assert!(e.contains("expected cpu, cuda or cuda:N"), "{bad}: {e}");
        }
        if !candle_core::utils::cuda_is_available() {
            assert!(from_name(None).unwrap().is_cpu());
            assert!(from_name(Some("")).unwrap().is_cpu());
            let e = from_name(Some("cuda:1")).unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{e}");
        }
    }
}
