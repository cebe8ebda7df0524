"""The ground service: the GCS and API ports and the Zenoh bus, served by a process of its own so
that the control loop never waits on, and is never delayed by, a ground station.

Boundary (sockets, the clock, a process). ``rhc-autopilot`` forks it at start
(:class:`ServiceProcess`), before any thread exists; a thread would share the control loop's
interpreter lock (under a flood, the tick's p99 was 20-40% higher with the service as a thread,
docs/reliability.md) and its crashes. The two processes share nothing but a Unix socket pair of
messages (pickled tuples) and the fleet phase's slot of shared memory (:class:`PhaseSlot`):

- control loop -> service, each tick (lockstep: batched, :data:`BATCH_S`): the flight's
  :class:`~rhcflight.autopilot.tick.FlightView` (its circle and settings only when they changed),
  the telemetry sample to publish (only while a subscriber matches its key), the events to say;
  the outcome of each change; never blocking
  in real time (a full socket drops that tick's sample and counts it), blocking in lockstep (a
  lockstep recording has every tick); the fleet phase in the slot, ahead of the queue;
- service -> control loop: the changes it has validated (:meth:`CommandHandler.prepare`, plain
  values), which the control loop applies between two ticks (a settings change's controller is
  built first by its builder thread, ``autopilot.app``), the neighbours' phases, and whether the
  telemetry has a subscriber.

The budget (docs/reliability.md). The service works in slices of at most :data:`SLICE_S` of
datagrams and queries (the control loop's messages are always handled first, whole) and, while
work is still waiting, sleeps :data:`GAP_S` after each: under any flood it takes at most about a
quarter of a core, and what it cannot read the kernel drops. Requests beyond the rate limits are
dropped and counted: MAVLink datagrams per sender and in total (:data:`DATAGRAM_LIMITS`, dropped
unread) and the commands among them (:data:`COMMAND_LIMITS`); Zenoh queries, which carry no sender
identity, per key and in total (:data:`ZENOH_LIMITS`: over it refused with the reason while
:data:`ZENOH_REFUSALS_PER_S` allows, then dropped unanswered); the changes the control loop applies
(:data:`CHANGES_PER_S`) and the controller rebuilds among them (:data:`REBUILDS_PER_S`), refused
with the reason ("busy"). A PARAM_REQUEST_LIST is answered paced (``gcs.PARAM_PACE_S``), one list
at a time. The service ends when the control loop's end of the socket closes (its exit, a SIGKILL).
"""

from __future__ import annotations

import mmap
import os
import pickle
import select
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass

from rhcflight.common import link
from .budget import Limits, PeerLimiter, TokenBucket
from .commands import READS, CommandError, CommandHandler, printable
from .gcs import GcsHandler
from .gcs_lost import RETRY_S, GcsLostWatch, lost_change
from rhcflight.common.link import mavlink

__all__ = ["ServiceProcess", "GroundService", "ServiceCounters", "SLICE_S", "GAP_S", "DATAGRAM_LIMITS",
           "COMMAND_LIMITS", "ZENOH_LIMITS", "ZENOH_REFUSALS_PER_S", "CHANGES_PER_S", "REBUILDS_PER_S",
           "EVENTS_PER_S"]

#: The longest stretch the service reads datagrams and queries in one go, s.
SLICE_S = 0.0005
#: After a slice with work still waiting, the service sleeps this long, s.
GAP_S = 0.0015
#: The service's scheduling priority below the control loop's (``nice``): on busy cores the kernel
#: runs the control loop first, as PX4 runs its controllers above MAVLink.
SERVICE_NICE = 10
#: Idle, the service still looks at the telemetry due and Zenoh's queries this often, s.
WAKE_S = 0.005
#: Datagrams on the GCS and API ports: per sender address and in total, a second (burst).
DATAGRAM_LIMITS = Limits(peer_rate=200.0, peer_burst=200.0, total_rate=500.0, total_burst=500.0)
#: Commands and parameter requests among them (each may change the flight or answer with messages).
COMMAND_LIMITS = Limits(peer_rate=50.0, peer_burst=100.0, total_rate=100.0, total_burst=200.0)
#: Zenoh queries carry no sender identity: their limits are per key and over all keys, a second.
ZENOH_LIMITS = Limits(peer_rate=100.0, peer_burst=250.0, total_rate=200.0, total_burst=250.0)
#: Queries over that limit are still refused with the reason up to this many a second (burst 500).
ZENOH_REFUSALS_PER_S = 500.0
#: Changes the control loop applies, from every link together, a second (burst 40): each costs it
#: a reference swap, a new circle a re-linearization (~1 ms).
CHANGES_PER_S = 20.0
#: Controller rebuilds among them (a settings change, a controller switch), a second (burst 10).
REBUILDS_PER_S = 4.0
#: STATUSTEXT / stderr events a second (burst 40); beyond it they are counted, then summed up in one line.
EVENTS_PER_S = 20.0
_COMMAND_MSGS = frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT,
                           mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                           mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                           # the mission protocol (autopilot/missions.py): each message costs a reply
                           mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                           mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
                           mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
                           mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT})
_SOCKBUF = 4 << 20  # bytes each way between the processes: ~2,000 telemetry samples


class PhaseSlot:
    """The fleet phase, from the control loop to the service through shared memory, not the
    message queue: in lockstep the flight runs ahead of its service (the queue holds up to
    ~2,000 samples), and a phase queued behind them went out tens of seconds of flight late (two
    vehicles through a router lined up, then drifted apart on stale phases: `rhc-ground fleet
    --n 2 --router`, 4 of 7 runs 0.48-1.67 rad apart). The service publishes the newest one each
    slice. A sequence counter, odd while a write is under way (a seqlock), keeps a read from
    mixing two phases: there is one writer."""

    _SEQ, _VALUES = struct.Struct("<q"), struct.Struct("<dd")  # sequence; beta0 (rad), t (simulated s)

    def __init__(self):
        self._mem = mmap.mmap(-1, 24)  # anonymous, MAP_SHARED: both sides of the fork see it
        self._seq = 0

    def write(self, beta0: float, t_s: float) -> None:
        """The control loop's newest phase (the one writer)."""
        self._SEQ.pack_into(self._mem, 0, self._seq + 1)  # odd: a write under way
        self._VALUES.pack_into(self._mem, 8, beta0, t_s)
        self._seq += 2
        self._SEQ.pack_into(self._mem, 0, self._seq)

    def read(self) -> tuple[int, float, float] | None:
        """``(sequence, beta0, t_s)`` as last written whole; None before the first (or mid-write)."""
        seq = self._SEQ.unpack_from(self._mem, 0)[0]
        beta0, t_s = self._VALUES.unpack_from(self._mem, 8)
        if seq == 0 or seq % 2 or self._SEQ.unpack_from(self._mem, 0)[0] != seq:
            return None
        return seq, beta0, t_s


#: Lockstep: the ticks' samples are sent together at least this often (wall s) ...
BATCH_S = 0.01
#: ... or every this many samples.
BATCH_TICKS = 64
#: Lockstep with no sample to publish (no subscriber): the newest view alone, this often (wall s).
#: Each message wakes the service, which on two busy cores preempts the flight (~250 us a wake-up
#: in a lockstep flight, measured with bench/lockstep_parts.py-style timers): the view's readers
#: (a status query, a parameter read) see it at most this old.
BATCH_IDLE_S = 0.05


@dataclass
class ServiceCounters:
    """What the ground service dropped, and why (the summary's ``ground_service``)."""

    datagrams_limited: int = 0  # GCS/API datagrams over the per-peer or total rate, dropped unread
    commands_limited: int = 0  # MAVLink commands and parameter requests over their rate
    zenoh_limited: int = 0  # Zenoh queries over their rate (refused with the reason, or dropped unanswered)
    zenoh_dropped: int = 0  # of those, dropped unanswered (over the refusals' rate too)
    zenoh_wildcard: int = 0  # command queryables a wildcard or selector query reached: never executed
    changes_refused: int = 0  # changes refused while the control loop's changes were at their rate
    rebuilds_refused: int = 0  # settings changes refused while controller rebuilds were at their rate
    events_suppressed: int = 0  # events over their rate (counted, summed up in one line)
    telemetry_dropped: int = 0  # samples the control loop could not hand over at once (real time)
    slices: int = 0  # work slices run

    def as_dict(self) -> dict:
        return dict(vars(self))


def _die_with_parent() -> None:
    """Linux: the kernel kills the service when the control process dies (SIGKILL included), even
    if the service is busy and has not yet read the socket's end (which it also watches)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # elsewhere: the closed socket alone ends it
    if os.getppid() == 1:  # the parent died before the call took effect
        os._exit(0)


# ---------------------------------------------------------------------------- the control loop's side
class ServiceProcess:
    """The control loop's handle on the ground service: forks it, talks to it.

    Parameters
    ----------
    cfg : AutopilotConfig
    flight : ControllerTick
        The flight (:class:`~rhcflight.autopilot.tick.ControllerTick`): its ``view``, ``circle``
        and ``settings`` are read, the view when it is sent.
    vehicle : str
        This vehicle's id (``status``).
    """

    def __init__(self, cfg, flight, vehicle: str):
        self.cfg = cfg
        self.flight = flight
        view = flight.view  # the flight before its first tick
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        for s in (parent, child):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SOCKBUF)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _SOCKBUF)
        self.phase = PhaseSlot()  # (made before the fork: shared)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the service: never returns
            parent.close()
            code = 0
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # the control loop stops it (Ctrl-C reaches both)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                os.nice(SERVICE_NICE)  # below the control loop when the cores are busy (a flood, a hog)
                _die_with_parent()
                GroundService(cfg, child, view, vehicle, self.phase).run()
            except BaseException as exc:  # noqa: BLE001 - the service must never outlive a failure silently
                print(f"rhc-autopilot: ground service failed: {printable(exc)}", file=sys.stderr, flush=True)
                code = 1
            finally:
                sys.stderr.flush()
                os._exit(code)
        child.close()
        self.pid = pid
        self.sock = parent
        self.sock.setblocking(False)
        self.lockstep = not cfg.flight.realtime
        self._last_circle = self._last_settings = None
        self._pending: list = []  # messages that could not be sent at once (events, results, views)
        self._samples: list = []  # lockstep: the ticks' samples, sent together (a wake-up of the service each)
        self._unsent = 0  # lockstep: ticks flown since the view last went
        self._batch_t = time.monotonic()
        self.telemetry_dropped = 0
        self.final: dict | None = None
        self.early: list = []
        self.alive = True
        self.send_view(view, full=True)

    # ------------------------------------------------------------------ out
    def _send(self, msg, *, droppable: bool = False) -> bool:
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        if not self.alive:
            return False
        if self._pending and not self._flush():
            if droppable:
                return False
            self._pending.append(data)
            return True
        try:
            if self.lockstep:
                self.sock.setblocking(True)  # lockstep: the service's pace is the flight's (every sample kept)
                try:
                    self.sock.sendall(data)
                finally:
                    self.sock.setblocking(False)
            else:
                self.sock.send(data)
            return True
        except BlockingIOError:
            if not droppable:
                self._pending.append(data)
            return False
        except OSError:  # the service is gone: the flight goes on without a ground station
            self.alive = False
            return False

    def _flush(self) -> bool:
        while self._pending:
            try:
                self.sock.send(self._pending[0])
            except BlockingIOError:
                return False
            except OSError:
                self.alive = False
                self._pending.clear()
                return False
            self._pending.pop(0)
        return True

    def _new_path(self, circle, settings) -> bool:
        """Another circle or settings than the last view sent carried."""
        return circle is not self._last_circle or settings is not self._last_settings

    def send_view(self, view, *, full: bool = False) -> None:
        """The flight's view (its circle and settings only when they changed since the last)."""
        if full or self._new_path(view.circle, view.settings):
            self.flush_batch()  # the ticks batched so far come before it
            self._last_circle, self._last_settings = view.circle, view.settings
            self._send(("view", view))

    def tick(self, telemetry: bytes | None, events, phase=None) -> None:
        """One tick's messages: the flight's view, the sample to publish, the events, the
        fleet phase ``(beta0, t_s)`` (through :class:`PhaseSlot`, ahead of the others). In
        lockstep (a tick every ~0.4 ms) the samples go together every :data:`BATCH_S` or
        :data:`BATCH_TICKS` samples, with the newest view, built only then; with no sample, the
        view alone every :data:`BATCH_IDLE_S`. In real time all at once."""
        if phase is not None:
            self.phase.write(*phase)
        flight = self.flight
        if self._new_path(flight.circle, flight.settings):
            self.send_view(flight.view)  # a new circle or settings: the ticks so far go first
        if events:
            self.flush_batch()
            self._send(("events", events))
        if self.lockstep:
            self._unsent += 1
            if telemetry is not None:
                self._samples.append(telemetry)
            if len(self._samples) >= BATCH_TICKS:
                self.flush_batch()
            else:
                self.flush_due(time.monotonic())
            return
        small = flight.view._replace(circle=None, settings=None)
        if not self._send(("ticks", small, [] if telemetry is None else [telemetry]), droppable=True) \
                and telemetry is not None:
            self.telemetry_dropped += 1

    def flush_due(self, now: float) -> None:
        """Send the batched ticks if they have waited :data:`BATCH_S` (with samples) or
        :data:`BATCH_IDLE_S` (the view alone); the tick and the loop between ticks call it."""
        if self._unsent and now - self._batch_t >= (BATCH_S if self._samples else BATCH_IDLE_S):
            self.flush_batch(now)

    def flush_batch(self, now: float | None = None) -> None:
        """Send the lockstep ticks flown so far: ``("ticks", view, samples)``, the view the
        flight's newest (its circle and settings left out: they go as a whole view, when changed)."""
        self._batch_t = now if now is not None else time.monotonic()
        if self._unsent:
            samples, self._samples, self._unsent = self._samples, [], 0
            self._send(("ticks", self.flight.view._replace(circle=None, settings=None), samples))

    def events(self, events) -> None:
        if events:
            self.flush_batch()
            self._send(("events", events))

    def result(self, req_id: int, ok: bool, body) -> None:
        self.flush_batch()
        self._send(("result", req_id, ok, body))

    # ------------------------------------------------------------------ in
    def incoming(self) -> list:
        """The service's messages waiting (never blocks): ``("change", id, change)``,
        ``("phases", {id: beta0})``, ``("telemetry", wanted)``, ``("ready", None)``, ``("fatal", reason)``."""
        out = []
        resets = 0
        while self.alive:
            try:
                data = self.sock.recv(1 << 20)
            except BlockingIOError:
                break
            except ConnectionResetError:
                # The service exited with our messages unread: Linux says so once, *before* what it
                # sent us (its "fatal" reason among them), so read on; EOF follows what is left.
                resets += 1
                if resets > 1:
                    self.alive = False
                    break
                continue
            except OSError:
                self.alive = False
                break
            if not data:
                self.alive = False  # the service exited
                break
            msg = pickle.loads(data)
            if msg[0] == "final":
                self.final = msg[1]
            else:
                out.append(msg)
        if self._pending:
            self._flush()
        return out

    def wait_ready(self, timeout: float) -> str | None:
        """Wait for the service to be up (its Zenoh session open): None, or the reason it failed."""
        end = time.monotonic() + timeout
        early: list = []
        while time.monotonic() < end:
            select.select([self.sock], [], [], 0.05)
            for m in self.incoming():
                if m[0] == "ready":
                    self.early = early  # what came before "ready" (none today), for the control loop
                    return None
                if m[0] == "fatal":
                    return m[1]
                early.append(m)
            if not self.alive:  # what it said before it exited may have come after the read above
                fatal = [m[1] for m in self.incoming() if m[0] == "fatal"]
                return fatal[0] if fatal else "the ground service exited at start"
        return f"the ground service was not up within {timeout:g} s"

    def stop(self, timeout: float = 5.0) -> dict:
        """Stop the service after it has said what is waiting; its counters (``final``)."""
        self.flush_batch()
        self._send(("stop",))
        end = time.monotonic() + timeout
        while self.final is None and self.alive and time.monotonic() < end:
            select.select([self.sock], [], [], 0.05)
            self.incoming()
        self._reap(max(0.5, end - time.monotonic()))
        self.sock.close()
        return self.final or {}

    def _reap(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                pid, _ = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                return
            if pid:
                return
            time.sleep(0.01)
        try:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass


# ---------------------------------------------------------------------------- the service's process
class _Shared:
    """The service's picture of the flight (what its handlers read, what they submit through)."""

    def __init__(self, view):
        self.view = view


class GroundService:
    """The ground service (runs in its own process: :class:`ServiceProcess`).

    Parameters
    ----------
    cfg : AutopilotConfig
    sock : socket
        Its end of the socket pair to the control loop.
    view : FlightView
        The flight before its first tick.
    vehicle : str
    """

    def __init__(self, cfg, sock, view, vehicle: str, phase: PhaseSlot):
        self.cfg, self.sock = cfg, sock
        self.flight = _Shared(view)
        self.counters = ServiceCounters()
        self.commands = CommandHandler(None, vehicle, cfg=cfg.flight)
        self.commands.may_build = self._may_build
        self._datagrams = PeerLimiter(DATAGRAM_LIMITS)
        self._mav_commands = PeerLimiter(COMMAND_LIMITS)
        self._zenoh = PeerLimiter(ZENOH_LIMITS)
        self._refusals = TokenBucket(ZENOH_REFUSALS_PER_S, 500.0)
        self._changes = TokenBucket(CHANGES_PER_S, 40.0)
        self._rebuilds = TokenBucket(REBUILDS_PER_S, 10.0)
        self._events = TokenBucket(EVENTS_PER_S, 40.0)
        self._suppressed = 0
        self._text_id = 0  # the last long STATUSTEXT's id (its chunks')
        self._done: dict[int, object] = {}
        self._next_id = 0
        self._phases, self._telemetry_wanted = None, True  # (the control loop builds samples until told)
        self.phase, self._phase_seq = phase, 0  # the control loop's phase (PhaseSlot), the last published
        self._stopping = False
        self.endpoints: list = []
        self.handlers: list = []
        self.bus = None
        self.gcs_lost = GcsLostWatch()

    # ------------------------------------------------------------------ set-up
    def _open(self) -> None:
        cfg = self.cfg
        i, gk = cfg.link.instance, cfg.link.gcs_signing_key or cfg.link.signing_key
        lk = cfg.link
        bind_host = link.HOST if lk.gcs_loopback else "0.0.0.0"
        gcs_peer_port = lk.gcs_port if lk.gcs_port is not None else link.gcs_port(i)
        for port, local, link_id in ((gcs_peer_port, link.gcs_local_port(i), 2),
                                     (link.api_port(i), link.api_local_port(i), 3)):
            # one .tlog per link (each endpoint owns its file, 0600): two links' sequence numbers
            # under one system id in one file read as loss to mavloss.py
            tlog = lk.gcs_tlog and (lk.gcs_tlog if link_id == 2 else link.api_tlog_path(lk.gcs_tlog))
            try:
                ep = link.GroundEndpoint(sysid=cfg.gcs.sysid, compid=link.AUTOPILOT_COMPID, bind=(bind_host, local),
                                         default_peer=(lk.gcs_host, port), tlog=tlog or None)
            except link.PortInUse as exc:
                what = "GCS" if link_id == 2 else "API"
                raise link.PortInUse(exc.errno, f"{exc.strerror} (instance {i}: its {what} link's own port): another "
                                                f"rhc-autopilot of this instance is running") from None
            ep.count_kernel_drops()  # what a flood left unread is counted too
            if cfg.gcs.require_signing:
                # telemetry goes out signed; a command or a parameter change is obeyed only when signed
                ep.setup_signing(gk, link_id=link_id, allow_unsigned=lambda msg_id: msg_id not in _SIGNED_ONLY)
            self.endpoints.append(ep)
            # ints cast on the GCS port (MAVProxy), bytewise on the API port (MAVSDK): gcs.ParamProtocol
            self.handlers.append(GcsHandler(cfg.gcs, self.flight, self.commands, ep.mav, submit=self.submit,
                                            say=self.say, param_bytewise=port == link.api_port(i)))
        if cfg.zenoh is not None:
            from .bus import VehicleBus, session_config

            z = cfg.zenoh
            self.bus = VehicleBus(z.vehicle, session_config(
                mode=z.mode, listen=list(z.listen) if z.listen is not None else None,
                connect=list(z.connect) if z.connect is not None else None, config_file=z.config_file),
                realtime=cfg.flight.realtime)
            if cfg.flight.neighbours:
                self.bus.track_neighbours(list(cfg.flight.neighbours))

    def _to_control(self, msg) -> None:
        try:
            self.sock.sendall(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:
            self._stopping = True  # the control loop is gone

    # ------------------------------------------------------------------ events
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """An event to the operator: stderr and STATUSTEXT on every ground link (rate-limited)."""
        if not self._events.take(time.monotonic()):
            self.counters.events_suppressed += 1
            self._suppressed += 1
            return
        if self._suppressed:
            n, self._suppressed = self._suppressed, 0
            self._emit(f"{n} events suppressed (over {EVENTS_PER_S:g} a second)", mavlink.MAV_SEVERITY_WARNING)
        self._emit(text, severity)

    def _emit(self, text: str, severity: int) -> None:
        text = printable(text, 300)
        print(f"rhc-autopilot: {text}", file=sys.stderr, flush=True)
        self._text_id = self._text_id % 65535 + 1  # a long text's chunks share it (MAVLink 2)
        for ep in self.endpoints:
            for m in link.statustext_msgs(ep.mav, severity, text, self._text_id):
                ep.send(m)

    # ------------------------------------------------------------------ changes
    def _may_build(self) -> bool:
        if self._rebuilds.take(time.monotonic()):
            return True
        self.counters.rebuilds_refused += 1
        return False

    def submit(self, change, done) -> None:
        """A prepared change to the control loop, within :data:`CHANGES_PER_S` ("busy" otherwise);
        ``done(ok, body)`` once it has been applied."""
        if not self._changes.take(time.monotonic()):
            self.counters.changes_refused += 1
            done(False, f"busy: at most {CHANGES_PER_S:g} changes a second; try again")
            return
        self._next_id += 1
        self._done[self._next_id] = done
        self._to_control(("change", self._next_id, change))

    # ------------------------------------------------------------------ Zenoh
    def _admit_query(self, name: str, query, now: float) -> bool:
        if self._zenoh.allow(name, now):
            return True
        self.counters.zenoh_limited += 1
        if self._refusals.take(now):
            self.bus.reject(query, f"rate limited: at most {ZENOH_LIMITS.total_rate:g} queries a second; try again")
        else:
            self.counters.zenoh_dropped += 1
            query.drop()  # over the refusals' rate too: unanswered (the asker times out), counted
        return False

    def _serve_query(self, name: str, query) -> None:
        bus = self.bus
        if name in READS:
            bus.accept(name, query, self.commands.read(name, self.flight.view))
            return
        try:
            change = self.commands.prepare(name, bus.payload(query), self.flight.view)
        except CommandError as exc:
            bus.reject(query, str(exc))
            return

        def done(ok, body):
            if ok:
                bus.accept(name, query, body)
            else:
                bus.reject(query, f"cmd/{name}: {body}")

        self.submit(change, done)

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        try:
            self._open()
        except Exception as exc:  # a taken Zenoh port, a bad config: the autopilot exits 2 (app.main)
            self._to_control(("fatal", printable(exc, 400)))
            return
        self._to_control(("ready", None))
        from . import payloads  # noqa: F401  (pydantic, once up: neither the control loop nor its start waits for it)

        socks = {ep.sock.fileno(): (ep, h) for ep, h in zip(self.endpoints, self.handlers)}
        fds = [self.sock.fileno(), *socks]
        backlog = False
        try:
            while not self._stopping:
                if not backlog:
                    try:
                        select.select(fds, [], [], WAKE_S)
                    except (OSError, ValueError):
                        pass
                backlog = self._slice(socks, time.monotonic())
                self.counters.slices += 1
                if backlog and not self._stopping:
                    time.sleep(GAP_S)
        finally:
            self._close()

    def _close(self) -> None:
        if self.bus is not None:
            self.counters.zenoh_wildcard = self.bus.wildcard
        for ep in self.endpoints:
            ep.settle_counts()  # the kernel's drops as they stand, and what is still queued
        final = {"ground_service": self.counters.as_dict(),
                 "gcs_link": _sum_counts(*(ep.counters.as_dict() for ep in self.endpoints),
                                         {"invalid": sum(h.invalid for h in self.handlers)}),
                 "rejected": self.commands.counts["rejected"]}
        self._to_control(("final", final))
        for ep in self.endpoints:
            ep.close()
        if self.bus is not None:
            self.bus.close()

    def _from_control(self) -> None:
        """Every message the control loop has sent (handled whole, before any datagram)."""
        sh = self.flight
        while True:
            try:
                data = self.sock.recv(1 << 20, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            except OSError:
                self._stopping = True
                return
            if not data:
                self._stopping = True  # the control loop exited (or was killed): so does the service
                return
            msg = pickle.loads(data)
            kind = msg[0]
            if kind == "ticks":  # the newest view (without circle and settings), the samples
                sh.view = msg[1]._replace(circle=sh.view.circle, settings=sh.view.settings)
                if self.bus is not None:
                    for sample in msg[2]:
                        self.bus.publish(sample)
            elif kind == "view":
                sh.view = msg[1]
            elif kind == "events":
                for severity, text in msg[1]:
                    self.say(text, severity)
            elif kind == "result":
                done = self._done.pop(msg[1], None)
                if done is not None:
                    done(msg[2], msg[3])
            elif kind == "stop":
                self._stopping = True

    def _slice(self, socks, t0: float) -> bool:
        """One slice of work; True if work is still waiting at its end. The control loop's
        messages first, whole; then each source of requests (the GCS port, the API port, Zenoh)
        its own share of :data:`SLICE_S`, so that a flood on one does not starve the others."""
        self._from_control()
        for ep, h in socks.values():
            for m in h.periodic(t0):
                ep.send(m)
        watch_gcs_lost(self, t0)
        if self.bus is not None:
            self._bus_state()
        share = SLICE_S / (len(socks) + (self.bus is not None))
        waiting = False
        for ep, h in socks.values():
            deadline = time.monotonic() + share
            while True:
                if time.monotonic() >= deadline:
                    waiting = True
                    break
                got = ep.receive_one()
                if got is None:
                    break
                data, addr = got
                if not self._datagrams.allow(addr, t0):
                    self.counters.datagrams_limited += 1
                    continue
                msgs = ep.decode(data)
                # valid MAVLink makes its sender a client; signed, when signing is required, a
                # ground station the GCS-lost failsafe hears
                trusted = not self.cfg.gcs.require_signing or any(m.get_signed() for m in msgs)
                if not msgs or not ep.heard(addr, t0, trusted=trusted):
                    continue
                msgs = [m for m in msgs if m.get_msgId() not in _COMMAND_MSGS or self._command_allowed(addr, t0)]
                if msgs:
                    h.handle(msgs, reply=ep.send)
        bus = self.bus
        deadline = time.monotonic() + share
        while bus is not None:
            if time.monotonic() >= deadline:
                waiting = True
                break
            queries = bus.poll(16)
            if not queries:
                break
            for name, query in queries:
                if not self._admit_query(name, query, t0):
                    continue
                try:
                    self._serve_query(name, query)
                except Exception as exc:  # a query whose asker went away, a reply Zenoh refused
                    print(f"rhc-autopilot: zenoh query {name}: {printable(exc)}", file=sys.stderr, flush=True)
        return waiting

    def _bus_state(self) -> None:
        """Once a slice: the telemetry's subscriber (said when it changes), the fleet phases out and in."""
        if (wanted := self.bus.telemetry_wanted) != self._telemetry_wanted:
            self._telemetry_wanted = wanted  # the control loop builds the samples only while someone listens
            self._to_control(("telemetry", wanted))
        if self.cfg.flight.neighbours:
            got = self.phase.read()
            if got is not None and got[0] != self._phase_seq:
                self._phase_seq = got[0]
                self.bus.publish_phase(got[1], got[2])
            phases = self.bus.neighbour_phases()
            if phases != self._phases:
                self._phases = dict(phases)
                self._to_control(("phases", self._phases))

    def _command_allowed(self, addr, now: float) -> bool:
        if self._mav_commands.allow(addr, now):
            return True
        self.counters.commands_limited += 1
        return False


def watch_gcs_lost(svc: "GroundService", now: float) -> None:
    """The GCS-lost failsafe (autopilot/gcs_lost.py) for the ground service ``svc``, once a
    slice: the change a loss asks for, submitted; refused, asked again (``GcsLostWatch.refused``)."""
    heard = [ep.last_heard_s for ep in svc.endpoints if ep.last_heard_s is not None]
    view = svc.flight.view
    st = view.settings
    lost = svc.gcs_lost.update(now, max(heard, default=None), view.armed, st.gcs_lost, st.gcs_lost_s)
    if lost is None:
        return
    svc.say(lost.text, mavlink.MAV_SEVERITY_CRITICAL)

    def refused(why, when: float) -> None:
        svc.say(f"failsafe: {why}; again in {RETRY_S:g} s", mavlink.MAV_SEVERITY_CRITICAL)
        svc.gcs_lost.refused(when)

    try:
        change = lost_change(lost, view, svc.commands)
    except CommandError as exc:
        refused(exc, now)
        return
    if change is not None:
        svc.submit(change, lambda ok, body: ok or refused(body, time.monotonic()))


#: With --gcs-require-signing, what the GCS and API ports obey only when signed.
_SIGNED_ONLY = {mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_PARAM_SET,
                mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
                mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT}


def _sum_counts(*parts: dict) -> dict:
    out: dict = {}
    for d in parts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out
