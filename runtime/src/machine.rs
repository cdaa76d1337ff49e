//! What this machine does to real-time loops, read from `/proc` and `/sys`, with advice
//! (`flightloop doctor`, and the machine section of every run report).
//!
//! The files are read under a root directory (`/` on a live machine), so the parsing is
//! tested on fixture trees (`runtime/tests/fixtures/machine/`) and passes on any machine. The
//! process's own limits (memlock, rtprio) and its access to `/dev/cpu_dma_latency` are read
//! only by [`Machine::probe`], which is about the live machine.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// A device interrupt a CPU served: (irq, device name, count).
pub type Irq = (String, String, u64);

/// The file of a run directory that holds the machine's facts at the run's start.
pub const FILE: &str = crate::run_dir::MACHINE;

/// The cores a loop set pins its loops on.
pub fn pinned_cores(resolved: &crate::config::Resolved) -> Vec<usize> {
    let mut c: Vec<usize> = resolved.set.loops.iter().filter_map(|l| l.core).collect();
    c.sort_unstable();
    c.dedup();
    c
}

/// Facts about the machine, each None when its file was not there to read.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// `uname -r` and `uname -v`.
    pub kernel_release: Option<String>,
    pub kernel_version: Option<String>,
    /// `PREEMPT_RT`, `PREEMPT_DYNAMIC (<mode>)`, `PREEMPT`, `PREEMPT_VOLUNTARY or none`.
    pub preemption: String,
    /// The kernel command line's `isolcpus`, `nohz_full`, `rcu_nocbs`, `irqaffinity`.
    pub cmdline: BTreeMap<String, String>,
    /// CPUs configured.
    pub cpus: usize,
    /// /proc/sys/kernel/sched_rt_runtime_us and sched_rt_period_us (-1: no throttling).
    pub rt_runtime_us: Option<i64>,
    pub rt_period_us: Option<i64>,
    /// Frequency governor per CPU (none: no cpufreq, e.g. a VM).
    pub governors: BTreeMap<usize, String>,
    /// CPU 0's idle states: (name, exit latency [us]).
    pub idle_states: Vec<(String, u64)>,
    /// Each CPU's SMT siblings besides itself.
    pub smt_siblings: BTreeMap<usize, Vec<usize>>,
    /// Device interrupts by CPU that served them: (irq, name, count).
    pub irqs: BTreeMap<usize, Vec<Irq>>,
    /// Device interrupts that may be routed to each CPU (`/proc/irq/N/smp_affinity_list`
    /// includes it), by number.
    #[serde(default)]
    pub irq_affinity: BTreeMap<usize, Vec<u32>>,
    /// Transparent huge pages mode (`always`, `madvise`, `never`).
    pub thp: Option<String>,
    /// Active swap devices.
    pub swap_devices: Vec<String>,
    /// A hypervisor, if this is a VM (or container host) that says so.
    pub virtualization: Option<String>,
    /// This process's limits: RLIMIT_MEMLOCK [bytes, None = unlimited] and RLIMIT_RTPRIO.
    pub memlock_bytes: Option<u64>,
    pub rtprio: Option<u64>,
    /// Effective user id 0 (root has the capabilities whatever the limits).
    pub root: bool,
    /// Whether `/dev/cpu_dma_latency` could be opened for writing.
    pub cpu_dma_latency: Option<bool>,
    /// The CPU flags that decide whether its counter may be the time base (`constant_tsc`,
    /// `nonstop_tsc`, `rdtscp`, `tsc_known_freq`, `tsc_reliable`, as CPU 0 has them).
    #[serde(default)]
    pub counter_flags: Vec<String>,
    /// The kernel's current clocksource.
    #[serde(default)]
    pub clocksource: Option<String>,
    /// The time base a run took (a run's machine.json; the doctor leaves it unset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_base: Option<crate::clock::TimeBase>,
}

/// The CPU flags [`Machine::counter_flags`] keeps.
const COUNTER_FLAGS: [&str; 5] = [
    "constant_tsc",
    "nonstop_tsc",
    "rdtscp",
    "tsc_known_freq",
    "tsc_reliable",
];

/// One finding: what, why it matters, what to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    pub ok: bool,
    pub what: String,
    pub advice: String,
}

impl Finding {
    fn new(ok: bool, what: String, advice: &str) -> Finding {
        Finding {
            ok,
            what,
            advice: advice.to_string(),
        }
    }
}

fn read(root: &Path, rel: &str) -> Option<String> {
    std::fs::read_to_string(root.join(rel.trim_start_matches('/')))
        .ok()
        .map(|s| s.trim().to_string())
}

/// Parses a CPU list such as `0-3,6,8-9`; None when it is not one.
pub fn cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut out = vec![];
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        // isolcpus may carry flags first: isolcpus=nohz,domain,2-3.
        if part.chars().all(|c| c.is_ascii_alphabetic() || c == '_') {
            continue;
        }
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
                if b < a || b - a > 4096 {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().ok()?),
        }
    }
    Some(out)
}

/// The preemption model from the kernel's version string, `/sys/kernel/realtime` and, for
/// a PREEMPT_DYNAMIC kernel, its current mode (debugfs, else `preempt=` on the command line).
fn preemption(root: &Path, version: Option<&str>, cmdline: &str) -> String {
    let v = version.unwrap_or("");
    if read(root, "/sys/kernel/realtime").as_deref() == Some("1") || v.contains("PREEMPT_RT") {
        return "PREEMPT_RT".into();
    }
    if v.contains("PREEMPT_DYNAMIC") {
        // debugfs lists the modes with the current one in parentheses.
        let mode = read(root, "/sys/kernel/debug/sched/preempt")
            .and_then(|s| {
                let a = s.find('(')?;
                let b = s[a..].find(')')? + a;
                Some(s[a + 1..b].to_string())
            })
            .or_else(|| {
                cmdline
                    .split_whitespace()
                    .find_map(|w| w.strip_prefix("preempt="))
                    .map(|m| format!("{m}, from the command line"))
            })
            .unwrap_or_else(|| "mode unknown: debugfs not mounted, no preempt= given".into());
        return format!("PREEMPT_DYNAMIC ({mode})");
    }
    if v.contains("PREEMPT ") || v.ends_with("PREEMPT") {
        return "PREEMPT".into();
    }
    "PREEMPT_VOLUNTARY or none".into()
}

/// Device interrupts (numbered lines of /proc/interrupts) per CPU that served any.
fn interrupts(text: &str) -> (usize, BTreeMap<usize, Vec<Irq>>) {
    let mut lines = text.lines();
    let cpus = lines.next().map_or(0, |h| {
        h.split_whitespace()
            .filter(|w| w.starts_with("CPU"))
            .count()
    });
    let mut out: BTreeMap<usize, Vec<Irq>> = BTreeMap::new();
    for l in lines {
        let Some((irq, rest)) = l.trim_start().split_once(':') else {
            continue;
        };
        if irq.parse::<u32>().is_err() {
            continue;
        }
        let words: Vec<&str> = rest.split_whitespace().collect();
        let counts: Vec<u64> = words
            .iter()
            .take(cpus)
            .map_while(|w| w.parse().ok())
            .collect();
        let name = words.last().copied().unwrap_or("").to_string();
        for (cpu, n) in counts.iter().enumerate() {
            if *n > 0 {
                out.entry(cpu)
                    .or_default()
                    .push((irq.to_string(), name.clone(), *n));
            }
        }
    }
    (cpus, out)
}

/// CPU -> the interrupts whose `smp_affinity_list` names it, under `root`.
fn irq_affinity(root: &Path) -> BTreeMap<usize, Vec<u32>> {
    let mut out: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
    let Ok(dir) = std::fs::read_dir(root.join("proc/irq")) else {
        return out;
    };
    let mut numbers: Vec<u32> = dir
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse().ok())
        .collect();
    numbers.sort_unstable();
    for n in numbers {
        if let Some(cpus) =
            read(root, &format!("/proc/irq/{n}/smp_affinity_list")).and_then(|s| cpu_list(&s))
        {
            for c in cpus {
                out.entry(c).or_default().push(n);
            }
        }
    }
    out
}

/// A hypervisor the machine names (DMI vendor or product), else the CPU's hypervisor flag.
fn virtualization(root: &Path) -> Option<String> {
    let vendor = read(root, "/sys/class/dmi/id/sys_vendor").unwrap_or_default();
    let product = read(root, "/sys/class/dmi/id/product_name").unwrap_or_default();
    let hypervisor_flag = read(root, "/proc/cpuinfo").is_some_and(|c| {
        c.lines()
            .any(|l| l.starts_with("flags") && l.split_whitespace().any(|w| w == "hypervisor"))
    });
    let known = [
        "KVM",
        "QEMU",
        "VMware",
        "VirtualBox",
        "Xen",
        "Amazon EC2",
        "Google",
        "Microsoft Corporation",
    ];
    known
        .iter()
        .find(|k| vendor.contains(*k) || product.contains(*k))
        .map(|k| format!("{k} ({vendor} {product})").trim().to_string())
        .or_else(|| hypervisor_flag.then(|| "a hypervisor (the CPU's hypervisor flag)".into()))
}

impl Machine {
    /// Reads the files under `root` (`/` for this machine); the process facts stay unset.
    pub fn read_files(root: &Path) -> Machine {
        let mut m = Machine {
            kernel_release: read(root, "/proc/sys/kernel/osrelease"),
            kernel_version: read(root, "/proc/sys/kernel/version"),
            ..Default::default()
        };
        let cmdline = read(root, "/proc/cmdline").unwrap_or_default();
        m.preemption = preemption(root, m.kernel_version.as_deref(), &cmdline);
        for w in cmdline.split_whitespace() {
            if let Some((k, v)) = w.split_once('=') {
                if matches!(k, "isolcpus" | "nohz_full" | "rcu_nocbs" | "irqaffinity") {
                    m.cmdline.insert(k.into(), v.into());
                }
            }
        }
        m.rt_runtime_us =
            read(root, "/proc/sys/kernel/sched_rt_runtime_us").and_then(|s| s.parse().ok());
        m.rt_period_us =
            read(root, "/proc/sys/kernel/sched_rt_period_us").and_then(|s| s.parse().ok());
        let present = read(root, "/sys/devices/system/cpu/present")
            .and_then(|s| cpu_list(&s))
            .unwrap_or_default();
        let (irq_cpus, irqs) = read(root, "/proc/interrupts")
            .map(|t| interrupts(&t))
            .unwrap_or_default();
        m.irqs = irqs;
        m.irq_affinity = irq_affinity(root);
        m.cpus = present.len().max(irq_cpus);
        m.read_cpus(root);
        for k in 0..16 {
            let base = format!("/sys/devices/system/cpu/cpu0/cpuidle/state{k}");
            let Some(name) = read(root, &format!("{base}/name")) else {
                break;
            };
            let lat = read(root, &format!("{base}/latency"))
                .and_then(|s| s.parse().ok())
                .unwrap_or(0);
            m.idle_states.push((name, lat));
        }
        m.thp = read(root, "/sys/kernel/mm/transparent_hugepage/enabled").and_then(|s| {
            let a = s.find('[')?;
            let b = s.find(']')?;
            (a < b).then(|| s[a + 1..b].to_string())
        });
        m.swap_devices = read(root, "/proc/swaps")
            .map(|t| {
                t.lines()
                    .skip(1)
                    .filter_map(|l| l.split_whitespace().next().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        m.virtualization = virtualization(root);
        m.counter_flags = read(root, "/proc/cpuinfo")
            .and_then(|t| {
                let l = t.lines().find(|l| l.starts_with("flags"))?;
                let (_, fl) = l.split_once(':')?;
                Some(
                    fl.split_whitespace()
                        .filter(|f| COUNTER_FLAGS.contains(f))
                        .map(str::to_string)
                        .collect(),
                )
            })
            .unwrap_or_default();
        m.clocksource = read(
            root,
            "/sys/devices/system/clocksource/clocksource0/current_clocksource",
        );
        m
    }

    /// Whether the CPU counter may be the time base here: Ok(why) or Err(why not).
    pub fn counter_qualifies(&self) -> Result<String, String> {
        crate::clock::qualifies(
            std::env::consts::ARCH,
            &self.counter_flags,
            self.clocksource.as_deref(),
        )
    }

    /// Each CPU's frequency governor and SMT siblings, under `root`.
    fn read_cpus(&mut self, root: &Path) {
        for cpu in 0..self.cpus {
            let base = format!("/sys/devices/system/cpu/cpu{cpu}");
            if let Some(g) = read(root, &format!("{base}/cpufreq/scaling_governor")) {
                self.governors.insert(cpu, g);
            }
            if let Some(sib) = read(root, &format!("{base}/topology/thread_siblings_list"))
                .and_then(|s| cpu_list(&s))
            {
                let others: Vec<usize> = sib.into_iter().filter(|&c| c != cpu).collect();
                if !others.is_empty() {
                    self.smt_siblings.insert(cpu, others);
                }
            }
        }
    }

    /// This machine, and this process's limits and access.
    pub fn probe() -> Machine {
        let mut m = Machine::read_files(Path::new("/"));
        let lim = |r| {
            let mut l = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            // SAFETY: getrlimit writes into the struct it is given.
            (unsafe { libc::getrlimit(r, &mut l) } == 0).then_some(l.rlim_cur)
        };
        m.memlock_bytes = lim(libc::RLIMIT_MEMLOCK).filter(|&v| v != libc::RLIM_INFINITY);
        m.rtprio = lim(libc::RLIMIT_RTPRIO);
        // SAFETY: geteuid has no preconditions.
        m.root = unsafe { libc::geteuid() } == 0;
        m.cpu_dma_latency = Some(
            std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/cpu_dma_latency")
                .is_ok(),
        );
        m
    }

    /// The findings, each with its advice.
    pub fn findings(&self) -> Vec<Finding> {
        let mut f = vec![];
        let mut add = |ok: bool, what: String, advice: &str| f.push(Finding::new(ok, what, advice));
        self.kernel_findings(&mut add);
        self.cpu_findings(&mut add);
        self.memory_and_access_findings(&mut add);
        self.time_base_findings(&mut add);
        f
    }

    /// The time base a run took, or (the doctor) whether the counter qualifies.
    fn time_base_findings(&self, add: &mut dyn FnMut(bool, String, &str)) {
        if let Some(tb) = &self.time_base {
            let ok = tb.calibration.is_some() || self.counter_qualifies().is_ok();
            return add(ok, tb.describe(), "stamps and release times cost a clock_gettime each (a few tens of ns); everything still works");
        }
        match self.counter_qualifies() {
            Ok(why) => add(
                true,
                format!("time base: runs read the calibrated CPU counter: {why}"),
                "",
            ),
            Err(why_not) => add(
                false,
                format!("time base: {why_not}"),
                "stamps and release times then cost a clock_gettime each (a few tens of ns); everything still works",
            ),
        }
    }

    /// Preemption model, isolated cores, RT throttling.
    fn kernel_findings(&self, add: &mut dyn FnMut(bool, String, &str)) {
        let p = &self.preemption;
        add(
            p == "PREEMPT_RT" || p.starts_with("PREEMPT_DYNAMIC (full"),
            format!("preemption: {p}"),
            if p == "PREEMPT_RT" {
                ""
            } else if p.starts_with("PREEMPT_DYNAMIC") {
                "boot with preempt=full (or a PREEMPT_RT kernel) for bounded wake-up latency; none and voluntary let kernel code run unpreempted for milliseconds"
            } else {
                "a PREEMPT_RT (or PREEMPT_DYNAMIC with preempt=full) kernel bounds wake-up latency; this one lets kernel code run unpreempted"
            },
        );
        let iso = self
            .cmdline
            .get("isolcpus")
            .or(self.cmdline.get("nohz_full"));
        add(
            iso.is_some(),
            match iso {
                Some(_) => format!(
                    "isolated cores: {}",
                    ["isolcpus", "nohz_full", "rcu_nocbs"]
                        .iter()
                        .filter_map(|k| self.cmdline.get(*k).map(|v| format!("{k}={v}")))
                        .collect::<Vec<_>>()
                        .join(" ")
                ),
                None => "no isolated cores (no isolcpus / nohz_full on the command line)".into(),
            },
            "isolcpus=N-M nohz_full=N-M rcu_nocbs=N-M on the kernel command line keeps the scheduler, the tick and RCU callbacks off the loops' cores",
        );
        match self.rt_runtime_us {
            Some(-1) => add(true, "RT throttling: off".into(), ""),
            Some(r) => add(
                false,
                format!(
                    "RT throttling: real-time tasks get {r} us of every {} us",
                    self.rt_period_us.unwrap_or(1_000_000)
                ),
                "a loop that spins past the budget is stopped for the rest of the period; echo -1 > /proc/sys/kernel/sched_rt_runtime_us turns the safety net off (only with loops you trust)",
            ),
            None => {}
        }
    }

    /// Frequency governor and idle states.
    fn cpu_findings(&self, add: &mut dyn FnMut(bool, String, &str)) {
        let slow: Vec<String> = self
            .governors
            .iter()
            .filter(|(_, g)| g.as_str() != "performance")
            .map(|(c, g)| format!("cpu{c} {g}"))
            .collect();
        if self.governors.is_empty() {
            add(
                true,
                "CPU frequency: no cpufreq governor (fixed, or the host's)".into(),
                "",
            );
        } else {
            add(
                slow.is_empty(),
                if slow.is_empty() {
                    "CPU frequency governor: performance on every core".into()
                } else {
                    format!("CPU frequency governor: {}", slow.join(", "))
                },
                "cpupower frequency-set -g performance: a core that clocks down takes longer to run a release and to wake",
            );
        }
        let deep: Vec<String> = self
            .idle_states
            .iter()
            .filter(|(_, l)| *l > 10)
            .map(|(n, l)| format!("{n} ({l} us)"))
            .collect();
        add(
            deep.is_empty(),
            if deep.is_empty() {
                "idle states: none deeper than 10 us".into()
            } else {
                format!("deep idle states: {}", deep.join(", "))
            },
            "flightloop holds /dev/cpu_dma_latency at 0 while it runs (cpu_dma_latency in [run]), which keeps cores out of deep states; idle=poll or processor.max_cstate=1 does it for the whole machine",
        );
    }

    /// Transparent huge pages, swap, virtualisation, this user's limits and access.
    fn memory_and_access_findings(&self, add: &mut dyn FnMut(bool, String, &str)) {
        add(
            self.thp.as_deref() != Some("always"),
            format!("transparent huge pages: {}", self.thp.as_deref().unwrap_or("unknown")),
            "echo madvise > /sys/kernel/mm/transparent_hugepage/enabled: with always, khugepaged compacts memory under the loops",
        );
        add(
            self.swap_devices.is_empty(),
            if self.swap_devices.is_empty() {
                "swap: none".into()
            } else {
                format!("swap: {}", self.swap_devices.join(", "))
            },
            "mlockall keeps the loops' memory resident, but a swapping machine stalls everything else, the supervisor included",
        );
        if let Some(v) = &self.virtualization {
            add(
                false,
                format!("virtualised: {v}"),
                "a vCPU can be descheduled by the host for milliseconds: tails here measure the host too; measure on bare metal for a flight computer's figures",
            );
        }
        if !self.root {
            let memlock_ok = self.memlock_bytes.is_none();
            add(
                memlock_ok,
                format!(
                    "memlock limit: {}",
                    self.memlock_bytes
                        .map_or("unlimited".to_string(), |b| format!("{} KiB", b / 1024))
                ),
                "add '<user> - memlock unlimited' to /etc/security/limits.conf (or setcap cap_ipc_lock+ep on the binary): mlockall needs it",
            );
            add(
                self.rtprio.is_some_and(|r| r >= 90),
                format!("rtprio limit: {}", self.rtprio.unwrap_or(0)),
                "add '<user> - rtprio 95' to /etc/security/limits.conf (or setcap cap_sys_nice+ep on the binary): SCHED_FIFO needs it",
            );
        }
        if let Some(ok) = self.cpu_dma_latency {
            add(
                ok,
                format!(
                    "/dev/cpu_dma_latency: {}",
                    if ok { "writable" } else { "not writable" }
                ),
                "run as root or give the user write access (a udev rule) so that runs can keep cores out of deep idle states",
            );
        }
    }

    /// What shares the cores that `cores` pins loops on: SMT siblings (busy with other work
    /// unless they are pinned or isolated too) and device interrupts served there.
    pub fn core_warnings(&self, cores: &[usize]) -> Vec<String> {
        let isolated = self
            .cmdline
            .get("isolcpus")
            .and_then(|s| cpu_list(s))
            .unwrap_or_default();
        let mut out = vec![];
        let mut seen = std::collections::BTreeSet::new();
        for &c in cores {
            if !seen.insert(c) {
                continue;
            }
            if let Some(sib) = self.smt_siblings.get(&c) {
                let busy: Vec<String> = sib
                    .iter()
                    .filter(|s| !cores.contains(s) && !isolated.contains(s))
                    .map(|s| s.to_string())
                    .collect();
                if !busy.is_empty() {
                    out.push(format!(
                        "core {c} shares its execution units with SMT sibling {} (not pinned by this set, not isolated): other work there slows the loops on {c}; pin both siblings or disable SMT",
                        busy.join(", ")
                    ));
                }
            }
            let served: Vec<&Irq> = self
                .irqs
                .get(&c)
                .map(|v| v.iter().collect())
                .unwrap_or_default();
            let routable = self.irq_affinity.get(&c).map_or(0, |v| v.len());
            if served.is_empty() && routable > 0 {
                out.push(format!(
                    "core {c} may be sent {routable} device interrupts (their smp_affinity_list includes it), though none has landed there yet; move them with /proc/irq/N/smp_affinity_list (or irqaffinity= on the command line)"
                ));
            }
            if let Some(irqs) = self.irqs.get(&c) {
                let mut top = irqs.clone();
                top.sort_by_key(|x| std::cmp::Reverse(x.2));
                let names: Vec<String> = top
                    .iter()
                    .take(4)
                    .map(|(irq, name, n)| format!("{irq} {name} ({n})"))
                    .collect();
                out.push(format!(
                    "core {c} serves device interrupts: {}{}; move them with /proc/irq/N/smp_affinity_list (or irqaffinity= on the command line)",
                    names.join(", "),
                    if top.len() > 4 {
                        format!(" and {} more", top.len() - 4)
                    } else {
                        String::new()
                    }
                ));
            }
        }
        out
    }
}

/// The doctor's text: facts, findings with advice, and the warnings for `cores`.
pub fn render(m: &Machine, cores: &[usize]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "kernel {} {}, {} CPUs",
        m.kernel_release.as_deref().unwrap_or("?"),
        m.kernel_version.as_deref().unwrap_or(""),
        m.cpus
    );
    for f in m.findings() {
        let _ = writeln!(s, "{} {}", if f.ok { "  ok  " } else { "  NOTE" }, f.what);
        if !f.ok && !f.advice.is_empty() {
            let _ = writeln!(s, "         {}", f.advice);
        }
    }
    let w = m.core_warnings(cores);
    if !cores.is_empty() {
        let _ = writeln!(
            s,
            "cores the loop set pins: {}",
            cores
                .iter()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        if w.is_empty() {
            let _ = writeln!(s, "  ok   no SMT sibling or device interrupt shares them");
        }
        for x in w {
            let _ = writeln!(s, "  NOTE {x}");
        }
    }
    s
}
