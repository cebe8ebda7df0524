"""Floods for the isolation tests: an attacker's socket on the GCS peer's port, and a Zenoh session
querying as fast as it may. Each runs on a thread of the test process until told to stop and
counts what it sent and what came back (bytes), so that a test can bound the amplification."""

from __future__ import annotations

import random
import socket
import threading
import time

from rhcflight.common import link
from rhcflight.common.link import mavlink


def gcs_packets(sysid: int, *, kinds=("mixed",), seed: int = 3) -> list[bytes]:
    """Datagrams a careless or hostile ground-station script sends: heartbeats, parameter list and
    read requests, message requests, out-of-range PARAM_SETs, unknown names with escape codes,
    NaN arm commands and random bytes (``kinds=("list",)``: PARAM_REQUEST_LIST only)."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    rng = random.Random(seed)
    out = []
    if "list" in kinds:
        return [mav.param_request_list_encode(sysid, 1).pack(mav) for _ in range(8)]
    for k in range(400):
        c = k % 8
        if c == 0:
            m = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        elif c == 1:
            m = mav.param_request_list_encode(sysid, 1)
        elif c == 2:
            m = mav.param_request_read_encode(sysid, 1, b"CIRC_RADIUS", -1)
        elif c == 3:
            m = mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        elif c == 4:
            m = mav.param_set_encode(sysid, 1, rng.choice([b"Q_BETA", b"Q_THDOT", b"CIRC_PHASE", b"R_FS"]),
                                     rng.choice([3.4e38, 1e18, -3.4e38, float("nan")]), mavlink.MAV_PARAM_TYPE_REAL32)
        elif c == 5:
            m = mav.param_set_encode(sysid, 1, b"\x1b[31mEVIL\nX", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
        elif c == 6:
            m = mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, float("nan"),
                                        0, 0, 0, 0, 0, 0)
        else:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 60))))
            continue
        out.append(m.pack(mav))
    return out


class UdpFlood:
    """``rate`` datagrams a second from ``bind`` (a port of the attacker's: the GCS peer's) to the
    autopilot's GCS link, in bursts every 5 ms; counts the bytes sent and received."""

    def __init__(self, bind_port: int, packets: list[bytes], rate: float):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind((link.HOST, bind_port))
        self.sock.setblocking(False)
        self.packets, self.rate = packets, rate
        self.target = None  # learnt from the autopilot's first datagram (its ephemeral port)
        self.sent = self.sent_bytes = self.received = self.received_bytes = 0
        self.received_types: dict[int, int] = {}
        self._stop = threading.Event()
        self._go = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def start(self) -> None:
        self._go.set()

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self.target = self.target or addr
            self.received += 1
            self.received_bytes += len(data)
            if len(data) > 9 and data[0] == 253:
                mid = data[7] | data[8] << 8 | data[9] << 16
                self.received_types[mid] = self.received_types.get(mid, 0) + 1

    def _run(self) -> None:
        k = 0
        next_t = None
        while not self._stop.is_set():
            self._drain()
            if not self._go.is_set() or self.target is None:
                time.sleep(0.005)
                continue
            now = time.monotonic()
            next_t = next_t or now
            n = int(self.rate * 0.005)
            for _ in range(n):
                p = self.packets[k % len(self.packets)]
                k += 1
                try:
                    self.sock.sendto(p, self.target)
                    self.sent += 1
                    self.sent_bytes += len(p)
                except OSError:
                    pass
            next_t += 0.005
            time.sleep(max(0.0, next_t - time.monotonic()))

    def stop(self) -> None:
        """Stop sending and read what came back (once: a second call does nothing)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(10)
        self._drain()
        self.sock.close()


class ZenohFlood:
    """Zenoh queries at ``rate`` a second from a session of our own on the vehicle's port: reads,
    wildcard reads, bad and wildcard commands. Counts the queries and the replies."""

    def __init__(self, vid: int, rate: float, selectors: list[tuple[str, bytes]] | None = None, config_file=None):
        from rhcflight.autopilot.bus import default_endpoint
        from rhcflight.ground.station import GroundStation

        self.gs = GroundStation([default_endpoint(vid)], config_file=config_file)
        v = str(vid)
        self.selectors = selectors or [(f"rhc/{v}/status", b""), ("rhc/**", b""), (f"rhc/{v}/cmd/circle", b"{\"rho\": 9}"),
                                       ("rhc/*/cmd/*", b""), (f"rhc/{v}/cmd/disarm?now=1", b""),
                                       (f"rhc/{v}/params", b"")]
        self.rate = rate
        self.sent = self.ok = self.err = 0
        self.ok_keys: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        import collections

        pending = collections.deque()
        k = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            for _ in range(max(1, int(self.rate * 0.01))):
                key, payload = self.selectors[k % len(self.selectors)]
                k += 1
                try:
                    pending.append(self.gs.session.get(key, payload=payload, timeout=1.0))
                    self.sent += 1
                except Exception:
                    pass
            while len(pending) > 2000:
                self._collect(pending.popleft())
            next_t += 0.01
            time.sleep(max(0.0, next_t - time.monotonic()))
        for h in pending:
            self._collect(h)

    def _collect(self, handler) -> None:
        for r in handler:
            if r.ok is not None:
                self.ok += 1
                key = str(r.ok.key_expr)
                self.ok_keys[key] = self.ok_keys.get(key, 0) + 1
            else:
                self.err += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(30)
        self.gs.close()
