"""``rhc-ground fleet``: N SITL + autopilot pairs on concentric circles aligning their phases.

Vehicle ``i`` (instance ``i``: its own MAVLink and Zenoh ports) flies a circle of radius
``radii[i]`` at the common rate ``xi``, starting on its reference at phase ``beta0_i``. Each
autopilot moves its own reference phase by the bounded alignment law (eq. 16) using only its
graph neighbours' phases, received over Zenoh (``rhc/<j>/phase``); a neighbour whose liveliness
token goes is dropped from the sum. The recorder writes every vehicle into one ``.rrd``. The
summary reports the phase spread over time (the largest wrapped difference of the vehicles'
reference phase offsets, as the telemetry shows them) and each vehicle's own flight summary.

Zenoh: by default embedded peers (vehicle ``i`` listens on ``tcp/127.0.0.1:7447+i`` and connects
to its neighbours); with ``--router`` a router session (``rhc-ground router``) relays between
client sessions instead, as for several hosts. ``--secure``: every session with a fresh password
and access control (:mod:`rhcflight.ground.secure`; peers only, not with ``--router``).
"""

from __future__ import annotations

import contextlib
import sys
import json
import math
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rhcflight.autopilot import consensus as cs
from rhcflight.autopilot.bus import ROUTER_PORT, default_endpoint
from rhcflight.autopilot.reference import ReferenceCircle, check_alignment_gain, check_reference
from rhcflight.autopilot.summary import PLANT_FIELDS, merge
from rhcflight.autopilot.telemetry import decode

from .launch import Launcher, flight_key, gcs_key
from .secure import write_secure_configs
from .station import GroundStation

__all__ = ["run_fleet", "fleet_layout"]



def fleet_layout(n: int, radii: list[float] | None, xi: float) -> list[ReferenceCircle]:
    """The circles: concentric (default radii 1.2 to 2.8 m), common rate, phases spread over [-1.2, 1.2] rad."""
    if radii is None:
        radii = list(np.linspace(1.2, 2.8, n))
    if len(radii) != n:
        raise ValueError(f"--radii has {len(radii)} values for --n {n}")
    phases = np.linspace(-1.2, 1.2, n)
    return [check_reference(ReferenceCircle(float(r), xi, float(b))) for r, b in zip(radii, phases)]


def _scenario_file(tmpdir: Path, i: int, c: ReferenceCircle, duration: float) -> Path:
    z0 = [float(v) for v in c.state(0.0)]
    f = tmpdir / f"vehicle{i}.toml"
    f.write_text(f'name = "fleet{i}"\nduration_s = {duration!r}\n[circle]\nrho = {c.rho!r}\nxi = {c.xi!r}\n'
                 f'beta0 = {c.beta0!r}\n[initial]\nz0 = {json.dumps(z0)}\n')
    return f


@contextlib.contextmanager
def _removed(directory: Path):
    """The flight's scratch directory (scenarios, signing key, passwords), removed at the end."""
    try:
        yield directory
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def run_fleet(args) -> int:
    n = args.n
    if not (2 <= n <= 8):
        raise ValueError(f"--n {n} must lie in [2, 8]")
    radii = [float(r) for r in args.radii.split(",")] if args.radii else None
    circles = fleet_layout(n, radii, args.xi)
    A = cs.graph(args.graph, n, seed=args.seed)
    for i, c in enumerate(circles):  # refuse before starting anything
        check_alignment_gain(c, args.gain, len(cs.neighbours(A, i)))
    kill_id, kill_t = None, None
    if args.kill:
        kid, _, kt = args.kill.partition("@")
        kill_id, kill_t = int(kid), float(kt)
        if not (0 <= kill_id < n) or not math.isfinite(kill_t):
            raise ValueError(f"--kill {args.kill!r} must be ID@T with ID in [0, {n - 1}]")
    if args.secure and args.router:
        raise ValueError("--secure runs the fleet as authenticated peers; it does not configure --router")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix="rhc-fleet-"))  # 0700: the key and passwords stay ours
    # every sim link signed with one fresh key for this flight, in a 0600 file (unless --no-signing)
    signing = [] if args.no_signing else ["--signing-key", str(flight_key(tmpdir))]
    ids = [str(i) for i in range(n)]
    mode = ["--realtime"] if args.realtime else []
    spread_t: list[tuple[float, float]] = []
    events: list[str] = []
    latest: dict[str, dict] = {}
    history: dict[str, list] = {}
    lock = threading.Lock()
    router = [f"tcp/127.0.0.1:{ROUTER_PORT}"]
    st = write_secure_configs(tmpdir, range(n)) if args.secure else None
    gcs_signing = []
    if args.secure:  # the GCS and API ports signed too: one key for the fleet's ground station
        key_file, passphrase = gcs_key(tmpdir)
        gcs_signing = ["--gcs-signing-key", str(key_file)]
        print(f"rhc-ground fleet: ground-station ports signed: in MAVProxy `signing key {passphrase}` (the key is "
              f"sha256 of it, in {key_file}, 0600, for this flight)", file=sys.stderr, flush=True)
    with _removed(tmpdir), Launcher() as launch:  # every process ended before the directory goes
        if args.router:
            launch.start("rhc-ground", "router", "--listen", router[0], name="router").wait_for("router up")
        for i, c in enumerate(circles):
            nb = [str(j) for j in cs.neighbours(A, i)]
            if args.router:
                zen = ["--zenoh-mode", "client", "--zenoh-connect", router[0]]
            else:
                zen = [x for j in nb if int(j) < i for x in ("--zenoh-connect", default_endpoint(int(j)))]
                if st is not None:
                    zen += ["--zenoh-config", str(st.vehicles[i])]
            scen = _scenario_file(tmpdir, i, c, args.duration)
            launch.start("rhc-autopilot", "--scenario", str(scen), "--instance", str(i), "--duration",
                         f"{args.duration:g}", "--json", "--align-neighbours", ",".join(nb), "--align-gain",
                         f"{args.gain:g}", *zen, *mode, *signing, *gcs_signing, name=f"autopilot{i}")
        rec_zen = ["--zenoh-mode", "client", "--connect", router[0]] if args.router else [
            x for i in range(n) for x in ("--connect", default_endpoint(i))]
        if st is not None:
            rec_zen += ["--zenoh-config", str(st.viewer)]
        recorder = launch.start("rhc-ground", "record", "--out", str(out), *[x for v in ids for x in ("--vehicle", v)],
                                *rec_zen, name="recorder")
        recorder.wait_for("recording")
        gs = (GroundStation(router, mode="client") if args.router
              else GroundStation([default_endpoint(i) for i in range(n)],
                                 config_file=str(st.operator) if st is not None else None))

        def on_sample(vid, payload):
            s = decode(payload)
            with lock:
                latest[vid] = s
                history.setdefault(vid, []).append((s["t_s"], s["circle"]["beta0"]))

        sub = gs.subscribe("*", on_sample)
        deadline = time.monotonic() + 60
        while len(gs.alive()) < n:
            dead = launch.first_exited()
            if dead is not None:
                raise RuntimeError(f"{dead.name} exited with {dead.returncode}: {dead.stderr_text.strip()[-400:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"only {gs.alive()} of {n} autopilots came up")
            time.sleep(0.1)
        for v in ids:  # the recorder connected to every vehicle before the first tick
            recorder.wait_for(f"vehicle {v} seen", timeout=60)
        time.sleep(0.5)  # the neighbours find each other's phases
        for i in range(n):
            scen = tmpdir / f"vehicle{i}.toml"
            launch.start("rhc-sitl", "--scenario", str(scen), "--instance", str(i), "--json", *mode, *signing,
                         name=f"sitl{i}")
        procs = launch.procs
        killed = False
        while any(procs[f"sitl{i}"].poll() is None for i in range(n)):
            with lock:
                snap = dict(latest)
            if kill_id is not None and not killed and snap.get(str(kill_id), {}).get("t_s", 0.0) >= kill_t:
                for name in (f"autopilot{kill_id}", f"sitl{kill_id}"):
                    procs[name].kill()
                killed = True
                events.append(f"vehicle {kill_id} killed (SIGKILL) at t={kill_t:g} s")
            time.sleep(0.01)
        sub.undeclare()
        gs.close()
        results = {}
        for i in range(n):
            if killed and i == kill_id:
                continue
            sitl, ap = procs[f"sitl{i}"], procs[f"autopilot{i}"]
            rc_s, _, s_err = sitl.finish(timeout=60)
            rc_a, _, a_err = ap.finish(timeout=60)
            if rc_s != 0 or rc_a != 0:
                raise RuntimeError(f"vehicle {i} failed: {s_err.strip()[-300:]} {a_err.strip()[-300:]}")
            events += [ln.split("rhc-autopilot: ", 1)[1] for ln in a_err.splitlines() if "neighbour" in ln]
            results[str(i)] = merge(ap.summary(), {k: sitl.summary()[k] for k in PLANT_FIELDS})
        time.sleep(0.3)
        recorder.stop(timeout=120)
        recorded = recorder.summary()["rows"]
    # Phase spread against simulated time: each vehicle's reference phase at its own time t (in
    # lockstep the vehicles' clocks run at different wall speeds), over the vehicles still flying.
    for t in np.arange(0.0, args.duration, 1.0):
        phases = []
        for v, h in history.items():
            if killed and v == str(kill_id) and t >= kill_t:
                continue
            ts = np.array([x[0] for x in h])
            if ts[0] <= t <= ts[-1]:
                phases.append(float(np.interp(t, ts, [x[1] for x in h])))
        if len(phases) >= 2:
            spread_t.append((float(t), cs.phase_spread(phases)))
    final = {v: s["circle"]["beta0"] for v, s in latest.items() if not (kill_id is not None and v == str(kill_id))}
    summary = {
        "fleet": n, "graph": args.graph, "xi": args.xi, "gain": args.gain, "duration_s": args.duration,
        "zenoh": "router" if args.router else ("secure peers" if st is not None else "peers"),
        "radii": [c.rho for c in circles], "beta0_initial": [c.beta0 for c in circles],
        "beta0_final": final, "phase_spread_final": cs.phase_spread(final.values()),
        "phase_spread": spread_t, "vehicles": results, "events": events,
        "kept_constraints": all(r["radius_violation_m"] <= 1e-3 and r["force_violation_n"] <= 1e-6
                                for r in results.values()),
        "recording": str(out), "recorded_rows": recorded,
    }
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=1))
    return 0 if summary["kept_constraints"] else 1
