//! flightloop-bench: criterion micro-benchmarks of the runtime (`cargo bench -p
//! flightloop-bench`): a bus hop, the checks and clocks on it, the fault engine, the
//! executive's bookkeeping. It depends on the runtime alone.
//!
//! The loop-set benchmarks, each against a baseline in the same run (`ipc`, `wakeup`, `e2e`,
//! `scale`, `faults`, `laws`, `compare`), are the flightloop binary's `bench` command
//! (`src/bench` of the flightloop crate), so every binary built on flightloop has them;
//! their committed results are in `baseline/` and `README.md` here.
