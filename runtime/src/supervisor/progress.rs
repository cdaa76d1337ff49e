//! The progress bar of a run, from the loops' stats snapshots.

use super::LostInstance;
use crate::bus;
use crate::clock::now_ns;
use crate::config::Resolved;
use crate::port;

/// The progress bar of a run: simulated (or wall) time from the loops' stats snapshots, the
/// releases of the slowest loop against its schedule, and the deadline misses and input
/// faults so far. Hidden when stderr is not a terminal.
pub(super) struct Progress {
    bar: indicatif::ProgressBar,
    loops: Vec<(String, f64, port::Subscriber<crate::msg::LoopStatsSnapshot>)>,
    /// The newest snapshot of each loop's current process.
    last: Vec<Option<crate::msg::LoopStatsSnapshot>>,
    last_ns: u64,
    /// The supervisor's iceoryx2 node (after the subscribers: dropped last, cleanly).
    _node: Option<bus::Bus>,
}

impl Progress {
    pub(super) fn new(resolved: &Resolved, run_id: &str, verbose: bool) -> Progress {
        let duration = resolved.set.run.duration_s;
        let bar = if verbose {
            indicatif::ProgressBar::new((duration * 10.0).ceil() as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos:>5}/{len} ds  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix(if resolved.set.run.lockstep {
            "sim time"
        } else {
            "run time"
        });
        let mut loops = vec![];
        let mut node = None;
        // Subscribed even without a bar: the last snapshot of a process that dies is what
        // the report keeps of it.
        {
            if let Ok(b) = bus::Bus::new(run_id, "supervisor") {
                for lp in &resolved.set.loops {
                    let topic = crate::node::stats_topic(&lp.name);
                    if let Ok(s) = b.subscriber(&topic, bus::Qos::latest(), u64::MAX) {
                        loops.push((lp.name.clone(), lp.rate_hz as f64, s));
                    }
                }
                node = Some(b);
            }
        }
        let last = vec![None; loops.len()];
        Progress {
            bar,
            loops,
            last,
            last_ns: 0,
            _node: node,
        }
    }

    /// The last snapshot of loop `name` as a lost instance's counts.
    pub(super) fn last_of(&self, name: &str) -> Option<LostInstance> {
        let i = self.loops.iter().position(|(n, _, _)| n == name)?;
        self.last[i].map(|s: crate::msg::LoopStatsSnapshot| LostInstance {
            releases: s.releases,
            skipped: s.skipped,
            deadline_misses: s.deadline_misses,
            input_faults: s.input_faults,
            faults_injected: s.faults_injected,
        })
    }

    /// Reads the snapshots; returns the processes seen for the first time after a restart
    /// (loop, pid, estimated first release [ns]).
    pub(super) fn update(&mut self) -> Vec<(String, u32, u64)> {
        let now = now_ns();
        let mut new = vec![];
        for (i, (name, rate, sub)) in self.loops.iter_mut().enumerate() {
            if let Ok(Some(s)) = sub.latest(0) {
                if s.fresh {
                    let prev = self.last[i].map(|p| p.header.instance);
                    if prev.is_some_and(|p| p != s.sample.header.instance) {
                        // Releases so far, one period apart, the newest just before the stamp.
                        let period = (1e9 / *rate) as u64;
                        let first = s
                            .sample
                            .header
                            .stamp_ns
                            .saturating_sub(s.sample.releases.saturating_sub(1) * period);
                        new.push((name.clone(), s.sample.header.instance, first));
                    }
                    self.last[i] = Some(s.sample);
                }
            }
        }
        if self.bar.is_hidden() || now < self.last_ns + 100_000_000 {
            return new;
        }
        self.last_ns = now;
        let (mut t_s, mut misses, mut faults) = (f64::INFINITY, 0, 0);
        let mut seen = 0;
        for (s, (_, rate, _)) in self.last.iter().zip(&self.loops) {
            let Some(s) = s else { continue };
            seen += 1;
            t_s = t_s.min(s.releases as f64 / *rate);
            misses += s.deadline_misses + s.skipped;
            // Sequence gaps count lost samples only, not those a slower reader of a faster
            // topic skips by design.
            faults += s.input_faults.iter().sum::<u64>();
        }
        if seen == 0 {
            return new;
        }
        self.bar.set_position((t_s * 10.0) as u64);
        self.bar.set_message(format!(
            "{seen}/{} loops, {misses} misses, {faults} input faults",
            self.loops.len()
        ));
        new
    }

    pub(super) fn finish(&self) {
        self.bar.finish_and_clear();
    }

    /// A line above the bar (or on stderr without one).
    pub(super) fn println(&self, line: &str) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }
}
