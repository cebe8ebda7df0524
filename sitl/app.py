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
import dataclasses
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
from rhcflight.autopilot.summary import QuantileSketch, merge, summary_head

from .simulator import Controls, LinkFaults, SitlConfig, Simulator, select_controls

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


def sitl_config(args) -> SitlConfig:
    """The typed, checked configuration from the command line (ValueError names the option)."""
    spec = resolve_spec(args)
    plant = SitlConfig.plant_settings(spec, inertia_scale=args.inertia_scale, friction_scale=args.friction_scale,
                                      dt_int_s=args.dt_int)
    return SitlConfig(
        spec=dataclasses.replace(spec, plant=plant), fan_lag_s=args.fan_lag, disturbance_n=args.disturbance,
        seed=args.seed, resend_s=args.resend, link_timeout_s=args.link_timeout, realtime=args.realtime,
        speed=args.speed, faults=LinkFaults(loss=args.loss, delay=args.delay, jitter=args.jitter,
                                            duplicate=args.duplicate, reorder=args.reorder))


def _controls(msgs, f_max: float) -> list[Controls]:
    """The HIL_ACTUATOR_CONTROLS of a batch, each parsed (forces None when it is invalid)."""
    out = []
    for m in msgs:
        if m.get_type() != "HIL_ACTUATOR_CONTROLS":
            continue
        try:
            forces, armed = link.forces_from_actuator(m, f_max)
            out.append(Controls(m.time_usec, forces, armed))
        except ValueError:
            out.append(Controls(m.time_usec))
    return out


def run(args) -> int:
    cfg = sitl_config(args)
    sim = Simulator(cfg)
    sc, st = cfg.spec.scenario, cfg.spec.settings
    tick, n_ticks, f_max = cfg.tick_s, cfg.n_ticks, cfg.true_params.f_max
    i = args.instance
    ep = link.connect(link.sim_port(i), sysid=link.autopilot_sysid(i), compid=link.SITL_COMPID)
    ep.spin_s = args.spin
    if args.signing_key_bytes is not None:
        ep.setup_signing(args.signing_key_bytes, link_id=1)
    if cfg.faults.any:
        ep = _FaultyLink(ep, np.random.default_rng([cfg.seed, 1]), hold=tick / cfg.speed,
                         **dataclasses.asdict(cfg.faults))
    say = _Say(ep)
    stop = {"now": False}

    def _stop(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    hb_next = 0.0
    last_rx_wall = time.monotonic()
    last_rx_sim = 0.0  # simulated time at which the newest controls arrived (real time)
    failsafe = False
    failsafes = []  # real time: when the fans were switched off, and how long after the last controls
    command, armed = np.zeros(2), False
    counters = ep.counters
    wall0 = None
    period = tick / cfg.speed
    next_wall = time.monotonic()
    send_at = 0.0
    first_sent = 0.0
    round_trips = QuantileSketch()  # wall s from a state's first send to the controls answering it
    # Real time starts once the autopilot answers the first state: until then the SITL waits as
    # in lockstep, so a slow-starting autopilot does not find the vehicle already adrift.
    waiting = cfg.realtime
    say(f"sitl up: {'real time x%g' % cfg.speed if cfg.realtime else 'lockstep'}, {n_ticks} ticks")
    while not sim.done and not stop["now"]:
        t_usec = link.usec(sim.t)
        now = time.monotonic()
        if now >= hb_next:
            ep.send(ep.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                            mavlink.MAV_STATE_ACTIVE))
            hb_next = now + 1.0
        if not cfg.realtime or waiting:
            # lockstep (and real time's start-up handshake): the state until it is answered
            if now >= send_at:
                ep.send(link.odometry_msg(ep.mav, t_usec, sim.plant.X))
                first_sent = first_sent if send_at else now  # send_at == 0: first send of this tick
                send_at = now + cfg.resend_s
            msgs = ep.poll(min(send_at, hb_next) - time.monotonic())
        else:
            # real time: the state now, then every controls until the next tick is due
            ep.send(link.odometry_msg(ep.mav, t_usec, sim.plant.X))
            first_sent = time.monotonic()
            msgs = []
            deadline = next_wall + period
            while (remaining := deadline - time.monotonic()) > 0.0:
                batch = ep.poll(remaining)
                if any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_usec for m in batch):
                    round_trips.add(time.monotonic() - first_sent)
                msgs += batch
            next_wall = deadline
        batch = _controls(msgs, f_max)
        pick = select_controls(batch, t_usec, lockstep=not cfg.realtime)
        counters.invalid += pick.invalid
        counters.duplicate += pick.duplicate
        counters.stale += pick.stale
        got = pick.fly is not None
        if got:
            chosen = batch[pick.fly]
            command, armed = chosen.forces, chosen.armed
            last_rx_wall = time.monotonic()
            if chosen.time_usec == t_usec and not cfg.realtime:  # lockstep round trip
                round_trips.add(last_rx_wall - first_sent)
            if waiting:
                waiting = False
                next_wall = time.monotonic()
                say("autopilot answered: real time starts")
            last_rx_sim = sim.t
            if failsafe:
                failsafe = False
                failsafes[-1]["until_s"] = round(sim.t, 6)
                say("actuator controls back: fans on")
        if cfg.realtime and not waiting:
            if (sim.t - last_rx_sim) >= ACTUATOR_TIMEOUT_S - 1e-9 and not failsafe:
                failsafe = True
                failsafes.append({"t_s": round(sim.t, 6), "after_s": round(sim.t - last_rx_sim, 6)})
                say(f"failsafe: no actuator controls for {ACTUATOR_TIMEOUT_S:g} s: fans off",
                    mavlink.MAV_SEVERITY_CRITICAL)
        elif not got:
            if time.monotonic() - last_rx_wall > cfg.link_timeout_s:
                say(f"no controls for {cfg.link_timeout_s:g} s of wall time: giving up", mavlink.MAV_SEVERITY_CRITICAL)
                break
            continue  # lockstep: time advances only with the answer
        if wall0 is None:
            wall0 = time.monotonic()
        sim.step(command, fans_on=armed and not failsafe)
        send_at = 0.0  # lockstep: the next state goes out at once
    wall = time.monotonic() - wall0 if wall0 is not None else 0.0
    summary = merge(
        summary_head(sc, st, sim.k, controller=False),
        sim.stats.fields(),
        {"wall_s": wall, "link": {**counters.as_dict(), **getattr(ep, "faults", {})},
         "mode": "realtime" if cfg.realtime else "lockstep", "failsafes": failsafes,
         "round_trip_ms": round_trips.stats_ms(), "max_rss_mb": peak_rss_mb()},
    )
    say(f"sitl done: {sim.k} ticks")
    ep.close()
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0 if sim.done or stop["now"] else 3


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_process_options(args)
        return run(args)
    except ValueError as exc:
        ap.error(str(exc))
