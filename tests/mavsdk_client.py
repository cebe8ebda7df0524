"""A MAVSDK (4.x, the C++ core through ctypes) client for the GCS tests, run as its own process
(a crash of the library is then the test's failure, not pytest's end): it connects to an
autopilot's API port and does the steps it is given, printing one JSON line per step.

    python tests/mavsdk_client.py PORT STEP [STEP ...]

Steps: ``geofence:LAT_E7,LON_E7,R`` uploads one exclusion circle and downloads the geofence back;
``download`` the mission; ``upload:LAT_E7,LON_E7,R1,R2,...`` a mission of LOITER_TIME 1 s circles
of those radii at that centre (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT); ``start`` the mission, then
its progress until every item is done (at most 60 s).
"""

import json
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw, MissionRawResult


def _items(items) -> list:
    return [[i.seq, i.frame, i.command, i.param1, i.param2, i.param3, i.x, i.y] for i in items]


def main(port: int, steps: list[str]) -> None:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = mavsdk.first_autopilot(15.0)
    print(json.dumps({"step": "connect", "ok": system is not None}), flush=True)
    if system is None:
        return
    mission = MissionRaw(system)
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
            else:
                out = {"error": f"unknown step {name}"}
        except Exception as exc:  # the step's failure, said; the next steps still run
            out = {"error": repr(exc)}
        print(json.dumps({"step": name, **out}), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2:])
