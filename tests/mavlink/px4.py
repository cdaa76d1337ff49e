#!/usr/bin/env python3
"""PX4's side of the simulator link for flightloop's px4-sim tests, built on pymavlink: it
connects to the simulator's TCP port as PX4 does and answers each HIL_SENSOR with
HIL_ACTUATOR_CONTROLS, following a script, and writes what it saw to a JSON file.

    px4.py --connect 127.0.0.1:PORT --out FILE --script lockstep|realtime|malformed|takeoff
"""
import argparse
import json
import os
import socket
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402


def connect(addr):
    t_end = time.time() + 30
    while True:
        try:
            return mavutil.mavlink_connection("tcp:" + addr, source_system=1,
                                              source_component=1, retries=0)
        except (ConnectionRefusedError, OSError):
            if time.time() > t_end:
                raise
            time.sleep(0.05)


def controls(conn, t_us, u):
    c = [0.0] * 16
    c[:4] = u
    conn.mav.hil_actuator_controls_send(t_us, c, mav.MAV_MODE_FLAG_SAFETY_ARMED, 0)


def next_sensor(conn, seen, timeout):
    t_end = time.time() + timeout
    while time.time() < t_end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is None:
            continue
        t = m.get_type()
        if t == "HIL_GPS":
            seen["gps"].append({"t": m.time_usec, "alt": m.alt, "lat": m.lat, "lon": m.lon})
        elif t == "HIL_STATE_QUATERNION":
            seen["state"].append({"t": m.time_usec, "alt": m.alt, "q": list(m.attitude_quaternion)})
        elif t == "HIL_SENSOR":
            seen["sensor"].append({"t": m.time_usec, "zacc": m.zacc, "xgyro": m.xgyro,
                                   "abs_pressure": m.abs_pressure,
                                   "diff_pressure": m.diff_pressure,
                                   "fields": m.fields_updated})
            return m
    return None


def quiet(conn, seen, seconds):
    """Reads without answering for `seconds`: how many HIL_SENSORs came meanwhile."""
    n = 0
    t_end = time.time() + seconds
    while time.time() < t_end:
        if next_sensor(conn, seen, max(0.0, t_end - time.time())) is not None:
            n += 1
    return n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--script", required=True)
    a = ap.parse_args()
    conn = connect(a.connect)
    seen = {"sensor": [], "gps": [], "state": []}
    res = {"seen": seen}
    if a.script == "lockstep":
        # 1 s idle on the ground, then the handshake: no answer for 0.5 s of wall time (the
        # simulator must not advance), then 1 s at full throttle, then the motors off.
        idle = []
        for _ in range(250):
            m = next_sensor(conn, seen, 10)
            idle.append(m.zacc)
            controls(conn, m.time_usec, [0.0] * 4)
        res["idle_zacc"] = idle
        m = next_sensor(conn, seen, 10)
        held = m.time_usec
        res["sensors_while_held"] = quiet(conn, seen, 0.5)
        controls(conn, held, [1.0] * 4)
        m = next_sensor(conn, seen, 10)
        res["held_at"] = held
        res["after_answer"] = m.time_usec
        climb_from = m.time_usec
        for _ in range(249):
            controls(conn, m.time_usec, [1.0] * 4)
            m = next_sensor(conn, seen, 10)
        res["climb_from_us"] = climb_from
        res["climb_to_us"] = m.time_usec
        controls(conn, m.time_usec, [0.0] * 4)
    elif a.script == "realtime":
        # Answer nothing: in real time the simulator steps anyway.
        t_end = time.time() + 1.0
        while time.time() < t_end:
            next_sensor(conn, seen, 1.0)
    elif a.script == "malformed":
        # Garbage, a NaN control, an out-of-range control: refused; then valid ones.
        m = next_sensor(conn, seen, 10)
        first = m.time_usec
        conn.port.send(b"\x00\x01garbage\x02")
        c = [float("nan")] + [0.0] * 15
        conn.mav.hil_actuator_controls_send(m.time_usec, c, 0, 0)
        c = [7.0] + [0.0] * 15
        conn.mav.hil_actuator_controls_send(m.time_usec, c, 0, 0)
        # Those answered nothing: the simulator still waits.
        res["sensors_while_refused"] = quiet(conn, seen, 0.5)
        for _ in range(50):
            controls(conn, m.time_usec, [0.2] * 4)
            m = next_sensor(conn, seen, 10)
        res["first"] = first
        res["last"] = m.time_usec
    elif a.script == "takeoff":
        # PX4's plane outputs (airframe 1030): 8 s of motor 1 (output 4) at full throttle and
        # the elevator (output 7) a quarter nose up, the flaps (3, 8) out, which the
        # simulated airplane does not have.
        m = next_sensor(conn, seen, 10)
        for _ in range(2000):
            c = [0.0] * 16
            c[4], c[7], c[3], c[8] = 1.0, 0.25, 1.0, -1.0
            conn.mav.hil_actuator_controls_send(m.time_usec, c, mav.MAV_MODE_FLAG_SAFETY_ARMED, 0)
            m = next_sensor(conn, seen, 10)
    conn.close()
    json.dump(res, open(a.out, "w"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
