"""``rhc-sitl``: the plant as a process. Integrates the vehicle, talks MAVLink with the autopilot.

Each tick the SITL sends ``ODOMETRY`` (``time_usec`` = simulated time) and applies the
``HIL_ACTUATOR_CONTROLS`` that answer it. The simulator owns time:

- ``--lockstep`` (default): time advances one tick only when the controls echoing the current
  ``time_usec`` arrive; the state is re-sent every ``--resend`` s of wall time until they do, so
  a lost datagram (either way) costs a resend, never a deadlock. Controls for an older
  ``time_usec`` (a duplicate, or the answer to a resend) are dropped and counted.
- ``--realtime``: one tick per ``tick / speed`` wall seconds, applying the newest controls; when
  none arrived for 0.2 s of simulated time the fans are switched off (failsafe) and it says so.

``--duration`` ends the flight; ``--json`` prints the plant part of the flight summary (true state
at every integration step) as the last line of stdout.
"""

from __future__ import annotations

import argparse
import heapq
import json
import signal
import sys
import time

import numpy as np

from rhcflight.autopilot import link
from rhcflight.autopilot.link import mavlink
from rhcflight.autopilot.options import (add_flight_options, add_process_options, check_process_options, finite_float,
                               peak_rss_mb, resolve_spec)
from rhcflight.autopilot.scenario import PlantSettings
from rhcflight.autopilot.summary import PlantStats, QuantileSketch, merge, summary_head

from .plant import FanActuators, Plant

__all__ = ["main", "build_parser"]

#: Real-time failsafe: fans off after this much simulated time without actuator controls.
ACTUATOR_TIMEOUT_S = 0.2


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-sitl", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    add_process_options(ap)
    ap.add_argument("--inertia-scale", type=finite_float, help="true inertia / nominal (default 1)")
    ap.add_argument("--friction-scale", type=finite_float, help="true frictions / nominal (default 1)")
    ap.add_argument("--dt-int", type=finite_float, help="integration step, s (default 0.001)")
    ap.add_argument("--fan-lag", type=finite_float, default=0.0, help="fan time constant, s (default 0)")
    ap.add_argument("--disturbance", type=finite_float, default=0.0,
                    help="std of a random external force on the body, N, new every tick (default 0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the disturbances and link faults (default 0)")
    fi = ap.add_argument_group("link faults on the sim link, both ways, seeded by --seed")
    fi.add_argument("--loss", type=finite_float, default=0.0, help="fraction of datagrams dropped")
    fi.add_argument("--delay", type=finite_float, default=0.0, help="added delay, wall s")
    fi.add_argument("--jitter", type=finite_float, default=0.0, help="added uniform jitter, wall s")
    fi.add_argument("--duplicate", type=finite_float, default=0.0, help="fraction of datagrams sent twice")
    fi.add_argument("--reorder", type=finite_float, default=0.0, help="fraction of datagrams held back")
    ap.add_argument("--resend", type=finite_float, default=0.02, help="lockstep resend period, wall s")
    ap.add_argument("--link-timeout", type=finite_float, default=60.0,
                    help="give up after this many wall seconds without controls (default 60)")
    ap.add_argument("--json", action="store_true", help="print the plant part of the summary as JSON")
    return ap


class _FaultyLink:
    """Fault injection on the sim link, both ways, seeded: loss, delay + jitter, duplication,
    reordering (a reordered datagram is held back by an extra ``2 * jitter + tick``)."""

    def __init__(self, ep: link.Endpoint, rng: np.random.Generator, *, loss=0.0, delay=0.0, jitter=0.0,
                 duplicate=0.0, reorder=0.0, hold=0.02):
        self._ep, self._rng = ep, rng
        self._loss, self._delay, self._jitter = loss, delay, jitter
        self._dup, self._reorder, self._hold = duplicate, reorder, hold
        self.mav, self.counters = ep.mav, ep.counters
        self.faults = {"dropped": 0, "duplicated": 0, "reordered": 0}
        self._out: list = []  # heap of (due, seq, bytes)
        self._in: list = []  # heap of (due, seq, message)
        self._seq = 0

    def _schedule(self, heap, item) -> None:
        """Copies of ``item`` into ``heap`` with their faults (none if it is lost)."""
        r = self._rng
        if r.random() < self._loss:
            self.faults["dropped"] += 1
            return
        copies = 2 if r.random() < self._dup else 1
        self.faults["duplicated"] += copies - 1
        now = time.monotonic()
        for _ in range(copies):
            due = now + self._delay + self._jitter * r.random()
            if r.random() < self._reorder:
                due += 2.0 * self._jitter + self._hold
                self.faults["reordered"] += 1
            self._seq += 1
            heapq.heappush(heap, (due, self._seq, item))

    def _due(self, heap) -> list:
        now, out = time.monotonic(), []
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)  # packed now: the sequence number is the sender's
        self._schedule(self._out, buf)
        for b in self._due(self._out):
            self._ep.send_bytes(b)

    def poll(self, timeout: float) -> list:
        end = time.monotonic() + max(0.0, timeout)
        while True:
            for b in self._due(self._out):
                self._ep.send_bytes(b)
            ready = self._due(self._in)
            if ready:
                return ready
            nxt = min([end] + [h[0][0] for h in (self._out, self._in) if h])
            for m in self._ep.poll(max(0.0, nxt - time.monotonic())):
                self._schedule(self._in, m)
            if time.monotonic() >= end and not (self._in and self._in[0][0] <= end):
                return self._due(self._in)

    def close(self) -> None:
        self._ep.close()


class _Say:
    """Events: to stderr and, as STATUSTEXT, to the autopilot's link."""

    def __init__(self, ep: link.Endpoint):
        self.ep = ep

    def __call__(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        print(f"rhc-sitl: {text}", file=sys.stderr, flush=True)
        self.ep.send(self.ep.mav.statustext_encode(severity, text[:50].encode()))


def run(args) -> int:
    spec = resolve_spec(args)
    plant_kw = {k: v for k, v in (("inertia_scale", args.inertia_scale), ("friction_scale", args.friction_scale),
                                  ("dt_int_s", args.dt_int)) if v is not None}
    plant_settings = PlantSettings(**{**spec.plant.__dict__, **plant_kw})
    if not (0.001 <= args.resend <= 5.0):
        raise ValueError(f"--resend {args.resend} s must lie in [0.001, 5] s")
    if args.disturbance < 0.0 or args.disturbance > 10.0:
        raise ValueError(f"--disturbance {args.disturbance} N must lie in [0, 10] N")
    for name in ("loss", "duplicate", "reorder"):
        v = getattr(args, name)
        if not (0.0 <= v < 1.0):
            raise ValueError(f"--{name} {v} must lie in [0, 1)")
    for name in ("delay", "jitter"):
        v = getattr(args, name)
        if not (0.0 <= v <= 1.0):
            raise ValueError(f"--{name} {v} s must lie in [0, 1] s")
    if args.link_timeout <= 0.0:
        raise ValueError(f"--link-timeout {args.link_timeout} s must be > 0")
    sc, st = spec.scenario, spec.settings
    true_params = plant_settings.true_params(sc.params)
    plant = Plant(true_params, sc.z0, plant_settings.dt_int_s)
    fans = FanActuators(true_params, args.fan_lag)
    tick = st.tick_s
    plant.substeps(tick)  # raises unless the tick is a whole number of integration steps
    n_ticks = int(round(sc.duration_s / tick))
    rng = np.random.default_rng(args.seed)
    i = args.instance
    ep = link.connect(link.sim_port(i), sysid=link.autopilot_sysid(i), compid=link.SITL_COMPID)
    ep.spin_s = args.spin
    if args.signing_key_bytes is not None:
        ep.setup_signing(args.signing_key_bytes, link_id=1)
    faults = dict(loss=args.loss, delay=args.delay, jitter=args.jitter, duplicate=args.duplicate,
                  reorder=args.reorder)
    if any(faults.values()):
        ep = _FaultyLink(ep, np.random.default_rng([args.seed, 1]), hold=tick / args.speed, **faults)
    say = _Say(ep)
    stop = {"now": False}

    def _stop(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    # the summary's plant fields, accumulated as the flight goes (constant memory in its length)
    stats = PlantStats(true_params)
    stats.add_states(plant.X)
    hb_next = 0.0
    last_rx_wall = time.monotonic()
    last_rx_sim = 0.0  # simulated time at which the newest controls arrived (real time)
    failsafe = False
    failsafes = []  # real time: when the fans were switched off, and how long after the last controls
    command, armed = np.zeros(2), False
    counters = ep.counters
    k = 0
    wall0 = None
    period = tick / args.speed
    next_wall = time.monotonic()
    send_at = 0.0
    first_sent = 0.0
    round_trips = QuantileSketch()  # wall s from a state's first send to the controls answering it
    # Real time starts once the autopilot answers the first state: until then the SITL waits as
    # in lockstep, so a slow-starting autopilot does not find the vehicle already adrift.
    waiting = args.realtime
    say(f"sitl up: {'real time x%g' % args.speed if args.realtime else 'lockstep'}, {n_ticks} ticks")
    while k < n_ticks and not stop["now"]:
        t_usec = link.usec(k * tick)
        now = time.monotonic()
        if now >= hb_next:
            ep.send(ep.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                            mavlink.MAV_STATE_ACTIVE))
            hb_next = now + 1.0
        got = False
        if not args.realtime or waiting:
            if now >= send_at:
                ep.send(link.odometry_msg(ep.mav, t_usec, plant.X))
                first_sent = first_sent if send_at else now  # send_at == 0: first send of this tick
                send_at = now + args.resend
            msgs = ep.poll(min(send_at, hb_next) - time.monotonic())
        else:
            ep.send(link.odometry_msg(ep.mav, t_usec, plant.X))
            first_sent = time.monotonic()
            msgs = []
            deadline = next_wall + period
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    break
                batch = ep.poll(remaining)
                if any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_usec for m in batch):
                    round_trips.add(time.monotonic() - first_sent)
                msgs += batch
            next_wall = deadline
        newest = None  # (message, forces, armed) of the newest valid controls in this batch
        for m in msgs:
            if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                continue
            if m.time_usec > t_usec:
                counters.invalid += 1  # controls for a time not simulated yet: a confused peer
                continue
            if not args.realtime and m.time_usec < t_usec:
                counters.duplicate += 1  # the answer to a resend, or a duplicate datagram
                continue
            try:  # validated before it can displace anything: a bad packet must not hide a good one
                forces, arm_flag = link.forces_from_actuator(m, true_params.f_max)
            except ValueError:
                counters.invalid += 1
                continue
            if newest is not None and m.time_usec <= newest[0].time_usec:
                counters.stale += 1
            else:
                newest = (m, forces, arm_flag)
        if newest is not None:
            newest, command, armed = newest
            got = True
            last_rx_wall = time.monotonic()
            if newest.time_usec == t_usec and not args.realtime:  # lockstep round trip
                round_trips.add(last_rx_wall - first_sent)
            if waiting:
                waiting = False
                next_wall = time.monotonic()
                say("autopilot answered: real time starts")
            last_rx_sim = k * tick
            if failsafe:
                failsafe = False
                failsafes[-1]["until_s"] = round(k * tick, 6)
                say("actuator controls back: fans on")
        if args.realtime and not waiting:
            if (k * tick - last_rx_sim) >= ACTUATOR_TIMEOUT_S - 1e-9 and not failsafe:
                failsafe = True
                failsafes.append({"t_s": round(k * tick, 6), "after_s": round(k * tick - last_rx_sim, 6)})
                say(f"failsafe: no actuator controls for {ACTUATOR_TIMEOUT_S:g} s: fans off",
                    mavlink.MAV_SEVERITY_CRITICAL)
            step = True
        else:
            step = got
            if not got and time.monotonic() - last_rx_wall > args.link_timeout:
                say(f"no controls for {args.link_timeout:g} s of wall time: giving up", mavlink.MAV_SEVERITY_CRITICAL)
                break
        if not step:
            continue
        if wall0 is None:
            wall0 = time.monotonic()
        cmd = np.zeros(2) if (failsafe or not armed) else command
        applied = fans.update(cmd, tick)
        dist = rng.normal(0.0, args.disturbance, 2) if args.disturbance > 0.0 else (0.0, 0.0)
        stats.add_forces(applied)
        stats.add_states(plant.advance(applied, tick, dist))
        k += 1
        send_at = 0.0  # lockstep: the next state goes out at once
    wall = time.monotonic() - wall0 if wall0 is not None else 0.0
    summary = merge(
        summary_head(sc, st, k, controller=False),
        stats.fields(),
        {"wall_s": wall, "link": {**counters.as_dict(), **getattr(ep, "faults", {})},
         "mode": "realtime" if args.realtime else "lockstep", "failsafes": failsafes,
         "round_trip_ms": round_trips.stats_ms(), "max_rss_mb": peak_rss_mb()},
    )
    say(f"sitl done: {k} ticks")
    ep.close()
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0 if k == n_ticks or stop["now"] else 3


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_process_options(args)
        return run(args)
    except ValueError as exc:
        ap.error(str(exc))
