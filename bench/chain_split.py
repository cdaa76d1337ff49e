#!/usr/bin/env python3
# The data-triggered chain state -> attitude -> actuators, split at the attitude loop's wake-up,
# from a run directory of the default set recorded with run.mcap: the state's stamp (run.mcap,
# by sequence number), the attitude loop's wake time and the state it read (its .reads
# trace), and the command's stamp. Needs the mcap package (tests/requirements.txt).
#   python bench/chain_split.py runs/<id> [STATE_TOPIC] [COMMAND_TOPIC]
import sys, glob, struct, statistics as st
from mcap.reader import make_reader
d = sys.argv[1]
stamps = {}
with open(f"{d}/run.mcap", "rb") as f:
    r = make_reader(f)
    for schema, ch, m in r.iter_messages():
        stamps.setdefault(ch.topic, {})[m.sequence] = m.log_time
print({t: len(v) for t, v in stamps.items()})
tr = glob.glob(f"{d}/attitude.*.reads")[0]
b = open(tr, "rb").read()
n_in, cap, rows = struct.unpack_from("<QQQ", b, 8)
rb = 16 + 24 * n_in
state_topic = sys.argv[2] if len(sys.argv) > 2 else "state"
cmd_topic = sys.argv[3] if len(sys.argv) > 3 else "actuators"
sst = stamps[state_topic]
cmd = sorted(stamps[cmd_topic].items())
wake_after, work, total = [], [], []
for k in range(rows):
    idx, wake = struct.unpack_from("<QQ", b, 32 + k * rb)
    read_ns, inst, seq = struct.unpack_from("<QQQ", b, 32 + k * rb + 16)
    if seq not in sst or k >= len(cmd):
        continue
    s = sst[seq]
    c = cmd[k][1]
    wake_after.append(wake - s); work.append(c - wake); total.append(c - s)
def pc(x, q): x = sorted(x); return x[int(q * (len(x) - 1))] / 1e3
for name, x in [("state stamp -> attitude wake", wake_after), ("wake -> command stamp", work), ("state stamp -> command stamp", total)]:
    print(f"{name}: p50 {pc(x, .5):.1f} us, p90 {pc(x, .9):.1f}, p99 {pc(x, .99):.1f} (n {len(x)})")
