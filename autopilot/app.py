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

The ground-station links (GCS and API ports, Zenoh) are served by ``autopilot.service`` in a
process of its own, forked at start, with rate limits and a work budget: this loop only moves the
sim link's bytes, flies the tick, and between ticks applies the commands that process has
validated (a reference swap each; a settings change's controller is built first by the builder
thread). When a state arrives late, the tick waits for it (lockstep) or, after
:data:`~rhcflight.autopilot.params.STALE_TICKS` silent ticks, flies the rest of the last plan
open-loop (real time); a command arriving meanwhile takes effect at the next tick flown.

It stops on SIGINT/SIGTERM or after ``--duration`` s of simulated time; ``--json`` then prints the
tracking and controller part of the flight summary as the last line of stdout.
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import threading
import time
from collections import deque

from rhcflight.common import link
from .commands import CommandError, CommandHandler, materialize, needs_build, printable
from .config import AutopilotConfig, autopilot_config
from .gcs import mode_of
from rhcflight.common.link import mavlink
from rhcflight.common.options import (add_flight_options, add_process_options, check_process_options, enter_rt_priority,
                                      finite_float, floats, ipv4, limit_blas_threads, peak_rss_mb, resolve_spec)
from .params import STALE_TICKS, read_param_file
from rhcflight.common.summary import QuantileSketch, merge
from .service import ServiceProcess
from .telemetry import encode
from .tick import CRITICAL, ControllerTick, TickMismatch

__all__ = ["main", "build_parser", "AutopilotProcess"]

#: Lockstep: after the last tick, keep answering re-sent states until the link is quiet this long (s).
LINGER_S = 0.3
#: The ground service's messages (changes, phases, the telemetry's subscriber) are read between
#: ticks at most this often (wall s): in lockstep a tick is ~0.4 ms, and each read (a recv that
#: finds nothing) took ~9 us of it in flight (bench/lockstep_parts.py's timers).
SERVE_EVERY_S = 0.001
#: Python's switch interval in the autopilot, s: the most the builder thread can hold the
#: interpreter when the control loop wants it (a controller build, ~10-40 ms of Python; default 5 ms).
SWITCH_INTERVAL_S = 0.001


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-autopilot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    add_process_options(ap)
    ap.add_argument("--tlog", help="write the sim link to this MAVLink telemetry log")
    ap.add_argument("--gcs-tlog", metavar="FILE", help="write the GCS and API links' traffic to this telemetry log")
    ap.add_argument("--sitl-host", type=ipv4, default="127.0.0.1", metavar="ADDR",
                    help="the SITL's host (IPv4): the sim link hears only ADDR:4660+i; another host than this one "
                         "binds the sim port on every interface (default: 127.0.0.1; sign the link: --signing-key)")
    ap.add_argument("--gcs-host", default="127.0.0.1", metavar="ADDR",
                    help="the ground station's host (IPv4): the GCS and API links send there; another host than "
                         "this one binds them on every interface (default: 127.0.0.1)")
    ap.add_argument("--gcs-port", type=int, metavar="PORT",
                    help="the port the ground station listens on (default: 14550 + instance; 14550 for every "
                         "vehicle of a fleet: one GCS sees them all, told apart by system id)")
    ap.add_argument("--start-disarmed", action="store_true", help="wait for an arm command (default: armed)")
    ap.add_argument("--gcs-require-signing", action="store_true",
                    help="the GCS and API ports sign their telemetry and obey only commands and parameter changes "
                         "signed with --gcs-signing-key (default: --signing-key)")
    ap.add_argument("--gcs-signing-key", metavar="FILE",
                    help="the ground-station links' 32-byte key (raw or 64 hex characters; MAVProxy's `signing key "
                         "PASSPHRASE` uses sha256(PASSPHRASE)); implies --gcs-require-signing")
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


def _sum_counts(*parts: dict) -> dict:
    out: dict = {}
    for d in parts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out


class Builder:
    """Builds the controllers of settings changes on a thread of its own, so that the control loop
    only swaps the finished one in (a build is ~10-40 ms of Python: several ticks). The ground
    service allows :data:`~rhcflight.autopilot.service.REBUILDS_PER_S` of them, so this thread
    shares the interpreter with the control loop only for those moments."""

    def __init__(self, build):
        import queue

        self._build = build
        self._todo: "queue.SimpleQueue" = queue.SimpleQueue()
        self.done: deque = deque()  # (req_id, change or None, reason)
        self._thread = threading.Thread(target=self._run, name="controller-builder", daemon=True)
        self._thread.start()

    def submit(self, req_id: int, change) -> None:
        self._todo.put((req_id, change))

    def _run(self) -> None:
        while True:
            item = self._todo.get()
            if item is None:
                return
            req_id, change = item
            try:
                self.done.append((req_id, materialize(change, self._build), None))
            except CommandError as exc:
                self.done.append((req_id, None, str(exc)))
            except Exception as exc:  # never the builder's end
                self.done.append((req_id, None, f"internal error: {printable(exc)}"))

    def stop(self) -> None:
        self._todo.put(None)
        self._thread.join(5.0)


class AutopilotProcess:
    """The shell: the sim endpoint and the ground service's process around the pure parts
    (:class:`ControllerTick`, :class:`CommandHandler`), and the two loops, which only move bytes
    and time."""

    def __init__(self, cfg: AutopilotConfig):
        self.cfg = cfg
        self.tick = ControllerTick(cfg.flight, clock=time.perf_counter)
        self.sim: link.Endpoint | None = None  # opened by open_sim, after the service is forked
        self.vehicle = cfg.zenoh.vehicle if cfg.zenoh is not None else str(cfg.link.instance)
        self.commands = CommandHandler(self.tick, self.vehicle)
        self.service: ServiceProcess | None = None  # started by start_service (after --params)
        self.builder: Builder | None = None
        self.phases: dict | None = {} if cfg.flight.neighbours else None
        self._hb_next = self._serve_next = 0.0  # the next heartbeat; the next read of the service's messages
        self.deadline_misses = 0
        self.jitter = QuantileSketch()  # real time: arrival jitter of the states, s
        self.wall_first = self.wall_last = None
        self._answer = None  # the last answer's fields (re-sent to a repeated state)
        self._seq = 0  # telemetry samples published (the recorder finds its gaps from it)
        # whether a subscriber matches the telemetry key (the service says when it changes): no
        # sample is built for nobody (~45 us of CPU a tick in lockstep: its numbers, encoding, hand-over)
        self._telemetry_wanted = True
        self._events_out: list = []
        self.watch = link.PeerWatch("states")  # who sends on the SITL's port

    def open_sim(self) -> None:
        """The sim link (after the fork, so that the service holds none of its sockets or files;
        :class:`~.link.PortInUse` when the port is taken)."""
        i, key = self.cfg.link.instance, self.cfg.link.signing_key
        # the sim port hears only this instance's SITL (its fixed port): any other sender is foreign
        self.sim = link.listen(link.sim_port(i), sysid=self.cfg.gcs.sysid, compid=link.AUTOPILOT_COMPID,
                               tlog=self.cfg.link.tlog, peer_port=link.sitl_port(i), peer_host=self.cfg.link.sitl_host)
        self.sim.spin_s = self.cfg.link.spin_s
        if key is not None:
            self.sim.setup_signing(key, link_id=0)

    def start_service(self, timeout: float = 30.0) -> None:
        """Fork the ground service (GCS and API ports, Zenoh) and wait until it is up; ValueError
        with the reason when it cannot start (a Zenoh port taken: exit 2)."""
        self.service = ServiceProcess(self.cfg, self.tick, self.vehicle)
        reason = self.service.wait_ready(timeout)
        if reason is not None:
            self.service.stop(1.0)
            self.service = None
            raise ValueError(reason)
        self.builder = Builder(self.commands._build)
        self._serve(self.service.early)

    # ------------------------------------------------------------------ events, commands
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """An event for the operator, said by the ground service (stderr and STATUSTEXT)."""
        self._events_out.append((severity, text))
        if self.service is None:
            print(f"rhc-autopilot: {printable(text, 300)}", file=sys.stderr, flush=True)
            self._events_out.clear()

    def _events(self) -> list:
        ev = self.tick.pop_events()
        if self._events_out:
            ev, self._events_out = self._events_out + ev, []
        return ev

    def link_counts(self) -> dict:
        """The sim link's counters: the endpoint's and the states the admission dropped."""
        return _sum_counts(self.sim.counters.as_dict(), vars(self.tick.drops))

    def _serve(self, msgs) -> None:
        """The ground service's messages: changes applied now (a settings change once the builder
        has its controller), the neighbours' phases, whether the telemetry has a subscriber."""
        for m in msgs:
            if m[0] == "change":
                _, req_id, change = m
                if needs_build(change):
                    self.builder.submit(req_id, change)
                else:
                    self._apply(req_id, change)
            elif m[0] == "phases":
                self.phases = m[1]
            elif m[0] == "telemetry":
                self._telemetry_wanted = m[1]

    def _apply(self, req_id: int, change) -> None:
        """Apply a change between two ticks; the service gets the flight as it is now, then the
        outcome (so that its reply, a PARAM_VALUE, reads the new value)."""
        ok, body = self.commands.apply(change)
        self.service.send_view(self.tick.view, full=True)
        self.service.result(req_id, ok, body)
        self._changed = True

    def _between_ticks(self, now: float) -> None:
        """What the control loop does between two ticks: the changes the ground service validated
        (a reference swap each), the view and events for it, the sim link's heartbeat."""
        svc = self.service
        self._changed = False
        if svc is not None:
            svc.flush_due(now)
            if now >= self._serve_next:
                self._serve_next = now + SERVE_EVERY_S
                self._serve(svc.incoming())
            done = self.builder.done
            while done:
                req_id, change, reason = done.popleft()
                if change is None:
                    svc.result(req_id, False, reason)
                    continue
                self._apply(req_id, change)
            ev = self._events()
            if self._changed or ev:
                svc.send_view(self.tick.view, full=False)
                svc.events(ev)
        if now >= self._hb_next:
            self._hb_next = now + 1.0
            self.sim.send(link.heartbeat_msg(self.sim.mav, self.tick.armed, mode_of(self.tick.view)))

    def _other(self, m) -> None:
        """A sim-link message that is not a state: heartbeats and texts are expected, anything
        else (a command among them: commands are obeyed on the GCS port only) is counted as
        invalid and dropped."""
        if m.get_type() not in ("HEARTBEAT", "STATUSTEXT"):
            self.sim.counters.invalid += 1

    def _watch(self, msgs):
        """Every message of the SITL's port to the :class:`~.link.PeerWatch` (a new process there is
        said within a second); returns ``msgs``."""
        now = time.monotonic() if msgs else 0.0
        for m in msgs:
            if warning := self.watch.see(m, now):
                self.say(warning, mavlink.MAV_SEVERITY_WARNING)
        return msgs

    def _publish(self, ans, phase=None) -> None:
        """The tick's messages to the ground service: the view, the telemetry sample (by simulated
        time, so lockstep runs publish the same ticks; skipped on the ticks not published: issue
        15's profile, ~86 us a tick; and while no subscriber matches its key), the events, the
        fleet phase."""
        svc = self.service
        if svc is None:
            return
        sample = None
        z = self.cfg.zenoh
        if z is not None and self._telemetry_wanted and (
                z.telemetry_every == 1 or round(ans.t / self.cfg.flight.tick_s) % z.telemetry_every == 0):
            self._seq += 1
            sample = encode(self.tick.sample(ans, self.link_counts(), seq=self._seq))
        svc.tick(sample, self._events(), phase)  # (the flight's view built only when sent)

    # ------------------------------------------------------------------ the tick's bytes
    def _admit(self, msgs, wall_now: float, read_at: float | None = None) -> bool:
        """A batch of ODOMETRY to the controller tick; its answer (or the cached one) sent back.
        True if a state was flown. In real time every state overtaken unanswered by a newer one
        of the same batch is a missed deadline (a 3 s stall at 50 Hz: ~150); ``read_at``: when the
        batch's reading began (``ControllerTick.receive``)."""
        states = []
        for m in msgs:  # validated first: an invalid packet must not hide a good one
            try:
                states.append((m.time_usec, link.state_from_odometry(m)))
            except ValueError:
                states.append((m.time_usec, None))
        reply = self.tick.receive(states, self.phases, now=wall_now, read_at=read_at)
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
        self._between_ticks(wall_now)  # the changes waiting, so that the next tick is prepared for them
        self.tick.prepare()  # the next tick's QP while the SITL integrates this one
        if self.wall_first is None:
            self.wall_first = wall_now
        self.wall_last = wall_now
        self._publish(ans, (self.tick.circle.beta0, ans.t) if self.phases is not None else None)
        self.tick.record()  # the tick's bookkeeping, now that the answer is out
        return True

    def _open_loop(self, n_missed: int) -> None:
        ans = self.tick.open_loop(n_missed)
        if ans is None:
            return
        self.sim.send_fields(link.ACTUATOR_CONTROLS, link.actuator_fields(ans.time_usec, ans.forces, self.tick.f_max,
                                                                          ans.armed, False))
        self._publish(ans)

    def summary(self) -> dict:
        head = self.tick.summary(self.deadline_misses)
        final = self._final or {}
        ground = dict(final.get("ground_service", {}))
        ground["telemetry_dropped"] = self.service.telemetry_dropped if self.service is not None else 0
        ground["telemetry_published"] = self._seq  # the last sample's seq: a recorder's rows + its gaps
        commands = {"accepted": self.commands.counts["accepted"],
                    "rejected": self.commands.counts["rejected"] + final.get("rejected", 0)}
        # (also for a flight of no tick: what was refused is the story then)
        wall = self.wall_last - self.wall_first if self.wall_first is not None else 0.0
        extra = {"wall_s": wall, "link": self.link_counts() if self.sim is not None else {},
                 "peer_changes": self.watch.changes,
                 "commands": commands, "gcs_link": final.get("gcs_link", {}),
                 "ground_service": ground, "max_rss_mb": peak_rss_mb()}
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
        served = False  # the last poll's state was flown, and the changes waiting served with it
        while not stop["now"]:
            now = time.monotonic()
            if self.tick.done:
                quiet_since = quiet_since or now
                if now - quiet_since > LINGER_S:
                    break
            elif self.tick.t is not None and now - last_state > self.cfg.link.link_timeout_s:
                self.say(f"no state for {self.cfg.link.link_timeout_s:g} s: the SITL is gone", mavlink.MAV_SEVERITY_CRITICAL)
                return False
            if not served:  # (a tick's _admit served them just now: once a tick, ~20 us each)
                self._between_ticks(now)
            served = False
            for m in self._watch(self.sim.poll(0.05)):
                if m.get_type() == "ODOMETRY":
                    quiet_since = None
                    last_state = time.monotonic()
                    served = self._admit([m], last_state) or served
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
            for m in self._watch(self.sim.poll(max(0.0, waited_since + period - time.monotonic()))):
                if m.get_type() == "ODOMETRY":
                    states.append(m)
                else:
                    self._other(m)
            now = time.monotonic()
            # (read_at: a stall after the reading and before `now` is not the state's age)
            if states and self._admit(states, now, self.sim.ready_at):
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
            self._between_ticks(time.monotonic())
        return True

    def load_params(self, path) -> None:
        """``--params FILE`` (before the service starts): each value set as a PARAM_SET would be
        (ValueError names the line)."""
        skipped: list = []
        for n, name, value in read_param_file(path, skipped):
            ok, reason = self.commands.set_param(name, value)
            if not ok:
                raise ValueError(f"--params {path!r} line {n}: {reason}")
        for note in skipped:
            print(f"rhc-autopilot: {note}", file=sys.stderr)
        self._events_out += self.tick.pop_events()

    _final: dict | None = None

    def close(self) -> None:
        """Stop the ground service (it says what is waiting first) and close the sim link."""
        if self.service is not None:
            svc = self.service
            ev = self._events()
            if ev:
                svc.events(ev)
            self._final = svc.stop()
        if self.builder is not None:
            self.builder.stop()
        if self.sim is not None:
            self.sim.close()


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    limit_blas_threads()
    try:
        check_process_options(args)
        enter_rt_priority(args.rt_priority)  # before any thread starts: they inherit it
        from .bus import default_endpoint  # the instance's Zenoh endpoint (the bus contract)

        if args.gcs_signing_key is not None:
            args.gcs_signing_key_bytes = link.read_signing_key(args.gcs_signing_key)
            args.gcs_require_signing = True
        cfg = autopilot_config(args, resolve_spec(args), sysid=link.autopilot_sysid(args.instance),
                               default_listen=default_endpoint(args.instance))
        proc = AutopilotProcess(cfg)
        if args.params:
            proc.load_params(args.params)
        proc.start_service()
        proc.open_sim()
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
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    # Everything built so far (modules, solver, sessions) frozen out of the garbage collector's
    # reach: its full collections would otherwise traverse it inside a tick (45-50 ms measured in
    # a long-lived process; rhcflight.ground.harness does the same before a flight). No collection
    # first: it took 31 ms of a restart, for a few hundred kB of start-up garbage kept.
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
        proc.close()
        summary = proc.summary()
    if cfg.json:
        print(json.dumps(summary), flush=True)
    return 0 if ok else 3
