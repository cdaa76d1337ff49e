"""Writes the default mission split over two hosts for the Zenoh benchmarks: its position loop
on host "companion", main listening on 127.0.0.1:PORT, the companion connecting to it, plus
the text of EXTRA (e.g. [[fault]] tables). With ZLINK=quic or ZLINK=tls in the environment,
over that link with the test certificates of tests/fixtures/zenoh-tls (default tcp).
    python3 bench/zenoh_split_config.py OUT PORT [EXTRA]"""
import os
import sys

out, port = sys.argv[1], sys.argv[2]
link = os.environ.get("ZLINK", "tcp")
s = open("configs/quadrotor.toml").read()
s = s.replace('kind = "quad.position"', 'kind = "quad.position"\nhost = "companion"')
s += f'''
[zenoh]
vehicle = "quad"
[zenoh.hosts.main]
listen = ["{link}/127.0.0.1:{port}"]
[zenoh.hosts.companion]
connect = ["{link}/127.0.0.1:{port}"]
'''
if link != "tcp":
    certs = os.path.abspath("tests/fixtures/zenoh-tls")
    s = s.replace("[zenoh.hosts.main]\n", f'[zenoh.tls]\nca = "{certs}/ca.pem"\n[zenoh.hosts.main]\ncert = "{certs}/main.pem"\nkey = "{certs}/main.key"\n')
    s = s.replace("[zenoh.hosts.companion]\n", f'[zenoh.hosts.companion]\ncert = "{certs}/companion.pem"\nkey = "{certs}/companion.key"\n')
if len(sys.argv) > 3:
    s += "\n" + sys.argv[3]
open(out, "w").write(s)
