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

/// Waits until every queued kernel of `device` has finished (a CUDA device's own index, not
/// device 0), so that a timing covers the work; nothing to wait for on the CPU.
pub fn synchronize(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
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

/// The CPU a run is on, for benchmark reports: its model name and the instruction-set features
/// that decide which kernels libtorch can use.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CpuInfo {
    /// Model name (`AMD EPYC`, `Intel(R) Xeon(R) …`), or `unknown`.
    pub model: String,
    /// Logical CPUs available to this process.
    pub logical_cpus: usize,
    /// Of [`CPU_FEATURES`], those the CPU has.
    pub features: Vec<String>,
}

/// The features [`CpuInfo`] reports: vector widths and native bf16 (AVX512-BF16, AMX).
pub const CPU_FEATURES: [&str; 6] = ["avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"];

impl CpuInfo {
    /// Parses `/proc/cpuinfo` text (the first processor's `model name` and `flags`).
    pub fn parse(cpuinfo: &str) -> CpuInfo {
        let field = |key: &str| {
            cpuinfo.lines().find_map(|l| {
                let (k, v) = l.split_once(':')?;
                (k.trim() == key).then(|| v.trim().to_string())
            })
        };
        let flags = field("flags").unwrap_or_default();
        let have: std::collections::HashSet<&str> = flags.split_whitespace().collect();
        CpuInfo {
            model: field("model name").unwrap_or_else(|| "unknown".into()),
            logical_cpus: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            features: CPU_FEATURES.iter().filter(|f| have.contains(**f)).map(|f| f.to_string()).collect(),
        }
    }

    /// This machine's CPU (`unknown` where `/proc/cpuinfo` cannot be read).
    pub fn this_machine() -> CpuInfo {
        CpuInfo::parse(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default())
    }

    /// Whether bf16 matrix arithmetic is native (AVX512-BF16 or AMX); elsewhere libtorch
    /// emulates it, measured 18× slower than fp32 on an AVX2 CPU.
    pub fn native_bf16(&self) -> bool {
        self.features.iter().any(|f| f == "avx512_bf16" || f == "amx_bf16")
    }

    /// One line: `AMD EPYC, 2 logical CPUs; has avx2 fma; lacks avx512f avx512_bf16 …`.
    pub fn line(&self) -> String {
        let lacks: Vec<&str> = CPU_FEATURES.iter().copied().filter(|f| !self.features.iter().any(|x| x == f)).collect();
        format!("{}, {} logical CPUs; has {}; lacks {}", self.model, self.logical_cpus, self.features.join(" "), lacks.join(" "))
    }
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
    fn cpu_model_and_features_from_cpuinfo() {
        let text = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx fma avx2 bmi2\n\nprocessor\t: 1\nmodel name\t: AMD EPYC\n";
        let c = CpuInfo::parse(text);
        assert_eq!((c.model.as_str(), c.features.clone()), ("AMD EPYC", vec!["avx2".to_string(), "fma".to_string()]));
        assert!(!c.native_bf16());
        assert!(c.line().contains("lacks avx512f avx512_bf16 amx_bf16 amx_tile"), "{}", c.line());
        let amx = CpuInfo::parse("model name : Intel(R) Xeon(R) Platinum\nflags : avx2 avx512f amx_bf16 amx_tile\n");
        assert!(amx.native_bf16() && amx.model.starts_with("Intel"));
        assert_eq!(CpuInfo::parse("").model, "unknown");
    }

    #[test]
    fn absurd_thread_counts_are_refused() {
        let e = set_threads(100_000).unwrap_err().to_string();
        assert!(e.contains("100000") && e.contains("threads"), "{e}");
    }
}
