"""The MAVLink transport of the stack: a UDP endpoint on loopback (:class:`Endpoint`) that parses
robustly (a malformed datagram is counted and dropped), signs and checks signatures, logs every
packet to a ``.tlog``, and watches who is behind a pinned port (:class:`PeerWatch`). The messages
themselves are the contract's (:mod:`rhcflight.common.contract`).

Security (docs/reliability.md): no listener shares its port (no ``SO_REUSEADDR``: a taken port is
an error naming it); the autopilot's sim port hears only the SITL's fixed port on loopback (which no
other process can bind while the SITL runs, and a SITL cannot start while another holds it); a
:class:`PeerWatch` says so when the sender behind a pinned port changes (a restart, or another
process that took the port in the moment it was free); signing timestamps follow MAVLink 2's rule
(10 us units since 2015-01-01 UTC, never behind the clock, strictly increasing), so a restarted
peer re-syncs, and a signed packet is accepted only within :data:`SIGNING_WINDOW_S` of the
receiver's clock, so an old log replayed is refused; ``.tlog`` files are written 0600.

Where this is not pymavlink's own, and why (one line each):

- :meth:`Endpoint.pack_fields` frames the state and the controls from their fields, not through a
  message object (pymavlink's object and framing took ~17 us of ODOMETRY's 20; the same bytes,
  tests/test_link.py); every other message is pymavlink's ``msg.pack``;
- :meth:`Endpoint._reset_parser` empties pymavlink's parser between datagrams (a datagram holds
  whole packets; pymavlink has no public reset, and a new parser per datagram costs ~10x);
- :meth:`Endpoint._check_signature` replaces pymavlink's check (it records a stream's timestamp
  before it verifies the signature, so one forged packet could lock the genuine stream out, and it
  has no window against a replayed log).
"""

from __future__ import annotations

import ipaddress

import errno
import functools
import hashlib
import os
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass

from fastcrc.crc16 import mcrf4xx  # the CRC pymavlink itself uses when it is installed (pyproject.toml)

from .contract import HOST, mavlink
from .defaults import DEFAULT_SPIN_S  # re-exported: the spin window's default

__all__ = ["Endpoint", "GroundEndpoint", "decode_unsigned", "LinkCounters", "SpinPolicy", "PeerWatch", "PortInUse",
           "connect", "listen", "open_tlog", "signing_now", "SIGNING_WINDOW_S", "SIGNING_EPOCH_S", "DEFAULT_SPIN_S"]

#: MAVLink 2 signing clock: 10 us units since 2015-01-01 00:00 UTC.
SIGNING_EPOCH_S = 1420070400
#: A signed packet whose timestamp is further than this from the receiver's clock (either way) is
#: refused, s: a replayed log is older; hosts' clocks must agree within it (NTP keeps them within ms).
SIGNING_WINDOW_S = 5.0


class PortInUse(OSError):
    """A port this process must bind is taken (another process of the same instance?)."""


# ---------------------------------------------------------------------------- the endpoint
@dataclass
class LinkCounters:
    """What an endpoint dropped, by reason (each datagram counted once)."""

    received: int = 0
    sent: int = 0
    malformed: int = 0
    stale: int = 0
    duplicate: int = 0
    invalid: int = 0
    foreign: int = 0
    unsigned: int = 0
    stale_signature: int = 0  # of the unsigned: correctly signed, but outside SIGNING_WINDOW_S (a replay)
    kernel_dropped: int = 0  # datagrams the kernel dropped, the socket's buffer full (a flood): see count_kernel_drops
    unread_at_close: int = 0  # datagrams still in the socket's buffer when it was closed (settle_counts)

    def as_dict(self) -> dict:
        return dict(self.__dict__)  # (dataclasses.asdict deep-copies: 20 us, and telemetry asks every tick)


class SpinPolicy:
    """How long an endpoint busy-waits for its peer before it sleeps in ``select``: adaptive.

    Spinning pays while the peer answers within the window and has a core of its own (waking a
    sleeping process costs more than a lockstep tick's wait). It costs when neither holds: a
    window that expires unanswered (real time, where the next state is a period away) is halved,
    and a spin that was preempted (a gap of more than ``PREEMPTED_S`` between two looks at the
    socket: the cores are busy, and the spin takes a core from the peer) stops spinning at once.
    A window that paid grows back by a quarter. After a stop it probes again every
    ``PROBE_EVERY`` polls with an eighth of the maximum. Measured: ``docs/results.md`` ("The
    defaults, measured").

    Parameters
    ----------
    max_s : float
        The largest window, s.
    """

    PREEMPTED_S = 5e-4
    PROBE_EVERY = 256
    MIN_S = 5e-5  # below this a window is no window

    def __init__(self, max_s: float):
        self.max_s = max_s
        self._w = max_s
        self._idle = 0  # polls since spinning stopped

    def window(self) -> float:
        """The spin window for the next poll, s (0: sleep at once)."""
        if self._w > 0.0:
            return self._w
        self._idle += 1
        if self._idle >= self.PROBE_EVERY:
            self._idle = 0
            return self.max_s / 8.0
        return 0.0

    def record(self, answered: bool, gap_s: float) -> None:
        """What the last spin bought: the peer ``answered`` within it; the longest gap between looks."""
        if gap_s > self.PREEMPTED_S:
            self._w = 0.0
        elif answered:
            self._w = min(self.max_s, max(self._w, self.max_s / 8.0) * 1.25)
        else:
            self._w = self._w / 2.0 if self._w / 2.0 >= self.MIN_S else 0.0


class Endpoint:
    """A MAVLink 2 endpoint over one UDP socket on loopback.

    ``listen(port)`` binds a port and hears anyone (answering nobody), or hears and answers only
    a given peer;
    ``connect(port)`` sends to a fixed peer and hears only that peer (anything else is counted in
    ``counters.foreign`` and dropped), from an ephemeral port or a given ``bind`` one. Parsing is robust: a datagram that
    does not hold valid MAVLink is counted in ``counters.malformed`` and dropped. Every packet
    sent or received is appended to the ``.tlog`` when one is given.
    """

    def __init__(self, *, sysid: int, compid: int, bind: tuple[str, int] | None = None,
                 peer: tuple[str, int] | None = None, tlog=None):
        if bind is None and peer is None:
            raise ValueError("an endpoint binds a port (listen) or sends to a peer (connect)")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        # no SO_REUSEADDR: on UDP it would let another process bind the same port and take the link
        try:
            self.sock.bind(bind if bind is not None else (HOST, 0))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(exc.errno, f"UDP port {bind[1]} on {bind[0]} is in use") from None
            raise
        self.sock.setblocking(False)
        self.peer = peer  # fixed for the endpoint's life: None hears anyone and answers nobody
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.counters = LinkCounters()
        # a path (this endpoint's own log) or an open binary file shared with other endpoints
        self._own_tlog = isinstance(tlog, (str, os.PathLike))
        self._tlog = open_tlog(tlog) if self._own_tlog else tlog
        self._tlog_flushed = time.time()

    #: The .tlog is flushed at least this often (wall s): a killed process loses at most that much.
    TLOG_FLUSH_S = 1.0

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            # .tlog: 8-byte big-endian wall-clock microseconds, then the raw packet (MAVProxy's format)
            now = time.time()
            self._tlog.write(struct.pack(">Q", int(now * 1e6)) + bytes(buf))
            if now - self._tlog_flushed >= self.TLOG_FLUSH_S:
                self._tlog.flush()
                self._tlog_flushed = now

    def pack(self, msg) -> bytes:
        """``msg`` as a datagram: this endpoint's next sequence number and, when signing, a
        timestamp by MAVLink 2's rule (never behind the clock; pymavlink adds 1 per packet after it)."""
        sg = self.mav.signing
        if sg.sign_outgoing:
            sg.timestamp = max(sg.timestamp, signing_now())
        buf = msg.pack(self.mav)
        # msg.pack reads the sequence number but does not advance it (MAVLink.send would): each
        # packet of this endpoint gets the next one, so a GCS counts no loss on a lossless link
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def pack_fields(self, cls, fields) -> bytes:
        """The datagram of message class ``cls`` (e.g. :data:`ODOMETRY`)
        with ``fields`` in its ``*_encode`` order, framed as :meth:`pack` frames the message
        (the same bytes: tests/test_link.py) without building it: the state and the controls go
        this way every tick (pymavlink's object and framing took ~17 us of the ODOMETRY's 20)."""
        payload = cls.unpacker.pack(*_wire_values(cls)(fields))
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 drops trailing zero bytes
            plen -= 1
        mav = self.mav
        sg = mav.signing
        signed = sg.sign_outgoing
        if signed:
            sg.timestamp = max(sg.timestamp, signing_now())
        buf = _HEADER_V2.pack(253, plen, 1 if signed else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                              cls.id & 0xFFFF, cls.id >> 16) + payload[:plen]
        crc = mcrf4xx(bytes((cls.crc_extra,)), mcrf4xx(buf[1:], 0xFFFF))  # X.25 with the message's CRC extra
        buf += struct.pack("<H", crc)
        if signed:  # MAVLink 2 signing: link id, 48-bit timestamp, SHA-256 of key + packet, first 6 bytes
            buf += struct.pack("<BQ", sg.link_id, sg.timestamp)[:7]
            buf += hashlib.sha256(sg.secret_key + buf).digest()[:6]
            sg.timestamp += 1
        mav.seq = (mav.seq + 1) % 256  # as pack: each packet of this endpoint the next number
        return buf

    def send(self, msg) -> None:
        if self.peer is None:
            return  # nobody has spoken yet: nothing to answer (as pymavlink's udpin)
        self.send_bytes(self.pack(msg))

    def send_fields(self, cls, fields) -> None:
        """:meth:`send` of the message :meth:`pack_fields` frames."""
        if self.peer is None:
            return
        self.send_bytes(self.pack_fields(cls, fields))

    def send_bytes(self, buf: bytes) -> None:
        """Send an already packed datagram to the peer."""
        if self.peer is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
            self.counters.sent += 1
        except OSError:
            pass  # the peer's port is closed (a process restarting): a lost datagram, not an error
        self._log(buf)

    def _reset_parser(self) -> None:
        # A datagram carries whole packets: bytes left from a truncated one must not prefix the
        # next datagram. (These are the parser's own fields, as its __init__ sets them.)
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    _spin: "SpinPolicy | None" = None
    _stale_seen = False

    @property
    def spin_s(self) -> float:
        """Busy-wait up to this long (s) before sleeping in select (:class:`SpinPolicy` adapts the
        window below it; 0: never spin)."""
        return self._spin.max_s if self._spin is not None else 0.0

    @spin_s.setter
    def spin_s(self, s: float) -> None:
        self._spin = SpinPolicy(s) if s > 0.0 else None

    def poll(self, timeout: float) -> list:
        """Messages received within ``timeout`` s (returns once a datagram arrived and was read)."""
        out = []
        timeout = max(0.0, timeout)
        ready = False
        window = self._spin.window() if self._spin is not None else 0.0
        if window > 0.0 and timeout > 0.0:
            t0 = now = time.monotonic()
            spin_end = t0 + min(window, timeout)
            gap = 0.0  # the longest stretch between two looks: a preemption when the cores are busy
            while not ready and now < spin_end:
                ready = bool(select.select([self.sock], [], [], 0.0)[0])
                t = time.monotonic()
                gap, now = max(gap, t - now), t
            self._spin.record(ready, gap)
            timeout -= now - t0
        if not ready:
            ready = bool(select.select([self.sock], [], [], max(0.0, timeout))[0])
        if not ready:
            return out
        self.ready_at = time.monotonic()  # before the first read: no datagram of this poll was read earlier
        while True:
            got = self.receive_one()
            if got is None:
                break
            out.extend(self.decode(got[0]))
        return out

    #: When the last poll that read anything found the socket ready (monotonic s), None before.
    ready_at: float | None = None

    def count_kernel_drops(self) -> None:
        """Have :meth:`receive_one` count the datagrams the kernel dropped for a full buffer
        (Linux's SO_RXQ_OVFL: a counter on every datagram read; elsewhere nothing is counted).

        The count a datagram carries is the one when it was *queued*: behind a full buffer it
        lags (a starved reader under a flood saw 0 of 317,000 drops); ``GroundEndpoint.settle_counts``
        reads the count as it stands."""
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
            self._ovfl = True
        except OSError:
            self._ovfl = False

    _ovfl = False

    def receive_one(self) -> tuple[bytes, tuple] | None:
        """One datagram from the peer, ``(data, address)``, without waiting; None when there is
        none. Datagrams from anyone else are counted (``foreign``) and dropped unread. (The ground
        service reads this way, to rate-limit by sender before it parses.)"""
        while True:
            try:
                if self._ovfl:
                    data, anc, _, addr = self.sock.recvmsg(65535, _OVFL_SPACE)
                    for level, kind, value in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(value) >= 4:
                            self.counters.kernel_dropped = int.from_bytes(value[:4], "little")
                else:
                    data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:  # ICMP port unreachable from an earlier send: nothing to read
                continue
            self.counters.received += 1
            if self.peer is not None and addr != self.peer:
                self.counters.foreign += 1  # not our peer: dropped unread
                continue
            return data, addr

    def decode(self, data: bytes) -> list:
        """The messages of one datagram; a malformed or refused one is counted and gives none."""
        self._stale_seen = False
        msgs = self._decode_one(data)
        leftover = False
        if msgs is None:  # not one clean packet: the byte-wise parser reads it, and says why
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises several types on garbage; all mean "malformed"
                msgs = []
            leftover = len(self.mav.buf) > self.mav.buf_index
            self._reset_parser()
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        refused = [m for m in msgs if m.get_type() == "BAD_DATA" and "signature" in str(getattr(m, "reason", ""))]
        if refused:
            self.counters.unsigned += 1  # unsigned, wrongly signed or replayed: not from our peer
            self.counters.stale_signature += self._stale_seen
        elif not good or len(good) != len(msgs) or leftover:
            self.counters.malformed += 1
        if good:
            self._log(data)
        return good

    def _decode_one(self, data: bytes) -> list | None:
        """A datagram that is exactly one MAVLink 2 packet (every state and every controls),
        decoded without pymavlink's byte-by-byte parser: unsigned on a link without a key by
        :func:`decode_unsigned` (pymavlink's ``decode``, its per-message overhead cut), otherwise
        by pymavlink's own ``decode`` (its CRC, signature and payload checks); None for anything
        else, or a packet that fails a check."""
        n = len(data)
        if n < 12 or data[0] != 253 or data[2] & ~1 or n != 12 + data[1] + (13 if data[2] & 1 else 0):
            return None
        mav = self.mav
        if not data[2] and mav.signing.secret_key is None:  # unsigned, and no key to check one against
            m = decode_unsigned(data)
            if m is not None:
                return [m]
        try:
            return [mav.decode(bytearray(data))]
        except Exception:  # a failed check: the parser's path counts it (BAD_DATA and its reason)
            return None

    def setup_signing(self, key: bytes, *, link_id: int, allow_unsigned=None) -> None:
        """MAVLink 2 signing: sign every packet sent; accept only correctly signed packets, except
        message ids for which ``allow_unsigned(msg_id)`` is true. Rejected packets (unsigned,
        wrongly signed, replayed) are counted in ``counters.unsigned``."""
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key has 32 bytes, got {len(key)}")
        sg = self.mav.signing
        sg.secret_key = bytes(key)
        sg.sign_outgoing = True
        sg.link_id = link_id
        sg.timestamp = signing_now()
        sg.allow_unsigned_callback = (lambda _mav, msg_id: bool(allow_unsigned(msg_id))) if allow_unsigned else None
        # pymavlink's own check records a stream's timestamp before it verifies the signature, so
        # one forged packet with a future timestamp would make it reject the genuine stream after
        # it. Verify first, then apply the timestamp rules.
        self.mav.check_signature = self._check_signature

    def _check_signature(self, msgbuf, src_system: int, src_component: int) -> bool:
        sg = self.mav.signing
        h = hashlib.sha256()
        h.update(sg.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], src_system, src_component)
        last = sg.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay within the stream
        if abs(timestamp - signing_now()) > _WINDOW_10US:
            self._stale_seen = True
            return False  # an old log replayed (or a clock far off): outside the window
        sg.stream_timestamps[stream] = timestamp
        sg.timestamp = max(sg.timestamp, timestamp)
        return True

    def close(self) -> None:
        self.sock.close()
        if self._tlog is not None:
            if self._own_tlog:
                self._tlog.close()
            else:
                self._tlog.flush()
            self._tlog = None


class GroundEndpoint(Endpoint):
    """A ground-station link (the GCS or the API port): bound to a fixed local port every client
    can reach, it sends to the ground station's well-known address (``default_peer``: MAVProxy's
    ``udpin``, QGroundControl, MAVSDK listen there) and to every client it heard from within
    :data:`PEER_TIMEOUT_S` (a second MAVProxy by ``udpout`` to the local port, a GCS on another
    host). Each packet goes to all of them, so every client sees one unbroken sequence (MAVProxy's
    ``link`` counts no loss) and the answers to the others, which it tells apart by their target
    ids as on a radio link. At most :data:`MAX_PEERS` clients: one more is counted ``foreign`` and
    dropped until one falls silent. A client is heard once one of its datagrams held valid MAVLink
    (:meth:`heard`)."""

    #: A client silent this long (wall s; MAVLink's heartbeats are 1 Hz) is dropped.
    PEER_TIMEOUT_S = 5.0
    MAX_PEERS = 8

    def __init__(self, *, sysid: int, compid: int, bind: tuple[str, int], default_peer: tuple[str, int], tlog=None):
        super().__init__(sysid=sysid, compid=compid, bind=bind, peer=None, tlog=tlog)
        self.default_peer = default_peer
        self.peers: dict[tuple, float] = {}  # address -> when last heard (monotonic s)

    def settle_counts(self, budget_s: float = 0.1) -> None:
        """Before :meth:`close`: count the datagrams still queued (``unread_at_close``, read and
        dropped for at most ``budget_s``, so that a flood cannot hold a shutdown) and the kernel's
        drops as they stand (SO_MEMINFO, Linux >= 4.6; elsewhere the last SO_RXQ_OVFL count)."""
        end = time.monotonic() + budget_s
        while time.monotonic() < end:
            try:
                self.sock.recv(1)  # (the rest of a longer datagram is discarded with it)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error queued by an earlier send: not a datagram
                continue
            self.counters.unread_at_close += 1
        if _SO_MEMINFO is None:
            return
        try:
            info = self.sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * (_SK_MEMINFO_DROPS + 1))
        except OSError:
            return
        if len(info) >= 4 * (_SK_MEMINFO_DROPS + 1):
            drops = int.from_bytes(info[4 * _SK_MEMINFO_DROPS:4 * _SK_MEMINFO_DROPS + 4], "little")
            self.counters.kernel_dropped = max(self.counters.kernel_dropped, drops)

    def heard(self, addr: tuple, now: float, *, trusted: bool = True) -> bool:
        """``addr`` sent valid MAVLink at ``now``: a client from now on. False when refused (the
        table is full of live clients). ``trusted`` False (an unsigned packet on a link that
        requires signing): a client that gets telemetry, but not a ground station the GCS-lost
        failsafe counts as heard (:attr:`last_heard_s`), or anyone's unsigned heartbeats would
        hold off the failsafe."""
        if addr not in self.peers:
            self._expire(now)
            if len(self.peers) >= self.MAX_PEERS:
                self.counters.foreign += 1
                return False
        self.peers[addr] = now
        if trusted:
            self.last_heard_s = now
        return True

    #: When a trusted client was last heard (monotonic s), None before the first.
    last_heard_s: float | None = None

    def _expire(self, now: float) -> None:
        for a in [a for a, t in self.peers.items() if now - t > self.PEER_TIMEOUT_S]:
            del self.peers[a]

    def send(self, msg) -> None:
        self.send_bytes(self.pack(msg))

    def send_fields(self, cls, fields) -> None:
        self.send_bytes(self.pack_fields(cls, fields))

    def send_bytes(self, buf: bytes) -> None:
        """Send a packed datagram to the well-known address and every live client."""
        self._expire(time.monotonic())
        for addr in (self.default_peer, *(a for a in self.peers if a != self.default_peer)):
            try:
                self.sock.sendto(buf, addr)
                self.counters.sent += 1
            except OSError:
                pass  # nobody listens there (yet): a lost datagram, not an error
        self._log(buf)


_WINDOW_10US = int(SIGNING_WINDOW_S * 1e5)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux's value; Python's socket module lacks it
_OVFL_SPACE = socket.CMSG_SPACE(4)
# Linux's getsockopt: u32 sk_meminfo[SK_MEMINFO_VARS] (include/uapi/linux/sock_diag.h); elsewhere 55 is not it
_SO_MEMINFO = 55 if sys.platform.startswith("linux") else None
_SK_MEMINFO_DROPS = 8  # its index of sk_drops, the socket's datagrams dropped
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # MAVLink 2: magic, len, incompat, compat, seq, sys, comp, msgid (24 bit)


@functools.lru_cache(maxsize=None)
def _field_slices(cls) -> tuple:
    """``(start, length)`` of each constructor argument of ``cls`` in its unpacked payload (what
    pymavlink's ``decode`` recomputes for every field of every message it decodes)."""
    return tuple((sum(cls.lengths[:o]), cls.lengths[o]) for o in cls.orders)


@functools.lru_cache(maxsize=None)
def _arguments(cls):
    """The function from ``cls``'s unpacked payload to its constructor's arguments, as pymavlink's
    ``decode`` makes them: a scalar as unpacked, an array as a list, a char array as its string
    (unterminated). Written out once per class (``t[3], list(t[6:10]), ...``: a loop over the
    fields per message took ~2.4 us of an ODOMETRY's ~7, timeit); built from pymavlink's own
    class tables only, never from received bytes."""
    parts = []
    for j, (tip, length) in enumerate(_field_slices(cls)):
        if cls.fieldtypes[j] == "char":
            parts.append(f"t[{tip}].rstrip(b'\\x00')")
        elif length == 1:
            parts.append(f"t[{tip}]")
        else:
            parts.append(f"list(t[{tip}:{tip + length}])")
    return eval("lambda t: (" + "".join(p + ", " for p in parts) + ")")  # noqa: S307 - our own table's text


def decode_unsigned(data: bytes):
    """One unsigned MAVLink 2 packet (the whole datagram, its length checked) as the message
    pymavlink's ``MAVLink.decode`` makes of it without a signing key (the same class, fields and
    header: tests/test_link.py), or None where that would fail (an unknown message, a bad CRC:
    the caller's path then says why). Every state and every controls of the sim link come this
    way: pymavlink's took 13 us of an ODOMETRY, mostly its per-field offsets (timeit); this ~7."""
    n = len(data)
    if n < 12 or data[0] != 253:  # not a MAVLink 2 packet
        return None
    _, mlen, incompat, compat, seq, sysid, compid, lo, hi = _HEADER_V2.unpack_from(data)
    msgid = lo | (hi << 16)
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None or incompat or mlen != n - 12:
        return None
    crc = data[n - 2] | (data[n - 1] << 8)
    if mcrf4xx(bytes((cls.crc_extra,)), mcrf4xx(data[1:n - 2], 0xFFFF)) != crc:
        return None
    size = cls.unpacker.size
    payload = data[10:n - 2]
    if len(payload) < size:  # MAVLink 2 drops trailing zero bytes
        payload += bytes(size - len(payload))
    try:
        t = cls.unpacker.unpack(payload[:size])
    except struct.error:
        return None
    try:
        m = cls(*_arguments(cls)(t))
    except Exception:
        return None
    msgbuf = bytearray(data)
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:n - 2]  # (pymavlink's slice, header bytes included, kept as it is)
    m._crc = crc
    m._header = mavlink.MAVLink_header(msgid, incompat, compat, mlen, seq, sysid, compid)
    return m


@functools.lru_cache(maxsize=None)
def _wire_order(cls) -> tuple:
    """``(index in the *_encode order, is an array)`` of each field of ``cls`` in wire order
    (MAVLink sorts fields by type size; pymavlink's ``ordered_fieldnames``)."""
    return tuple((cls.fieldnames.index(f), cls.array_lengths[k] > 0) for k, f in enumerate(cls.ordered_fieldnames))


@functools.lru_cache(maxsize=None)
def _wire_values(cls):
    """The function from ``cls``'s fields in ``*_encode`` order to its payload's values in wire
    order, arrays spread (``(f[3], f[0], *f[6], ...)``): written out once per class from
    :func:`_wire_order` (the loop over the fields took ~1.5 us of every state and controls sent)."""
    parts = [f"*f[{i}]" if is_array else f"f[{i}]" for i, is_array in _wire_order(cls)]
    return eval("lambda f: (" + "".join(p + ", " for p in parts) + ")")  # noqa: S307 - our own table's text


def signing_now() -> int:
    """MAVLink 2's signing clock now: 10 us units since 2015-01-01 00:00 UTC."""
    return int(max(0.0, time.time() - SIGNING_EPOCH_S) * 1e5)


def open_tlog(path):
    """A ``.tlog`` for writing, readable by its owner only (0600: a signed link's log in another's
    hands is a replay waiting to happen, and the GCS log holds the parameters)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)  # an existing file keeps its mode through O_CREAT
    return os.fdopen(fd, "wb")


class PeerWatch:
    """Who is behind a pinned port: says when the sender changes.

    The sim link pins its peer's address, which any process can bind in the moment the peer's
    process is gone (a SIGKILL, before a restart). Unsigned, the bytes cannot prove who sent them;
    what can be seen is that another process is speaking: other system/component ids, or a
    sequence number that does not follow the last one. Every packet of an endpoint takes the next
    number (MAVLink 2), so on a link without injected faults (``strict``) any other step is a new
    sender; with loss, duplication or reordering on the link a step of up to :attr:`TOLERANCE`
    either way is the link's, a larger one, or any after :attr:`QUIET_S` of silence, a new sender
    (a restart, or another program on the port: ``--signing-key`` tells them apart). :meth:`see`
    returns the warning to say (at most one a second), or None.
    """

    QUIET_S = 0.25
    EVERY_S = 1.0
    TOLERANCE = 32

    def __init__(self, what: str, *, strict: bool = False):
        self.what = what  # "controls", "states": for the text
        self.strict = strict
        self._ident: tuple | None = None
        self._seq: int | None = None
        self._last: float | None = None
        self._said = -1e9
        self.changes = 0

    def see(self, msg, now: float) -> str | None:
        ident = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        text = None
        if self._ident is None:
            pass  # the first sender: pinned
        elif ident != self._ident:
            text = (f"{self.what} now come from system {ident[0]} component {ident[1]}, not {self._ident[0]} "
                    f"{self._ident[1]}: another process holds the peer's port")
        else:
            step = (seq - self._seq) % 256
            quiet = self._last is not None and now - self._last >= self.QUIET_S
            if step != 1 and (self.strict or quiet or self.TOLERANCE < step < 256 - self.TOLERANCE):
                gap = f" after {now - self._last:.2f} s of silence" if quiet else ""
                text = (f"{self.what}{gap} from a new process (its sequence jumped {self._seq} -> {seq}): a "
                        f"restart, or another program that took the peer's port (--signing-key tells)")
        self._ident, self._seq, self._last = ident, seq, now
        if text is None:
            return None
        self.changes += 1
        if now - self._said < self.EVERY_S:
            return None
        self._said = now
        return text


def _bind_host(peer_host: str) -> str:
    """Loopback for a peer on this host; else every interface (the peer filter, and the signing
    when keyed, keep everyone else out)."""
    return HOST if ipaddress.ip_address(peer_host).is_loopback else "0.0.0.0"


def connect(peer_port: int, *, sysid: int, compid: int, tlog=None, local_port: int | None = None,
            host: str = HOST) -> Endpoint:
    """An endpoint that sends to ``host:peer_port`` (default this host's loopback; and hears only
    its replies), from ``local_port`` when given (raises :class:`PortInUse` when it is taken)."""
    bind = (_bind_host(host), local_port) if local_port is not None else None
    return Endpoint(sysid=sysid, compid=compid, peer=(host, peer_port), bind=bind, tlog=tlog)


def listen(port: int, *, sysid: int, compid: int, tlog: str | None = None, peer_port: int | None = None,
           peer_host: str = HOST) -> Endpoint:
    """An endpoint bound to ``port`` (raises :class:`PortInUse` when it is taken) that hears
    anyone, or, given ``peer_port``, hears and answers only ``peer_host:peer_port`` (the
    autopilot's sim port hears only its SITL's :func:`sitl_port`, on this host unless told)."""
    peer = (peer_host, peer_port) if peer_port is not None else None
    return Endpoint(sysid=sysid, compid=compid, bind=(_bind_host(peer_host), port), peer=peer, tlog=tlog)
