//! The fuzz targets on the stable toolchain, for a bounded time: every committed corpus file
//! (seeds and the regressions found so far) is replayed, then mutated (bit flips, bytes and
//! numbers replaced by edge values, ranges deleted or repeated, tokens inserted, seeds
//! spliced) for FLIGHTLOOP_FUZZ_SECS seconds per target (default 8). The mutations are
//! driven by a fixed seed, so a run repeats; a finding is written to
//! target/fuzz-findings/ and fails the test with the input. `fuzz/` runs the same targets
//! under libFuzzer for longer searches (`fuzz/run.sh`).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Edge values spliced in where a number stands.
const NUMBERS: &[&str] = &[
    "0",
    "-0.0",
    "-1",
    "1",
    "2",
    "0.5",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551616",
    "1e6",
    "65",
    "4294967295",
    "1000000000",
];

/// Tokens of the formats (TOML, JSON and the field vocabulary).
const TOKENS: &[&str] = &[
    "\n[[loop]]\n",
    "\n[mavlink]\n",
    "\n[zenoh]\n",
    "\n[zenoh.hosts.main]\n",
    "listen = [\"tcp/127.0.0.1:0\"]\n",
    "endpoints = [\"255.255.255.255:14550\"]\n",
    "\n[grid]\n",
    "\n[random]\n",
    "runs_per_point = 9223372036854775807\n",
    "\n[[fault]]\n",
    "\n[run]\n",
    "\n[topic.\"x\"]\n",
    "name = \"a\"\n",
    "kind = \"drop\"\n",
    "rate_hz = 0\n",
    "core = 99\n",
    "trigger = \"in\"\n",
    "phase = \"auto\"\n",
    "lockstep = true\n",
    "armed = true\n",
    "params = {}\n",
    "field = \"values[99]\"\n",
    "[[]]",
    "[]",
    "{}",
    "\"\"",
    ",",
    "=",
    "\"",
    "[",
    "]",
    "{",
    "}",
    ":",
    "null",
    "true",
    "-",
    "\"A\": [[1e308]]",
    "\"T\": -0.01",
    "\"poles\": []",
    "\"num\": [0]",
    "\"den\": [0, 0]",
    "kind = \"fixed-wing\"\n",
    "kind = \"quadrotor\"\n",
    "max_deflection_rad = -0.5\n",
    "values[0]",
    "position_ned[2]",
    "\u{0}",
    "\u{feff}",
    "é",
];

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

fn mutate(rng: &mut Lcg, input: &[u8], seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = v.len();
        match rng.below(7) {
            0 if len > 0 => {
                let i = rng.below(len);
                v[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                v[i] = [0u8, 0xff, 0x7f, 0x80, b'9', b'-', b'.', b'e'][rng.below(8)];
            }
            2 if len > 0 => {
                let i = rng.below(len);
                let n = (1 + rng.below(16)).min(len - i);
                v.drain(i..i + n);
            }
            3 if len > 0 => {
                let i = rng.below(len);
                let n = (1 + rng.below(32)).min(len - i);
                let part: Vec<u8> = v[i..i + n].to_vec();
                let at = rng.below(len);
                v.splice(at..at, part);
            }
            4 => {
                let t = TOKENS[rng.below(TOKENS.len())].as_bytes();
                let at = rng.below(len + 1);
                v.splice(at..at, t.iter().copied());
            }
            5 => {
                // A number (a run of digits, with its sign and point) becomes an edge value.
                let starts: Vec<usize> = (0..len)
                    .filter(|&i| v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_digit()))
                    .collect();
                if starts.is_empty() {
                    continue;
                }
                let s = starts[rng.below(starts.len())];
                let mut e = s;
                while e < len && (v[e].is_ascii_digit() || v[e] == b'.' || v[e] == b'e') {
                    e += 1;
                }
                let n = NUMBERS[rng.below(NUMBERS.len())].as_bytes();
                v.splice(s..e, n.iter().copied());
            }
            _ => {
                let other = &seeds[rng.below(seeds.len())];
                let cut = rng.below(len + 1);
                let from = rng.below(other.len() + 1);
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
        }
    }
    v.truncate(64 * 1024);
    v
}

fn corpus(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut files: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .map(|e| (e.path(), std::fs::read(e.path()).unwrap()))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no corpus", dir.display());
    files
}

/// The input a target is on and since when, for the watchdog.
type Current = std::sync::Arc<std::sync::Mutex<(Vec<u8>, Instant, bool)>>;

/// Watches `cur`: an input still running after 20 s is a hang; it is saved and the test
/// process ends (a hung call cannot be unwound).
fn watchdog(target: &'static str, cur: Current) {
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_secs(1));
        let g = cur.lock().unwrap();
        if g.2 {
            return;
        }
        if g.1.elapsed() > Duration::from_secs(20) {
            let path = save(target, &g.0);
            eprintln!(
                "fuzz target {target} hangs (over 20 s on one input); input saved to {}:\n{}",
                path.display(),
                String::from_utf8_lossy(&g.0[..g.0.len().min(2000)])
            );
            std::process::exit(101);
        }
    });
}

fn save(target: &str, input: &[u8]) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-findings");
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("{target}-{:016x}", fnv(input)));
    let _ = std::fs::write(&path, input);
    path
}

/// Runs `f` on `input`; a panic or an input that takes over 10 s is a finding.
fn judge(target: &str, f: fn(&[u8]), input: &[u8], what: &str, cur: &Current) {
    {
        let mut g = cur.lock().unwrap();
        g.0.clear();
        g.0.extend_from_slice(input);
        g.1 = Instant::now();
    }
    let t0 = Instant::now();
    let r = catch_unwind(AssertUnwindSafe(|| f(input)));
    let took = t0.elapsed();
    let problem = match r {
        Err(e) => Some(format!(
            "panicked: {}",
            e.downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        )),
        Ok(()) if took > Duration::from_secs(10) => Some(format!("took {took:?} (a hang)")),
        Ok(()) => None,
    };
    if let Some(p) = problem {
        let path = save(target, input);
        panic!(
            "fuzz target {target} on {what} {p}\ninput saved to {} (add it to fuzz/corpus/{target}/ once fixed):\n{}",
            path.display(),
            String::from_utf8_lossy(&input[..input.len().min(2000)])
        );
    }
}

fn fnv(b: &[u8]) -> u64 {
    b.iter().fold(0xcbf29ce484222325u64, |h, x| {
        (h ^ *x as u64).wrapping_mul(0x100000001b3)
    })
}

fn fuzz(target: &'static str) {
    let cur: Current = std::sync::Arc::new(std::sync::Mutex::new((vec![], Instant::now(), false)));
    watchdog(target, cur.clone());
    let f = flightloop::fuzz_targets::TARGETS
        .iter()
        .find(|(n, _)| *n == target)
        .unwrap()
        .1;
    let files = corpus(target);
    for (path, input) in &files {
        judge(target, f, input, &path.display().to_string(), &cur);
    }
    let secs: f64 = std::env::var("FLIGHTLOOP_FUZZ_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(8.0);
    let seeds: Vec<Vec<u8>> = files.into_iter().map(|(_, b)| b).collect();
    let mut rng = Lcg(fnv(target.as_bytes()));
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut runs = 0u64;
    let mut current = seeds[0].clone();
    while Instant::now() < end {
        // Mostly walk on from the last input, sometimes restart from a seed.
        if rng.below(8) == 0 {
            current = seeds[rng.below(seeds.len())].clone();
        }
        current = mutate(&mut rng, &current, &seeds);
        judge(target, f, &current, &format!("mutation {runs}"), &cur);
        runs += 1;
    }
    cur.lock().unwrap().2 = true;
    eprintln!(
        "fuzz {target}: {} corpus files, {runs} mutations in {secs} s",
        seeds.len()
    );
}

#[test]
fn fuzz_loopset() {
    fuzz("loopset");
}

#[test]
fn fuzz_fault_file() {
    fuzz("fault_file");
}

#[test]
fn fuzz_design_json() {
    fuzz("design_json");
}

#[test]
fn fuzz_vehicle() {
    fuzz("vehicle");
}

#[test]
fn fuzz_control() {
    fuzz("control");
}

#[test]
fn fuzz_inject() {
    fuzz("inject");
}

#[test]
fn fuzz_campaign() {
    fuzz("campaign");
}

#[test]
fn fuzz_tables() {
    fuzz("tables");
}

#[test]
fn every_target_has_a_test_and_a_corpus() {
    let names: Vec<&str> = flightloop::fuzz_targets::TARGETS
        .iter()
        .map(|(n, _)| *n)
        .collect();
    let me = include_str!("fuzz.rs");
    for n in names {
        assert!(
            me.contains(&format!("fn fuzz_{n}()")),
            "no test for target {n}"
        );
        corpus(n);
    }
}
