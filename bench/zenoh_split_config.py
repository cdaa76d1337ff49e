"""Writes the default mission split over two hosts for the Zenoh benchmarks: its position loop
on host "companion", main listening on 127.0.0.1:PORT, the companion connecting to it, plus
the text of EXTRA (e.g. [[fault]] tables).
    python3 bench/zenoh_split_config.py OUT PORT [EXTRA]"""
import sys

out, port = sys.argv[1], sys.argv[2]
s = open("configs/quadrotor.toml").read()
s = s.replace('kind = "quad.position"', 'kind = "quad.position"\nhost = "companion"')
s += f'''
[zenoh]
vehicle = "quad"
[zenoh.hosts.main]
listen = ["tcp/127.0.0.1:{port}"]
[zenoh.hosts.companion]
connect = ["tcp/127.0.0.1:{port}"]
'''
if len(sys.argv) > 3:
    s += "\n" + sys.argv[3]
open(out, "w").write(s)
