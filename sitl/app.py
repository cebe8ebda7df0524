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
import gc
import json
import signal
import sys
import time

import numpy as np

from rhcflight.common import link
from rhcflight.common.transport import DEFAULT_SPIN_S
from rhcflight.common.link import mavlink
from rhcflight.common.options import (add_flight_options, add_process_options, check_process_options, enter_rt_priority,
                                      finite_float, ipv4, peak_rss_mb, resolve_spec)
from rhcflight.common.summary import QuantileSketch, merge, realism_fields, summary_head

from .faults import FaultyLink
from .simulator import ACTUATOR_TIMEOUT_S, ActuatorFailsafe, Controls, LinkFaults, SitlConfig, Simulator, select_controls

__all__ = ["main", "build_parser", "SitlProcess", "WAIT_SAY_S"]

#: A SITL waiting for its autopilot says so this often, wall s.
WAIT_SAY_S = 5.0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-sitl", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    add_process_options(ap)
    ap.add_argument("--autopilot-host", type=ipv4, default="127.0.0.1", metavar="ADDR",
                    help="the autopilot's host (IPv4): the sim link sends to ADDR:4560+i (default: 127.0.0.1; "
                         "sign the link: --signing-key)")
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
    ap.add_argument("--peer-timeout", "--link-timeout", dest="link_timeout", type=finite_float, default=60.0,
                    metavar="S", help="give up after S wall seconds without controls, the autopilot gone or never "
                                      "started, and print the summary (exit 3; default 60); said every 5 s meanwhile")
    ap.add_argument("--json", action="store_true", help="print the plant part of the summary as JSON")
    return ap


class _Say:
    """Events: to stderr and, as STATUSTEXT, to the autopilot's link."""

    def __init__(self, ep: link.Endpoint):
        self.ep = ep

    def __call__(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        print(f"rhc-sitl: {text}", file=sys.stderr, flush=True)
        self.ep.send(link.statustext_msg(self.ep.mav, severity, text))  # cut at 50 bytes, not characters


def sitl_config(args) -> SitlConfig:
    """The typed, checked configuration from the command line (ValueError names the option)."""
    spec = resolve_spec(args)  # the plant's knobs (--friction-scale, --dt-int, ...) with the rest
    return SitlConfig(
        spec=spec, fan_lag_s=args.fan_lag, disturbance_n=args.disturbance,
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


class SitlProcess:
    """The shell around the :class:`Simulator`: the sim link (faults and signing on it), events,
    and the two loops, which only move bytes and time."""

    def __init__(self, cfg: SitlConfig, *, instance: int = 0, spin_s: float = DEFAULT_SPIN_S,
                 signing_key: bytes | None = None, autopilot_host: str = link.HOST):
        self.cfg = cfg
        self.sim = Simulator(cfg)
        self.f_max = cfg.true_params.f_max
        ep = link.connect(link.sim_port(instance), sysid=link.autopilot_sysid(instance), compid=link.SITL_COMPID,
                          local_port=link.sitl_port(instance), host=autopilot_host)
        ep.spin_s = spin_s
        if signing_key is not None:
            ep.setup_signing(signing_key, link_id=1)
        if cfg.faults.any:
            ep = FaultyLink(ep, cfg.faults, np.random.default_rng([cfg.seed, 1]), hold=cfg.tick_s / cfg.speed)
        self.ep = ep
        self.say = _Say(ep)
        self.command, self.armed = np.zeros(2), False
        self.failsafe = ActuatorFailsafe(ACTUATOR_TIMEOUT_S)
        self.round_trips = QuantileSketch()  # wall s from a state's first send to the controls answering it
        # who answers on the autopilot's port (strict: without injected faults every step is one)
        self.watch = link.PeerWatch("controls", strict=not cfg.faults.any)
        self.wall0 = None
        self._hb_next = 0.0
        self._last_rx_wall = time.monotonic()
        self._wait_said = 0.0  # the silence (s) last said "waiting for the autopilot" at

    def _heartbeat(self, now: float) -> None:
        if now >= self._hb_next:
            self.ep.send(link.sitl_heartbeat_msg(self.ep.mav))
            self._hb_next = now + 1.0

    def _send_state(self) -> None:
        self.ep.send_fields(link.ODOMETRY, link.odometry_fields(link.usec(self.sim.t), self.sim.measurement()))

    def _apply(self, msgs, t_usec: int, *, lockstep: bool) -> Controls | None:
        """The controls of a batch to fly for the state ``t_usec`` (each other one counted once)."""
        now = time.monotonic()
        for m in msgs:  # every message of the peer: a heartbeat also says it is the same process
            if warning := self.watch.see(m, now):
                self.say(warning, mavlink.MAV_SEVERITY_WARNING)
        batch = _controls(msgs, self.f_max)
        pick = select_controls(batch, t_usec, lockstep=lockstep)
        c = self.ep.counters
        c.invalid += pick.invalid
        c.duplicate += pick.duplicate
        c.stale += pick.stale
        if pick.fly is None:
            return None
        chosen = batch[pick.fly]
        self.command, self.armed = chosen.forces, chosen.armed
        self._last_rx_wall = time.monotonic()
        return chosen

    def _step(self) -> None:
        if self.wall0 is None:
            self.wall0 = time.monotonic()
        self.sim.step(self.command, fans_on=self.armed and not self.failsafe.active, record=False)

    def _await_answer(self, stop, *, lockstep: bool) -> bool:
        """The current state, re-sent every ``resend`` s until controls answer it (True), the link
        stays silent ``link_timeout`` s, or a stop (False)."""
        t_usec = link.usec(self.sim.t)
        first_sent = send_at = 0.0
        while not stop["now"]:
            now = time.monotonic()
            self._heartbeat(now)
            if now >= send_at:
                self._send_state()
                first_sent = first_sent or now
                send_at = now + self.cfg.resend_s
                self.sim.record()  # the last tick's statistics while the autopilot computes
            chosen = self._apply(self.ep.poll(min(send_at, self._hb_next) - time.monotonic()), t_usec,
                                 lockstep=lockstep)
            if chosen is not None:
                if lockstep and chosen.time_usec == t_usec:
                    self.round_trips.add(self._last_rx_wall - first_sent)
                self._wait_said = 0.0
                return True
            silent = time.monotonic() - self._last_rx_wall
            if silent > self.cfg.link_timeout_s:
                self.say(f"no controls for {self.cfg.link_timeout_s:g} s of wall time: giving up",
                         mavlink.MAV_SEVERITY_CRITICAL)
                return False
            if silent >= self._wait_said + WAIT_SAY_S:
                self._wait_said = silent - silent % WAIT_SAY_S
                self.say(f"waiting for the autopilot: no controls for {silent:.0f} s (giving up after "
                         f"--peer-timeout {self.cfg.link_timeout_s:g} s)", mavlink.MAV_SEVERITY_WARNING)
        return False

    def run_lockstep(self, stop) -> None:
        """Time advances one tick only when the controls echoing the current state arrive."""
        while not self.sim.done and self._await_answer(stop, lockstep=True):
            self._step()

    def run_realtime(self, stop) -> None:
        """One tick per ``tick / speed`` wall seconds with the newest controls, the actuator
        failsafe on simulated time. It starts once the autopilot answers the first state (until
        then the SITL waits as in lockstep, so a slow-starting autopilot does not find the vehicle
        already adrift)."""
        if not self._await_answer(stop, lockstep=False):
            return
        self.say("autopilot answered: real time starts")
        self.failsafe.controls(self.sim.t)
        self._step()
        period = self.cfg.tick_s / self.cfg.speed
        next_wall = time.monotonic()
        while not self.sim.done and not stop["now"]:
            t_usec = link.usec(self.sim.t)
            self._heartbeat(time.monotonic())
            self._send_state()  # the state now, then every controls until the next tick is due
            first_sent = time.monotonic()
            self.sim.record()
            msgs = []
            deadline = next_wall + period
            while (remaining := deadline - time.monotonic()) > 0.0:
                batch = self.ep.poll(remaining)
                if any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_usec for m in batch):
                    self.round_trips.add(time.monotonic() - first_sent)
                msgs += batch
            next_wall = deadline
            if self._apply(msgs, t_usec, lockstep=False) is not None and self.failsafe.controls(self.sim.t):
                self.say("actuator controls back: fans on")
            if self.failsafe.check(self.sim.t):
                self.say(f"failsafe: no actuator controls for {ACTUATOR_TIMEOUT_S:g} s: fans off",
                         mavlink.MAV_SEVERITY_CRITICAL)
            self._step()

    def summary(self) -> dict:
        cfg, sim = self.cfg, self.sim
        sim.record()
        wall = time.monotonic() - self.wall0 if self.wall0 is not None else 0.0
        return merge(
            summary_head(cfg.spec.scenario, cfg.spec.settings, sim.k, controller=False),
            sim.stats.fields(),
            {"wall_s": wall, "link": {**self.ep.counters.as_dict(), **getattr(self.ep, "faults", {})},
             "mode": "realtime" if cfg.realtime else "lockstep", "failsafes": self.failsafe.episodes,
             "peer_changes": self.watch.changes,
             "round_trip_ms": self.round_trips.stats_ms(), "max_rss_mb": peak_rss_mb()},
            realism_fields(cfg.spec),
        )


def run(args) -> int:
    cfg = sitl_config(args)
    proc = SitlProcess(cfg, instance=args.instance, spin_s=args.spin, signing_key=args.signing_key_bytes,
                       autopilot_host=args.autopilot_host)
    stop = {"now": False}

    def _stop(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    gc.collect()
    gc.freeze()  # what exists now out of the collector's reach (as the autopilot's: no full collection inside a tick)
    proc.say(f"sitl up: {'real time x%g' % cfg.speed if cfg.realtime else 'lockstep'}, {cfg.n_ticks} ticks")
    (proc.run_realtime if cfg.realtime else proc.run_lockstep)(stop)
    summary = proc.summary()
    proc.say(f"sitl done: {proc.sim.k} ticks")
    proc.ep.close()
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0 if proc.sim.done or stop["now"] else 3


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_process_options(args)
        enter_rt_priority(args.rt_priority)
        return run(args)
    except link.PortInUse:
        ap.error(f"the SITL's port {link.sitl_port(args.instance)} (instance {args.instance}) is in use: "
                 f"another rhc-sitl of this instance is running")
    except ValueError as exc:
        ap.error(str(exc))
