//! `flightloop campaign FILE --slurm`: the campaign as a Slurm job array, one shard per task
//! (`--shard $SLURM_ARRAY_TASK_ID/N`, each into its own directory), and `campaign merge` as
//! a job that depends on the array (`--dependency=afterok`) and writes the one report.
//!
//! The scripts go into `OUT/slurm/` and are what is submitted (`sbatch --parsable`), so a
//! user can read, change and submit them again by hand; `--dry-run` writes and prints them
//! without submitting. A task that Slurm runs twice (requeued, or the array submitted
//! again) flies only what its shard has not: a run whose summary is there is not run again.
//! The paths in the scripts are absolute (the executable, the campaign file, OUT), for a
//! cluster whose nodes share the file system where they are.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// `--slurm`'s options.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// Tasks of the array (shards); at most the campaign's runs.
    pub tasks: usize,
    /// `#SBATCH --partition`.
    pub partition: Option<String>,
    /// Runs at a time within a task (`--jobs` of each shard).
    pub jobs: Option<usize>,
    /// Each run a process per loop (`--processes` of each shard).
    pub processes: bool,
    /// Write and print the scripts without submitting them.
    pub dry_run: bool,
}

/// What `--slurm` wrote and submitted.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Submitted {
    pub array_script: PathBuf,
    pub merge_script: PathBuf,
    /// The shards' directories, task i's at `shards/i`.
    pub shards: PathBuf,
    /// Where the merged campaign (campaign.json, campaign.md) is written.
    pub merged: PathBuf,
    /// Slurm's job ids (None with `--dry-run`).
    pub array_job: Option<String>,
    pub merge_job: Option<String>,
}

/// The array's tasks without `--array-size`: one per run, at most 16.
pub fn default_tasks(runs: usize) -> usize {
    runs.min(16)
}

/// `s` quoted for a POSIX shell.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

fn path_str(p: &Path) -> String {
    p.display().to_string()
}

/// The job array's script and the merge job's, for campaign `file` (`name`, `runs` runs)
/// into `out` with the executable `exe`.
pub fn scripts(
    exe: &Path,
    file: &Path,
    name: &str,
    out: &Path,
    o: &SlurmOptions,
) -> (String, String) {
    let n = o.tasks;
    let slurm = out.join("slurm");
    let shards = out.join("shards");
    let partition = o
        .partition
        .as_ref()
        .map_or(String::new(), |p| format!("#SBATCH --partition={p}\n"));
    let mut jobs = o.jobs.map_or(String::new(), |j| format!(" --jobs {j}"));
    if o.processes {
        jobs.push_str(" --processes");
    }
    let array = format!(
        "#!/bin/sh\n\
         # flightloop campaign {name}: shard $SLURM_ARRAY_TASK_ID of {n} (written by `flightloop campaign --slurm`).\n\
         #SBATCH --job-name=flightloop-{name}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --output={log}\n\
         {partition}\
         set -e\n\
         exec {exe} campaign {file} --shard \"$SLURM_ARRAY_TASK_ID/{n}\" --out {shards}/\"$SLURM_ARRAY_TASK_ID\"{jobs}\n",
        last = n - 1,
        log = path_str(&slurm.join("task-%a.log")),
        exe = quote(&path_str(exe)),
        file = quote(&path_str(file)),
        shards = quote(&path_str(&shards)),
    );
    let dirs: Vec<String> = (0..n)
        .map(|i| quote(&path_str(&shards.join(i.to_string()))))
        .collect();
    let merge = format!(
        "#!/bin/sh\n\
         # flightloop campaign {name}: the {n} shards into one report, after every task succeeded.\n\
         #SBATCH --job-name=flightloop-{name}-merge\n\
         #SBATCH --output={log}\n\
         {partition}\
         set -e\n\
         exec {exe} campaign merge --json --out {merged} {dirs} > {json}\n",
        log = path_str(&slurm.join("merge.log")),
        exe = quote(&path_str(exe)),
        merged = quote(&path_str(&out.join("merged"))),
        dirs = dirs.join(" "),
        json = quote(&path_str(&slurm.join("merged.json"))),
    );
    (array, merge)
}

/// Writes the scripts for campaign `file` (`runs` runs, named `name`) into `out/slurm/` and,
/// unless `o.dry_run`, submits the array and the merge job after it.
pub fn submit(
    file: &Path,
    name: &str,
    runs: usize,
    out: &Path,
    o: &SlurmOptions,
) -> Result<Submitted> {
    if o.tasks == 0 || o.tasks > runs {
        bail!(
            "--array-size {}: campaign {name} has {runs} runs; give 1 to {runs} tasks (a task without a run would leave the merge a shard of nothing)",
            o.tasks
        );
    }
    if let Some(p) = &o.partition {
        if p.is_empty()
            || !p
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            bail!("--partition {p:?}: give a Slurm partition's name (letters, digits, - _ .)");
        }
    }
    let exe = std::env::current_exe().context("cannot find the flightloop executable")?;
    let file = std::fs::canonicalize(file).with_context(|| format!("{}", file.display()))?;
    std::fs::create_dir_all(out.join("slurm"))
        .with_context(|| format!("cannot create {}", out.join("slurm").display()))?;
    let out = std::fs::canonicalize(out)?;
    let (array, merge) = scripts(&exe, &file, name, &out, o);
    let (a, m) = (out.join("slurm/array.sh"), out.join("slurm/merge.sh"));
    std::fs::write(&a, &array)?;
    std::fs::write(&m, &merge)?;
    let mut s = Submitted {
        array_script: a.clone(),
        merge_script: m.clone(),
        shards: out.join("shards"),
        merged: out.join("merged"),
        array_job: None,
        merge_job: None,
    };
    if o.dry_run {
        return Ok(s);
    }
    let id = sbatch(&[], &a)?;
    let after = format!("--dependency=afterok:{id}");
    s.merge_job = Some(sbatch(&[&after], &m)?);
    s.array_job = Some(id);
    Ok(s)
}

/// `sbatch --parsable ARGS SCRIPT`: the job's id.
fn sbatch(args: &[&str], script: &Path) -> Result<String> {
    let o = std::process::Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .context("cannot run sbatch: is Slurm's client installed (apt-get install slurm-client) and on PATH?")?;
    if !o.status.success() {
        bail!(
            "sbatch {}: {}",
            script.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&o.stdout);
    // "<id>" or "<id>;<cluster>".
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch {}: no job id in {text:?}", script.display());
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_array_runs_one_shard_a_task_and_the_merge_joins_them_all() {
        let o = SlurmOptions {
            tasks: 4,
            partition: Some("debug".into()),
            jobs: Some(1),
            processes: false,
            dry_run: true,
        };
        let (a, m) = scripts(
            Path::new("/opt/fl bin/flightloop"),
            Path::new("/c/gain's.toml"),
            "gain",
            Path::new("/o"),
            &o,
        );
        for want in [
            "#SBATCH --array=0-3\n",
            "#SBATCH --output=/o/slurm/task-%a.log\n",
            "#SBATCH --partition=debug\n",
            "exec '/opt/fl bin/flightloop' campaign '/c/gain'\\''s.toml' --shard \"$SLURM_ARRAY_TASK_ID/4\" --out '/o/shards'/\"$SLURM_ARRAY_TASK_ID\" --jobs 1\n",
        ] {
            assert!(a.contains(want), "{want:?} not in:\n{a}");
        }
        assert!(
            m.contains("campaign merge --json --out '/o/merged' '/o/shards/0' '/o/shards/1' '/o/shards/2' '/o/shards/3' > '/o/slurm/merged.json'\n"),
            "{m}"
        );
        assert!(m.starts_with("#!/bin/sh\n") && a.starts_with("#!/bin/sh\n"));
    }

    #[test]
    fn by_default_a_task_takes_a_run_up_to_sixteen_tasks() {
        assert_eq!(default_tasks(8), 8);
        assert_eq!(default_tasks(16), 16);
        assert_eq!(default_tasks(500), 16);
    }

    #[test]
    fn more_tasks_than_runs_or_a_strange_partition_is_refused() {
        let dir = std::env::temp_dir().join(format!("fl-slurm-{}", std::process::id()));
        let o = |tasks, partition: Option<&str>| SlurmOptions {
            tasks,
            partition: partition.map(str::to_string),
            jobs: None,
            processes: false,
            dry_run: true,
        };
        let f = Path::new("/nonexistent.toml");
        let e = submit(f, "c", 8, &dir, &o(9, None))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--array-size 9: campaign c has 8 runs; give 1 to 8"),
            "{e}"
        );
        let e = submit(f, "c", 8, &dir, &o(0, None))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--array-size 0"), "{e}");
        let e = submit(f, "c", 8, &dir, &o(2, Some("a b")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--partition \"a b\""), "{e}");
    }
}
