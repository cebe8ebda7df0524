"""``rhc-ground``: the ground station. Commands over Zenoh, telemetry to Rerun, figures, the demo.

Subcommands::

    rhc-ground circle --rho 2 --xi 0.7 [--beta0 B] [--vehicle ID]   # prints the acknowledgement
    rhc-ground arm | disarm [--vehicle ID]
    rhc-ground controller rhc|lqr [--model ltv|lti] [--vehicle ID]
    rhc-ground status [--vehicles 0,1]                               # alive, mode, circle, telemetry age
    rhc-ground record --out flight.rrd [--vehicle ID] [--serve-web | --spawn]
    rhc-ground plot flight.rrd --out DIR                             # the paper's figures from a recording
    rhc-ground demo [--scenario example2] [--out out/flight.rrd] [--json]

A rejected command prints the vehicle's reason and exits 1; no answer exits 3; bad options exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

from rhcflight.autopilot.bus import ROUTER_PORT
from rhcflight.common.options import floats, finite_float, peak_rss_mb

from . import console_script, rerun_binary, rerun_env

__all__ = ["main", "build_parser"]

#: The recorder's loop: rows sent and written through to the file this often, s (a SIGKILL loses
#: at most this much of the flight, plus what Zenoh had in flight).
RECORD_EVERY_S = 0.2
#: A loop that comes back after more than this many wall s was stopped or starved: a stall.
STALL_S = 1.0


def _vehicle_arg(p):
    p.add_argument("--vehicle", default="0", help="vehicle id (default 0: instance 0)")


def _zenoh_args(p):
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447+vehicle)")
    p.add_argument("--zenoh-mode", default="peer", choices=("peer", "client", "router"))
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")
    p.add_argument("--timeout", type=finite_float, default=5.0, help="seconds to wait for an answer (default 5)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-ground", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("circle", help="send a reference circle")
    c.add_argument("--rho", type=float, required=True, help="radius, m")
    c.add_argument("--xi", type=float, required=True, help="angular rate, rad/s")
    c.add_argument("--beta0", type=float, help="phase at t = 0, rad (default: keep the current phase)")
    for name in ("arm", "disarm"):
        p = sub.add_parser(name, help=f"{name} the vehicle")
        _vehicle_arg(p)
        _zenoh_args(p)
    k = sub.add_parser("controller", help="switch controller / prediction model")
    k.add_argument("controller", choices=("rhc", "lqr"))
    k.add_argument("--model", choices=("ltv", "lti"))
    fe = sub.add_parser("fence", help="replace the vehicle's fences (docs/fences.md; none given: cleared)")
    fe.add_argument("--keepout", action="append", default=[], type=floats(3), metavar="X,Y,R",
                    help="a keep-out disc, floor frame m (repeat; --keepout=X,Y,R for a negative X)")
    fe.add_argument("--inclusion", type=floats(3), metavar="X,Y,R", help="the inclusion circle")
    mi = sub.add_parser("mission", help="a mission of circles (docs/missions.md), or start / pause the one held")
    mi.add_argument("legs", nargs="?", help='legs as JSON: \'[{"rho": 2, "turns": 1}, {"rho": 1.8, "time_s": 10}]\'')
    mi.add_argument("--hold", action="store_true", help="hold the legs, do not start them")
    mi.add_argument("--start", type=int, metavar="ITEM", help="fly the mission held from this item")
    mi.add_argument("--pause", action="store_true", help="leave the mission for the circle flown")
    for p in (c, k, fe, mi):
        _vehicle_arg(p)
        _zenoh_args(p)
    s = sub.add_parser("status", help="which vehicles are alive, their mode, circle and telemetry age")
    s.add_argument("--vehicles", default="0", help="comma-separated ids to look for (default 0)")
    _zenoh_args(s)
    _add_recording_parsers(sub)
    _add_launch_parsers(sub)
    return ap


def _add_recording_parsers(sub) -> None:
    """``record``, ``plot``, ``repair``."""
    r = sub.add_parser("record", help="record telemetry to a Rerun .rrd until SIGINT/SIGTERM")
    r.add_argument("--out", required=True, help="the .rrd file to write")
    r.add_argument("--vehicle", action="append", help="vehicle id (repeatable; default 0)")
    view = r.add_mutually_exclusive_group()
    view.add_argument("--serve-web", action="store_true", help="also serve a web viewer on 127.0.0.1")
    view.add_argument("--spawn", action="store_true", help="also open the native viewer (needs a display)")
    r.add_argument("--web-port", type=int, default=9090)
    _zenoh_args(r)
    pl = sub.add_parser("plot", help="the paper's figures from a recording")
    pl.add_argument("recording")
    pl.add_argument("--out", required=True, help="directory for the figures")
    pl.add_argument("--vehicle", help="vehicle id (default: the first in the recording)")
    rp = sub.add_parser("repair", help="finish a recording whose recorder was killed (FILE.rrd.part -> FILE.rrd)")
    rp.add_argument("part", help="the streamed recording, FILE.rrd.part")
    rp.add_argument("--out", help="the finished recording (default: FILE.rrd)")


def _add_launch_parsers(sub) -> None:
    """``fleet``, ``router``, ``demo``: what launches processes."""
    f = sub.add_parser("fleet", help="N vehicles on concentric circles aligning their phases (eq. 16)")
    f.add_argument("--n", type=int, help="vehicles (default 4, or one per [[vehicle]] of --hosts)")
    f.add_argument("--graph", default="ring", choices=("ring", "path", "complete", "star", "random"))
    f.add_argument("--radii", help="comma-separated radii, m (default: spread over [1.2, 2.8])")
    f.add_argument("--xi", type=finite_float, default=0.4, help="common angular rate, rad/s (default 0.4)")
    f.add_argument("--gain", type=finite_float, default=0.05, help="alignment gain, rad/s (default 0.05)")
    f.add_argument("--duration", type=finite_float, default=60.0)
    f.add_argument("--seed", type=int, default=0, help="seed of the random graph")
    f.add_argument("--out", default="out/fleet.rrd")
    f.add_argument("--router", action="store_true", help="relay through a Zenoh router session")
    f.add_argument("--hosts", metavar="FILE.toml",
                   help="where the router and each vehicle run (a command prefix each: ip netns exec NS, ssh HOST) "
                        "and the router's endpoint; implies a router (ground/hosts.py, docs/scaling.md)")
    f.add_argument("--restart-router", type=finite_float, metavar="T",
                   help="SIGKILL the router once every vehicle is past t = T s and start it again (a test)")
    f.add_argument("--kill", metavar="ID@T", help="SIGKILL vehicle ID's processes at its t = T s (a test)")
    f.add_argument("--realtime", action="store_true")
    f.add_argument("--gcs-port", type=int, metavar="PORT",
                   help="every vehicle's GCS link to this port (14550: one ground station sees the whole fleet, "
                        "each vehicle by its system id; default 14550+i each)")
    f.add_argument("--no-signing", action="store_true",
                   help="leave the sim links unsigned (default: signed with a fresh key per flight)")
    f.add_argument("--secure", action="store_true",
                   help="Zenoh with fresh passwords and access control (operator, viewer, vehicle roles)")
    f.add_argument("--json", action="store_true")
    ro = sub.add_parser("router", help="a Zenoh router session relaying between hosts (zenohd is not on PyPI)")
    ro.add_argument("--listen", action="append", metavar="ENDPOINT", help=f"default tcp/127.0.0.1:{ROUTER_PORT}")
    ro.add_argument("--zenoh-config", metavar="FILE")
    d = sub.add_parser("demo", help="launch SITL, autopilot and recorder, fly, change circle, summarize")
    d.add_argument("--scenario", default="example2")
    d.add_argument("--out", default="out/flight.rrd")
    d.add_argument("--duration", type=finite_float, default=50.0, help="flight length, s (default 50)")
    d.add_argument("--second-circle-at", type=finite_float, default=30.0, help="s (default 30)")
    d.add_argument("--instance", type=int, default=0)
    d.add_argument("--realtime", action="store_true", help="fly in real time (default: lockstep)")
    d.add_argument("--no-signing", action="store_true",
                   help="leave the sim link unsigned (default: signed with a fresh key per flight)")
    d.add_argument("--secure", action="store_true",
                   help="Zenoh with fresh passwords and access control (operator, viewer, vehicle roles)")
    d.add_argument("--json", action="store_true", help="print the merged summary as one JSON line")


def _station(args, vehicles):
    from .station import GroundStation

    return GroundStation(args.connect, vehicles=vehicles, mode=args.zenoh_mode, config_file=args.zenoh_config)


def _mission_payload(args) -> dict:
    """``cmd/mission``'s payload (docs/zenoh.md) from ``rhc-ground mission``'s arguments."""
    if args.legs is not None:
        if args.pause or args.start is not None:
            raise ValueError("mission: legs replace the mission: give them without --pause or --start")
        try:
            legs = json.loads(args.legs)
        except ValueError as exc:
            raise ValueError(f"mission: the legs are not JSON: {exc}") from None
        return {"legs": legs, "start": not args.hold}
    if args.pause:
        return {"pause": True}
    return {"start": True} if args.start is None else {"start": True, "item": args.start}


def _send(args, name: str, payload) -> int:
    from .station import CommandRejected, NoReply

    gs = _station(args, [args.vehicle])
    try:
        reply = gs.command(args.vehicle, name, payload, timeout=args.timeout)
    except CommandRejected as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    except NoReply as exc:
        print(f"no answer: {exc}", file=sys.stderr)
        return 3
    finally:
        gs.close()
    print(json.dumps(reply))
    return 0


def _status(args) -> int:
    from rhcflight.autopilot.telemetry import decode

    from .station import NoReply

    vehicles = [v.strip() for v in args.vehicles.split(",") if v.strip()]
    gs = _station(args, vehicles)
    last: dict[str, tuple[float, dict]] = {}
    subs = [gs.subscribe(v, lambda vid, payload: last.__setitem__(vid, (time.monotonic(), decode(payload))))
            for v in vehicles]
    try:
        time.sleep(1.0)
        alive = gs.alive()
        rows = []
        for v in vehicles:
            row = {"vehicle": v, "alive": v in alive}
            if v in alive:
                try:
                    row.update(gs.command(v, "status", b"", timeout=args.timeout))
                except NoReply:
                    pass
            if v in last:
                row["telemetry_age_s"] = round(time.monotonic() - last[v][0], 3)
            rows.append(row)
    finally:
        for s in subs:
            s.undeclare()
        gs.close()
    for row in rows:
        print(json.dumps(row))
    return 0 if any(r["alive"] for r in rows) else 3


def _viewer_sinks(args):
    """``(viewer process or None, extra sinks)`` for ``--serve-web``: the rerun CLI serves the web
    viewer bound to loopback, and the recording streams to its gRPC port too."""
    if not args.serve_web:
        return None, []
    import rerun as rr

    grpc_port = args.web_port + 1
    viewer = subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
                               str(args.web_port), "--port", str(grpc_port)], env=rerun_env())
    time.sleep(1.0)  # the viewer's server up before the sink connects to it
    print(f"web viewer: http://127.0.0.1:{args.web_port}", file=sys.stderr)
    return viewer, [rr.GrpcSink(f"rerun+http://127.0.0.1:{grpc_port}/proxy")]


def _record_loop(recorder, gs, vehicles, stop: threading.Event) -> str | None:
    """Every RECORD_EVERY_S until ``stop``: the rows sent and written through, the recorder's own
    stalls said, the vehicles seen said; the cause when the recording had to stop (a full disk)."""
    unseen = set(vehicles)
    stopped = None
    last = time.monotonic()
    while not stop.wait(RECORD_EVERY_S):
        now = time.monotonic()
        if now - last > STALL_S:  # stopped (SIGSTOP) or starved: said in the recording
            recorder.note_stall(now - last)
        last = now
        if stopped is None:
            try:
                recorder.check_disk()
                recorder.flush()
                recorder.sync()  # written through: a SIGKILL loses at most RECORD_EVERY_S
            except OSError as exc:
                stopped = str(exc)
                recorder.stop(stopped)
                print(f"recorder: {stopped}: recording stopped", file=sys.stderr, flush=True)
        if unseen:
            # a vehicle's liveliness token here means our sessions are connected and our
            # subscription is declared to it: say so, so that a launcher can start flying then
            for v in sorted(unseen & set(gs.alive(timeout=0.2))):
                unseen.discard(v)
                print(f"recorder: vehicle {v} seen", file=sys.stderr, flush=True)
    return stopped


def _record(args) -> int:
    from rhcflight.autopilot.telemetry import decode

    from .recorder import FlightRecorder

    vehicles = args.vehicle or ["0"]
    viewer, sinks = _viewer_sinks(args)
    recorder = FlightRecorder(args.out, vehicles, extra_sinks=sinks)
    if args.spawn:
        recorder.rec.spawn(connect=False)
    gs = _station(args, vehicles)
    bad = {"n": 0}

    def on_sample(vid, payload):
        try:
            recorder.add(vid, decode(payload))
        except (ValueError, KeyError, TypeError):
            bad["n"] += 1  # a malformed sample is counted and dropped

    subs = [gs.subscribe(v, on_sample) for v in vehicles]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(f"recording {', '.join(vehicles)} to {args.out}", file=sys.stderr, flush=True)
    try:
        stopped = _record_loop(recorder, gs, vehicles, stop)
    finally:
        for s in subs:
            s.undeclare()
        gs.close()
        recorder.close()
        if viewer is not None:
            viewer.terminate()
            viewer.wait(timeout=10)
    print(json.dumps({"recording": args.out, "rows": recorder.counts, "malformed": bad["n"],
                      "gaps": recorder.gaps, "stalls": recorder.stalls, "stopped": stopped,
                      "not_recorded": recorder.not_recorded, "max_rss_mb": peak_rss_mb()}), flush=True)
    if stopped is not None:
        print(f"recorder: error: {stopped}; {args.out} holds the rows recorded before it "
              f"({recorder.not_recorded} samples came after)", file=sys.stderr, flush=True)
        return 1
    return 0


def _router(args) -> int:
    import zenoh

    from rhcflight.autopilot.bus import session_config

    listen = args.listen or [f"tcp/127.0.0.1:{ROUTER_PORT}"]
    session = zenoh.open(session_config(mode="router", listen=listen, config_file=args.zenoh_config))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(f"router up on {', '.join(listen)}", file=sys.stderr, flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def _plot(args) -> int:
    from .figures import write_figures
    from .playback import trace_from_recording

    try:
        trace = trace_from_recording(args.recording, args.vehicle)
    except ValueError as exc:
        print(f"rhc-ground plot: {exc}", file=sys.stderr)
        return 2
    stem = os.path.splitext(os.path.basename(args.recording))[0]
    for p in write_figures(trace, args.out, stem):
        print(f"wrote {p}")
    return 0


def _repair(args) -> int:
    from pathlib import Path

    from .recorder import finish_recording

    part = Path(args.part)
    if not part.is_file():
        raise ValueError(f"recording {part} does not exist")
    if args.out is None and part.suffix != ".part":
        raise ValueError(f"{part} is not a streamed recording (FILE.rrd.part); give --out")
    out = Path(args.out) if args.out else part.with_suffix("")
    try:
        finish_recording(part, out)
    except RuntimeError as exc:
        print(f"rhc-ground repair: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        if args.cmd in ("circle", "arm", "disarm", "controller", "status", "fence", "mission"):
            from rhcflight.autopilot.bus import keys

            for v in ([args.vehicle] if args.cmd != "status" else args.vehicles.split(",")):
                keys(v)
            if args.timeout <= 0:
                raise ValueError(f"--timeout {args.timeout} must be > 0")
        if args.cmd == "circle":
            payload = {"rho": args.rho, "xi": args.xi}
            if args.beta0 is not None:
                payload["beta0"] = args.beta0
            # sent as given (NaN included): the vehicle validates, and its reason is printed
            return _send(args, "circle", json.dumps(payload))
        if args.cmd in ("arm", "disarm"):
            return _send(args, args.cmd, b"")
        if args.cmd == "controller":
            payload = {"controller": args.controller}
            if args.model:
                payload["model"] = args.model
            return _send(args, "controller", payload)
        if args.cmd == "fence":
            return _send(args, "fence", {"keepouts": [list(k) for k in args.keepout],
                                         "inclusion": list(args.inclusion) if args.inclusion else None})
        if args.cmd == "mission":
            return _send(args, "mission", _mission_payload(args))
        if args.cmd == "status":
            return _status(args)
        if args.cmd == "record":
            return _record(args)
        if args.cmd == "plot":
            return _plot(args)
        if args.cmd == "repair":
            return _repair(args)
        if args.cmd == "fleet":
            from .fleet import run_fleet

            return run_fleet(args)
        if args.cmd == "router":
            return _router(args)
        if args.cmd == "demo":
            from .demo import run_demo

            return run_demo(args)
    except ValueError as exc:
        ap.error(str(exc))
    return 2


if __name__ == "__main__":
    sys.exit(main())
