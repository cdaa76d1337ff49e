#!/usr/bin/env python3
"""A ground station for flightloop's MAVLink tests, built on pymavlink (an independent
MAVLink implementation): it listens where the bridge sends telemetry, records what arrives,
and runs the actions it is asked for against the vehicle, writing everything it saw to a
JSON file the Rust test checks against the run's own files.

    gcs.py --listen 127.0.0.1:PORT --out FILE [--sysid 255] [--key HEX]
           [--actions params,inject,malformed,foreign,unsigned,replay,mission,intervals]
           [--waypoints JSON] [--seconds QUIET]

After the actions it records until the vehicle has been quiet for QUIET seconds.
"""
import argparse
import json
import os
import socket
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

TELEMETRY = ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
             "VFR_HUD", "HIGHRES_IMU", "SERVO_OUTPUT_RAW", "SYS_STATUS", "HEARTBEAT",
             "STATUSTEXT", "GPS_RAW_INT", "HOME_POSITION", "MISSION_CURRENT"]


def clean(v):
    """JSON has no NaN: null instead."""
    if isinstance(v, float) and v != v:
        return None
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [clean(x) for x in v]
    return v


def record(m, out):
    d = m.to_dict()
    d.pop("mavpackettype", None)
    d["_sys"] = m.get_srcSystem()
    if m.get_type() == "STATUSTEXT":
        d["text"] = m.text
    out.setdefault(m.get_type(), []).append(d)


def pump(conn, seen, until, want=None):
    """Reads messages until `until` or until one of type `want` (a predicate) arrives."""
    while time.time() < until:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is None:
            continue
        if m.get_type() == "BAD_DATA":
            continue
        if m.get_type() in TELEMETRY:
            record(m, seen)
        if want is not None and want(m):
            return m
    return None


def read_kp_z(conn, seen, target):
    """velocity.kp_z as the vehicle reads it back."""
    conn.mav.param_request_read_send(target, 1, b"velocity.kp_z", -1)
    m = pump(conn, seen, time.time() + 3,
             lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "velocity.kp_z")
    return None if m is None else m.param_value


def kp_z_after(conn, seen, target):
    """velocity.kp_z a second after what was sent, read back."""
    pump(conn, seen, time.time() + 1.0)
    return read_kp_z(conn, seen, target)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--sysid", type=int, default=255)
    ap.add_argument("--key")
    ap.add_argument("--actions", default="")
    ap.add_argument("--seconds", type=float, default=4.0)
    # The mission action's waypoints: north, east [m] from home, altitude above it [m].
    ap.add_argument("--waypoints", default="[[6.0, -4.0, 12.0], [-2.0, 5.0, 10.0]]")
    a = ap.parse_args()
    actions = [x for x in a.actions.split(",") if x]
    conn = mavutil.mavlink_connection("udpin:" + a.listen, source_system=a.sysid,
                                      source_component=190)
    if a.key:
        conn.setup_signing(bytes.fromhex(a.key), sign_outgoing=True)
    # A lockstep run sends its telemetry as fast as simulated time goes, seconds of it in a
    # burst: with the default receive buffer (net.core.rmem_default, 208 KiB, a few hundred
    # datagrams) a station that Python keeps busy drops some (130 of 160 ATTITUDE seen on a
    # loaded machine). 4 MiB holds a whole test's telemetry; as root the limit
    # (net.core.rmem_max) does not apply.
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            conn.port.setsockopt(socket.SOL_SOCKET, opt, 4 << 20)
            break
        except OSError:
            continue
    # The socket is bound: the test starts the run only now (a lockstep run may end before
    # this interpreter has imported pymavlink).
    print("listening", flush=True)
    res = {"seen": {}, "actions": {}}
    seen = res["seen"]
    hb = pump(conn, seen, time.time() + 30, lambda m: m.get_type() == "HEARTBEAT")
    if hb is None:
        res["error"] = "no heartbeat"
        json.dump(res, open(a.out, "w"))
        return 1
    res["heartbeat"] = {"type": hb.type, "autopilot": hb.autopilot, "base_mode": hb.base_mode,
                        "system": hb.get_srcSystem(), "component": hb.get_srcComponent(),
                        "signed": hb.get_signed()}
    target = hb.get_srcSystem()
    # The bridge's address (pymavlink replies to whoever sent last).
    peer = next(iter(conn.clients))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send_raw(data):
        raw.sendto(data, peer)

    for act in actions:
        r = {}
        if act == "params":
            conn.mav.param_request_list_send(target, 1)
            values = {}
            t_end = time.time() + 5
            count = None
            while time.time() < t_end and (count is None or len(values) < count):
                m = pump(conn, seen, t_end, lambda m: m.get_type() == "PARAM_VALUE")
                if m is None:
                    break
                count = m.param_count
                values[m.param_id] = m.param_value
            r["list"] = values
            r["count"] = count
            conn.mav.param_set_send(target, 1, b"velocity.kp_z", 4.5,
                                    mav.MAV_PARAM_TYPE_REAL32)
            m = pump(conn, seen, time.time() + 6,
                     lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "velocity.kp_z")
            r["set"] = None if m is None else m.param_value
            r["read"] = read_kp_z(conn, seen, target)
            # Out of range: refused, the value as it stays, and a STATUSTEXT.
            conn.mav.param_set_send(target, 1, b"position.kp", 500.0,
                                    mav.MAV_PARAM_TYPE_REAL32)
            m = pump(conn, seen, time.time() + 3,
                     lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "position.kp")
            r["out_of_range"] = None if m is None else m.param_value
        elif act == "vehicles":
            # Every system that sends a HEARTBEAT (a run may fly several vehicles, each on
            # a bridge of its own), and the parameters each lists when asked. The request
            # goes to every bridge that sent something; each answers only its own system's.
            systems = set()
            t_end = time.time() + 10
            while time.time() < t_end and len(systems) < 2:
                m = pump(conn, seen, t_end, lambda m: m.get_type() == "HEARTBEAT")
                if m is not None:
                    systems.add(m.get_srcSystem())
            lists = {}
            for sysid in sorted(systems):
                ask = conn.mav.param_request_list_encode(sysid, 1)
                for addr in list(conn.clients):
                    conn.port.sendto(ask.pack(conn.mav), addr)
                ids, count = set(), None
                t_end = time.time() + 5
                while time.time() < t_end and (count is None or len(ids) < count):
                    m = pump(conn, seen, t_end, lambda m: m.get_type() == "PARAM_VALUE"
                             and m.get_srcSystem() == sysid)
                    if m is None:
                        break
                    count = m.param_count
                    ids.add(m.param_id)
                lists[str(sysid)] = sorted(ids)
            r["params"] = lists
        elif act == "intervals":
            # MAV_CMD_REQUEST_MESSAGE and MAV_CMD_SET_MESSAGE_INTERVAL, as MAVSDK and
            # QGroundControl send them: each answer is a COMMAND_ACK (and what was asked).
            def ack_of(cmd, send):
                send()
                m = pump(conn, seen, time.time() + 3,
                         lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
                return None if m is None else m.result

            def request(msg_id, p2=0, use_int=False):
                cmd = mav.MAV_CMD_REQUEST_MESSAGE
                if use_int:
                    return ack_of(cmd, lambda: conn.mav.command_int_send(
                        target, 1, 0, cmd, 0, 0, msg_id, p2, 0, 0, 0, 0, 0))
                return ack_of(cmd, lambda: conn.mav.command_long_send(
                    target, 1, cmd, 0, msg_id, p2, 0, 0, 0, 0, 0))

            def interval(msg_id, us):
                cmd = mav.MAV_CMD_SET_MESSAGE_INTERVAL
                return ack_of(cmd, lambda: conn.mav.command_long_send(
                    target, 1, cmd, 0, msg_id, us, 0, 0, 0, 0, 0))

            def count(name, seconds):
                n0 = len(seen.get(name, []))
                pump(conn, seen, time.time() + seconds)
                return len(seen.get(name, [])) - n0

            r["home_ack"] = request(242)
            m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() == "HOME_POSITION")
            r["home"] = None if m is None else [m.latitude, m.longitude, m.altitude]
            r["version_ack_int"] = request(148, use_int=True)
            r["battery_ack"] = request(147)  # BATTERY_STATUS: not simulated
            r["interval_of_attitude_ack"] = request(244, 30)
            m = pump(conn, seen, time.time() + 3,
                     lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == 30)
            r["attitude_interval_us"] = None if m is None else m.interval_us
            r["off_ack"] = interval(30, -1)
            pump(conn, seen, time.time() + 0.2)  # what was on its way
            r["attitude_off_1s"] = count("ATTITUDE", 1.0)
            r["fast_ack"] = interval(30, 10000)
            pump(conn, seen, time.time() + 0.2)
            r["attitude_fast_2s"] = count("ATTITUDE", 2.0)
            r["default_ack"] = interval(30, 0)
            pump(conn, seen, time.time() + 0.2)
            r["attitude_default_2s"] = count("ATTITUDE", 2.0)
            r["bad_ack"] = interval(30, -5)
            r["unsent_ack"] = interval(147, 100000)
        elif act == "version":
            # What QGroundControl asks first: AUTOPILOT_VERSION (message 148).
            conn.mav.command_long_send(target, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                       148, 0, 0, 0, 0, 0, 0)
            m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() == "AUTOPILOT_VERSION")
            r["capabilities"] = None if m is None else m.capabilities
        elif act == "inject":
            # Motor 1 off.
            conn.mav.command_long_send(target, 1, mav.MAV_CMD_INJECT_FAILURE, 0,
                                       101, 1, 1, 0, 0, 0, 0)
            acks = []
            t_end = time.time() + 5
            while time.time() < t_end:
                m = pump(conn, seen, t_end, lambda m: m.get_type() == "COMMAND_ACK")
                if m is None:
                    break
                acks.append(m.result)
                if m.result != mav.MAV_RESULT_IN_PROGRESS:
                    break
            r["acks"] = acks
            # A unit flightloop does not simulate: refused.
            conn.mav.command_long_send(target, 1, mav.MAV_CMD_INJECT_FAILURE, 0,
                                       100, 1, 0, 0, 0, 0, 0)
            m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() == "COMMAND_ACK")
            r["battery"] = None if m is None else m.result
        elif act == "mission":
            # Upload two waypoints (global frame, relative altitude), then download the
            # mission the vehicle flies.
            home = (47.397742, 8.545594)
            R = 6371007.2
            import math
            wps = [tuple(w) for w in json.loads(a.waypoints)]
            pts = [(int(round((home[0] + math.degrees(n / R)) * 1e7)),
                    int(round((home[1] + math.degrees(e / (R * math.cos(math.radians(home[0]))))) * 1e7)),
                    alt) for (n, e, alt) in wps]
            r["sent"] = pts
            conn.mav.mission_count_send(target, 1, len(pts))
            asked = []
            ack = None
            t_end = time.time() + 10
            while time.time() < t_end:
                m = pump(conn, seen, t_end, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
                if m is None:
                    break
                if m.get_type() == "MISSION_ACK":
                    ack = m.type
                    break
                asked.append(m.seq)
                lat, lon, alt = pts[m.seq]
                conn.mav.mission_item_int_send(target, 1, m.seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                               mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                               lat, lon, alt)
            r["asked"] = asked
            r["ack"] = ack
            conn.mav.mission_request_list_send(target, 1)
            m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() == "MISSION_COUNT")
            r["count"] = None if m is None else m.count
            got = []
            for seq in range(r["count"] or 0):
                conn.mav.mission_request_int_send(target, 1, seq)
                m = pump(conn, seen, time.time() + 3,
                         lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq)
                got.append(None if m is None else [m.x, m.y, m.z, m.frame, m.command])
            r["downloaded"] = got
            # A mission of 40 items: no space.
            conn.mav.mission_count_send(target, 1, 40)
            m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() == "MISSION_ACK")
            r["too_many"] = None if m is None else m.type
            # A float MISSION_ITEM (the deprecated form) with a NaN latitude: refused, answered.
            conn.mav.mission_count_send(target, 1, 1)
            m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            if m is not None and m.get_type() != "MISSION_ACK":
                conn.mav.mission_item_send(target, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                           mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                           float("nan"), 8.5, 10.0)
                m = pump(conn, seen, time.time() + 3, lambda m: m.get_type() == "MISSION_ACK")
            r["nan_item"] = None if m is None else m.type
        elif act == "malformed":
            # A valid PARAM_SET with one payload byte flipped (bad CRC), a truncated frame,
            # MAVLink 1, garbage, an unknown message id: all refused, none acted on.
            msg = mav.MAVLink_param_set_message(target, 1, b"velocity.kp_z", 1.0,
                                                mav.MAV_PARAM_TYPE_REAL32)
            good = msg.pack(conn.mav)
            bad = bytearray(good)
            bad[12] ^= 0xFF
            send_raw(bytes(bad))
            send_raw(good[:8])
            send_raw(b"\xfe\x09\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00")
            send_raw(b"not mavlink at all")
            unknown = bytearray(good)
            unknown[7:10] = struct.pack("<I", 0xABCDE)[:3]
            send_raw(bytes(unknown))
            # A NaN value in a well-formed PARAM_SET.
            conn.mav.param_set_send(target, 1, b"velocity.kp_z", float("nan"),
                                    mav.MAV_PARAM_TYPE_REAL32)
            r["after"] = kp_z_after(conn, seen, target)
        elif act == "foreign":
            # The same set from a system that is not allowed.
            other = mavutil.mavlink.MAVLink(None, srcSystem=42, srcComponent=190)
            if a.key:
                other.signing.secret_key = bytes.fromhex(a.key)
                other.signing.sign_outgoing = True
                other.signing.link_id = 3
                other.signing.timestamp = int((time.time() - 1420070400) * 100000)
            send_raw(mav.MAVLink_param_set_message(target, 1, b"velocity.kp_z", 2.0,
                                                   mav.MAV_PARAM_TYPE_REAL32).pack(other))
            r["after"] = kp_z_after(conn, seen, target)
        elif act == "unsigned":
            plain = mavutil.mavlink.MAVLink(None, srcSystem=a.sysid, srcComponent=190)
            send_raw(mav.MAVLink_param_set_message(target, 1, b"velocity.kp_z", 2.5,
                                                   mav.MAV_PARAM_TYPE_REAL32).pack(plain))
            wrong = mavutil.mavlink.MAVLink(None, srcSystem=a.sysid, srcComponent=190)
            wrong.signing.secret_key = b"\x01" * 32
            wrong.signing.sign_outgoing = True
            wrong.signing.timestamp = int((time.time() - 1420070400) * 100000)
            send_raw(mav.MAVLink_param_set_message(target, 1, b"velocity.kp_z", 2.6,
                                                   mav.MAV_PARAM_TYPE_REAL32).pack(wrong))
            r["after"] = kp_z_after(conn, seen, target)
        elif act == "replay":
            # A signed set, sent once (applied), then its very bytes again after the value
            # was changed back: the copy is refused as a replay.
            msg = mav.MAVLink_param_set_message(target, 1, b"velocity.kp_z", 3.5,
                                                mav.MAV_PARAM_TYPE_REAL32)
            packed = msg.pack(conn.mav)
            send_raw(packed)
            m = pump(conn, seen, time.time() + 6,
                     lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "velocity.kp_z")
            r["first"] = None if m is None else m.param_value
            conn.mav.param_set_send(target, 1, b"velocity.kp_z", 3.0,
                                    mav.MAV_PARAM_TYPE_REAL32)
            m = pump(conn, seen, time.time() + 6,
                     lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "velocity.kp_z"
                     and abs(m.param_value - 3.0) < 1e-6)
            r["back"] = None if m is None else m.param_value
            send_raw(packed)
            r["after"] = kp_z_after(conn, seen, target)
        res["actions"][act] = r
    # Then until the vehicle has been quiet for --seconds (the run has ended).
    last = time.time()
    while time.time() - last < a.seconds:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is not None and m.get_type() != "BAD_DATA":
            last = time.time()
            if m.get_type() in TELEMETRY:
                record(m, seen)
    json.dump(clean(res), open(a.out, "w"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
