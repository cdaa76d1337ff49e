//! The doctor's parsing, on fixture trees of /proc and /sys (so it passes on any machine):
//! `vm` is this development machine's kind (a Firecracker VM, PREEMPT_DYNAMIC, nothing
//! tuned), `rt` a tuned PREEMPT_RT box with isolated cores and some mistakes left in,
//! `dynfull` / `dynnone` the two ways a dynamic kernel reports its mode.

use flightloop_runtime::machine::{cpu_list, Machine};
use std::path::PathBuf;

fn fixture(name: &str) -> Machine {
    let root: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "tests",
        "fixtures",
        "machine",
        name,
    ]
    .iter()
    .collect();
    Machine::read_files(&root)
}

fn finding(m: &Machine, starts: &str) -> (bool, String, String) {
    m.findings()
        .into_iter()
        .find(|f| f.what.starts_with(starts))
        .map(|f| (f.ok, f.what, f.advice))
        .unwrap_or_else(|| panic!("no finding {starts:?} in {:?}", m.findings()))
}

#[test]
fn cpu_lists_parse_as_the_kernel_writes_them() {
    assert_eq!(cpu_list("0-3,6,8-9"), Some(vec![0, 1, 2, 3, 6, 8, 9]));
    assert_eq!(cpu_list("nohz,domain,2-3"), Some(vec![2, 3]));
    assert_eq!(cpu_list("5"), Some(vec![5]));
    assert_eq!(cpu_list(""), Some(vec![]));
    assert_eq!(cpu_list("3-1"), None);
    assert_eq!(cpu_list("x-y"), None);
}

#[test]
fn an_untuned_vm_is_described_with_its_advice() {
    let m = fixture("vm");
    assert_eq!(m.kernel_release.as_deref(), Some("6.18.44-fc-v1782"));
    assert_eq!(
        m.preemption,
        "PREEMPT_DYNAMIC (mode unknown: debugfs not mounted, no preempt= given)"
    );
    assert_eq!(m.cpus, 2);
    assert!(m.cmdline.is_empty());
    assert_eq!(
        (m.rt_runtime_us, m.rt_period_us),
        (Some(950_000), Some(1_000_000))
    );
    assert!(m.governors.is_empty());
    assert_eq!(
        m.idle_states,
        vec![("POLL".to_string(), 0), ("haltpoll".to_string(), 1)]
    );
    assert!(m.smt_siblings.is_empty());
    assert_eq!(m.thp.as_deref(), Some("madvise"));
    assert!(m.swap_devices.is_empty());
    assert_eq!(
        m.virtualization.as_deref(),
        Some("a hypervisor (the CPU's hypervisor flag)")
    );
    // The findings: preemption, isolation, throttling and the VM are notes with advice;
    // THP, swap and idle states are fine.
    let (ok, _, advice) = finding(&m, "preemption");
    assert!(!ok && advice.contains("preempt=full"));
    assert!(!finding(&m, "no isolated cores").0);
    let (ok, what, _) = finding(&m, "RT throttling");
    assert!(
        !ok && what.contains("950000 us of every 1000000 us"),
        "{what}"
    );
    assert!(!finding(&m, "virtualised").0);
    assert!(finding(&m, "transparent huge pages: madvise").0);
    assert!(finding(&m, "swap: none").0);
    assert!(finding(&m, "idle states: none deeper").0);
    // Interrupts by the CPU that served them (this machine's /proc/interrupts, first 20
    // lines): core 1 served the block device's requests, among others.
    let on1 = m.core_warnings(&[1]);
    assert_eq!(on1.len(), 1, "{on1:?}");
    assert!(
        on1[0].starts_with(
            "core 1 serves device interrupts: 36 virtio1-req.0 (907859), 42 virtio3-tx (25611), 31 virtio0-stats (4685), 38 virtio2-input.0 (4372) and 3 more;"
        ),
        "{on1:?}"
    );
}

#[test]
fn a_tuned_rt_box_is_recognised_and_its_leftover_mistakes_named() {
    let m = fixture("rt");
    assert_eq!(m.preemption, "PREEMPT_RT");
    assert_eq!(m.cmdline["isolcpus"], "nohz,domain,2-3");
    assert_eq!(m.cmdline["nohz_full"], "2-3");
    assert_eq!(m.cmdline["irqaffinity"], "0-1");
    assert_eq!(m.cpus, 4);
    assert!(finding(&m, "preemption: PREEMPT_RT").0);
    let (ok, what, _) = finding(&m, "isolated cores");
    assert!(
        ok && what.contains("isolcpus=nohz,domain,2-3 nohz_full=2-3 rcu_nocbs=2-3"),
        "{what}"
    );
    assert!(finding(&m, "RT throttling: off").0);
    let (ok, what, advice) = finding(&m, "CPU frequency governor");
    assert!(
        !ok && what == "CPU frequency governor: cpu1 powersave",
        "{what}"
    );
    assert!(advice.contains("performance"));
    let (ok, what, _) = finding(&m, "deep idle states");
    assert!(!ok && what == "deep idle states: C6 (133 us)", "{what}");
    assert!(!finding(&m, "transparent huge pages: always").0);
    assert!(!finding(&m, "swap: /dev/sda2").0);
    assert!(m.virtualization.is_none());
    assert_eq!(m.smt_siblings[&0], vec![2]);
    assert_eq!(m.smt_siblings[&3], vec![1]);
    // Loops on core 2 (isolated) and 3: core 2's sibling 0 is neither pinned nor isolated,
    // and eth0 interrupts land on core 2; core 3's sibling 1 is not isolated either, and
    // the disk's interrupts reach core 3 too.
    let w = m.core_warnings(&[2, 3, 2]);
    assert_eq!(w.len(), 4, "{w:?}");
    assert!(w[0].starts_with("core 2 shares its execution units with SMT sibling 0"));
    assert!(w[1].starts_with("core 2 serves device interrupts: 16 eth0 (181234)"));
    assert!(w[2].starts_with("core 3 shares its execution units with SMT sibling 1"));
    assert!(w[3].starts_with("core 3 serves device interrupts: 17 ahci[0000:00:17.0] (12)"));
    // Where the interrupts may go (smp_affinity_list), beside where they went: core 1 may be
    // sent the timer's and the disk's, though none has landed there.
    assert_eq!(m.irq_affinity[&2], vec![16]);
    assert_eq!(m.irq_affinity[&1], vec![0, 17]);
    let w = m.core_warnings(&[1, 3]);
    assert!(
        w.iter()
            .any(|x| x.starts_with("core 1 may be sent 2 device interrupts")),
        "{w:?}"
    );
    assert!(
        w.iter().all(|x| !x.starts_with("core 3 may be sent")),
        "{w:?}"
    );
    // Pinning both siblings removes the SMT warnings; the timer line and LOC are not
    // device interrupts of a pinned core.
    let w = m.core_warnings(&[0, 2]);
    assert!(w.iter().all(|x| !x.contains("SMT")), "{w:?}");
    assert!(
        w.iter()
            .any(|x| x.starts_with("core 0 serves device interrupts: 17 ahci")),
        "{w:?}"
    );
}

#[test]
fn a_dynamic_kernel_reports_its_current_mode() {
    assert_eq!(fixture("dynfull").preemption, "PREEMPT_DYNAMIC (full)");
    assert!(finding(&fixture("dynfull"), "preemption").0);
    let none = fixture("dynnone");
    assert_eq!(
        none.preemption,
        "PREEMPT_DYNAMIC (none, from the command line)"
    );
    assert!(!finding(&none, "preemption").0);
}

#[test]
fn the_time_base_finding_says_whether_the_cpu_counter_qualifies_and_why_not() {
    // This development machine's kind: an invariant TSC that is the kernel's clocksource.
    let vm = fixture("vm");
    for f in ["constant_tsc", "nonstop_tsc", "rdtscp", "tsc_known_freq"] {
        assert!(
            vm.counter_flags.iter().any(|x| x == f),
            "{f}: {:?}",
            vm.counter_flags
        );
    }
    assert_eq!(vm.clocksource.as_deref(), Some("tsc"));
    // The arch of the fixture is x86_64; on another host the finding is about that host's arch.
    if std::env::consts::ARCH == "x86_64" {
        let (ok, what, _) = finding(&vm, "time base");
        assert!(ok && what.contains("calibrated CPU counter"), "{what}");
        // The tuned box was left on hpet: a note naming the clocksource and the way back.
        let (ok, what, advice) = finding(&fixture("rt"), "time base");
        assert!(
            !ok && what.contains("hpet") && what.contains("CLOCK_MONOTONIC"),
            "{what}"
        );
        assert!(advice.contains("clock_gettime"), "{advice}");
    }
    // A run's machine.json carries the base it took, and the finding names that instead.
    let mut run = vm.clone();
    run.time_base = Some(flightloop_runtime::clock::TimeBase::monotonic(
        "[run] time_base = \"monotonic\"",
    ));
    let (_, what, _) = finding(&run, "time base");
    assert!(
        what.contains("CLOCK_MONOTONIC") && what.contains("time_base"),
        "{what}"
    );
}
