"""Where the wall time of `flightloop run --lockstep` (the default mission) goes, from the
modification times of the run directory's files: start (the supervisor's checks, the
spawns, until every loop process has its ports), the lockstep phase (until the loops write
their stats), the loops' files (log.csv, trajectory.csv), the recorder's close (run.mcap's
channels and attachments), the report and the plots, and the exit. Median and range of N
runs; extra arguments go to `run` (e.g. --no-mcap).
    python3 bench/lockstep_timeline.py BIN N [RUN ARGS...]"""
import subprocess, time, os, glob, sys, shutil
exe = sys.argv[1]; n = int(sys.argv[2]); extra = sys.argv[3:]
out = "/tmp/flightloop-lockstep-timeline"
def one():
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.time()
    subprocess.run([exe, "run", "--lockstep", "--runs-dir", out] + extra, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t1 = time.time()
    d = glob.glob(out + "/*")[0]
    m = lambda f: os.stat(os.path.join(d, f)).st_mtime - t0
    reads = [m(f) for f in os.listdir(d) if f.endswith(".reads")] or [m("epoch.json")]
    stats = [m(f) for f in os.listdir(d) if f.endswith(".hlog")]
    pngs = [m(f) for f in os.listdir(d) if f.endswith(".png")]
    mc = m("run.mcap") if os.path.exists(os.path.join(d, "run.mcap")) else m("trajectory.csv")
    return dict(start=max(reads), lockstep=min(stats) - max(reads), files=m("trajectory.csv") - min(stats),
                recorder_close=mc - m("trajectory.csv"), plots_report=m("report.md") - mc, exit=(t1 - t0) - m("report.md"), whole=t1 - t0)
rows = [one() for _ in range(n)]
import statistics as st
for k in rows[0]:
    v = [r[k] for r in rows]
    print(f"{k:15} {st.median(v):6.3f} s  [{min(v):.3f}, {max(v):.3f}]  {100*st.median(v)/st.median([r['whole'] for r in rows]):5.1f} %")
