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
client sessions instead; with ``--hosts FILE`` the router and each vehicle run on hosts of their
own (:mod:`rhcflight.ground.hosts`: a command prefix each), every session a client of the router.
``--secure``: every session with a fresh password and access control
(:mod:`rhcflight.ground.secure`: the vehicles enforce it as peers, or the router for its clients).
``--restart-router T`` kills the router once every vehicle is past ``t = T`` and starts it again.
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
from rhcflight.common.reference import ReferenceCircle, check_alignment_gain, check_reference
from rhcflight.common.summary import PLANT_FIELDS, merge
from rhcflight.autopilot.telemetry import decode

from . import console_script
from .hosts import FleetHosts, load_hosts
from .launch import Launcher, flight_key, gcs_key
from .secure import write_secure_configs, write_secure_router_configs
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


def _kill_option(args, n: int):
    """``(vehicle id, t)`` of ``--kill ID@T``, or ``(None, None)``."""
    if not args.kill:
        return None, None
    kid, _, kt = args.kill.partition("@")
    kill_id, kill_t = int(kid), float(kt)
    if not (0 <= kill_id < n) or not math.isfinite(kill_t):
        raise ValueError(f"--kill {args.kill!r} must be ID@T with ID in [0, {n - 1}]")
    return kill_id, kill_t


def _checked_fleet(args):
    """``(circles, graph, kill, hosts)`` of the command line, refused before anything starts."""
    hosts = load_hosts(args.hosts) if args.hosts else None
    if hosts is not None and args.n is not None and args.n != len(hosts.vehicles):
        raise ValueError(f"--n {args.n} but --hosts {args.hosts} places {len(hosts.vehicles)} vehicles")
    n = len(hosts.vehicles) if hosts is not None else (4 if args.n is None else args.n)
    if not (2 <= n <= 8):
        raise ValueError(f"--n {n} must lie in [2, 8]")
    radii = [float(r) for r in args.radii.split(",")] if args.radii else None
    circles = fleet_layout(n, radii, args.xi)
    A = cs.graph(args.graph, n, seed=args.seed)
    for i, c in enumerate(circles):
        check_alignment_gain(c, args.gain, len(cs.neighbours(A, i)))
    kill = _kill_option(args, n)
    if args.gcs_port is not None and not 1024 <= args.gcs_port <= 65535:  # the autopilot's own rule, before any start
        raise ValueError(f"--gcs-port {args.gcs_port} must lie in [1024, 65535]")
    if args.restart_router is not None and not (args.router or hosts is not None):
        raise ValueError("--restart-router needs a router: --router or --hosts")
    if args.restart_router is not None and not (math.isfinite(args.restart_router) and args.restart_router > 0):
        raise ValueError(f"--restart-router {args.restart_router} s must be a positive time")
    return circles, A, kill, hosts


def _start(launch, prefix, script: str, *args: str, name: str):
    """``script`` on the host that ``prefix`` reaches (empty: this one)."""
    return launch.start_argv(name, [*prefix, console_script(script), *args])


def start_router(launch, hosts: FleetHosts | None, router: list[str], st=None, name: str = "router"):
    secure = [] if st is None else ["--zenoh-config", str(st.router)]  # the passwords and roles it checks
    p = _start(launch, hosts.router_run if hosts else (), "rhc-ground", "router", "--listen", router[0], *secure,
               name=name)
    p.wait_for("router up", timeout=60)
    return p


def _start_stack(launch, args, circles, A, tmpdir: Path, st, router: list[str], hosts: FleetHosts | None):
    """The router (``--router``, ``--hosts``), the autopilots and the recorder; the options the
    SITLs share."""
    n = len(circles)
    # every sim link signed with one fresh key for this flight, in a 0600 file (unless --no-signing)
    signing = [] if args.no_signing else ["--signing-key", str(flight_key(tmpdir))]
    mode = ["--realtime"] if args.realtime else []
    gcs_port = [] if args.gcs_port is None else ["--gcs-port", str(args.gcs_port)]  # checked by each autopilot
    gcs_signing = []
    if st is not None:  # the GCS and API ports signed too: one key for the fleet's ground station
        key_file, passphrase = gcs_key(tmpdir)
        gcs_signing = ["--gcs-signing-key", str(key_file)]
        print(f"rhc-ground fleet: ground-station ports signed: in MAVProxy `signing key {passphrase}` (the key is "
              f"sha256 of it, in {key_file}, 0600, for this flight)", file=sys.stderr, flush=True)
    routed = args.router or hosts is not None
    if routed:
        start_router(launch, hosts, router, st)
    for i, c in enumerate(circles):
        nb = [str(j) for j in cs.neighbours(A, i)]
        if routed:
            zen = ["--zenoh-mode", "client", "--zenoh-connect", router[0]]
            if st is not None:
                zen += ["--zenoh-config", str(st.vehicle)]
        else:
            zen = [x for j in nb if int(j) < i for x in ("--zenoh-connect", default_endpoint(int(j)))]
            if st is not None:
                zen += ["--zenoh-config", str(st.vehicles[i])]
        scen = _scenario_file(tmpdir, i, c, args.duration)
        _start(launch, hosts.vehicles[i] if hosts else (), "rhc-autopilot", "--scenario", str(scen), "--instance",
               str(i), "--duration", f"{args.duration:g}", "--json", "--align-neighbours", ",".join(nb),
               "--align-gain", f"{args.gain:g}", *zen, *mode, *signing, *gcs_signing, *gcs_port, name=f"autopilot{i}")
    rec_zen = ["--zenoh-mode", "client", "--connect", router[0]] if routed else [
        x for i in range(n) for x in ("--connect", default_endpoint(i))]
    if st is not None:
        rec_zen += ["--zenoh-config", str(st.viewer)]
    recorder = launch.start("rhc-ground", "record", "--out", str(args.out),
                            *[x for v in range(n) for x in ("--vehicle", str(v))], *rec_zen, name="recorder")
    recorder.wait_for("recording")
    return recorder, [*mode, *signing]


def _wait_for_the_fleet(launch, gs, recorder, n: int) -> None:
    """Every autopilot alive on Zenoh, the recorder connected to every vehicle before the first tick."""
    deadline = time.monotonic() + 60
    while len(gs.alive()) < n:
        dead = launch.first_exited()
        if dead is not None:
            raise RuntimeError(f"{dead.name} exited with {dead.returncode}: {dead.stderr_text.strip()[-400:]}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"only {gs.alive()} of {n} autopilots came up")
        time.sleep(0.1)  # polled: the liveliness query itself waits up to 1 s
    for v in range(n):
        recorder.wait_for(f"vehicle {v} seen", timeout=60)
    time.sleep(0.5)  # the neighbours find each other's phases (no event says so)


def _fly(procs, n: int, latest: dict, lock, kill, events: list, restart=None) -> bool:
    """Until every SITL has landed; ``kill`` = ``(id, t)``: SIGKILL that vehicle's processes at its
    ``t``. True if it was killed. ``restart`` = ``(t, restart_router)``: once every vehicle is
    past ``t``, ``restart_router(t_now)`` SIGKILLs the router and starts it again."""
    kill_id, kill_t = kill
    killed = False
    while any(procs[f"sitl{i}"].poll() is None for i in range(n)):
        with lock:
            snap = dict(latest)
        if restart is not None and len(snap) == n and min(s.get("t_s", 0.0) for s in snap.values()) >= restart[0]:
            restart[1](max(s.get("t_s", 0.0) for s in snap.values()))  # killed, then started again
            restart = None
        if kill_id is not None and not killed and snap.get(str(kill_id), {}).get("t_s", 0.0) >= kill_t:
            for name in (f"autopilot{kill_id}", f"sitl{kill_id}"):
                procs[name].kill()
            killed = True
            events.append(f"vehicle {kill_id} killed (SIGKILL) at t={kill_t:g} s")
        time.sleep(0.01)  # the loop's pace
    return killed


def _results(procs, n: int, skip: int | None, events: list) -> dict:
    """Each vehicle's merged summary (the killed one's left out); its alignment events."""
    results = {}
    for i in range(n):
        if i == skip:
            continue
        sitl, ap = procs[f"sitl{i}"], procs[f"autopilot{i}"]
        rc_s, _, s_err = sitl.finish(timeout=60)
        rc_a, _, a_err = ap.finish(timeout=60)
        if rc_s != 0 or rc_a != 0:
            raise RuntimeError(f"vehicle {i} failed: {s_err.strip()[-300:]} {a_err.strip()[-300:]}")
        events += [ln.split("rhc-autopilot: ", 1)[1] for ln in a_err.splitlines() if "neighbour" in ln]
        results[str(i)] = merge(ap.summary(), {k: sitl.summary()[k] for k in PLANT_FIELDS})
    return results


def _spread_in_time(history: dict, duration: float, gone: str | None, gone_t: float | None) -> list:
    """Phase spread against simulated time: each vehicle's reference phase at its own time t (in
    lockstep the vehicles' clocks run at different wall speeds), over the vehicles still flying."""
    spread_t = []
    for t in np.arange(0.0, duration, 1.0):
        phases = []
        for v, h in history.items():
            if v == gone and t >= gone_t:
                continue
            ts = np.array([x[0] for x in h])
            if ts[0] <= t <= ts[-1]:
                phases.append(float(np.interp(t, ts, [x[1] for x in h])))
        if len(phases) >= 2:
            spread_t.append((float(t), cs.phase_spread(phases)))
    return spread_t


class _RouterRestart:
    """``--restart-router``: called with the flight's time, the router SIGKILLed and started again;
    told each telemetry sample (under the fleet's lock), it says when the first came back."""

    def __init__(self, launch, hosts, router, st, lock, events: list):
        self.launch, self.hosts, self.router, self.st, self.lock, self.events = launch, hosts, router, st, lock, events
        self.wall: float | None = None  # when the router was killed (wall s)
        self.back = False

    def __call__(self, t_kill: float) -> None:
        self.launch.procs["router"].kill()
        with self.lock:
            self.wall = time.monotonic()
            self.events.append(f"router killed (SIGKILL) at t={t_kill:.2f} s")
        start_router(self.launch, self.hosts, self.router, self.st)  # (named router#k: the first's record kept)
        with self.lock:
            self.events.append(f"router up again {time.monotonic() - self.wall:.2f} s of wall time after its kill")

    def sample(self, t_s: float) -> None:
        if self.wall is not None and not self.back:
            self.back = True
            self.events.append(f"telemetry through the router again at t={t_s:.2f} s "
                               f"({time.monotonic() - self.wall:.2f} s of wall time after its kill)")


def run_fleet(args) -> int:
    circles, A, kill, hosts = _checked_fleet(args)
    n = len(circles)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix="rhc-fleet-"))  # 0700: the key and passwords stay ours
    events: list[str] = []
    latest: dict[str, dict] = {}
    history: dict[str, list] = {}
    lock = threading.Lock()
    router = [hosts.router_listen if hosts is not None else f"tcp/127.0.0.1:{ROUTER_PORT}"]
    routed = args.router or hosts is not None
    st = None
    if args.secure:
        st = write_secure_router_configs(tmpdir, router[0]) if routed else write_secure_configs(tmpdir, range(n))
    with _removed(tmpdir), Launcher() as launch:  # every process ended before the directory goes
        recorder, sitl_opts = _start_stack(launch, args, circles, A, tmpdir, st, router, hosts)
        gs = (GroundStation(router, mode="client", config_file=str(st.operator) if st is not None else None) if routed
              else GroundStation([default_endpoint(i) for i in range(n)],
                                 config_file=str(st.operator) if st is not None else None))

        restart = _RouterRestart(launch, hosts, router, st, lock, events)

        def on_sample(vid, payload):
            s = decode(payload)
            with lock:
                latest[vid] = s
                history.setdefault(vid, []).append((s["t_s"], s["circle"]["beta0"]))
                restart.sample(s["t_s"])

        sub = gs.subscribe("*", on_sample)
        _wait_for_the_fleet(launch, gs, recorder, n)
        for i in range(n):
            _start(launch, hosts.vehicles[i] if hosts else (), "rhc-sitl", "--scenario", str(tmpdir / f"vehicle{i}.toml"),
                   "--instance", str(i), "--json", *sitl_opts, name=f"sitl{i}")

        killed = _fly(launch.procs, n, latest, lock, kill, events,
                      None if args.restart_router is None else (args.restart_router, restart))
        sub.undeclare()
        gs.close()
        results = _results(launch.procs, n, kill[0] if killed else None, events)
        time.sleep(0.3)  # the last telemetry samples are in flight to the recorder
        recorder.stop(timeout=120)
        recorded = recorder.summary()["rows"]
    gone = str(kill[0]) if killed else None
    final = {v: s["circle"]["beta0"] for v, s in latest.items() if not (kill[0] is not None and v == str(kill[0]))}
    summary = {
        "fleet": n, "graph": args.graph, "xi": args.xi, "gain": args.gain, "duration_s": args.duration,
        "zenoh": ("secure router" if st is not None else "router") if routed else (
            "secure peers" if st is not None else "peers"),
        "hosts": None if hosts is None else len({hosts.router_run, *hosts.vehicles}),
        "radii": [c.rho for c in circles], "beta0_initial": [c.beta0 for c in circles],
        "beta0_final": final, "phase_spread_final": cs.phase_spread(final.values()),
        "phase_spread": _spread_in_time(history, args.duration, gone, kill[1]), "vehicles": results,
        "events": events, "kept_constraints": all(r["radius_violation_m"] <= 1e-3 and r["force_violation_n"] <= 1e-6
                                                  for r in results.values()),
        "recording": str(out), "recorded_rows": recorded,
    }
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=1))
    return 0 if summary["kept_constraints"] else 1
