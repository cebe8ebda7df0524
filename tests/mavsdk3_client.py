"""A MAVSDK-Python 3 client (asyncio over gRPC to the ``mavsdk_server`` its wheel carries) for the
GCS tests, run as its own process with MAVSDK 3 on its path (``make`` installs it beside the venv,
in ``.venv/mavsdk3``: MAVSDK 4 is the venv's): it connects to an autopilot's API port and does the
steps it is given, printing one JSON line per step, as ``tests/mavsdk_client.py`` does for 4.

    PYTHONPATH=.venv/mavsdk3 python tests/mavsdk3_client.py PORT GRPC_PORT SYSID STEP [STEP ...]

Steps: ``telemetry`` (armed, health, home, position; the mode's name from CURRENT_MODE and
AVAILABLE_MODES through MavlinkDirect), ``params`` (an int and a float parameter read, set, read
back), ``orbit:R,V`` (about the current centre: NaN latitude and longitude), ``arm``, ``disarm``,
``altitude_control`` (PX4's ALTCTL asked, then whether the vehicle is armed).
"""

import asyncio
import json
import math
import sys

from mavsdk import System
from mavsdk.action import OrbitYawBehavior
from mavsdk.mavlink_direct import MavlinkMessage


async def _first(stream, pred=lambda v: True, timeout: float = 10.0):
    async def first():
        async for v in stream:
            if pred(v):
                return v
    return await asyncio.wait_for(first(), timeout)


async def _telemetry(drone: System, sysid: int) -> dict:
    modes, current = {}, []

    async def watch(name, take):
        async for m in drone.mavlink_direct.message(name):
            take(json.loads(m.fields_json))

    tasks = [asyncio.ensure_future(watch("AVAILABLE_MODES", lambda f: modes.update({f["custom_mode"]: f["mode_name"]}))),
             asyncio.ensure_future(watch("CURRENT_MODE", lambda f: current.append(f["custom_mode"])))]
    await asyncio.sleep(0.5)  # the subscriptions up before the answer comes
    ask = {"target_system": sysid, "target_component": 1, "command": 512, "confirmation": 0,
           "param1": 435, "param2": 0, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0}
    await drone.mavlink_direct.send_message(MavlinkMessage("COMMAND_LONG", 245, 190, sysid, 1, json.dumps(ask)))
    for _ in range(100):
        if current and current[-1] in modes:
            break
        await asyncio.sleep(0.1)
    health = await _first(drone.telemetry.health(), lambda h: h.is_local_position_ok)
    home = await _first(drone.telemetry.home())
    pos = await _first(drone.telemetry.position())
    armed = await _first(drone.telemetry.armed())
    for t in tasks:
        t.cancel()
    return {"armed": armed, "local_position_ok": health.is_local_position_ok,
            "home": [home.latitude_deg, home.longitude_deg], "position": [pos.latitude_deg, pos.longitude_deg],
            "modes": sorted(modes.values()), "mode": modes.get(current[-1]) if current else None}


async def _params(drone: System) -> dict:
    p = drone.param
    out = {"int": await p.get_param_int("CTRL_TYPE"), "float": await p.get_param_float("CIRC_RADIUS")}
    await p.set_param_int("CTRL_TYPE", 1)
    out["int_set"] = await p.get_param_int("CTRL_TYPE")
    await p.set_param_int("CTRL_TYPE", 0)
    out["int_back"] = await p.get_param_int("CTRL_TYPE")
    await p.set_param_float("CIRC_RADIUS", 1.5)
    out["float_set"] = await p.get_param_float("CIRC_RADIUS")
    return out


async def _step(drone: System, sysid: int, name: str, arg: str) -> dict:
    if name == "telemetry":
        return await _telemetry(drone, sysid)
    if name == "params":
        return await _params(drone)
    if name == "orbit":
        r, v = (float(a) for a in arg.split(","))
        await drone.action.do_orbit(r, v, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, math.nan, math.nan, math.nan)
        return {"result": "SUCCESS"}  # MAVSDK 3 raises ActionError on anything else
    if name in ("arm", "disarm"):
        await getattr(drone.action, name)()
        armed = await _first(drone.telemetry.armed(), lambda a: a == (name == "arm"), 5.0)
        return {"result": "SUCCESS", "armed": armed}
    if name == "altitude_control":
        await drone.manual_control.set_manual_control_input(0.0, 0.0, 0.5, 0.0)  # an input first
        try:
            await drone.manual_control.start_altitude_control()
            out = {"result": "SUCCESS"}
        except Exception as exc:
            out = {"result": repr(exc)}
        await asyncio.sleep(1.0)
        out["armed"] = await _first(drone.telemetry.armed())
        return out
    return {"error": f"unknown step {name}"}


async def main(port: int, grpc_port: int, sysid: int, steps: list[str]) -> None:
    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
    try:
        await _first(drone.core.connection_state(), lambda s: s.is_connected, 15.0)
    except asyncio.TimeoutError:
        print(json.dumps({"step": "connect", "ok": False}), flush=True)
        return
    print(json.dumps({"step": "connect", "ok": True}), flush=True)
    for step in steps:
        name, _, arg = step.partition(":")
        try:
            out = await asyncio.wait_for(_step(drone, sysid, name, arg), 30.0)
        except Exception as exc:  # the step's failure, said; the next steps still run
            out = {"error": repr(exc)}
        print(json.dumps({"step": name, **out}), flush=True)


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4:]))
