//! Which device to run on (`cpu`, `cuda`, `cuda:N`) and how many CPU threads libtorch uses.

use crate::config::{Contention, Precision};
use crate::error::{Error, Result};
use std::time::{Duration, Instant};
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
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let n = if threads == 0 { cores } else { threads };
    if n > cores {
        tracing::warn!(
            "{n} libtorch threads on {cores} cores: libgomp's spinning threads wait for descheduled siblings at every barrier \
             (4-7x slower steps measured); the training loops drop to {cores} unless runtime.under_contention = \"keep\""
        );
    }
    tch::set_num_threads(n as i32);
    Ok(())
}

/// Lowers the calling thread's scheduling priority to `priority`, before it runs any libtorch op:
/// libgomp's worker threads are created by the thread that first runs a parallel region and
/// inherit its policy and nice value, so the thread and the OpenMP team it will lead yield the
/// cores to the process's other threads. Lowering a priority needs no privilege (raising one
/// back does). Linux only: elsewhere an error says so.
pub fn lower_this_thread_priority(priority: crate::config::LearnerPriority) -> std::io::Result<()> {
    use crate::config::LearnerPriority;
    #[cfg(target_os = "linux")]
    {
        // Both calls act on the calling thread alone on Linux: pid 0 of sched_setscheduler is the
        // caller, and setpriority's PRIO_PROCESS with a thread id sets that thread's nice value.
        let r = match priority {
            LearnerPriority::Equal => return Ok(()),
            LearnerPriority::Idle => {
                let param = libc::sched_param { sched_priority: 0 };
                // SAFETY: a plain system call; `param` is a valid, initialised sched_param that
                // outlives the call.
                #[allow(unsafe_code)]
                unsafe {
                    libc::sched_setscheduler(0, libc::SCHED_IDLE, &param)
                }
            }
            LearnerPriority::Low => {
                // SAFETY: plain system calls on the calling thread's id; no memory is passed.
                #[allow(unsafe_code)]
                unsafe {
                    libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 19)
                }
            }
        };
        if r == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
    }
    #[cfg(not(target_os = "linux"))]
    match priority {
        LearnerPriority::Equal => Ok(()),
        _ => Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "a thread's own priority is set only on Linux")),
    }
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
    /// `ONEDNN_MAX_CPU_ISA` (or `DNNL_MAX_CPU_ISA`) when set: the instruction sets libtorch's
    /// convolutions may use, whatever the CPU has.
    pub isa_cap: Option<String>,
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
            isa_cap: None,
        }
    }

    /// This machine's CPU (`unknown` where `/proc/cpuinfo` cannot be read), with oneDNN's ISA
    /// cap from the environment.
    pub fn this_machine() -> CpuInfo {
        let mut c = CpuInfo::parse(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default());
        c.isa_cap = ["ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"].iter().find_map(|k| std::env::var(k).ok()).filter(|v| !v.trim().is_empty());
        c
    }

    /// Whether bf16 matrix arithmetic is native (AVX512-BF16 or AMX, and not capped below them
    /// by `ONEDNN_MAX_CPU_ISA`); elsewhere libtorch emulates it, measured 18× slower than fp32
    /// on an AVX2 CPU.
    pub fn native_bf16(&self) -> bool {
        let cap_allows = self.isa_cap.as_deref().is_none_or(|cap| {
            let cap = cap.to_ascii_uppercase();
            // oneDNN's names of the sets with bf16 dot products: AVX512_CORE_BF16, …_FP16,
            // …_AMX…, AVX10_…; DEFAULT / ALL mean no cap.
            ["BF16", "FP16", "AMX", "AVX10", "DEFAULT", "ALL"].iter().any(|k| cap.contains(k))
        });
        cap_allows && self.features.iter().any(|f| f == "avx512_bf16" || f == "amx_bf16")
    }

    /// One line: `AMD EPYC, 2 logical CPUs; has avx2 fma; lacks avx512f avx512_bf16 …`.
    pub fn line(&self) -> String {
        let lacks: Vec<&str> = CPU_FEATURES.iter().copied().filter(|f| !self.features.iter().any(|x| x == f)).collect();
        let list = |v: &[&str]| if v.is_empty() { "none".to_string() } else { v.join(" ") };
        let has: Vec<&str> = self.features.iter().map(String::as_str).collect();
        let cap = self.isa_cap.as_ref().map(|c| format!("; oneDNN capped at {c}")).unwrap_or_default();
        format!("{}, {} logical CPUs; has {}; lacks {}{cap}", self.model, self.logical_cpus, list(&has), list(&lacks))
    }
}

/// The smallest image (height × width, pixels) at which `precision = "auto"` picks bf16 on a CPU
/// with native bf16. Measured on 2 Intel Xeon cores with AMX (`coudepth bench --precisions
/// fp32,bf16 [--size 192x128]`): at 96×64 bf16 is slower (tiny SfM step 105 against 56 ms,
/// inference 16 against 5 ms: casts outweigh the small convolutions); at 192×128 it is as fast
/// or faster (paper networks' stereo step 203 against 248 ms, SfM 689 against 725 ms); at
/// 320×256 1.3–2× faster.
pub const AUTO_BF16_MIN_PIXELS: i64 = 128 * 192;

/// Whether the convolutions run in bf16 for `precision` on `device` at `pixels` (height × width)
/// per image, on the CPU `cpu` describes. `auto` picks bf16 only where it is native and the
/// images are large enough to gain ([`AUTO_BF16_MIN_PIXELS`]); on CUDA it stays fp32 (libtorch's
/// fp32 convolutions already use TF32 tensor cores; bf16 there is not measured yet). An explicit
/// `bf16` on a CPU without native bf16 is refused with the CPU's name (libtorch would emulate
/// it, measured 18× slower than fp32); `bf16-forced` runs it anyway.
pub fn resolve_precision(precision: Precision, device: Device, pixels: i64, cpu: &CpuInfo) -> Result<bool> {
    let cpu_native = device == Device::Cpu && cpu.native_bf16();
    match precision {
        Precision::Fp32 => Ok(false),
        Precision::Bf16Forced => Ok(true),
        Precision::Bf16 if device != Device::Cpu || cpu_native => Ok(true),
        Precision::Bf16 => Err(Error::config(
            "model.precision",
            format!(
                "bf16 on this CPU ({}) has no native bf16 arithmetic (it lacks avx512_bf16 and amx_bf16): libtorch would emulate it, \
                 about 18x slower than fp32. Use precision = \"auto\" (fp32 here) or \"fp32\"; \"bf16-forced\" runs it anyway",
                cpu.model
            ),
        )),
        Precision::Auto => Ok(cpu_native && pixels >= AUTO_BF16_MIN_PIXELS),
    }
}

/// CPU time counters at one moment, in clock ticks: all cores' busy and total time
/// (`/proc/stat`'s `cpu` line) and this process's own (`/proc/self/stat`, all its threads).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CpuTicks {
    /// user + nice + system + irq + softirq + steal, summed over the cores.
    pub busy: u64,
    /// busy + idle + iowait, summed over the cores.
    pub total: u64,
    /// Cores `/proc/stat` lists (`cpuN` lines).
    pub cpus: usize,
    /// This process's user + system time.
    pub own: u64,
}

impl CpuTicks {
    /// Parses `/proc/stat` and `/proc/self/stat` text; `None` if either is not in the kernel's format.
    pub fn parse(proc_stat: &str, self_stat: &str) -> Option<CpuTicks> {
        let cpu = proc_stat.lines().find(|l| l.starts_with("cpu "))?;
        let f: Vec<u64> = cpu.split_whitespace().skip(1).map(|x| x.parse().ok()).collect::<Option<_>>()?;
        let at = |i: usize| f.get(i).copied().unwrap_or(0);
        // user nice system idle iowait irq softirq steal (guest time is inside user).
        let busy = at(0) + at(1) + at(2) + at(5) + at(6) + at(7);
        let cpus = proc_stat.lines().filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit)).count();
        // The command name may hold spaces and parentheses: fields count from the last ')'.
        // After it: state (field 3) … utime (field 14), stime (field 15).
        let rest = &self_stat[self_stat.rfind(')')? + 1..];
        let g: Vec<&str> = rest.split_whitespace().collect();
        let own = g.get(11)?.parse::<u64>().ok()? + g.get(12)?.parse::<u64>().ok()?;
        Some(CpuTicks { busy, total: busy + at(3) + at(4), cpus, own })
    }

    /// The counters now (`None` off Linux or where `/proc` cannot be read).
    pub fn read() -> Option<CpuTicks> {
        CpuTicks::parse(&std::fs::read_to_string("/proc/stat").ok()?, &std::fs::read_to_string("/proc/self/stat").ok()?)
    }

    /// Cores' worth of CPU time that other processes used between `earlier` and `self`: (busy −
    /// own ticks) over the elapsed ticks per core. `None` if no time passed.
    pub fn others_cores_since(&self, earlier: &CpuTicks) -> Option<f64> {
        let elapsed = self.total.checked_sub(earlier.total)? as f64 / self.cpus.max(1) as f64;
        if elapsed <= 0.0 {
            return None;
        }
        let busy = self.busy.saturating_sub(earlier.busy);
        let own = self.own.saturating_sub(earlier.own);
        Some(busy.saturating_sub(own) as f64 / elapsed)
    }
}

/// How long the governor measures before it judges the load (the kernel counts in 10 ms ticks).
pub const GOVERNOR_WINDOW: Duration = Duration::from_millis(500);

/// Keeps libtorch's threads on the cores other processes leave free
/// (`runtime.under_contention = "fewer-threads"`).
///
/// libgomp's threads spin at every barrier waiting for each other; when another busy process
/// takes a core, one of them is descheduled for a whole time slice and the others wait: a step
/// of many small parallel regions was measured 4–9× slower on 2 cores beside a 2-thread
/// competitor, against 2.2× with one thread. So between steps ([`ThreadGovernor::tick`]) the
/// governor measures, over windows of [`GOVERNOR_WINDOW`], how many cores' worth of CPU time
/// other processes used, and runs on `cores − that` threads (at least one, at most the requested
/// count), changing only when two windows in a row agree. On an idle machine it never changes
/// anything. It acts only where `/proc/stat` describes the cores this process may use (a
/// container that sees the host's counters is left alone) and on the calling thread's libtorch
/// thread count, so call it from the thread that runs the steps.
#[derive(Debug)]
pub struct ThreadGovernor {
    requested: usize,
    current: usize,
    cores: usize,
    active: bool,
    last: Option<(Instant, CpuTicks)>,
    pending: Option<usize>,
}

impl ThreadGovernor {
    /// A governor for the thread count libtorch has now (set by [`set_threads`]) under `policy`.
    pub fn new(policy: Contention) -> ThreadGovernor {
        let requested = tch::get_num_threads().max(1) as usize;
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let view_matches = CpuTicks::read().is_some_and(|t| t.cpus == cores);
        let active = policy == Contention::FewerThreads && requested > 1 && view_matches;
        if policy == Contention::FewerThreads && requested > 1 && !view_matches {
            tracing::debug!(cores, "contention governor off: /proc/stat does not describe this process's cores");
        }
        ThreadGovernor { requested, current: requested, cores, active, last: None, pending: None }
    }

    /// The libtorch thread count the governor has set (the requested one unless contended).
    pub fn threads(&self) -> usize {
        self.current
    }

    /// Measures the load if a window has passed and changes the thread count if two windows in
    /// a row ask for it; returns the new count when it changed. Cheap (two small `/proc` reads
    /// per window); call it between steps.
    pub fn tick(&mut self) -> Option<usize> {
        if !self.active {
            return None;
        }
        let now = Instant::now();
        if self.last.is_some_and(|(t, _)| now.duration_since(t) < GOVERNOR_WINDOW) {
            return None;
        }
        let ticks = CpuTicks::read()?;
        let others = self.last.replace((now, ticks)).and_then(|(_, before)| ticks.others_cores_since(&before))?;
        let changed = self.decide(others)?;
        tch::set_num_threads(changed as i32);
        tracing::info!(
            others = format!("{others:.2}"),
            cores = self.cores,
            "other processes use {others:.1} of {} cores: libtorch threads now {changed} (requested {})",
            self.cores,
            self.requested
        );
        Some(changed)
    }

    /// The decision on one window in which other processes used `others` cores: the count to
    /// switch to, once two windows in a row want the same one.
    pub fn decide(&mut self, others: f64) -> Option<usize> {
        let free = (self.cores as f64 - others).round().max(1.0) as usize;
        let target = free.min(self.requested);
        if target == self.current {
            self.pending = None;
            return None;
        }
        if self.pending == Some(target) {
            self.pending = None;
            self.current = target;
            return Some(target);
        }
        self.pending = Some(target);
        None
    }
}

/// This machine's CPU, read once.
pub fn this_cpu() -> &'static CpuInfo {
    static CPU: std::sync::OnceLock<CpuInfo> = std::sync::OnceLock::new();
    CPU.get_or_init(CpuInfo::this_machine)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (nice value, scheduling policy) of a task, from its `/proc/.../stat` line (fields 19 and
    /// 41, counted after the parenthesised command name, which may hold spaces).
    #[cfg(target_os = "linux")]
    fn nice_and_policy(stat: &str) -> (i64, i64) {
        let f: Vec<&str> = stat[stat.rfind(')').unwrap() + 1..].split_whitespace().collect();
        (f[19 - 3].parse().unwrap(), f[41 - 3].parse().unwrap())
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_lowered_thread_and_the_libtorch_threads_it_starts_run_at_the_lowered_priority() {
        use crate::config::LearnerPriority;
        const SCHED_IDLE: i64 = 5;
        let own = || nice_and_policy(&std::fs::read_to_string("/proc/thread-self/stat").unwrap());
        let low = std::thread::spawn(move || {
            lower_this_thread_priority(LearnerPriority::Low).unwrap();
            own()
        });
        assert_eq!(low.join().unwrap(), (19, 0), "nice 19 under SCHED_OTHER (policy 0)");
        // SCHED_IDLE, then a libtorch op large enough for a parallel region of two threads: its
        // OpenMP worker is created by this thread and must inherit the policy.
        let idle = std::thread::spawn(move || {
            lower_this_thread_priority(LearnerPriority::Idle).unwrap();
            if tch::get_num_threads() < 2 {
                tch::set_num_threads(2);
            }
            let x = tch::Tensor::ones([1 << 22], (tch::Kind::Float, Device::Cpu)).sin().sum(tch::Kind::Double).double_value(&[]);
            let idle_tasks = std::fs::read_dir("/proc/self/task")
                .unwrap()
                .filter_map(|t| std::fs::read_to_string(t.unwrap().path().join("stat")).ok())
                .filter(|s| nice_and_policy(s).1 == SCHED_IDLE)
                .count();
            (own(), idle_tasks, x)
        });
        let (policy, idle_tasks, x) = idle.join().unwrap();
        assert_eq!(policy.1, SCHED_IDLE);
        assert!((x - (1u64 << 22) as f64 * 1f64.sin()).abs() < 1.0, "{x}");
        assert!(idle_tasks >= 2, "only {idle_tasks} SCHED_IDLE task(s): the OpenMP worker did not inherit the policy");
        // `equal` leaves the thread as it is: as its parent, this one.
        let equal = std::thread::spawn(move || {
            lower_this_thread_priority(LearnerPriority::Equal).unwrap();
            own()
        });
        assert_eq!(equal.join().unwrap(), own());
    }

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
        // oneDNN capped below bf16 (ONEDNN_MAX_CPU_ISA=AVX2): not native any more.
        let capped = CpuInfo { isa_cap: Some("AVX2".into()), ..amx.clone() };
        assert!(!capped.native_bf16() && capped.line().contains("capped at AVX2"));
        assert!(CpuInfo { isa_cap: Some("avx512_core_amx".into()), ..amx.clone() }.native_bf16());
        assert!(CpuInfo { isa_cap: Some("DEFAULT".into()), ..amx }.native_bf16());
    }

    #[test]
    fn precision_is_resolved_by_the_cpu_the_device_and_the_image_size() {
        let avx2 = CpuInfo::parse("model name : AMD EPYC 7B13\nflags : avx2 fma\n");
        let amx = CpuInfo::parse("model name : Intel(R) Xeon(R)\nflags : avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n");
        let (tiny, paper) = (64 * 96, 256 * 320);
        let cpu = Device::Cpu;
        // auto: bf16 only with native bf16 and large images; never on CUDA.
        assert!(!resolve_precision(Precision::Auto, cpu, paper, &avx2).unwrap());
        assert!(!resolve_precision(Precision::Auto, cpu, tiny, &amx).unwrap());
        assert!(resolve_precision(Precision::Auto, cpu, paper, &amx).unwrap());
        assert!(!resolve_precision(Precision::Auto, Device::Cuda(0), paper, &amx).unwrap());
        // explicit choices
        assert!(!resolve_precision(Precision::Fp32, cpu, paper, &amx).unwrap());
        assert!(resolve_precision(Precision::Bf16, cpu, tiny, &amx).unwrap());
        assert!(resolve_precision(Precision::Bf16, Device::Cuda(0), tiny, &avx2).unwrap());
        assert!(resolve_precision(Precision::Bf16Forced, cpu, tiny, &avx2).unwrap());
        let e = resolve_precision(Precision::Bf16, cpu, paper, &avx2).unwrap_err().to_string();
        assert!(e.contains("model.precision") && e.contains("AMD EPYC 7B13") && e.contains("bf16-forced"), "{e}");
    }

    #[test]
    fn cpu_ticks_parse_the_kernel_formats_and_give_the_others_share() {
        let stat = |user: u64, idle: u64| {
            format!(
                "cpu  {user} 0 100 {idle} 10 0 5 5 0 0\ncpu0 1 0 0 0 0 0 0 0 0 0\ncpu1 1 0 0 0 0 0 0 0 0 0\nintr 1 2\nprocs_running 1\n"
            )
        };
        // A command name with spaces and a parenthesis; utime 300, stime 20 (fields 14, 15).
        let me = |utime: u64| format!("4242 (my (odd) prog) R 1 2 3 4 5 6 7 8 9 10 {utime} 20 0 0 20 0 3 0 100 0");
        let a = CpuTicks::parse(&stat(1000, 5000), &me(300)).unwrap();
        assert_eq!(a, CpuTicks { busy: 1000 + 100 + 5 + 5, total: 1110 + 5000 + 10, cpus: 2, own: 320 });
        // 200 ticks pass per core (400 in all): 300 busy, of which 100 are ours → others 1 core.
        let b = CpuTicks::parse(&stat(1300, 5100), &me(400)).unwrap();
        assert!((b.others_cores_since(&a).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(a.others_cores_since(&a), None);
        assert_eq!(CpuTicks::parse("intr 1", &me(1)), None);
        assert_eq!(CpuTicks::parse(&stat(1, 1), "4242 (x) R 1"), None);
    }

    #[test]
    fn the_governor_uses_the_free_cores_once_two_windows_agree() {
        let mut g = ThreadGovernor { requested: 4, current: 4, cores: 4, active: true, last: None, pending: None };
        assert_eq!(g.decide(0.3), None, "idle: nothing changes");
        assert_eq!(g.decide(2.2), None, "one window is not enough");
        assert_eq!(g.decide(2.1), Some(2), "two windows with ~2 busy cores: 4 − 2 threads");
        assert_eq!(g.decide(1.9), None);
        assert_eq!(g.decide(3.8), None);
        assert_eq!(g.decide(0.2), None, "windows must agree in a row");
        assert_eq!(g.decide(9.0), None);
        assert_eq!(g.decide(9.0), Some(1), "never fewer than one thread");
        assert_eq!(g.decide(0.1), None);
        assert_eq!(g.decide(0.0), Some(4), "back to the requested count, never more");
        assert_eq!(g.threads(), 4);
        // Not active (policy keep, or a single requested thread): tick never changes anything.
        let mut off = ThreadGovernor::new(Contention::Keep);
        assert_eq!(off.tick(), None);
    }

    #[test]
    fn absurd_thread_counts_are_refused() {
        let e = set_threads(100_000).unwrap_err().to_string();
        assert!(e.contains("100000") && e.contains("threads"), "{e}");
    }
}
