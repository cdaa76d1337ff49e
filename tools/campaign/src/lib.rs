//! Campaigns: many lockstep runs of one loop set, each with its own values of what the
//! campaign file varies, and one verdict over all of them.
//!
//! A campaign file names a loop set and what varies per run:
//!
//! ```toml
//! [campaign]
//! name = "attitude-gain"
//! config = "../quadrotor.toml"     # relative to this file; default: the embedded set
//! seed = 7                         # every run's seed derives from it and the run's index
//! runs_per_point = 2               # runs per grid point (each with its own random draws)
//! duration_s = 20                  # overrides run.duration_s
//! faults = ["../faults/actuator.toml"]   # [[fault]] tables added to the set
//! pass = "path_error_m.max < 2 and envelope.tilt_deg.max < 45"
//!
//! [grid]                           # every combination of these values
//! "attitude.wn" = [8.0, 12.0, 16.0]
//!
//! [random]                         # drawn per run from the run's seed
//! "plant.seed" = { seed = true }
//! "plant.wind_ned[0]" = { uniform = [0.0, 8.0] }
//! ```
//!
//! A key is `LOOP.PARAM` (a `[loop.params]` entry, `PARAM[i]` for an element of an array),
//! `run.FIELD`, or `fault.NAME.FIELD` (a `[[fault]]` table by name). Runs are lockstep, so a
//! run index gives the same trajectory on any machine; they run `--jobs` at a time, a
//! finished one (its `summary.json`) is not run again, and `--shard i/n` runs the indices
//! with `index % n == i`. The report (`campaign.json`, `campaign.md`) is built from the runs'
//! summaries alone: `campaign merge` of the shards gives the one-machine report.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

pub mod slurm;

use flightloop_runtime::fault::Rng;
use flightloop_runtime::report::Report;

/// The `[campaign]` table.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Head {
    pub name: String,
    /// The loop set, relative to the campaign file (default: the embedded set).
    pub config: Option<String>,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "one")]
    pub runs_per_point: usize,
    pub duration_s: Option<f64>,
    /// Fault files (relative to this file) whose `[[fault]]` tables join the loop set.
    #[serde(default)]
    pub faults: Vec<String>,
    /// The pass criterion: `metric OP number`, joined by `and` / `or` (`and` binds first).
    pub pass: Option<String>,
}

fn one() -> usize {
    1
}

/// A random draw per run.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Draw {
    /// Uniform on [lowest, highest].
    pub uniform: Option<[f64; 2]>,
    /// One of these values.
    pub choice: Option<Vec<toml::Value>>,
    /// A fresh seed (an integer below 2^31).
    #[serde(default)]
    pub seed: bool,
}

/// A campaign file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    pub campaign: Head,
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
    #[serde(default)]
    pub random: BTreeMap<String, Draw>,
}

/// One run of a campaign: its index, grid point, seed and the values it sets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub index: usize,
    pub point: usize,
    pub seed: u64,
    pub values: BTreeMap<String, toml::Value>,
}

/// What one run gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub spec: RunSpec,
    /// Empty when the run flew; else why it did not (invalid config, failed run).
    pub error: String,
    pub metrics: BTreeMap<String, f64>,
    /// FNV-1a 64 of the run's trajectory.csv (hex): equal for a rerun of the same index.
    pub digest: String,
    /// The pass criterion's verdict, given by the report (None without a criterion, or for
    /// a run that did not fly): a changed criterion needs no run again.
    pub pass: Option<bool>,
}

/// The most runs a campaign holds: each is planned (its spec, a few hundred bytes) before the
/// first flies, and 100,000 one-minute missions are weeks of one machine's time.
pub const MAX_RUNS: usize = 100_000;

/// Reads and checks a campaign file.
pub fn load(path: &Path) -> Result<Campaign> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the campaign {}", path.display()))?;
    parse(&text, &path.display().to_string())
}

/// Checks the campaign file `name` whose text is `text`.
pub fn parse(text: &str, name: &str) -> Result<Campaign> {
    let c: Campaign =
        toml::from_str(text).with_context(|| format!("{name}: not a campaign file"))?;
    let mut p = vec![];
    if c.campaign.runs_per_point == 0 {
        p.push("campaign.runs_per_point: must be at least 1".to_string());
    }
    let runs = c
        .grid
        .values()
        .try_fold(c.campaign.runs_per_point, |n, v| n.checked_mul(v.len()));
    if runs.is_none_or(|n| n > MAX_RUNS) {
        p.push(format!(
            "campaign: {} grid points x runs_per_point {} is more than {MAX_RUNS} runs; split it into campaigns (or shards of one) of fewer",
            c.grid
                .values()
                .map(|v| v.len().to_string())
                .collect::<Vec<_>>()
                .join(" x "),
            c.campaign.runs_per_point
        ));
    }
    if c.campaign
        .duration_s
        .is_some_and(|d| !(d.is_finite() && d > 0.0))
    {
        p.push("campaign.duration_s: must be positive".into());
    }
    for (k, v) in &c.grid {
        if v.is_empty() {
            p.push(format!("grid.{k:?}: give at least one value"));
        }
        if c.random.contains_key(k) {
            p.push(format!("random.{k:?}: also in [grid]; vary a key one way"));
        }
    }
    for (k, d) in &c.random {
        let n = d.uniform.is_some() as u8 + d.choice.is_some() as u8 + d.seed as u8;
        if n != 1 {
            p.push(format!(
                "random.{k:?}: give exactly one of uniform = [lo, hi], choice = [...], seed = true"
            ));
        }
        if let Some([lo, hi]) = d.uniform {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                p.push(format!(
                    "random.{k:?}.uniform: [{lo}, {hi}]: give [lowest, highest]"
                ));
            }
        }
        if d.choice.as_ref().is_some_and(|c| c.is_empty()) {
            p.push(format!("random.{k:?}.choice: give at least one value"));
        }
    }
    if let Some(e) = &c.campaign.pass {
        if let Err(why) = Criterion::parse(e) {
            p.push(format!("campaign.pass: {why}"));
        }
    }
    if !p.is_empty() {
        bail!("{name}:\n  {}", p.join("\n  "));
    }
    Ok(c)
}

impl Campaign {
    /// Grid points times runs per point.
    pub fn len(&self) -> usize {
        self.points() * self.campaign.runs_per_point
    }

    /// True for a campaign of no run (never: a grid has a value per key).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn points(&self) -> usize {
        self.grid.values().map(Vec::len).product()
    }

    /// Run `index`: its grid point's values and its random draws from its own seed.
    pub fn spec(&self, index: usize) -> RunSpec {
        let point = index / self.campaign.runs_per_point;
        let mut values = BTreeMap::new();
        let mut rest = point;
        // The last key varies fastest.
        for (k, vs) in self.grid.iter().rev() {
            values.insert(k.clone(), vs[rest % vs.len()].clone());
            rest /= vs.len();
        }
        let seed =
            Rng::new(self.campaign.seed ^ (index as u64).wrapping_mul(0x9e37_79b9)).next_u64();
        let mut rng = Rng::new(seed);
        for (k, d) in &self.random {
            let v = if let Some([lo, hi]) = d.uniform {
                toml::Value::Float(lo + (hi - lo) * rng.uniform())
            } else if let Some(c) = &d.choice {
                c[(rng.next_u64() % c.len() as u64) as usize].clone()
            } else {
                toml::Value::Integer((rng.next_u64() % (1 << 31)) as i64)
            };
            values.insert(k.clone(), v);
        }
        RunSpec {
            index,
            point,
            seed,
            values,
        }
    }
}

/// Sets `key` (see the module doc) to `value` in the loop set `set`.
pub fn apply(set: &mut toml::Table, key: &str, value: &toml::Value) -> Result<(), String> {
    let (head, rest) = key
        .split_once('.')
        .ok_or_else(|| format!("{key:?}: give LOOP.PARAM, run.FIELD or fault.NAME.FIELD"))?;
    let (field, index) = match rest.rsplit_once('[') {
        Some((f, i)) => {
            let i: usize = i
                .strip_suffix(']')
                .and_then(|i| i.parse().ok())
                .ok_or_else(|| format!("{key:?}: an element is NAME[i]"))?;
            (f, Some(i))
        }
        None => (rest, None),
    };
    let table: &mut toml::Table = match head {
        "run" => set
            .entry("run")
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .ok_or("run: not a table")?,
        "fault" => {
            let (name, f) = field
                .split_once('.')
                .ok_or_else(|| format!("{key:?}: a fault's field is fault.NAME.FIELD"))?;
            let t = named(set, "fault", name)?;
            return put(t, f, index, value, key);
        }
        name => named(set, "loop", name)?
            .entry("params")
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .ok_or_else(|| format!("loop {name:?}: params is not a table"))?,
    };
    put(table, field, index, value, key)
}

/// The table of array `array` (loop, fault) whose `name` is `name`.
fn named<'a>(
    set: &'a mut toml::Table,
    array: &str,
    name: &str,
) -> Result<&'a mut toml::Table, String> {
    let known: Vec<String> = set
        .get(array)
        .and_then(|a| a.as_array())
        .into_iter()
        .flatten()
        .filter_map(|t| t.get("name").and_then(|n| n.as_str()).map(str::to_string))
        .collect();
    set.get_mut(array)
        .and_then(|a| a.as_array_mut())
        .into_iter()
        .flatten()
        .filter_map(|t| t.as_table_mut())
        .find(|t| t.get("name").and_then(|n| n.as_str()) == Some(name))
        .ok_or_else(|| {
            format!(
                "no {array} is named {name:?}; the set has {}",
                known.join(", ")
            )
        })
}

fn put(
    t: &mut toml::Table,
    field: &str,
    index: Option<usize>,
    value: &toml::Value,
    key: &str,
) -> Result<(), String> {
    match index {
        None => {
            t.insert(field.to_string(), value.clone());
        }
        Some(i) => {
            let a = t
                .get_mut(field)
                .and_then(|v| v.as_array_mut())
                .ok_or_else(|| format!("{key:?}: {field} is not an array in the loop set"))?;
            let n = a.len();
            *a.get_mut(i)
                .ok_or_else(|| format!("{key:?}: {field} has {n} elements"))? = value.clone();
        }
    }
    Ok(())
}

/// The metrics of a run from its report, by name:
///
/// - `LOOP.COUNTER` for every counter of every loop (`plant.envelope.tilt_deg.max`) but the
///   runtime's own (`node::RUNTIME_COUNTERS`: they depend on scheduling), and
///   `COUNTER` over the loops that have it: the largest of `*.max`, the smallest of `*.min`,
///   the sum of the others (`failsafe_releases`, `saturations`);
/// - `NAME.rms` and `NAME.max` for every tracking error (`path_error_m.max`), also as
///   `LOOP.NAME.rms` / `.max`;
/// - `fault.NAME.injected`, `fault.NAME.detected` (1 or 0) and `fault.NAME.KEY` for each
///   measure of the fault's outcome (`fault.weak.max_tilt_deg`).
pub fn metrics(r: &Report) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    let mut across: BTreeMap<String, f64> = BTreeMap::new();
    for l in &r.loops {
        // The runtime's own counters depend on scheduling, not on the flight: a run index
        // must give the same metrics on any machine.
        let flight = l
            .counters
            .iter()
            .filter(|(k, _)| !flightloop_runtime::node::RUNTIME_COUNTERS.contains(&k.as_str()));
        for (k, &v) in flight {
            m.insert(format!("{}.{k}", l.name), v);
            across
                .entry(k.clone())
                .and_modify(|a| {
                    *a = if k.ends_with(".max") {
                        a.max(v)
                    } else if k.ends_with(".min") {
                        a.min(v)
                    } else {
                        *a + v
                    }
                })
                .or_insert(v);
        }
    }
    m.extend(across);
    for t in &r.tracking {
        for (q, v) in [("rms", t.rms), ("max", t.max)] {
            m.insert(format!("{}.{q}", t.name), v);
            m.insert(format!("{}.{}.{q}", t.loop_name, t.name), v);
        }
    }
    for f in &r.faults {
        m.insert(format!("fault.{}.injected", f.name), f.injected as f64);
        let seen = f.detections.iter().any(|d| d.count > 0);
        m.insert(format!("fault.{}.detected", f.name), seen as u8 as f64);
        for x in f.outcome.iter().flat_map(|o| &o.measures) {
            if let Some(v) = x.value {
                m.insert(format!("fault.{}.{}", f.name, x.key), v);
            }
        }
    }
    m
}

/// A pass criterion: comparisons joined by `and` / `or` (`and` binds first).
#[derive(Debug, Clone, PartialEq)]
pub struct Criterion {
    /// Disjunction of conjunctions of (metric, operator, bound).
    any: Vec<Vec<(String, String, f64)>>,
}

impl Criterion {
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut any = vec![];
        for alt in text.split(" or ") {
            let mut all = vec![];
            for c in alt.split(" and ") {
                let w: Vec<&str> = c.split_whitespace().collect();
                let [metric, op, bound] = w[..] else {
                    return Err(format!(
                        "{c:?}: write METRIC OP NUMBER (e.g. path_error_m.max < 2), joined by and / or"
                    ));
                };
                if !["<", "<=", ">", ">=", "==", "!="].contains(&op) {
                    return Err(format!("{c:?}: {op:?} is not one of < <= > >= == !="));
                }
                let b: f64 = bound
                    .parse()
                    .ok()
                    .filter(|b: &f64| b.is_finite())
                    .ok_or_else(|| format!("{c:?}: {bound:?} is not a finite number"))?;
                all.push((metric.to_string(), op.to_string(), b));
            }
            any.push(all);
        }
        Ok(Self { any })
    }

    /// The verdict on `m`; Err names a metric the run does not have.
    pub fn eval(&self, m: &BTreeMap<String, f64>) -> Result<bool, String> {
        let mut verdict = false;
        for all in &self.any {
            let mut ok = true;
            for (metric, op, b) in all {
                let Some(&v) = m.get(metric) else {
                    let near: Vec<&String> = m
                        .keys()
                        .filter(|k| k.ends_with(metric.rsplit('.').next().unwrap_or("")))
                        .take(6)
                        .collect();
                    return Err(format!(
                        "metric {metric:?} is not in this run's report; metrics ending alike: {near:?}"
                    ));
                };
                ok &= match op.as_str() {
                    "<" => v < *b,
                    "<=" => v <= *b,
                    ">" => v > *b,
                    ">=" => v >= *b,
                    "==" => v == *b,
                    _ => v != *b,
                };
            }
            verdict |= ok;
        }
        Ok(verdict)
    }

    /// The metrics it names.
    pub fn metrics(&self) -> Vec<String> {
        let mut v: Vec<String> = self.any.iter().flatten().map(|c| c.0.clone()).collect();
        v.sort();
        v.dedup();
        v
    }
}

/// FNV-1a 64 of a file, in hex ("" when it cannot be read).
fn digest(path: &Path) -> String {
    let Ok(b) = std::fs::read(path) else {
        return String::new();
    };
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for x in b {
        h ^= x as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The loop set the campaign varies, as a TOML table.
fn base_set(c: &Campaign, file: &Path) -> Result<toml::Table> {
    let text = match &c.campaign.config {
        Some(p) => {
            let path = file.parent().unwrap_or(Path::new(".")).join(p);
            std::fs::read_to_string(&path)
                .with_context(|| format!("campaign.config: cannot read {}", path.display()))?
        }
        None => flightloop_stack::DEFAULT_CONFIG.to_string(),
    };
    let mut t: toml::Table = toml::from_str(&text).context("campaign.config: not TOML")?;
    for f in &c.campaign.faults {
        let path = file.parent().unwrap_or(Path::new(".")).join(f);
        let ff: toml::Table = std::fs::read_to_string(&path)
            .with_context(|| format!("campaign.faults: cannot read {}", path.display()))
            .and_then(|t| toml::from_str(&t).context("campaign.faults: not TOML"))?;
        let Some(toml::Value::Array(tables)) = ff.get("fault").cloned() else {
            bail!("campaign.faults: {} has no [[fault]] table", path.display());
        };
        match t
            .entry("fault")
            .or_insert_with(|| toml::Value::Array(vec![]))
        {
            toml::Value::Array(a) => a.extend(tables),
            _ => bail!("campaign.config: fault is not an array of tables"),
        }
    }
    let run = t
        .entry("run")
        .or_insert_with(|| toml::Value::Table(Default::default()))
        .as_table_mut()
        .context("campaign.config: run is not a table")?;
    run.insert("lockstep".into(), toml::Value::Boolean(true));
    // Many runs, most deleted after their summary: no MCAP recording unless the loop set
    // asks for one (`[run] mcap = true` in the campaign's config).
    run.entry("mcap").or_insert(toml::Value::Boolean(false));
    if let Some(d) = c.campaign.duration_s {
        run.insert("duration_s".into(), toml::Value::Float(d));
    }
    Ok(t)
}

/// The loop set of run `spec`, checked against the registered kinds.
fn run_set(base: &toml::Table, spec: &RunSpec) -> Result<String, String> {
    let mut set = base.clone();
    for (k, v) in &spec.values {
        apply(&mut set, k, v)?;
    }
    let text = toml::to_string(&set).map_err(|e| e.to_string())?;
    let parsed = flightloop_runtime::config::parse(&text, None).map_err(|e| e.to_string())?;
    flightloop_runtime::config::validate(
        parsed,
        &flightloop_runtime::registry::infos(),
        flightloop_runtime::rt::cpu_count(),
        None,
    )
    .map_err(|e| e.to_string())?;
    Ok(text)
}

/// The summary in run directory `dir` when it is of `spec` (a finished run).
fn recorded(dir: &Path, spec: &RunSpec) -> Option<RunSummary> {
    std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<RunSummary>(&t).ok())
        .filter(|s| &s.spec == spec)
}

/// Runs `spec` in `dir` (unless its summary is there), keeping the run directory if `keep`.
fn run_one(
    exe: &Path,
    base: &toml::Table,
    spec: &RunSpec,
    dir: &Path,
    (keep, processes): (bool, bool),
) -> Result<RunSummary> {
    let summary_path = dir.join("summary.json");
    if let Some(s) = recorded(dir, spec) {
        return Ok(s);
    }
    std::fs::create_dir_all(dir)?;
    let mut s = RunSummary {
        spec: spec.clone(),
        error: String::new(),
        metrics: BTreeMap::new(),
        digest: String::new(),
        pass: None,
    };
    match run_set(base, spec) {
        Err(e) => s.error = format!("invalid loop set: {e}"),
        Ok(text) => {
            let cfg = dir.join("config.toml");
            std::fs::write(&cfg, text)?;
            let runs = dir.join("run");
            // `sim`: every loop in one thread; `run --lockstep`: a process per loop. The
            // same trajectory either way (tests/lockstep.rs).
            // No PNG plots: a campaign keeps each run's summary and track, not its plots.
            let how: &[&str] = match processes {
                true => &["run", "--lockstep"],
                false => &["sim", "--no-plots"],
            };
            let o = std::process::Command::new(exe)
                .arg(how[0])
                .arg(&cfg)
                .args(&how[1..])
                .arg("--json")
                .arg("--runs-dir")
                .arg(&runs)
                .stdin(std::process::Stdio::null())
                .output()
                .context("cannot run flightloop")?;
            match serde_json::from_slice::<Report>(&o.stdout) {
                Err(_) => {
                    s.error = format!(
                        "the run gave no report: {}",
                        String::from_utf8_lossy(&o.stderr).trim()
                    )
                }
                Ok(r) => {
                    s.metrics = metrics(&r);
                    let run_dir = runs.join(&r.run_id);
                    let traj = run_dir.join(flightloop_runtime::run_dir::TRAJECTORY);
                    s.digest = digest(&traj);
                    // Kept with the summary, so that the report can draw the worst runs.
                    if let Err(e) = write_track(&traj, &dir.join(TRACK)) {
                        s.error = format!("cannot write {TRACK}: {e}");
                    }
                    if !r.warnings.is_empty() {
                        s.error = r.warnings.join("; ");
                    }
                }
            }
            if !keep {
                let _ = std::fs::remove_dir_all(&runs);
                let _ = std::fs::remove_file(&cfg);
            }
        }
    }
    std::fs::write(&summary_path, serde_json::to_string_pretty(&s)?)?;
    Ok(s)
}

/// Options of `campaign`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out: PathBuf,
    pub jobs: usize,
    /// (i, n): run the indices with index % n == i.
    pub shard: Option<(usize, usize)>,
    pub keep: bool,
    /// A process per loop (`run --lockstep`) rather than `sim`'s one thread.
    pub processes: bool,
}

/// Parses `i/n`.
pub fn shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("give the shard as i/n, e.g. 0/4")?;
    let (i, n): (usize, usize) = (
        i.parse()
            .map_err(|_| format!("{i:?} is not a shard index"))?,
        n.parse()
            .map_err(|_| format!("{n:?} is not a shard count"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: the index is 0 .. n-1"));
    }
    Ok((i, n))
}

/// The bar of `runs` runs of campaign `name` (hidden when stderr is not a terminal).
fn progress_bar(name: &str, runs: usize, tty: bool) -> indicatif::ProgressBar {
    let bar = match tty {
        true => indicatif::ProgressBar::new(runs as u64),
        false => indicatif::ProgressBar::hidden(),
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} runs, {elapsed} elapsed, eta {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("campaign {name}"));
    bar
}

/// A fixed UDP address the base loop set's MAVLink bridges bind (`[mavlink] bind` or a
/// vehicle's, with a port other than 0), if any.
fn fixed_mavlink_port(base: &toml::Table) -> Option<String> {
    let m = base.get("mavlink")?.as_table()?;
    let default = "127.0.0.1:0".to_string();
    let mut binds = vec![m
        .get("bind")
        .and_then(|b| b.as_str())
        .map_or(default, str::to_string)];
    if let Some(v) = m.get("vehicles").and_then(|v| v.as_table()) {
        binds.extend(
            v.values()
                .filter_map(|t| t.get("bind")?.as_str().map(str::to_string)),
        );
    }
    binds
        .into_iter()
        .find(|b| b.rsplit_once(':').is_some_and(|(_, port)| port != "0"))
}

/// A campaign directory that holds runs of another campaign (its campaign.toml other than
/// `c` but for the pass criterion, which needs no run again, or its base.toml other than
/// `base`) is refused: resuming would mix runs of two specs in one verdict.
fn same_as_before(c: &Campaign, base: &toml::Table, out: &Path) -> Result<()> {
    let (Ok(old_c), Ok(old_b)) = (
        std::fs::read_to_string(out.join("campaign.toml")),
        std::fs::read_to_string(out.join("base.toml")),
    ) else {
        return Ok(());
    };
    let without_pass = |c: &Campaign| -> Result<String> {
        let mut c = c.clone();
        c.campaign.pass = None;
        Ok(toml::to_string(&c)?)
    };
    let before: Option<Campaign> = toml::from_str(&old_c).ok();
    let same_campaign = match &before {
        Some(b) => without_pass(b)? == without_pass(c)?,
        None => false,
    };
    let same_base = toml::from_str::<toml::Table>(&old_b).ok().as_ref() == Some(base);
    if !(same_campaign && same_base) {
        bail!(
            "--out {}: it holds runs of another campaign spec ({} changed since): give another --out, or remove it to run afresh",
            out.display(),
            match (same_campaign, same_base) {
                (false, false) => "campaign.toml and base.toml",
                (false, true) => "campaign.toml (grid, random draws, duration or runs)",
                _ => "base.toml (the loop set every run starts from)",
            }
        );
    }
    Ok(())
}

/// Every key of the grid and of the random draws at each value it can take (a random
/// range at both ends), each alone on the base set, checked as a loop set before any run
/// flies: a key that names nothing or a value out of range would otherwise fail every run.
fn check_values(c: &Campaign, base: &toml::Table) -> Result<(), String> {
    let first = c.spec(0);
    let mut tries: Vec<(String, toml::Value)> = vec![];
    for (k, vs) in &c.grid {
        tries.extend(vs.iter().map(|v| (format!("grid.{k:?}"), v.clone())));
    }
    for (k, d) in &c.random {
        let at = format!("random.{k:?}");
        if let Some([lo, hi]) = d.uniform {
            tries.push((at.clone(), toml::Value::Float(lo)));
            tries.push((at.clone(), toml::Value::Float(hi)));
        }
        for v in d.choice.iter().flatten() {
            tries.push((at.clone(), v.clone()));
        }
    }
    let mut problems: Vec<String> = vec![];
    for (at, v) in tries {
        let key = at.split_once('.').map_or("", |(_, k)| k).trim_matches('"');
        // The key alone on the base set: another key's fault is that key's line.
        let mut spec = first.clone();
        spec.values = BTreeMap::from([(key.to_string(), v.clone())]);
        if let Err(e) = run_set(base, &spec) {
            let line = format!("{at} = {v}: {}", e.replace('\n', " "));
            if !problems.contains(&line) {
                problems.push(line);
            }
        }
    }
    match problems.is_empty() {
        true => Ok(()),
        false => Err(format!(
            "refused before any run:\n  {}",
            problems.join("\n  ")
        )),
    }
}

/// The campaign of `file` and its base loop set, checked before any run (parallel jobs and
/// a fixed MAVLink port, every key and value, the spec of runs already in `o.out`), with its
/// directory made and the two written there.
fn prepare(file: &Path, o: &RunOptions) -> Result<(Campaign, toml::Table)> {
    let c = load(file)?;
    let base = base_set(&c, file)?;
    if o.jobs > 1 {
        if let Some(addr) = fixed_mavlink_port(&base) {
            bail!(
                "--jobs {}: the base loop set's [mavlink] binds the fixed address {addr}, which parallel runs cannot share; give --jobs 1, or bind port 0 (any free port) in the base config",
                o.jobs
            );
        }
    }
    check_values(&c, &base).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    same_as_before(&c, &base, &o.out)?;
    std::fs::create_dir_all(o.out.join("runs")).with_context(|| {
        format!(
            "--out {}: cannot make the campaign directory there (is it a file, or not writable?); give a directory",
            o.out.display()
        )
    })?;
    std::fs::write(o.out.join("campaign.toml"), toml::to_string(&c)?)?;
    std::fs::write(o.out.join("base.toml"), toml::to_string(&base)?)?;
    Ok((c, base))
}

/// The metrics a criterion names come from a run's report, so the first run to fly is
/// flown alone and the criterion checked on it before any other flies: a metric it lacks
/// stops the campaign there, naming the metrics that end alike.
fn first_run_has_the_metrics(
    c: &Campaign,
    base: &toml::Table,
    exe: &Path,
    todo: &[usize],
    o: &RunOptions,
) -> Result<()> {
    let (Some(pass), Some(&i)) = (&c.campaign.pass, todo.first()) else {
        return Ok(());
    };
    let crit = Criterion::parse(pass).map_err(anyhow::Error::msg)?;
    let dir = o.out.join("runs").join(format!("{i:05}"));
    let first = run_one(exe, base, &c.spec(i), &dir, (o.keep, o.processes))?;
    if !first.error.is_empty() {
        return Ok(());
    }
    if let Err(e) = crit.eval(&first.metrics) {
        bail!("campaign.pass: {e} (checked on run {i}, before the others fly)");
    }
    Ok(())
}

/// Runs the campaign `file` (its runs not yet done) and writes the report into `o.out`.
pub fn run(file: &Path, o: &RunOptions) -> Result<CampaignReport> {
    let (c, base) = prepare(file, o)?;
    let mine: Vec<usize> = (0..c.len())
        .filter(|i| o.shard.is_none_or(|(k, n)| i % n == k))
        .collect();
    // Resumable: a run whose summary is there (for the same spec) is not flown again.
    let (done_before, todo): (Vec<usize>, Vec<usize>) = mine.iter().partition(|&&i| {
        recorded(&o.out.join("runs").join(format!("{i:05}")), &c.spec(i)).is_some()
    });
    if !done_before.is_empty() {
        eprintln!(
            "campaign {}: {} of {} runs already done in {}, flying the other {}",
            c.campaign.name,
            done_before.len(),
            mine.len(),
            o.out.display(),
            todo.len()
        );
    }
    let exe = std::env::current_exe()?;
    first_run_has_the_metrics(&c, &base, &exe, &todo, o)?;
    let next = AtomicUsize::new(0);
    let done = Mutex::new((0usize, std::time::Instant::now()));
    let failures: Mutex<Vec<String>> = Mutex::new(vec![]);
    // A bar on a terminal; a line per run in a log.
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = progress_bar(&c.campaign.name, todo.len(), tty);
    std::thread::scope(|sc| {
        for _ in 0..o.jobs.max(1) {
            sc.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(&i) = todo.get(k) else { break };
                let spec = c.spec(i);
                let dir = o.out.join("runs").join(format!("{i:05}"));
                let outcome = run_one(&exe, &base, &spec, &dir, (o.keep, o.processes));
                let did_not_fly = match &outcome {
                    Err(e) => {
                        failures.lock().unwrap().push(format!("run {i}: {e:#}"));
                        true
                    }
                    Ok(r) => !r.error.is_empty(),
                };
                let mut d = done.lock().unwrap();
                d.0 += 1;
                bar.inc(1);
                if did_not_fly {
                    bar.println(format!("campaign {}: run {i} did not fly", c.campaign.name));
                }
                if !tty {
                    let per = d.1.elapsed().as_secs_f64() / d.0 as f64;
                    eprintln!(
                        "campaign {}: {}/{} runs, {:.0} s elapsed, eta {:.0} s",
                        c.campaign.name,
                        d.0,
                        todo.len(),
                        d.1.elapsed().as_secs_f64(),
                        per * (todo.len() - d.0) as f64
                    );
                }
            });
        }
    });
    bar.finish_and_clear();
    let failures = failures.into_inner().unwrap();
    if !failures.is_empty() {
        bail!("{}", failures.join("\n"));
    }
    report(&o.out)
}

/// Reruns index `index` of the campaign in `dir` into `dir/rerun-<index>` (kept) and
/// compares its trajectory digest with the campaign's record.
pub fn rerun(dir: &Path, index: usize) -> Result<(RunSummary, String)> {
    let file = dir.join("campaign.toml");
    let text = std::fs::read_to_string(&file).with_context(|| {
        format!(
            "{}: cannot read it: is {} a campaign directory (what `campaign FILE --out DIR` wrote)?",
            file.display(),
            dir.display()
        )
    })?;
    let c: Campaign = toml::from_str(&text)
        .with_context(|| format!("{}: not a campaign directory", dir.display()))?;
    if index >= c.len() {
        bail!(
            "--index {index}: the campaign has runs 0 .. {}",
            c.len() - 1
        );
    }
    let base_file = dir.join("base.toml");
    let base: toml::Table = toml::from_str(
        &std::fs::read_to_string(&base_file)
            .with_context(|| format!("{}: cannot read it", base_file.display()))?,
    )
    .with_context(|| format!("{}: not a loop set", base_file.display()))?;
    let recorded: Option<RunSummary> = std::fs::read_to_string(
        dir.join("runs")
            .join(format!("{index:05}"))
            .join("summary.json"),
    )
    .ok()
    .and_then(|t| serde_json::from_str(&t).ok());
    let out = dir.join(format!("rerun-{index:05}"));
    let _ = std::fs::remove_dir_all(&out);
    let s = run_one(
        &std::env::current_exe()?,
        &base,
        &c.spec(index),
        &out,
        (true, false),
    )?;
    let verdict = match recorded {
        None => "no record of this index in the campaign (not run yet, or another shard's)".into(),
        // A run that did not fly has no trajectory: nothing to compare (said, and an error).
        Some(r) if !r.error.is_empty() || !s.error.is_empty() || s.digest.is_empty() => format!(
            "did not fly, nothing to compare (campaign: {}; rerun: {})",
            if r.error.is_empty() { "flew" } else { &r.error },
            if s.error.is_empty() { "flew" } else { &s.error }
        ),
        Some(r) if r.digest == s.digest => {
            format!("trajectory digest {} equals the campaign's", s.digest)
        }
        Some(r) => format!(
            "trajectory digest {} differs from the campaign's {}",
            s.digest, r.digest
        ),
    };
    Ok((s, verdict))
}

/// Copies the run summaries of the shard directories `from` into `into` and writes the
/// report there.
pub fn merge(into: &Path, from: &[PathBuf]) -> Result<CampaignReport> {
    // A shard merged into itself (or into a folder of its own, or one holding it) would be
    // copied over itself: its files truncated to nothing. Refused before anything is written.
    let canonical = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let out = canonical(into);
    for d in from {
        let shard = canonical(d);
        if !d.join("campaign.toml").exists() {
            bail!(
                "{}: not a campaign directory (no campaign.toml): give the directories `campaign run --shard` wrote",
                d.display()
            );
        }
        if out.starts_with(&shard) || shard.starts_with(&out) {
            bail!(
                "--out {}: it is (or holds, or is inside) the shard {}; merge writes into a directory of its own, e.g. --out {}-merged",
                into.display(),
                d.display(),
                d.display()
            );
        }
    }
    let mut head: Option<String> = None;
    for d in from {
        let c = std::fs::read_to_string(d.join("campaign.toml"))
            .with_context(|| format!("{}: not a campaign directory", d.display()))?;
        match &head {
            None => head = Some(c.clone()),
            Some(h) if *h != c => bail!("{}: another campaign than the first shard's", d.display()),
            _ => {}
        }
        std::fs::create_dir_all(into.join("runs"))?;
        for f in ["campaign.toml", "base.toml"] {
            std::fs::copy(d.join(f), into.join(f))?;
        }
        let runs = d.join("runs");
        let listing = std::fs::read_dir(&runs).with_context(|| {
            format!(
                "{}: this shard has no runs (is it a shard of `campaign run --shard`?)",
                runs.display()
            )
        })?;
        for e in listing.flatten() {
            let s = e.path().join("summary.json");
            if s.exists() {
                let to = into.join("runs").join(e.file_name());
                std::fs::create_dir_all(&to)?;
                std::fs::copy(&s, to.join("summary.json"))?;
                let t = e.path().join(TRACK);
                if t.exists() {
                    std::fs::copy(&t, to.join(TRACK))?;
                }
            }
        }
    }
    report(into)
}

/// A metric's distribution over some runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub median: f64,
    pub p90: f64,
    /// The worst value (the smallest for a `*.min` metric, else the largest) and its run.
    pub worst: f64,
    pub worst_index: usize,
}

/// One grid point over its runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointReport {
    pub point: usize,
    pub values: BTreeMap<String, toml::Value>,
    pub runs: usize,
    pub passed: usize,
    pub metrics: BTreeMap<String, Spread>,
}

/// The campaign's verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignReport {
    pub name: String,
    pub pass: Option<String>,
    pub planned: usize,
    pub done: usize,
    pub passed: usize,
    pub failed: Vec<usize>,
    /// Runs that did not fly, with why.
    pub errors: Vec<(usize, String)>,
    pub points: Vec<PointReport>,
    /// Per varied numeric key and headline metric: the correlation (Pearson) over the runs.
    pub sensitivity: Vec<(String, String, f64)>,
    /// The plots in the campaign directory: per criterion metric and tracking error, a box
    /// per grid point.
    pub plots: Vec<String>,
    /// Why a plot is missing (no font, no values).
    pub notes: Vec<String>,
    pub runs: Vec<RunSummary>,
}

/// The metrics a report shows: the criterion's, the tracking errors, the envelope and the
/// failsafe, saturation and rejection counts (all are in each run's summary).
fn headline(m: &str, criterion: &[String], all: &[String]) -> bool {
    // A tracking error: NAME.rms, and NAME.max beside it.
    let tracked = m.matches('.').count() == 1
        && (m.ends_with(".rms")
            || m.strip_suffix(".max")
                .is_some_and(|n| all.iter().any(|x| x.strip_suffix(".rms") == Some(n))));
    tracked
        || criterion.iter().any(|c| c == m)
        || (!m.contains('.')
            && (m.contains("failsafe") || m.contains("saturation") || m == "commands_rejected"))
        || m.starts_with("envelope.")
        || m.starts_with("fault.")
        || ((m.ends_with(".rms") || m.ends_with(".max"))
            && m.matches('.').count() == 1
            && m.contains("error"))
}

fn spread(xs: &[(usize, f64)], smaller_worse: bool) -> Spread {
    let mut v: Vec<f64> = xs.iter().map(|x| x.1).collect();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let w = if smaller_worse {
        xs.iter().min_by(|a, b| a.1.total_cmp(&b.1))
    } else {
        xs.iter().max_by(|a, b| a.1.total_cmp(&b.1))
    }
    .copied()
    .unwrap_or((0, 0.0));
    Spread {
        median: q(0.5),
        p90: q(if smaller_worse { 0.1 } else { 0.9 }),
        worst: w.1,
        worst_index: w.0,
    }
}

fn pearson(xy: &[(f64, f64)]) -> Option<f64> {
    let n = xy.len() as f64;
    if xy.len() < 3 {
        return None;
    }
    let (mx, my) = (
        xy.iter().map(|p| p.0).sum::<f64>() / n,
        xy.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (x, y) in xy {
        sxy += (x - mx) * (y - my);
        sxx += (x - mx) * (x - mx);
        syy += (y - my) * (y - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// Builds and writes (`campaign.json`, `campaign.md`) the report of the campaign in `dir`
/// from its run summaries.
pub fn report(dir: &Path) -> Result<CampaignReport> {
    let c: Campaign = toml::from_str(&std::fs::read_to_string(dir.join("campaign.toml"))?)?;
    let crit = c
        .campaign
        .pass
        .as_deref()
        .map(Criterion::parse)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    let runs = judged_runs(dir, crit.as_ref())?;
    let criterion: Vec<String> = crit.as_ref().map(Criterion::metrics).unwrap_or_default();
    let flown: Vec<&RunSummary> = runs.iter().filter(|r| r.error.is_empty()).collect();
    let mut every: Vec<String> = flown
        .iter()
        .flat_map(|r| r.metrics.keys().cloned())
        .collect();
    every.sort();
    every.dedup();
    let names: Vec<String> = every
        .iter()
        .filter(|m| headline(m, &criterion, &every))
        .cloned()
        .collect();
    let mut rep = CampaignReport {
        name: c.campaign.name.clone(),
        pass: c.campaign.pass.clone(),
        planned: c.len(),
        done: runs.len(),
        passed: runs.iter().filter(|r| r.pass == Some(true)).count(),
        failed: runs
            .iter()
            .filter(|r| r.pass == Some(false))
            .map(|r| r.spec.index)
            .collect(),
        errors: runs
            .iter()
            .filter(|r| !r.error.is_empty())
            .map(|r| (r.spec.index, r.error.clone()))
            .collect(),
        points: point_reports(&c, &flown, &names),
        sensitivity: sensitivity(&c, &flown, &names),
        plots: vec![],
        notes: vec![],
        runs,
    };
    plots(dir, &criterion, &mut rep);
    worst_tracks(dir, &criterion, &mut rep);
    std::fs::write(
        dir.join("campaign.json"),
        serde_json::to_string_pretty(&rep)?,
    )?;
    std::fs::write(dir.join("campaign.md"), markdown(&rep))?;
    Ok(rep)
}

/// The run summaries in `dir`, by index, each judged by the criterion `crit` (a run that
/// lacks a metric it names did not fly for the campaign: its error says which).
fn judged_runs(dir: &Path, crit: Option<&Criterion>) -> Result<Vec<RunSummary>> {
    let mut runs: Vec<RunSummary> = vec![];
    for e in std::fs::read_dir(dir.join("runs"))?.flatten() {
        if let Ok(t) = std::fs::read_to_string(e.path().join("summary.json")) {
            runs.push(serde_json::from_str(&t)?);
        }
    }
    runs.sort_by_key(|r| r.spec.index);
    for r in runs.iter_mut().filter(|r| r.error.is_empty()) {
        r.pass = None;
        if let Some(k) = crit {
            match k.eval(&r.metrics) {
                Ok(v) => r.pass = Some(v),
                Err(e) => r.error = e,
            }
        }
    }
    Ok(runs)
}

/// Per grid point with flown runs: the spread of each of `names` and the runs passed.
fn point_reports(c: &Campaign, flown: &[&RunSummary], names: &[String]) -> Vec<PointReport> {
    let mut points = vec![];
    for p in 0..c.points() {
        let of: Vec<&&RunSummary> = flown.iter().filter(|r| r.spec.point == p).collect();
        if of.is_empty() {
            continue;
        }
        let mut metrics = BTreeMap::new();
        for m in names {
            let xs: Vec<(usize, f64)> = of
                .iter()
                .filter_map(|r| r.metrics.get(m).map(|v| (r.spec.index, *v)))
                .collect();
            if !xs.is_empty() {
                metrics.insert(m.clone(), spread(&xs, m.ends_with(".min")));
            }
        }
        points.push(PointReport {
            point: p,
            values: c
                .spec(p * c.campaign.runs_per_point)
                .values
                .into_iter()
                .filter(|(k, _)| c.grid.contains_key(k))
                .collect(),
            runs: of.len(),
            passed: of.iter().filter(|r| r.pass == Some(true)).count(),
            metrics,
        });
    }
    points
}

/// Per varied numeric key and metric of `names`: Pearson's r over the flown runs.
fn sensitivity(
    c: &Campaign,
    flown: &[&RunSummary],
    names: &[String],
) -> Vec<(String, String, f64)> {
    let number = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
    let mut out = vec![];
    for k in c.grid.keys().chain(c.random.keys()) {
        for m in names {
            let xy: Vec<(f64, f64)> = flown
                .iter()
                .filter_map(|r| Some((number(r.spec.values.get(k)?)?, *r.metrics.get(m)?)))
                .collect();
            if let Some(rho) = pearson(&xy) {
                out.push((k.clone(), m.clone(), (rho * 1000.0).round() / 1000.0));
            }
        }
    }
    out
}

/// A run's track beside its summary: `t_s,pn,pe,alt` every `TRACK_STEP_S` of trajectory.csv.
const TRACK: &str = "track.csv";
const TRACK_STEP_S: f64 = 0.2;
/// Runs drawn in `plot_worst_tracks.png`.
const WORST_TRACKS: usize = 4;

/// Writes the track of `trajectory` (t_s, pn, pe, pd, ... at the plant's rate) into `to`.
fn write_track(trajectory: &Path, to: &Path) -> Result<()> {
    let text = std::fs::read_to_string(trajectory)?;
    let mut out = String::from("t_s,pn,pe,alt\n");
    let mut next = 0.0;
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .take(4)
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        if v.len() == 4 && v[0] >= next - 1e-9 {
            let _ = writeln!(out, "{},{},{},{}", v[0], v[1], v[2], -v[3]);
            next += TRACK_STEP_S;
        }
    }
    std::fs::write(to, out)?;
    Ok(())
}

/// The (north, east) points of a track file.
fn read_track(path: &Path) -> Option<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).ok()?;
    Some(
        text.lines()
            .skip(1)
            .filter_map(|l| {
                let v: Vec<f64> = l.split(',').filter_map(|x| x.parse().ok()).collect();
                (v.len() == 4).then(|| (v[1], v[2]))
            })
            .collect(),
    )
}

/// The metric the worst runs are ranked by: the criterion's first, else the first tracking
/// maximum (`NAME.max` beside a `NAME.rms`).
fn rank_metric(criterion: &[String], r: &CampaignReport) -> Option<String> {
    let all: Vec<&String> = r.runs.iter().flat_map(|x| x.metrics.keys()).collect();
    criterion
        .iter()
        .find(|m| all.contains(m))
        .cloned()
        .or_else(|| {
            all.iter()
                .find(|m| {
                    m.matches('.').count() == 1
                        && m.strip_suffix(".max")
                            .is_some_and(|n| all.iter().any(|x| x.strip_suffix(".rms") == Some(n)))
                })
                .map(|m| m.to_string())
        })
}

/// The runs drawn in the worst-tracks plot: failed runs before passing ones, then the worst
/// by `metric` (the smallest for a `*.min`, else the largest); at most `WORST_TRACKS`.
fn worst_runs<'a>(r: &'a CampaignReport, metric: &str) -> Vec<(&'a RunSummary, f64)> {
    let smaller_worse = metric.ends_with(".min");
    let mut v: Vec<(&RunSummary, f64)> = r
        .runs
        .iter()
        .filter(|x| x.error.is_empty())
        .filter_map(|x| Some((x, *x.metrics.get(metric)?)))
        .collect();
    v.sort_by(|a, b| {
        let passing = |x: &RunSummary| x.pass != Some(false);
        passing(a.0).cmp(&passing(b.0)).then(match smaller_worse {
            true => a.1.total_cmp(&b.1),
            false => b.1.total_cmp(&a.1),
        })
    });
    v.truncate(WORST_TRACKS);
    v
}

/// Top view of the worst runs' tracks over the planned path, into `plot_worst_tracks.png`.
fn worst_tracks(dir: &Path, criterion: &[String], r: &mut CampaignReport) {
    const FILE: &str = "plot_worst_tracks.png";
    let Some(metric) = rank_metric(criterion, r) else {
        r.notes
            .push(format!("{FILE} not drawn: no metric to rank the runs by"));
        return;
    };
    let mission = std::fs::read_to_string(dir.join("base.toml"))
        .ok()
        .and_then(|t| flightloop_runtime::config::parse(&t, None).ok())
        .and_then(|p| {
            flightloop_runtime::config::validate(
                p,
                &flightloop_runtime::registry::infos(),
                flightloop_runtime::rt::cpu_count(),
                None,
            )
            .ok()
        })
        .map(|res| flightloop_stack::outcome::Mission::of(&res))
        .unwrap_or_default();
    let worst = worst_runs(r, &metric);
    let tracks: Vec<(String, Vec<(f64, f64)>)> = worst
        .iter()
        .filter_map(|(x, v)| {
            let t = read_track(
                &dir.join("runs")
                    .join(format!("{:05}", x.spec.index))
                    .join(TRACK),
            )?;
            let verdict = match x.pass {
                Some(false) => ", failed",
                _ => "",
            };
            Some((
                format!("run {}: {metric} = {v:.3}{verdict}", x.spec.index),
                t.iter().map(|&(n, e)| (e, n)).collect(),
            ))
        })
        .collect();
    if tracks.is_empty() {
        r.notes
            .push(format!("{FILE} not drawn: no run has its {TRACK}"));
        return;
    }
    let (path, circle) = mission.top_view();
    let mut series = flightloop_plot::plan_series(path, circle);
    for (k, (label, pts)) in tracks.iter().enumerate() {
        series.push((
            label,
            pts.clone(),
            flightloop_plot::PALETTE[k % flightloop_plot::PALETTE.len()],
        ));
    }
    let title = format!("{}: the {} worst runs by {metric}", r.name, tracks.len());
    match flightloop_plot::panel(
        &flightloop_plot::png(&dir.join(FILE), 800, 800),
        &title,
        "east [m]",
        "north [m]",
        &series,
        true,
    ) {
        Ok(()) => r.plots.push(FILE.into()),
        Err(e) => r.notes.push(format!("{FILE} not drawn: {e}")),
    }
}

/// Box plots of the criterion's metrics and the tracking errors (`NAME.rms`), a box per
/// grid point, into `dir` as `plot_<metric>.png`.
fn plots(dir: &Path, criterion: &[String], r: &mut CampaignReport) {
    let mut names: Vec<String> = r
        .points
        .iter()
        .flat_map(|p| p.metrics.keys())
        .filter(|m| criterion.contains(m) || (m.ends_with(".rms") && m.matches('.').count() == 1))
        .cloned()
        .collect();
    names.sort();
    names.dedup();
    // Labels name what varies between the points, not the one-valued keys.
    let varies = |k: &String| {
        let first = r.points.first().and_then(|p| p.values.get(k));
        r.points.iter().any(|p| p.values.get(k) != first)
    };
    for m in names {
        let groups: Vec<(String, Vec<f64>)> = r
            .points
            .iter()
            .map(|p| {
                let label = p
                    .values
                    .iter()
                    .filter(|(k, _)| varies(k))
                    .map(|(k, v)| format!("{}={v}", k.rsplit('.').next().unwrap_or(k)))
                    .collect::<Vec<_>>()
                    .join(" ");
                let vals = r
                    .runs
                    .iter()
                    .filter(|x| x.spec.point == p.point && x.error.is_empty())
                    .filter_map(|x| x.metrics.get(&m).copied())
                    .collect();
                (
                    if label.is_empty() {
                        "all".into()
                    } else {
                        label
                    },
                    vals,
                )
            })
            .collect();
        let file = format!("plot_{}.png", m.replace(['.', '/'], "_"));
        let title = format!("{}: {m} per grid point", r.name);
        match flightloop_plot::boxes_png(&dir.join(&file), &title, &m, &groups) {
            Ok(()) => r.plots.push(file),
            Err(e) => r.notes.push(format!("{file} not drawn: {e}")),
        }
    }
}

/// The report as markdown.
pub fn markdown(r: &CampaignReport) -> String {
    let mut s = format!("# Campaign {}\n\n", r.name);
    let _ = writeln!(s, "{} of {} runs done.", r.done, r.planned);
    if let Some(p) = &r.pass {
        let _ =
            writeln!(
                s,
                "Pass criterion `{p}`: **{} of {} passed**{}.",
                r.passed,
                r.done,
                if r.failed.is_empty() {
                    String::new()
                } else {
                    format!(
                    "; failed: runs {} (re-run one with `flightloop campaign rerun DIR --index N`)",
                    r.failed.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(", ")
                )
                }
            );
    }
    for (i, e) in &r.errors {
        let _ = writeln!(s, "- run {i} did not fly: {e}");
    }
    // Headings name what varies between the points; the one-valued keys are in the JSON.
    let first = r
        .points
        .first()
        .map(|p| p.values.clone())
        .unwrap_or_default();
    let varies = |k: &String| r.points.iter().any(|p| p.values.get(k) != first.get(k));
    for p in &r.points {
        let vals: Vec<String> = p
            .values
            .iter()
            .filter(|(k, _)| varies(k))
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        let _ = writeln!(
            s,
            "\n## Point {}: {} ({} runs, {} passed)\n",
            p.point,
            if vals.is_empty() {
                "no grid".into()
            } else {
                vals.join(", ")
            },
            p.runs,
            p.passed
        );
        let _ = writeln!(s, "| metric | median | p90 | worst | worst run |");
        let _ = writeln!(s, "|---|---|---|---|---|");
        for (m, x) in &p.metrics {
            let _ = writeln!(
                s,
                "| {m} | {:.4} | {:.4} | {:.4} | {} |",
                x.median, x.p90, x.worst, x.worst_index
            );
        }
    }
    if !r.plots.is_empty() {
        let _ = writeln!(s, "\n## Plots\n");
        for p in &r.plots {
            let _ = writeln!(s, "![{p}]({p})");
        }
    }
    for n in &r.notes {
        let _ = writeln!(s, "\n- {n}");
    }
    if !r.sensitivity.is_empty() {
        let _ = writeln!(s, "\n## Sensitivity (Pearson correlation over the runs)\n");
        let _ = writeln!(s, "| varied | metric | r |");
        let _ = writeln!(s, "|---|---|---|");
        for (k, m, rho) in r.sensitivity.iter().filter(|x| x.2.abs() >= 0.5) {
            let _ = writeln!(s, "| {k} | {m} | {rho:.3} |");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(index: usize, pass: Option<bool>, m: &[(&str, f64)]) -> RunSummary {
        RunSummary {
            spec: RunSpec {
                index,
                point: 0,
                seed: index as u64,
                values: BTreeMap::new(),
            },
            error: String::new(),
            metrics: m.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            digest: String::new(),
            pass,
        }
    }

    #[test]
    fn the_worst_tracks_are_the_failed_runs_first_then_the_worst_by_the_metric() {
        let mut r = CampaignReport {
            name: "t".into(),
            pass: None,
            planned: 6,
            done: 6,
            passed: 0,
            failed: vec![],
            errors: vec![],
            points: vec![],
            sensitivity: vec![],
            plots: vec![],
            notes: vec![],
            runs: vec![
                summary(0, Some(true), &[("e.max", 9.0), ("e.rms", 1.0)]),
                summary(1, Some(false), &[("e.max", 2.0), ("e.rms", 1.0)]),
                summary(2, Some(true), &[("e.max", 7.0), ("e.rms", 1.0)]),
                summary(3, Some(false), &[("e.max", 3.0), ("e.rms", 1.0)]),
                summary(4, Some(true), &[("e.max", 8.0), ("e.rms", 1.0)]),
                summary(5, Some(true), &[("e.max", 1.0), ("e.rms", 1.0)]),
            ],
        };
        // No criterion: the tracking maximum ranks.
        assert_eq!(rank_metric(&[], &r).as_deref(), Some("e.max"));
        let order: Vec<usize> = worst_runs(&r, "e.max")
            .iter()
            .map(|(x, _)| x.spec.index)
            .collect();
        assert_eq!(
            order,
            vec![3, 1, 0, 4],
            "failed (worst first), then the worst passing"
        );
        // A criterion's first metric ranks; a `.min` metric's worst is its smallest.
        for (i, x) in r.runs.iter_mut().enumerate() {
            x.metrics.insert("h.min".into(), i as f64);
            x.pass = None;
        }
        assert_eq!(
            rank_metric(&["h.min".into(), "e.max".into()], &r).as_deref(),
            Some("h.min")
        );
        let order: Vec<usize> = worst_runs(&r, "h.min")
            .iter()
            .map(|(x, _)| x.spec.index)
            .collect();
        assert_eq!(order, vec![0, 1, 2, 3]);
    }

    #[test]
    fn a_track_keeps_one_row_per_step_with_altitude_up() {
        let dir = std::env::temp_dir().join(format!("fl-track-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut t = String::from("t_s,pn,pe,pd,vn\n");
        for k in 0..=1000 {
            let ts = k as f64 * 1e-3;
            let _ = writeln!(t, "{ts:e},{:e},{:e},{:e},0e0", ts * 10.0, -ts, -5.0 - ts);
        }
        std::fs::write(dir.join("trajectory.csv"), t).unwrap();
        write_track(&dir.join("trajectory.csv"), &dir.join(TRACK)).unwrap();
        let text = std::fs::read_to_string(dir.join(TRACK)).unwrap();
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
            .collect();
        // 0, 0.2, ..., 1.0 s: six rows, 0.2 s apart.
        assert_eq!(rows.len(), 6, "{text}");
        for (k, r) in rows.iter().enumerate() {
            assert!((r[0] - 0.2 * k as f64).abs() < 1e-9, "{r:?}");
            assert!((r[1] - 10.0 * r[0]).abs() < 1e-9);
            assert!((r[3] - (5.0 + r[0])).abs() < 1e-9, "altitude is -pd");
        }
        assert_eq!(read_track(&dir.join(TRACK)).unwrap()[5], (10.0, -1.0));
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn campaign(text: &str) -> Campaign {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn campaign_runs_record_no_mcap_unless_the_loop_set_asks() {
        let dir = std::env::temp_dir().join(format!("fl-campaign-mcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.toml");
        let c = campaign("[campaign]\nname = \"t\"\n");
        let mcap = |t: &toml::Table| t["run"]["mcap"].as_bool();
        assert_eq!(mcap(&base_set(&c, &file).unwrap()), Some(false));
        // A loop set that sets it keeps it.
        let set = flightloop_stack::DEFAULT_CONFIG.replace("[run]\n", "[run]\nmcap = true\n");
        std::fs::write(dir.join("set.toml"), set).unwrap();
        let c = campaign("[campaign]\nname = \"t\"\nconfig = \"set.toml\"\n");
        assert_eq!(mcap(&base_set(&c, &file).unwrap()), Some(true));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_grid_is_every_combination_and_draws_follow_the_run_seed() {
        let c = campaign(
            "[campaign]\nname = \"t\"\nseed = 3\nruns_per_point = 2\n[grid]\n\"a.x\" = [1, 2]\n\"b.y\" = [10, 20, 30]\n[random]\n\"p.s\" = { seed = true }\n\"p.w\" = { uniform = [0.0, 8.0] }\n",
        );
        assert_eq!(c.len(), 12);
        let points: std::collections::BTreeSet<(i64, i64)> = (0..12)
            .map(|i| {
                let v = c.spec(i).values;
                (
                    v["a.x"].as_integer().unwrap(),
                    v["b.y"].as_integer().unwrap(),
                )
            })
            .collect();
        assert_eq!(points.len(), 6, "every combination once per point");
        assert_eq!(c.spec(5), c.spec(5), "a run's values are its index's");
        assert_ne!(c.spec(4).seed, c.spec(5).seed);
        assert_eq!(
            c.spec(4).values["a.x"],
            c.spec(5).values["a.x"],
            "same point"
        );
        let w = c.spec(7).values["p.w"].as_float().unwrap();
        assert!((0.0..=8.0).contains(&w));
    }

    #[test]
    fn keys_address_params_elements_run_fields_and_faults() {
        let mut set: toml::Table = toml::from_str(
            "[run]\nname = \"s\"\n[[loop]]\nname = \"plant\"\nparams = { wind_ned = [1.0, 2.0, 0.0], seed = 1 }\n[[fault]]\nname = \"weak\"\nstart_s = 1.0\n",
        )
        .unwrap();
        apply(&mut set, "plant.seed", &toml::Value::Integer(9)).unwrap();
        apply(&mut set, "plant.wind_ned[1]", &toml::Value::Float(5.0)).unwrap();
        apply(&mut set, "run.duration_s", &toml::Value::Float(3.0)).unwrap();
        apply(&mut set, "fault.weak.start_s", &toml::Value::Float(7.5)).unwrap();
        let text = toml::to_string(&set).unwrap();
        assert!(
            text.contains("seed = 9") && text.contains("5.0") && text.contains("duration_s = 3.0")
        );
        assert!(text.contains("start_s = 7.5"));
        let e = apply(&mut set, "autopilot.kp", &toml::Value::Float(1.0)).unwrap_err();
        assert!(
            e.contains("no loop is named \"autopilot\"") && e.contains("plant"),
            "{e}"
        );
        let e = apply(&mut set, "plant.wind_ned[3]", &toml::Value::Float(1.0)).unwrap_err();
        assert!(e.contains("3 elements"), "{e}");
    }

    #[test]
    fn criteria_combine_and_before_or_and_name_missing_metrics() {
        let m: BTreeMap<String, f64> = [("a.max".to_string(), 1.0), ("b".to_string(), 5.0)].into();
        let c = Criterion::parse("a.max < 2 and b >= 6 or b == 5").unwrap();
        assert_eq!(c.eval(&m), Ok(true));
        let c = Criterion::parse("a.max < 2 and b >= 6").unwrap();
        assert_eq!(c.eval(&m), Ok(false));
        assert!(Criterion::parse("a.max <").is_err());
        assert!(Criterion::parse("a.max ~ 2")
            .unwrap_err()
            .contains("not one of"));
        let e = Criterion::parse("z.max < 1").unwrap().eval(&m).unwrap_err();
        assert!(e.contains("\"z.max\"") && e.contains("a.max"), "{e}");
    }

    #[test]
    fn spreads_take_the_worst_side_of_the_metric() {
        let xs = [(0, 3.0), (1, 1.0), (2, 2.0)];
        let s = spread(&xs, false);
        assert_eq!((s.median, s.worst, s.worst_index), (2.0, 3.0, 0));
        let s = spread(&xs, true);
        assert_eq!((s.worst, s.worst_index), (1.0, 1));
        assert_eq!(pearson(&[(1.0, 2.0), (2.0, 4.0), (3.0, 6.0)]), Some(1.0));
        assert_eq!(shard("1/4"), Ok((1, 4)));
        assert!(shard("4/4").is_err());
    }
}

/// `flightloop campaign ...`
#[derive(clap::Args, Debug, Clone)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CampaignArgs {
    #[command(subcommand)]
    pub cmd: Option<CampaignCmd>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// Running a campaign file.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// The campaign file.
    pub file: Option<PathBuf>,
    /// Its directory (default: campaigns/<name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Runs at a time (default: the machine's CPU count).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run one part only: the indices i, i + n, i + 2n, ... (`campaign merge` joins them).
    #[arg(long, value_parser = shard)]
    pub shard: Option<(usize, usize)>,
    /// Keep each run's directory (default: its summary alone).
    #[arg(long)]
    pub keep: bool,
    /// Fly each run as `run --lockstep` does, a process per loop (default: `sim`, every
    /// loop in one thread, the same trajectory bit for bit, many times faster): for what
    /// must be shown across processes.
    #[arg(long)]
    pub processes: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Run it on a Slurm cluster: a job array of one shard per task, and `campaign merge` as
    /// a job after it, which writes the report into OUT/merged (the scripts in OUT/slurm).
    #[arg(long, conflicts_with = "shard")]
    pub slurm: bool,
    /// With --slurm: the array's tasks (default: the runs, at most 16).
    #[arg(long, requires = "slurm")]
    pub array_size: Option<usize>,
    /// With --slurm: the partition the jobs go to (default: the cluster's).
    #[arg(long, requires = "slurm")]
    pub partition: Option<String>,
    /// With --slurm: write and print the scripts, submit nothing.
    #[arg(long, requires = "slurm")]
    pub dry_run: bool,
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum CampaignCmd {
    /// Run one index of a campaign again (kept in DIR/rerun-<index>) and compare its
    /// trajectory digest with the campaign's record.
    Rerun {
        /// The campaign's directory.
        dir: PathBuf,
        #[arg(long)]
        index: usize,
    },
    /// Join the run summaries of shard directories into one campaign directory and report.
    Merge {
        /// Where the joined campaign goes.
        #[arg(long)]
        out: PathBuf,
        /// The shards' directories.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

fn print(r: &CampaignReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(r)?);
    } else {
        print!("{}", markdown(r));
    }
    Ok(())
}

/// `campaign FILE --slurm`: submits the array and the merge (or, `--dry-run`, prints
/// their scripts), and says where the report will be.
fn on_slurm(file: &Path, c: &Campaign, out: &Path, r: &RunArgs) -> Result<()> {
    let o = slurm::SlurmOptions {
        tasks: r
            .array_size
            .unwrap_or_else(|| slurm::default_tasks(c.len())),
        partition: r.partition.clone(),
        jobs: r.jobs,
        processes: r.processes,
        dry_run: r.dry_run,
    };
    let s = slurm::submit(file, &c.campaign.name, c.len(), out, &o)?;
    if r.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    match (&s.array_job, &s.merge_job) {
        (Some(a), Some(m)) => println!(
            "campaign {}: job array {a} ({} tasks, shards in {}), then merge job {m} into {} (squeue -j {a},{m})",
            c.campaign.name,
            o.tasks,
            s.shards.display(),
            s.merged.display()
        ),
        _ => {
            for p in [&s.array_script, &s.merge_script] {
                println!("# {}\n{}", p.display(), std::fs::read_to_string(p)?);
            }
        }
    }
    Ok(())
}

/// Runs `flightloop campaign`.
pub fn main(a: &CampaignArgs) -> Result<()> {
    match &a.cmd {
        Some(CampaignCmd::Rerun { dir, index }) => {
            let (s, verdict) = rerun(dir, *index)?;
            println!("run {index}: {verdict}");
            if !s.error.is_empty() {
                println!("run {index}: {}", s.error);
            }
            if verdict.contains("differs") {
                bail!("run {index} did not reproduce");
            }
            if verdict.starts_with("did not fly") {
                bail!("run {index} did not fly");
            }
            Ok(())
        }
        Some(CampaignCmd::Merge { out, shards, json }) => print(&merge(out, shards)?, *json),
        None => {
            let r = &a.run;
            let Some(file) = &r.file else {
                bail!("give a campaign file (see configs/campaigns/), or rerun / merge");
            };
            let c = load(file)?;
            let out = r
                .out
                .clone()
                .unwrap_or_else(|| Path::new("campaigns").join(&c.campaign.name));
            if r.slurm {
                return on_slurm(file, &c, &out, r);
            }
            let rep = run(
                file,
                &RunOptions {
                    out,
                    jobs: r.jobs.unwrap_or_else(flightloop_runtime::rt::cpu_count),
                    shard: r.shard,
                    keep: r.keep,
                    processes: r.processes,
                },
            )?;
            print(&rep, r.json)?;
            // Runs that did not fly (a metric the criterion names that no run has, a run
            // that failed) make the campaign a failure, not a verdict.
            if let Some((i, why)) = rep.errors.first() {
                bail!(
                    "campaign {}: {} of {} runs did not fly; run {i}: {why}",
                    rep.name,
                    rep.errors.len(),
                    rep.done
                );
            }
            Ok(())
        }
    }
}
