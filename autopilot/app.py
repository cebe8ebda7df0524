"""``rhc-autopilot``: the controller as a process. State in over MAVLink, fan forces out.

It listens for the SITL on ``127.0.0.1:4560 + i``, converts each ``ODOMETRY`` to the polar state,
runs the RHC (or LQR) and answers with ``HIL_ACTUATOR_CONTROLS`` echoing the state's
``time_usec``. It serves a ground station on UDP ``14550 + i`` (HEARTBEAT, SYS_STATUS,
LOCAL_POSITION_NED, ATTITUDE, STATUSTEXT; COMMAND_LONG arm/disarm with COMMAND_ACK) and writes the
sim link to a ``.tlog``.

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
import dataclasses
import json
import signal
import sys
import time

import numpy as np

from . import link
from .commands import CommandError, circle_reply, parse_circle, parse_controller, parse_empty
from .consensus import phase_alignment_rate
from .admission import StateAdmission
from .factory import make_controller
from .reference import ReferenceCircle, check_alignment_gain
from .telemetry import encode, telemetry_sample
from .link import mavlink
from .options import (add_flight_options, add_process_options, check_process_options, finite_float, peak_rss_mb,
                      resolve_spec)
from .summary import QuantileSketch, TrackingStats, merge, summary_head
from .vehicle import cartesian_to_polar, fan_forces

__all__ = ["main", "build_parser"]

#: Real time: this many ticks without a new state is a stale link.
STALE_TICKS = 5
#: Lockstep: after the last tick, keep answering re-sent states until the link is quiet this long (s).
LINGER_S = 0.3
#: Real time: the SITL's tick is known from the smallest spacing of this many states (a lost state
#: doubles one spacing: even at 50% loss, all 20 are that wide with probability ~1e-6); in lockstep
#: the first spacing is the tick.
TICK_SPACINGS = 20


class TickMismatch(ValueError):
    """The SITL integrates at another tick than this autopilot controls at."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-autopilot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    add_process_options(ap)
    ap.add_argument("--tlog", help="write the sim link to this MAVLink telemetry log")
    ap.add_argument("--start-disarmed", action="store_true", help="wait for an arm command (default: armed)")
    ap.add_argument("--gcs-require-signing", action="store_true",
                    help="the GCS port obeys only COMMAND_LONGs signed with --signing-key")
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
    f = ap.add_argument_group("fleet alignment (eq. 16 on the reference phases)")
    f.add_argument("--align-neighbours", metavar="IDS", help="comma-separated neighbour vehicle ids")
    f.add_argument("--align-gain", type=finite_float, default=0.05,
                   help="phase rate per unit of the bounded law, rad/s (default 0.05)")
    return ap


class Autopilot:
    """The process state: links, controller, arming, events, the record for the summary."""

    def __init__(self, args, spec):
        self.args, self.spec = args, spec
        st = spec.settings
        if args.realtime and st.controller == "rhc" and st.time_budget_s is None:
            # a solve may not eat the whole tick: over half of it, fly the fallback instead
            st = dataclasses.replace(st, time_budget_s=args.time_budget or 0.5 * st.tick_s / args.speed)
        elif args.time_budget is not None:
            st = dataclasses.replace(st, time_budget_s=args.time_budget)
        self.settings = st
        self.circle = spec.scenario.circle
        self.params = self.circle.params
        i = args.instance
        sysid = link.autopilot_sysid(i)
        self.sim = link.listen(link.sim_port(i), sysid=sysid, compid=link.AUTOPILOT_COMPID, tlog=args.tlog)
        self.sim.spin_s = args.spin
        if args.signing_key_bytes is not None:
            self.sim.setup_signing(args.signing_key_bytes, link_id=0)
        self.gcs = link.connect(link.gcs_port(i), sysid=sysid, compid=link.AUTOPILOT_COMPID)
        if args.gcs_require_signing:
            if args.signing_key_bytes is None:
                raise ValueError("--gcs-require-signing needs --signing-key")
            # telemetry goes out signed; a command is obeyed only when it is signed with the key
            self.gcs.setup_signing(args.signing_key_bytes, link_id=2,
                                   allow_unsigned=lambda msg_id: msg_id != mavlink.MAVLINK_MSG_ID_COMMAND_LONG)
        self.armed = not args.start_disarmed
        self.vehicle = args.vehicle if args.vehicle is not None else str(i)
        self.bus = None
        if not args.no_zenoh:
            from .bus import VehicleBus, default_endpoint, session_config

            listen = args.zenoh_listen if args.zenoh_listen is not None else (
                None if args.zenoh_config else [default_endpoint(i)])
            self.bus = VehicleBus(self.vehicle, session_config(mode=args.zenoh_mode, listen=listen,
                                                               connect=args.zenoh_connect,
                                                               config_file=args.zenoh_config))
        self.commands = {"accepted": 0, "rejected": 0}
        self.neighbours = [v for v in (args.align_neighbours or "").split(",") if v]
        if self.neighbours:
            if self.bus is None:
                raise ValueError("--align-neighbours needs Zenoh (drop --no-zenoh)")
            check_alignment_gain(self.circle, args.align_gain, len(self.neighbours))
            self.bus.track_neighbours(self.neighbours)
        self._seen_neighbours: set[str] = set()
        self._new_flight()
        self.deadline_misses = 0
        self.jitter = QuantileSketch()  # real time: arrival jitter of the states, s
        self._hb_next = 0.0
        self._pos_next = 0.0
        self.last_X = self.last_Z = None

    def _align(self, t: float) -> None:
        """One step of the bounded alignment law on this vehicle's reference phase (eq. 16)."""
        phases = self.bus.neighbour_phases()
        if set(phases) != self._seen_neighbours:
            gone, new = self._seen_neighbours - set(phases), set(phases) - self._seen_neighbours
            for j in sorted(gone):
                self.say(f"neighbour {j} gone: dropped from the alignment")
            for j in sorted(new):
                self.say(f"neighbour {j} joined the alignment")
            self._seen_neighbours = set(phases)
        if self.last_state_t is not None and phases:
            dt = t - self.last_state_t
            if 0.0 < dt <= 1.0:
                rate = self.args.align_gain * phase_alignment_rate(self.circle.beta0, phases.values())
                c = self.circle
                self.circle = ReferenceCircle(c.rho, c.xi, c.beta0 + rate * dt, c.params)
                self.ctrl.set_reference(self.circle)
        self.bus.publish_phase(self.circle.beta0, t)

    def _new_flight(self) -> None:
        self.ctrl = make_controller(self.circle, self.settings)
        # the summary's tracking fields, accumulated tick by tick (constant memory in flight length)
        self.rec = TrackingStats(self.ctrl.Q, self.ctrl.R, self.settings.tick_s, self.params.f_max)
        self.wall_first = self.wall_last = None
        self.last_usec = None
        self.admission = StateAdmission()
        self.last_answer = None
        self.last_out = None
        self.last_state_t = None
        self.beta = None
        self.stale = False
        self._zeroed = False
        self._spacings: list[int] = []  # time_usec spacings of the first states (tick check)

    # ------------------------------------------------------------------ events and ground station
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        print(f"rhc-autopilot: {text}", file=sys.stderr, flush=True)
        self.gcs.send(self.gcs.mav.statustext_encode(severity, text[:50].encode()))

    def _telemetry(self, now: float) -> None:
        g = self.gcs
        if now >= self._hb_next:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            hb = g.mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, base, 0, state)
            g.send(hb)
            self.sim.send(self.sim.mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC,
                                                        base, 0, state))
            present = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            g.send(g.mav.sys_status_encode(present, present, present, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0))
            self._hb_next = now + 1.0
        if now >= self._pos_next and self.last_X is not None:
            X = self.last_X
            t_ms = int((self.last_usec or 0) / 1000) & 0xFFFFFFFF
            # LOCAL_NED (x, y, z=0) and yaw: the paper's (x, y, theta), as on the sim link
            g.send(g.mav.local_position_ned_encode(t_ms, X[0], X[1], 0.0, X[3], X[4], 0.0))
            g.send(g.mav.attitude_encode(t_ms, 0.0, 0.0, X[2], 0.0, 0.0, X[5]))
            self._pos_next = now + 0.1

    def _command(self, ep: link.Endpoint, m) -> None:
        """COMMAND_LONG from a ground station: arm/disarm answered, anything else refused."""
        if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):  # MAVLink: 1 arms, 0 disarms; anything else (NaN) is refused
                ep.counters.invalid += 1
                result = mavlink.MAV_RESULT_DENIED
            else:
                arm = m.param1 == 1.0
                if arm != self.armed:
                    self.armed = arm
                    self.say("armed" if arm else "disarmed")
                result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        ep.send(ep.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _service_commands(self) -> None:
        """Zenoh commands: validated here, applied from the next tick on, each answered once."""
        if self.bus is None:
            return
        tick = self.settings.tick_s
        t_next = (self.last_state_t + tick) if self.last_state_t is not None else 0.0
        for name, query in self.bus.poll():
            payload = self.bus.payload(query)
            try:
                if name == "circle":
                    new = parse_circle(payload, self.circle, t_next)
                    self.circle = new
                    self.ctrl.set_reference(new)
                    body = circle_reply(new, t_next)
                    self.say(f"reference changed: rho={new.rho:g} xi={new.xi:g}")
                elif name == "controller":
                    controller, model = parse_controller(payload)
                    st = dataclasses.replace(self.settings, controller=controller,
                                             model=model or self.settings.model)
                    self.ctrl = make_controller(self.circle, st)
                    self.rec.set_weights(self.ctrl.Q, self.ctrl.R)  # the cost's weights from this tick on
                    self.settings = st
                    body = {"controller": st.controller, "model": st.model}
                    self.say(f"controller: {st.controller}" + (f"/{st.model}" if st.controller == "rhc" else ""))
                elif name in ("arm", "disarm"):
                    parse_empty(payload, f"cmd/{name}")
                    arm = name == "arm"
                    if arm != self.armed:
                        self.armed = arm
                        self.say("armed" if arm else "disarmed")
                    body = {"armed": self.armed}
                else:  # status
                    body = self.status()
            except CommandError as exc:
                self.commands["rejected"] += 1
                self.bus.reject(query, str(exc))
                continue
            except Exception as exc:  # a command must never take the autopilot down
                self.commands["rejected"] += 1
                self.bus.reject(query, f"cmd/{name}: internal error: {exc}")
                continue
            if name != "status":
                self.commands["accepted"] += 1
            self.bus.accept(query, body)

    def status(self) -> dict:
        c = self.circle
        return {"vehicle": self.vehicle, "armed": self.armed, "controller": self.settings.controller,
                "model": self.settings.model, "circle": {"rho": c.rho, "xi": c.xi, "beta0": c.beta0},
                "t_s": self.last_state_t, "mode": self.last_out.mode if self.last_out is not None else None,
                "ticks": self.rec.ticks, "realtime": bool(self.args.realtime)}

    def _other(self, m) -> None:
        """A sim-link message that is not a state: commands are served, heartbeats and texts
        are expected, anything else is counted as invalid and dropped."""
        typ = m.get_type()
        if typ == "COMMAND_LONG":
            self._command(self.sim, m)
        elif typ not in ("HEARTBEAT", "STATUSTEXT"):
            self.sim.counters.invalid += 1

    def _handle_gcs(self, msgs) -> None:
        for m in msgs:
            if m.get_type() == "COMMAND_LONG" and m.target_system in (0, self.sim.mav.srcSystem):
                self._command(self.gcs, m)

    # ------------------------------------------------------------------ control
    def _admit(self, msgs, wall_now: float) -> bool:
        """Judge a batch of ODOMETRY messages (:mod:`rhcflight.autopilot.admission`) and act on the verdict:
        fly the newest fresh state, or re-send the cached answer to a repeat. True if one was flown."""
        valid = []
        for m in msgs:  # validated first: an invalid packet must not hide a good one
            try:
                m.state = link.state_from_odometry(m)
                valid.append(m)
            except ValueError:
                self.sim.counters.invalid += 1
        if not valid:
            return False
        v = self.admission.judge([m.time_usec for m in valid])
        self.sim.counters.stale += v.stale
        self.sim.counters.duplicate += v.duplicate
        if v.fly is None:
            if v.resend and self.last_answer is not None:
                self.sim.send(self.last_answer)
            return False
        if v.restart:
            self.say("sitl restarted: new flight")
            self._new_flight()
        self._answer(valid[v.fly], wall_now)
        return True

    def _answer(self, m, wall_now: float) -> None:
        """Control for one admitted ODOMETRY (its state parsed and checked by :meth:`_admit`)."""
        tu, X = m.time_usec, m.state
        if self.last_usec is not None and tu > self.last_usec:
            self._check_tick(tu - self.last_usec)
        self.sim.adopt(m.src_addr)  # a valid state: its sender is the SITL we answer
        t = tu * 1e-6
        if self.neighbours:
            self._align(t)
        Z = cartesian_to_polar(X, beta_near=self.beta)
        self.beta = Z[1]
        c0 = time.perf_counter()
        out = self.ctrl.step(t, Z)
        compute = time.perf_counter() - c0
        forces = fan_forces(out.forces, self.params.f_max) if self.armed else np.zeros(2)
        answer = link.actuator_msg(self.sim.mav, tu, forces, self.params.f_max, self.armed,
                                   lockstep=not self.args.realtime)
        self.sim.send(answer)
        if out.qp_failed and (self.last_out is None or not self.last_out.qp_failed):
            self.say(f"fallback: {out.mode} ({out.qp_status})", mavlink.MAV_SEVERITY_WARNING)
        if self.stale:
            self.stale = self._zeroed = False
            self.say("state back: closed loop")
        self.last_usec, self.last_answer, self.last_out = tu, answer, out
        self.admission.flown(tu)
        self.last_state_t, self.last_X, self.last_Z = t, X, Z
        self.rec.add_tick(t, Z, out.forces if self.armed else (0.0, 0.0), self.circle, compute, out.qp_failed)
        if self.wall_first is None:
            self.wall_first = wall_now
        self.wall_last = wall_now
        if self.bus is not None:
            st = self.settings
            self.bus.publish(encode(telemetry_sample(t, X, Z, self.circle, forces, out, compute, self.armed,
                                                     st.controller, st.model, self.sim.counters.as_dict())))

    def _check_tick(self, spacing_usec: int) -> None:
        """Refuse a SITL whose states are not spaced by this autopilot's tick.

        A tick mismatch would fly at the wrong rate and mis-scale every integral of the summary
        (``--tick 0.04`` against a 0.02 s SITL reported twice the true cost).
        """
        tick_usec = link.usec(self.settings.tick_s)
        n = round(spacing_usec / tick_usec)
        exact = n >= 1 and abs(spacing_usec - n * tick_usec) <= 2  # usec rounding of k * tick
        self._spacings.append(spacing_usec)
        decided = not self.args.realtime or len(self._spacings) >= TICK_SPACINGS
        if not exact or (decided and min(self._spacings) > tick_usec + 2):
            sitl = min(self._spacings) * 1e-6 if exact else spacing_usec * 1e-6
            raise TickMismatch(f"the SITL ticks every {sitl:g} s (the spacing of its states' time_usec) but this "
                               f"autopilot's --tick is {self.settings.tick_s:g} s: give both the same --tick")

    def _open_loop(self, n_missed: int) -> None:
        """Stale state in real time: the rest of the last plan, then zero."""
        if not self.stale:
            self.stale = True
            self.say(f"failsafe: no state for {n_missed} ticks: open loop", mavlink.MAV_SEVERITY_CRITICAL)
        tick = self.settings.tick_s
        t = self.last_state_t + n_missed * tick
        forces = np.zeros(2)
        out = self.last_out
        k = int((n_missed * tick) / self.settings.dt_pred_s)
        if self.armed and out is not None and out.plan_forces is not None and k < len(out.plan_forces):
            forces = out.plan_forces[k]
        elif not self._zeroed:
            self._zeroed = True
            self.say("link lost: plan used up, commanding zero", mavlink.MAV_SEVERITY_CRITICAL)
        self.sim.send(link.actuator_msg(self.sim.mav, link.usec(t), forces, self.params.f_max, self.armed, False))
        if self.bus is not None and self.last_X is not None:
            st = self.settings
            sample = telemetry_sample(t, self.last_X, self.last_Z, self.circle, forces, None, 0.0, self.armed,
                                      st.controller, st.model, self.sim.counters.as_dict())
            self.bus.publish(encode(sample))

    def summary(self) -> dict:
        r, st, sc = self.rec, self.settings, self.spec.scenario
        head = summary_head(sc, st, r.ticks)
        if not r.ticks:
            return merge(head, {"wall_s": 0.0})
        extra = {"wall_s": self.wall_last - self.wall_first, "link": self.sim.counters.as_dict(),
                 "commands": dict(self.commands), "gcs_link": self.gcs.counters.as_dict(),
                 "max_rss_mb": peak_rss_mb()}
        if self.args.realtime and self.jitter.count:
            extra["jitter_ms"] = self.jitter.stats_ms()
        return merge(head, r.fields(self.deadline_misses), extra)

    # ------------------------------------------------------------------ loops
    def done(self) -> bool:
        """``--duration`` given and its last tick answered."""
        if self.args.duration is None or self.last_state_t is None:
            return False
        tick = self.settings.tick_s
        last_tick_t = (round(self.spec.scenario.duration_s / tick) - 1) * tick
        return self.last_state_t >= last_tick_t - 0.5 * tick

    def run_lockstep(self, stop) -> None:
        quiet_since = None
        while not stop["now"]:
            now = time.monotonic()
            if self.done():
                # Linger until the SITL stops re-sending: our last answer may have been lost.
                quiet_since = quiet_since or now
                if now - quiet_since > LINGER_S:
                    break
            self._telemetry(now)
            self._service_commands()
            for m in self.sim.poll(0.05):
                if m.get_type() == "ODOMETRY":
                    quiet_since = None
                    self._admit([m], time.monotonic())  # one at a time, in arrival order
                else:
                    self._other(m)
            self._handle_gcs(self.gcs.poll(0.0))

    def run_realtime(self, stop) -> None:
        """Real time: one control per simulator tick, each due within a tick of its state.

        The loop runs at the simulator's rate (a state every ``tick / speed`` s, as PX4's
        controllers run on sensor data): it answers each new state at once, so the controls
        reach the SITL within the same tick. Deadline accounting: ``jitter`` is how far each
        state's arrival strays from one period after the previous one; a deadline miss is an
        answer sent more than a period after its state arrived. A period with no new state
        counts toward the stale-link failsafe.
        """
        period = self.settings.tick_s / self.args.speed
        last_arrival = None
        waited_since = time.monotonic()
        missed = 0
        while not stop["now"] and not self.done():
            states = []
            for m in self.sim.poll(max(0.0, waited_since + period - time.monotonic())):
                typ = m.get_type()
                if typ == "ODOMETRY":
                    states.append(m)
                else:
                    self._other(m)
            now = time.monotonic()
            if self._admit(states, now):
                if last_arrival is not None:
                    self.jitter.add(abs((now - last_arrival) - period))
                last_arrival = now
                if time.monotonic() - now > period:
                    self.deadline_misses += 1
                missed = 0
                waited_since = now
            elif now - waited_since >= period:
                waited_since += period
                if self.last_state_t is not None:
                    missed += 1
                    if missed >= STALE_TICKS:
                        self._open_loop(missed)
            self._telemetry(time.monotonic())
            self._service_commands()
            self._handle_gcs(self.gcs.poll(0.0))

    def close(self) -> None:
        self.sim.close()
        self.gcs.close()
        if self.bus is not None:
            self.bus.close()


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_process_options(args)
        spec = resolve_spec(args)
        if args.time_budget is not None and not (0.0 < args.time_budget <= 1.0):
            raise ValueError(f"--time-budget {args.time_budget} s must lie in (0, 1] s")
        ap_state = Autopilot(args, spec)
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
    ap_state.say(f"autopilot up: {ap_state.settings.controller}"
                 + (f"/{ap_state.settings.model}" if ap_state.settings.controller == "rhc" else "")
                 + (" real time" if args.realtime else " lockstep") + (", armed" if ap_state.armed else ", disarmed"))
    try:
        (ap_state.run_realtime if args.realtime else ap_state.run_lockstep)(stop)
    except TickMismatch as exc:
        ap_state.say("tick mismatch: refusing the SITL", mavlink.MAV_SEVERITY_CRITICAL)
        print(f"rhc-autopilot: error: {exc}", file=sys.stderr)
        return 2
    finally:
        summary = ap_state.summary()
        ap_state.close()
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
