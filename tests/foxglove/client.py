"""A Foxglove WebSocket client of the tests' own, written from Foxglove's protocol
specification (github.com/foxglove/ws-protocol, docs/spec.md; subprotocol foxglove.sdk.v1,
the name Foxglove's SDK gives it) with Python's `websockets`, independent of the server's
code (Foxglove's Rust SDK). It decodes each message with the schema the server advertised,
through Python's ROS 2 CDR decoder (mcap_ros2), as Foxglove's app would.

usage: client.py URL TOPIC COUNT TIMEOUT_S

Connects (retrying until the server is up), reads the server info and the advertised
channels, subscribes to TOPIC and prints, as JSON, the channels and the first COUNT
messages of TOPIC decoded, each float as its 64 bits (no decimal conversion between the
readers).
"""
import json
import struct
import sys
import time

from mcap_ros2._dynamic import generate_dynamic
from websockets.sync.client import connect

OP_MESSAGE_DATA = 0x01
SUBSCRIPTION_ID = 7


def bits(x):
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def connect_retrying(url, deadline):
    while True:
        try:
            return connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=2,
                           max_size=None)
        except (OSError, Exception) as e:  # not up yet
            if time.monotonic() > deadline:
                raise SystemExit(f"cannot connect to {url}: {e}")
            time.sleep(0.1)


def main():
    url, topic, count, timeout_s = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    deadline = time.monotonic() + timeout_s
    ws = connect_retrying(url, deadline)
    server_info, channels, subscribed, decode = None, {}, False, None
    samples = []
    while len(samples) < count:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            msg = ws.recv(timeout=left)
        except TimeoutError:
            break
        if isinstance(msg, str):
            m = json.loads(msg)
            if m["op"] == "serverInfo":
                server_info = m
            elif m["op"] == "advertise":
                for c in m["channels"]:
                    channels[c["id"]] = c
        elif msg[0] == OP_MESSAGE_DATA:
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            assert sub == SUBSCRIPTION_ID, sub
            s = decode(msg[13:])
            samples.append({
                "log_time": log_time,
                "seq": s.header.seq,
                "stamp_ns": s.header.stamp_ns,
                "sim_time_s": bits(s.sim_time_s),
                "state": [bits(x) for x in [*s.position_ned, *s.velocity_ned,
                                             *s.attitude, *s.rates_body]],
            })
        if not subscribed:
            ch = [c for c in channels.values() if c["topic"] == topic]
            if ch:
                c = ch[0]
                assert c["encoding"] == "cdr", c
                decode = generate_dynamic(c["schemaName"], c["schema"])[c["schemaName"]]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": SUBSCRIPTION_ID, "channelId": c["id"]}]}))
                subscribed = True
    ws.close()
    print(json.dumps({
        "subprotocol": ws.subprotocol,
        "server_name": (server_info or {}).get("name"),
        "channels": [{k: c.get(k) for k in ("topic", "encoding", "schemaName", "schemaEncoding", "schema")}
                     for c in channels.values()],
        "samples": samples,
    }))


if __name__ == "__main__":
    main()
