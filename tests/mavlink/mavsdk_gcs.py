#!/usr/bin/env python3
"""A second, independent ground station for flightloop's MAVLink tests: MAVSDK (the C++
MAVSDK core through its native Python binding, `mavsdk` 4). It listens where the bridge
sends telemetry, discovers the vehicle as MAVSDK does for any autopilot, records what its
plugins report and runs the actions it is asked for, then writes everything to a JSON file
the Rust test checks against the run's own files.

    mavsdk_gcs.py --listen 127.0.0.1:PORT --out FILE [--actions A,B,...] [--seconds QUIET]

Actions (in this order, as given):
  rate       telemetry.set_rate_position(10) (MAV_CMD_SET_MESSAGE_INTERVAL)
  home       telemetry.home() once MAVSDK has asked for it (MAV_CMD_REQUEST_MESSAGE)
  params     param.get_all_params(), a set of velocity.kp_z read back, an out-of-range set
  actions    arm, takeoff, hold, return to launch, land: each answer
  mission    MissionRaw download, an upload of two waypoints, the download after it
Telemetry (position, attitude, velocity, flight mode, health) is recorded throughout, with
MAVSDK's own timestamps where it has them, until the vehicle has been quiet QUIET seconds.
"""
import argparse
import json
import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action, ActionError
from mavsdk.plugins.mission_raw.mission_raw import MissionItem, MissionRaw, MissionRawError
from mavsdk.plugins.param.param import Param, ParamError
from mavsdk.plugins.telemetry.telemetry import Telemetry, TelemetryError

# MAVSDK's ground-station ids (MAV_COMP_ID_MISSIONPLANNER 190 on system 245).
SYSTEM_ID = 245


def clean(v):
    """JSON has no NaN: null instead."""
    if isinstance(v, float) and v != v:
        return None
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [clean(x) for x in v]
    return v


def error_name(e):
    """The result of a failed MAVSDK call, by name (e.g. UNSUPPORTED)."""
    return getattr(getattr(e, "result", None), "name", None) or str(e).split(";")[0]


class Recorder:
    """What the telemetry plugin's subscriptions deliver, in order of arrival."""

    def __init__(self, tel):
        self.lock = threading.Lock()
        self.seen = {}
        self.last = time.time()
        subs = {
            "position": lambda p: {"lat": p.latitude_deg, "lon": p.longitude_deg,
                                   "alt": p.absolute_altitude_m,
                                   "rel": p.relative_altitude_m},
            "attitude_euler": lambda a: {"roll": a.roll_deg, "pitch": a.pitch_deg,
                                         "yaw": a.yaw_deg, "t_us": a.timestamp_us},
            "attitude_quaternion": lambda q: {"w": q.w, "x": q.x, "y": q.y, "z": q.z,
                                              "t_us": q.timestamp_us},
            "velocity_ned": lambda v: {"n": v.north_m_s, "e": v.east_m_s, "d": v.down_m_s},
            "position_velocity_ned": lambda pv: {
                "n": pv.position.north_m, "e": pv.position.east_m, "d": pv.position.down_m,
                "vn": pv.velocity.north_m_s, "ve": pv.velocity.east_m_s,
                "vd": pv.velocity.down_m_s},
            "home": lambda h: {"lat": h.latitude_deg, "lon": h.longitude_deg,
                               "alt": h.absolute_altitude_m},
            "flight_mode": lambda m: getattr(m, "name", str(m)),
            "health": lambda h: {"home_ok": bool(h.is_home_position_ok),
                                 "global_ok": bool(h.is_global_position_ok),
                                 "local_ok": bool(h.is_local_position_ok)},
            "armed": lambda a: bool(a),
        }
        for name, f in subs.items():
            getattr(tel, "subscribe_" + name)(self.callback(name, f))

    def callback(self, name, f):
        def cb(data, _user):
            with self.lock:
                self.seen.setdefault(name, []).append(f(data))
                self.last = time.time()
        return cb

    def count(self, name):
        with self.lock:
            return len(self.seen.get(name, []))


def params_action(param):
    r = {}
    all_params = param.get_all_params()
    r["all"] = {p.name: p.value for p in all_params.float_params}
    r["int_count"] = len(all_params.int_params)
    before = r["all"].get("velocity.kp_z")
    r["before"] = before
    try:
        param.set_param_float("velocity.kp_z", 3.5)
        r["set"] = "SUCCESS"
    except ParamError as e:
        r["set"] = error_name(e)
    time.sleep(0.3)
    r["read_back"] = param.get_param_float("velocity.kp_z")
    # Far out of any range the velocity loop accepts.
    try:
        param.set_param_float("velocity.kp_z", 1.0e6)
        r["refused_set"] = "SUCCESS"
    except ParamError as e:
        r["refused_set"] = error_name(e)
    time.sleep(0.3)
    r["after_refused"] = param.get_param_float("velocity.kp_z")
    return r


def actions_action(action):
    r = {}
    for name in ["arm", "takeoff", "hold", "return_to_launch", "land"]:
        t0 = time.time()
        try:
            getattr(action, name)()
            r[name] = {"result": "SUCCESS"}
        except ActionError as e:
            r[name] = {"result": error_name(e)}
        r[name]["s"] = time.time() - t0
    return r


def item_dict(i):
    return {"seq": i.seq, "frame": i.frame, "command": i.command, "current": i.current,
            "x": i.x, "y": i.y, "z": i.z, "mission_type": i.mission_type}


def mission_action(mission, waypoints):
    r = {}
    try:
        r["before"] = [item_dict(i) for i in mission.download_mission()]
    except MissionRawError as e:
        r["before"] = error_name(e)
    items = []
    for k, (lat, lon, rel_alt) in enumerate(waypoints):
        items.append(MissionItem(seq=k, frame=6,  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                                 command=16,  # MAV_CMD_NAV_WAYPOINT
                                 current=1 if k == 0 else 0, autocontinue=1,
                                 param2=0.4, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                                 z=float(rel_alt), mission_type=0))
    r["sent"] = [item_dict(i) for i in items]
    r["uploaded_at"] = time.time()
    try:
        mission.upload_mission(items)
        r["upload"] = "SUCCESS"
    except MissionRawError as e:
        r["upload"] = error_name(e)
    try:
        r["after"] = [item_dict(i) for i in mission.download_mission()]
    except MissionRawError as e:
        r["after"] = error_name(e)
    return r


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--actions", default="")
    ap.add_argument("--waypoints", default="[]", help="JSON [[lat, lon, rel_alt], ...]")
    ap.add_argument("--seconds", type=float, default=2.0)
    a = ap.parse_args()
    actions = [x for x in a.actions.split(",") if x]

    cfg = Configuration.create_manual(SYSTEM_ID, 190, True)
    drone = Mavsdk(cfg)
    res = {"actions": {}}
    result = drone.add_any_connection(f"udpin://{a.listen}")
    res["connection"] = getattr(result, "name", str(result))
    print("listening", flush=True)

    t0 = time.time()
    system = drone.first_autopilot(timeout_s=20.0)
    if system is None:
        res["found"] = False
        json.dump(res, open(a.out, "w"))
        return
    res["found"] = True
    res["found_after_s"] = time.time() - t0
    res["system_id"] = system.get_system_id()
    res["vehicle_type"] = getattr(system.vehicle_type(), "name", str(system.vehicle_type()))
    res["autopilot_type"] = getattr(system.autopilot_type(), "name",
                                    str(system.autopilot_type()))
    tel = Telemetry(system)
    rec = Recorder(tel)
    param = Param(system)
    action = Action(system)
    mission = MissionRaw(system)

    for act in actions:
        if act == "rate":
            try:
                tel.set_rate_position(10.0)
                res["actions"]["rate"] = {"result": "SUCCESS", "at": time.time()}
            except TelemetryError as e:
                res["actions"]["rate"] = {"result": error_name(e)}
        elif act == "home":
            # MAVSDK asks for HOME_POSITION itself when it finds the system.
            until = time.time() + 5.0
            while time.time() < until and rec.count("home") == 0:
                time.sleep(0.05)
            h = tel.home()
            res["actions"]["home"] = {"lat": h.latitude_deg, "lon": h.longitude_deg,
                                      "alt": h.absolute_altitude_m,
                                      "after_s": time.time() - t0,
                                      "health_home_ok": bool(tel.health().is_home_position_ok)}
        elif act == "params":
            res["actions"]["params"] = params_action(param)
        elif act == "actions":
            res["actions"]["actions"] = actions_action(action)
        elif act == "mission":
            res["actions"]["mission"] = mission_action(mission, json.loads(a.waypoints))
        else:
            print(f"unknown action {act}", file=sys.stderr)
            sys.exit(2)

    # Record until the vehicle has been quiet (the run has ended).
    while time.time() - rec.last < a.seconds:
        time.sleep(0.05)
    with rec.lock:
        res["seen"] = rec.seen
    res["flight_mode_now"] = getattr(tel.flight_mode(), "name", None)
    json.dump(clean(res), open(a.out, "w"))
    drone.destroy()


if __name__ == "__main__":
    main()
