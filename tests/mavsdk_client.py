"""A MAVSDK (4.x, the C++ core through ctypes) client for the GCS tests, run as its own process
(a crash of the library is then the test's failure, not pytest's end): it connects to an
autopilot's API port and does the steps it is given, printing one JSON line per step.

    python tests/mavsdk_client.py PORT STEP [STEP ...]

Steps: ``geofence:LAT_E7,LON_E7,R`` uploads one exclusion circle and downloads the geofence back;
``download`` the mission; ``upload:LAT_E7,LON_E7,R1,R2,...`` a mission of LOITER_TIME 1 s circles
of those radii at that centre (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT); ``start`` the mission, then
its progress until every item is done (at most 60 s); ``telemetry`` what MAVSDK reads of the
vehicle (armed, health, home, position; the mode's name from CURRENT_MODE and AVAILABLE_MODES
through its MavlinkDirect plugin: its ``flight_mode`` knows only PX4's); ``params`` an int and a
float parameter read, set and read back; ``orbit:R,V`` a DO_ORBIT about the current centre (NaN
latitude and longitude); ``arm``, ``disarm``; ``altitude_control`` MAVSDK's manual altitude control
started (PX4's mode ALTCTL), then whether the vehicle is armed.
"""

import json
import math
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, OrbitYawBehavior
from mavsdk.plugins.manual_control import ManualControl
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw, MissionRawResult
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import Telemetry


def _items(items) -> list:
    return [[i.seq, i.frame, i.command, i.param1, i.param2, i.param3, i.x, i.y] for i in items]


def _until(pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while not pred() and time.monotonic() < end:
        time.sleep(0.1)
    return pred()


def _telemetry(system, telemetry: Telemetry) -> dict:
    modes, current = {}, []
    direct = MavlinkDirect(system)
    direct.subscribe_message("AVAILABLE_MODES", lambda m, _: modes.update(
        {json.loads(m.fields_json)["custom_mode"]: json.loads(m.fields_json)["mode_name"]}))
    direct.subscribe_message("CURRENT_MODE", lambda m, _: current.append(json.loads(m.fields_json)["custom_mode"]))
    ask = {"target_system": system.get_system_id(), "target_component": 1, "command": 512, "confirmation": 0,
           "param1": 435, "param2": 0, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0}
    direct.send_message(MavlinkMessage("COMMAND_LONG", fields_json=json.dumps(ask)))
    _until(lambda: current and current[-1] in modes and telemetry.health().is_local_position_ok and telemetry.armed())
    health, home, pos = telemetry.health(), telemetry.home(), telemetry.position()
    return {"armed": telemetry.armed(), "local_position_ok": health.is_local_position_ok,
            "home": [home.latitude_deg, home.longitude_deg], "position": [pos.latitude_deg, pos.longitude_deg],
            "modes": sorted(modes.values()), "mode": modes.get(current[-1]) if current else None}


def _params(param: Param) -> dict:
    out = {"int": param.get_param_int("CTRL_TYPE"), "float": param.get_param_float("CIRC_RADIUS")}
    param.set_param_int("CTRL_TYPE", 1)
    out["int_set"] = param.get_param_int("CTRL_TYPE")
    param.set_param_int("CTRL_TYPE", 0)
    out["int_back"] = param.get_param_int("CTRL_TYPE")
    param.set_param_float("CIRC_RADIUS", 1.5)
    out["float_set"] = param.get_param_float("CIRC_RADIUS")
    return out


def main(port: int, steps: list[str]) -> None:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = mavsdk.first_autopilot(15.0)
    print(json.dumps({"step": "connect", "ok": system is not None}), flush=True)
    if system is None:
        return
    mission, action, telemetry = MissionRaw(system), Action(system), Telemetry(system)
    for step in steps:
        name, _, arg = step.partition(":")
        try:
            if name == "geofence":
                lat, lon, r = arg.split(",")
                fence = [MissionItem(0, 0, 5004, 0, 1, float(r), 0.0, 0.0, 0.0, int(lat), int(lon), 0.0, 1)]
                result = MissionRawResult(mission.upload_geofence(fence)).name
                out = {"result": result, "back": _items(mission.download_geofence())}
            elif name == "upload":
                lat, lon, *radii = arg.split(",")
                items = [MissionItem(k, 6, 19, int(k == 0), 1, 1.0, 0.0, float(r), 0.0, int(lat), int(lon), 0.0, 0)
                         for k, r in enumerate(radii)]
                out = {"result": MissionRawResult(mission.upload_mission(items)).name}
            elif name == "download":
                out = {"items": _items(mission.download_mission())}
            elif name == "start":
                out = {"result": MissionRawResult(mission.start_mission()).name, "progress": []}
                end = time.monotonic() + 60
                while time.monotonic() < end:
                    p = mission.mission_progress()
                    if not out["progress"] or out["progress"][-1] != [p.current, p.total]:
                        out["progress"].append([p.current, p.total])
                    if p.total and p.current >= p.total:
                        break
                    time.sleep(0.2)
            elif name == "telemetry":
                out = _telemetry(system, telemetry)
            elif name == "params":
                out = _params(Param(system))
            elif name == "orbit":
                r, v = (float(a) for a in arg.split(","))
                out = {"result": action.do_orbit(r, v, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER,
                                                 math.nan, math.nan, math.nan).name}
            elif name in ("arm", "disarm"):
                out = {"result": getattr(action, name)().name}
                _until(lambda: telemetry.armed() == (name == "arm"))
                out["armed"] = telemetry.armed()
            elif name == "altitude_control":
                manual = ManualControl(system)
                manual.set_manual_control_input(0.0, 0.0, 0.5, 0.0)  # MAVSDK wants an input first
                try:
                    out = {"result": manual.start_altitude_control().name}
                except Exception as exc:
                    out = {"result": repr(exc)}
                time.sleep(1.0)
                out["armed"] = telemetry.armed()
            else:
                out = {"error": f"unknown step {name}"}
        except Exception as exc:  # the step's failure, said; the next steps still run
            out = {"error": repr(exc)}
        print(json.dumps({"step": name, **out}), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2:])
