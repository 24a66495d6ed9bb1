//! Which device to run on (`cpu`, `cuda`, `cuda:N`) and how many CPU threads libtorch uses.

use crate::error::{Error, Result};
use tch::Device;

/// Parses a device string and checks that it can be used.
pub fn parse_device(s: &str) -> Result<Device> {
    let s = s.trim();
    if s == "cpu" {
        return Ok(Device::Cpu);
    }
    let idx = if s == "cuda" { Some(0) } else { s.strip_prefix("cuda:").and_then(|n| n.parse::<usize>().ok()) };
    let Some(idx) = idx else {
        return Err(Error::Device { device: s.into(), message: "expected cpu, cuda or cuda:N".into() });
    };
    if !tch::Cuda::is_available() {
        return Err(Error::Device {
            device: s.into(),
            message: "CUDA is not available (CPU-only libtorch, or no GPU/driver); install the CUDA wheel with `make TORCH_VARIANT=cuda` or use --device cpu".into(),
        });
    }
    let n = tch::Cuda::device_count() as usize;
    if idx >= n {
        return Err(Error::Device { device: s.into(), message: format!("only {n} CUDA device(s) present") });
    }
    Ok(Device::Cuda(idx))
}

/// Sets libtorch's intra-op threads (0 = all cores); more than [`crate::config::MAX_THREADS`]
/// is an error (libgomp dies trying to spawn them).
pub fn set_threads(threads: usize) -> Result<()> {
    if threads > crate::config::MAX_THREADS {
        return Err(Error::config("threads", format!("{threads}: at most {} (0 = all cores)", crate::config::MAX_THREADS)));
    }
    let n = if threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { threads };
    tch::set_num_threads(n as i32);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cpu_and_rejects_nonsense() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert!(parse_device("gpu0").unwrap_err().to_string().contains("gpu0"));
        if !tch::Cuda::is_available() {
            let e = parse_device("cuda:0").unwrap_err().to_string();
            assert!(e.contains("CUDA is not available"), "{e}");
        }
    }

    #[test]
    fn absurd_thread_counts_are_refused() {
        let e = set_threads(100_000).unwrap_err().to_string();
        assert!(e.contains("100000") && e.contains("threads"), "{e}");
    }
}
