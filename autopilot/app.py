"""``rhc-autopilot``: the controller as a process. State in over MAVLink, fan forces out.

It listens for the SITL on ``127.0.0.1:4560 + i``, converts each ``ODOMETRY`` to the polar state,
runs the RHC (or LQR) and answers with ``HIL_ACTUATOR_CONTROLS`` echoing the state's
``time_usec``. It serves a ground station on UDP ``14550 + i`` and an API client on ``14540 + i``
(telemetry, commands, parameters, modes: ``docs/mavlink.md``) and writes the sim link to a
``.tlog``.

- ``--lockstep`` (default): event-driven; each new ``time_usec`` is answered once; a repeated one
  (the SITL re-sent it: our answer was lost) gets the cached answer again, so a resend never
  changes the flight. An older one is dropped and counted, except ``time_usec = 0`` after more than
  1 s of flight, which is a restarted SITL: the controller starts a new flight.
- ``--realtime``: a loop at the simulator's rate, answering each new state at once; deadline
  accounting (arrival jitter p50/p99, answers later than a period). No new state for 5 ticks: the
  rest of the last plan is flown open-loop, then zero (the vehicle coasts to rest), and it says so.

It stops on SIGINT/SIGTERM or after ``--duration`` s of simulated time; ``--json`` then prints the
tracking and controller part of the flight summary as the last line of stdout.
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import time

from . import link
from .commands import CommandHandler
from .config import AutopilotConfig, autopilot_config
from .gcs import GcsHandler
from .link import mavlink
from .options import (add_flight_options, add_process_options, check_process_options, finite_float, floats,
                      limit_blas_threads, peak_rss_mb, resolve_spec)
from .params import STALE_TICKS, read_param_file
from .summary import QuantileSketch, merge
from .telemetry import encode
from .tick import CRITICAL, ControllerTick, TickMismatch

__all__ = ["main", "build_parser", "AutopilotProcess"]

#: Lockstep: after the last tick, keep answering re-sent states until the link is quiet this long (s).
LINGER_S = 0.3
#: Lockstep: the GCS, API and Zenoh links are served at most this often (wall s). Lockstep ticks
#: come every ~1 ms; serving them (two socket polls, the telemetry due, Zenoh's queue: ~25 us,
#: 0.4 ms when a burst of GCS telemetry is due) between every two would sit on the state's path
#: whenever the SITL answers first. Every telemetry period is longer than this.
SERVICE_S = 0.002


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-autopilot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    add_process_options(ap)
    ap.add_argument("--tlog", help="write the sim link to this MAVLink telemetry log")
    ap.add_argument("--gcs-tlog", metavar="FILE", help="write the GCS and API links' traffic to this telemetry log")
    ap.add_argument("--start-disarmed", action="store_true", help="wait for an arm command (default: armed)")
    ap.add_argument("--gcs-require-signing", action="store_true",
                    help="the GCS port obeys only COMMAND_LONGs signed with --signing-key")
    ap.add_argument("--params", metavar="FILE",
                    help="load MAVLink parameters at start (MAVProxy's 'param save' format; docs/mavlink.md)")
    ap.add_argument("--home", type=floats(3), metavar="LAT,LON,ALT",
                    help="WGS-84 position of the floor's origin (default the MVWT lab at Caltech)")
    ap.add_argument("--link-timeout", type=finite_float, default=30.0, metavar="S",
                    help="lockstep: once flying, end the flight after S wall seconds without a state (default 30)")
    ap.add_argument("--time-budget", type=finite_float, help="QP time budget, wall s (real time default: tick / (2 speed), half a wall-clock tick)")
    ap.add_argument("--json", action="store_true", help="print the tracking part of the summary as JSON")
    z = ap.add_argument_group("Zenoh (ground station commands and telemetry)")
    z.add_argument("--vehicle", help="vehicle id in the keys rhc/<id>/... (default: the instance number)")
    z.add_argument("--zenoh-mode", default="peer", choices=("peer", "client", "router"))
    z.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="listen endpoint (repeatable; default tcp/127.0.0.1:7447+i)")
    z.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="connect endpoint (repeatable)")
    z.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file (router, TLS, auth)")
    z.add_argument("--no-zenoh", action="store_true", help="no Zenoh session (MAVLink only)")
    z.add_argument("--telemetry-hz", type=finite_float, metavar="HZ",
                   help="telemetry samples per second, at most the tick rate (default: every tick)")
    f = ap.add_argument_group("fleet alignment (eq. 16 on the reference phases)")
    f.add_argument("--align-neighbours", metavar="IDS", help="comma-separated neighbour vehicle ids")
    f.add_argument("--align-gain", type=finite_float, default=0.05,
                   help="phase rate per unit of the bounded law, rad/s (default 0.05)")
    return ap


#: With --gcs-require-signing, what the GCS and API ports obey only when signed.
_SIGNED_ONLY = {mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_PARAM_SET}


def _sum_counts(*parts: dict) -> dict:
    out: dict = {}
    for d in parts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out


class AutopilotProcess:
    """The shell: the sim and GCS endpoints and the Zenoh bus around the pure parts
    (:class:`ControllerTick`, :class:`GcsHandler`, :class:`CommandHandler`), and the two loops,
    which only move bytes and time."""

    def __init__(self, cfg: AutopilotConfig):
        self.cfg = cfg
        self.tick = ControllerTick(cfg.flight, clock=time.perf_counter)
        i, key = cfg.link.instance, cfg.link.signing_key
        # the sim port hears only this instance's SITL (its fixed port): any other sender is foreign
        self.sim = link.listen(link.sim_port(i), sysid=cfg.gcs.sysid, compid=link.AUTOPILOT_COMPID, tlog=cfg.link.tlog,
                               peer_port=link.sitl_port(i))
        self.sim.spin_s = cfg.link.spin_s
        if key is not None:
            self.sim.setup_signing(key, link_id=0)
        # the ground station (14550+i) and PX4's API port (14540+i): two clients at once, one handler
        self._gcs_tlog = open(cfg.link.gcs_tlog, "wb") if cfg.link.gcs_tlog else None  # one log for both ports
        self.gcs = link.connect(link.gcs_port(i), sysid=cfg.gcs.sysid, compid=link.AUTOPILOT_COMPID, tlog=self._gcs_tlog)
        self.api = link.connect(link.api_port(i), sysid=cfg.gcs.sysid, compid=link.AUTOPILOT_COMPID, tlog=self._gcs_tlog)
        if cfg.gcs.require_signing:
            # telemetry goes out signed; a command or a parameter change is obeyed only when signed
            for ep, link_id in ((self.gcs, 2), (self.api, 3)):
                ep.setup_signing(key, link_id=link_id, allow_unsigned=lambda msg_id: msg_id not in _SIGNED_ONLY)
        self.bus = None
        vehicle = cfg.zenoh.vehicle if cfg.zenoh is not None else str(i)
        self.commands = CommandHandler(self.tick, vehicle)
        self.gcs_handler = GcsHandler(cfg.gcs, self.tick, self.commands, self.gcs.mav)
        if cfg.zenoh is not None:
            from .bus import VehicleBus, session_config

            z = cfg.zenoh
            self.bus = VehicleBus(z.vehicle, session_config(
                mode=z.mode, listen=list(z.listen) if z.listen is not None else None,
                connect=list(z.connect) if z.connect is not None else None, config_file=z.config_file))
            if cfg.flight.neighbours:
                self.bus.track_neighbours(list(cfg.flight.neighbours))
        self.deadline_misses = 0
        self.jitter = QuantileSketch()  # real time: arrival jitter of the states, s
        self.wall_first = self.wall_last = None
        self._answer = None  # the last answer's fields (re-sent to a repeated state)

    # ------------------------------------------------------------------ events, GCS, Zenoh
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        print(f"rhc-autopilot: {text}", file=sys.stderr, flush=True)
        for ep in (self.gcs, self.api):
            ep.send(link.statustext_msg(ep.mav, severity, text))

    def _events(self) -> None:
        for severity, text in self.tick.pop_events():
            self.say(text, severity)

    def link_counts(self) -> dict:
        """The sim link's counters: the endpoint's and the states the admission dropped."""
        return _sum_counts(self.sim.counters.as_dict(), vars(self.tick.drops))

    def _service(self, now: float) -> None:
        """Telemetry due, GCS commands, Zenoh commands: between ticks, never inside one."""
        g = self.gcs_handler
        if g.heartbeat_due(now):
            self.sim.send(g.heartbeat())
        periodic = g.periodic(now)
        for ep in (self.gcs, self.api):  # each client its telemetry, and the replies to its own messages
            for m in periodic + g.handle(ep.poll(0.0)):
                ep.send(m)
        if self.bus is not None:
            for name, query in self.bus.poll():
                ok, body = self.commands.handle(name, self.bus.payload(query))
                (self.bus.accept if ok else self.bus.reject)(query, body)
        self._events()

    def _other(self, m) -> None:
        """A sim-link message that is not a state: heartbeats and texts are expected, anything
        else (a command among them: commands are obeyed on the GCS port only) is counted as
        invalid and dropped."""
        if m.get_type() not in ("HEARTBEAT", "STATUSTEXT"):
            self.sim.counters.invalid += 1

    # ------------------------------------------------------------------ the tick's bytes
    def _admit(self, msgs, wall_now: float) -> bool:
        """A batch of ODOMETRY to the controller tick; its answer (or the cached one) sent back.
        True if a state was flown. In real time every state overtaken unanswered by a newer one
        of the same batch is a missed deadline (a 3 s stall at 50 Hz: ~150)."""
        states = []
        for m in msgs:  # validated first: an invalid packet must not hide a good one
            try:
                states.append((m.time_usec, link.state_from_odometry(m)))
            except ValueError:
                states.append((m.time_usec, None))
        phases = self.bus.neighbour_phases() if self.cfg.flight.neighbours else None
        reply = self.tick.receive(states, phases, now=wall_now)
        if reply.resend and self._answer is not None:
            self.sim.send_fields(link.ACTUATOR_CONTROLS, self._answer)
        ans = reply.answer
        if ans is None:
            return False
        if self.cfg.flight.realtime:
            self.deadline_misses += reply.superseded
        self._answer = link.actuator_fields(ans.time_usec, ans.forces, self.tick.f_max, ans.armed,
                                            lockstep=not self.cfg.flight.realtime)
        self.sim.send_fields(link.ACTUATOR_CONTROLS, self._answer)
        self.tick.prepare()  # the next tick's QP while the SITL integrates this one
        if self.wall_first is None:
            self.wall_first = wall_now
        self.wall_last = wall_now
        if self.bus is not None:
            if phases is not None:
                self.bus.publish_phase(self.tick.circle.beta0, ans.t)
            every = self.cfg.zenoh.telemetry_every
            # by simulated time, so lockstep runs publish the same ticks; the sample and its JSON
            # are skipped on the ticks not published (issue 15's profile: ~86 us a tick)
            if every == 1 or round(ans.t / self.cfg.flight.tick_s) % every == 0:
                self.bus.publish(encode(self.tick.sample(ans, self.link_counts())))
        self.tick.record()  # the tick's bookkeeping, now that the answer is out
        self._events()
        return True

    def _open_loop(self, n_missed: int) -> None:
        ans = self.tick.open_loop(n_missed)
        if ans is None:
            return
        self.sim.send_fields(link.ACTUATOR_CONTROLS, link.actuator_fields(ans.time_usec, ans.forces, self.tick.f_max,
                                                                          ans.armed, False))
        if self.bus is not None:
            self.bus.publish(encode(self.tick.sample(ans, self.link_counts())))
        self._events()

    def summary(self) -> dict:
        head = self.tick.summary(self.deadline_misses)
        if not self.tick.rec.ticks:
            return merge(head, {"wall_s": 0.0})
        gcs_link = _sum_counts(self.gcs.counters.as_dict(), self.api.counters.as_dict(),
                               {"invalid": self.gcs_handler.invalid})
        extra = {"wall_s": self.wall_last - self.wall_first, "link": self.link_counts(),
                 "commands": dict(self.commands.counts), "gcs_link": gcs_link, "max_rss_mb": peak_rss_mb()}
        if self.cfg.flight.realtime and self.jitter.count:
            extra["jitter_ms"] = self.jitter.stats_ms()
        return merge(head, extra)

    # ------------------------------------------------------------------ loops
    def run_lockstep(self, stop) -> bool:
        """Lockstep: each state answered as it comes, in arrival order; after the last tick,
        linger until the SITL stops re-sending (our last answer may have been lost). Once flying,
        a SITL silent for ``--link-timeout`` s of wall time is gone: False (the flight ends)."""
        quiet_since = None
        last_state = time.monotonic()
        served = -SERVICE_S
        while not stop["now"]:
            now = time.monotonic()
            if self.tick.done:
                quiet_since = quiet_since or now
                if now - quiet_since > LINGER_S:
                    break
            elif self.tick.t is not None and now - last_state > self.cfg.link.link_timeout_s:
                self.say(f"no state for {self.cfg.link.link_timeout_s:g} s: the SITL is gone", mavlink.MAV_SEVERITY_CRITICAL)
                return False
            if now - served >= SERVICE_S:
                self._service(now)
                served = now
            for m in self.sim.poll(0.05):
                if m.get_type() == "ODOMETRY":
                    quiet_since = None
                    last_state = time.monotonic()
                    self._admit([m], last_state)
                else:
                    self._other(m)
        return True

    def run_realtime(self, stop) -> bool:
        """Real time: one control per simulator tick, each due within a tick of its state.

        The loop runs at the simulator's rate (a state every ``tick / speed`` s, as PX4's
        controllers run on sensor data): it answers each new state at once, so the controls
        reach the SITL within the same tick. Deadline accounting: ``jitter`` is how far each
        state's arrival strays from one period after the previous one; a deadline miss is an
        answer sent more than a period after its state arrived. A period with no new state
        counts toward the stale-link failsafe.
        """
        period = self.cfg.flight.tick_s / self.cfg.link.speed
        last_arrival = None
        waited_since = time.monotonic()
        missed = 0
        while not stop["now"] and not self.tick.done:
            states = []
            for m in self.sim.poll(max(0.0, waited_since + period - time.monotonic())):
                if m.get_type() == "ODOMETRY":
                    states.append(m)
                else:
                    self._other(m)
            now = time.monotonic()
            if states and self._admit(states, now):
                if last_arrival is not None:
                    self.jitter.add(abs((now - last_arrival) - period))
                last_arrival = now
                if time.monotonic() - now > period:
                    self.deadline_misses += 1
                missed = 0
                waited_since = now
            elif now - waited_since >= period:
                waited_since += period
                if self.tick.t is not None:
                    missed += 1
                    if missed >= STALE_TICKS:
                        self._open_loop(missed)
            self._service(time.monotonic())
        return True

    def load_params(self, path) -> None:
        """``--params FILE``: each value set as a PARAM_SET would be (ValueError names the line)."""
        for n, name, value in read_param_file(path):
            ok, reason = self.commands.set_param(name, value)
            if not ok:
                raise ValueError(f"--params {path!r} line {n}: {reason}")
        self._events()

    def close(self) -> None:
        self.sim.close()
        self.gcs.close()
        self.api.close()
        if self._gcs_tlog is not None:
            self._gcs_tlog.close()
        if self.bus is not None:
            self.bus.close()


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    limit_blas_threads()
    try:
        check_process_options(args)
        from .bus import default_endpoint  # the instance's Zenoh endpoint (the bus contract)

        cfg = autopilot_config(args, resolve_spec(args), sysid=link.autopilot_sysid(args.instance),
                               default_listen=default_endpoint(args.instance))
        proc = AutopilotProcess(cfg)
        if args.params:
            proc.load_params(args.params)
    except link.PortInUse as exc:
        ap.error(f"{exc.strerror} (instance {args.instance}: sim port {link.sim_port(args.instance)}): another "
                 f"rhc-autopilot of this instance is running")
    except ValueError as exc:
        ap.error(str(exc))
    except OSError as exc:
        print(f"rhc-autopilot: cannot open the links: {exc}", file=sys.stderr)
        return 1
    stop = {"now": False}

    def _stop(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    # Everything built so far (modules, solver, sessions) frozen out of the garbage collector's
    # reach: its full collections would otherwise traverse it inside a tick (45-50 ms measured in
    # a long-lived process; rhcflight.ground.harness does the same before a flight).
    gc.collect()
    gc.freeze()
    st = cfg.flight.settings
    proc.say(f"autopilot up: {st.controller}" + (f"/{st.model}" if st.controller == "rhc" else "")
             + (" real time" if cfg.flight.realtime else " lockstep") + (", armed" if proc.tick.armed else ", disarmed"))
    try:
        ok = (proc.run_realtime if cfg.flight.realtime else proc.run_lockstep)(stop)
    except TickMismatch as exc:
        proc.say("tick mismatch: refusing the SITL", CRITICAL)
        print(f"rhc-autopilot: error: {exc}", file=sys.stderr)
        return 2
    finally:
        summary = proc.summary()
        proc.close()
    if cfg.json:
        print(json.dumps(summary), flush=True)
    return 0 if ok else 3
