"""The sim link's fast paths against pymavlink itself: the framing of ``Endpoint.pack_fields`` and
the one-packet decode of ``Endpoint.poll`` (real UDP sockets on 127.0.0.1)."""

import sys
import time

import numpy as np
import pytest

from rhcflight.common import link
from rhcflight.common.link import mavlink

KEY = bytes(range(32))
ODOMETRY, CONTROLS = link.ODOMETRY, link.ACTUATOR_CONTROLS


def _pair(signed: bool):
    rx = link.Endpoint(sysid=1, compid=1, bind=(link.HOST, 0))
    tx = link.Endpoint(sysid=7, compid=191, peer=rx.sock.getsockname(), bind=(link.HOST, 0))
    if signed:
        tx.setup_signing(KEY, link_id=1)
        rx.setup_signing(KEY, link_id=0)
    return tx, rx


def _poll(ep, n: int, timeout: float = 2.0) -> list:
    out, end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        out += ep.poll(0.05)
    return out


@pytest.mark.parametrize("signed", [False, True])
def test_pack_fields_frames_the_bytes_pymavlink_frames(signed):
    tx, rx = _pair(signed)
    rng = np.random.default_rng(11)
    try:
        for k in range(200):
            X = rng.uniform(-3.0, 3.0, 6)
            if k % 7 == 0:
                X[3:] = 0.0  # zero fields inside the payload
            # disarmed (mode 0) with zero forces: the controls' payload ends in zero bytes, which
            # MAVLink 2 drops
            forces = rng.uniform(0.0, 4.0, 2) if k % 5 else np.zeros(2)
            cases = [(ODOMETRY, link.odometry_fields(k * 20_000, X), tx.mav.odometry_encode),
                     (CONTROLS, link.actuator_fields(k * 20_000, forces, 4.0, k % 2 == 0, k % 3 == 0),
                      tx.mav.hil_actuator_controls_encode)]
            for cls, fields, encode in cases:
                if signed:
                    tx.mav.signing.timestamp += 10**9  # ahead of the clock: both take this one
                state = tx.mav.seq, tx.mav.signing.timestamp
                ref = tx.pack(encode(*fields))
                tx.mav.seq, tx.mav.signing.timestamp = state
                assert tx.pack_fields(cls, fields) == ref
                assert tx.mav.seq == (state[0] + 1) % 256
        # and any other message the same way
        hb = (mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        state = tx.mav.seq, tx.mav.signing.timestamp
        ref = tx.pack(tx.mav.heartbeat_encode(*hb))
        tx.mav.seq, tx.mav.signing.timestamp = state
        assert tx.pack_fields(mavlink.MAVLink_heartbeat_message, hb) == ref
    finally:
        tx.close()
        rx.close()


@pytest.mark.parametrize("signed", [False, True])
def test_one_packet_datagrams_decode_as_the_parser_does_and_bad_ones_are_still_counted(signed):
    tx, rx = _pair(signed)
    try:
        X = np.array([0.5, -1.5, 0.3, 0.1, -0.2, 0.05])
        tx.send_fields(ODOMETRY, link.odometry_fields(40_000, X))
        tx.send(link.actuator_msg(tx.mav, 40_000, (1.0, 2.0), 4.0, True, True))
        got = _poll(rx, 2)
        ref = mavlink.MAVLink(None)
        assert [m.get_type() for m in got] == ["ODOMETRY", "HIL_ACTUATOR_CONTROLS"]
        assert link.state_from_odometry(got[0]) == pytest.approx(X, abs=1e-6)  # float32 on the wire
        forces, armed = link.forces_from_actuator(got[1], 4.0)
        assert armed and forces == pytest.approx([1.0, 2.0], abs=1e-6)
        assert got[0].get_srcSystem() == 7 and got[0].get_srcComponent() == 191
        # the same message pymavlink's byte-wise parser makes of the same bytes
        buf = tx.pack_fields(ODOMETRY, link.odometry_fields(60_000, X))
        if signed:
            ref.signing.secret_key = KEY
        parsed = ref.parse_buffer(buf)[0]
        tx.send_bytes(buf)
        fast = _poll(rx, 1)[0]
        assert repr(fast.to_dict()) == repr(parsed.to_dict())  # repr: the covariances start with NaN
        # two packets in one datagram: the parser's path, both read
        two = tx.pack_fields(CONTROLS, link.actuator_fields(80_000, (1.0, 1.0), 4.0, True, True)) \
            + tx.pack_fields(CONTROLS, link.actuator_fields(100_000, (1.0, 1.0), 4.0, True, True))
        tx.send_bytes(two)
        assert [m.time_usec for m in _poll(rx, 2)] == [80_000, 100_000]
        before = rx.counters.as_dict()
        bad = bytearray(tx.pack_fields(ODOMETRY, link.odometry_fields(120_000, X)))
        bad[20] ^= 0xFF  # a payload byte: the CRC fails
        tx.send_bytes(bytes(bad))
        assert _poll(rx, 1, timeout=0.3) == []
        after = rx.counters.as_dict()
        if signed:  # the signature covers the payload too: pymavlink checks the CRC first
            assert after["malformed"] + after["unsigned"] == before["malformed"] + before["unsigned"] + 1
        else:
            assert after["malformed"] == before["malformed"] + 1
        if signed:  # a packet signed with another key: refused, counted as unsigned
            forger = link.Endpoint(sysid=7, compid=191, peer=rx.sock.getsockname(), bind=(link.HOST, 0))
            forger.setup_signing(bytes(32), link_id=1)
            forger.send_fields(ODOMETRY, link.odometry_fields(140_000, X))
            assert _poll(rx, 1, timeout=0.3) == []
            assert rx.counters.unsigned == after["unsigned"] + 1
            forger.close()
    finally:
        tx.close()
        rx.close()


def test_the_unsigned_fast_decode_makes_the_message_pymavlink_makes():
    """The sim link's own decode of an unsigned packet (issue 31) against pymavlink's ``decode``
    of the same bytes: the class, every field, the header, the buffers; a bad CRC or an unknown
    message gives None (pymavlink's path then counts it)."""
    from rhcflight.common.transport import decode_unsigned

    tx = link.Endpoint(sysid=7, compid=191, bind=(link.HOST, 0))
    try:
        X = np.array([0.5, -1.5, 0.3, 0.1, -0.2, 0.05])
        m = tx.mav
        bufs = [tx.pack_fields(ODOMETRY, link.odometry_fields(40_000, X)),
                tx.pack_fields(CONTROLS, link.actuator_fields(60_000, (1.0, 0.0), 4.0, True, True)),
                tx.pack_fields(CONTROLS, link.actuator_fields(0, (0.0, 0.0), 4.0, False, False)),  # trailing zeros
                tx.pack(m.heartbeat_encode(2, 3, 1, 4, 5)),
                tx.pack(m.statustext_encode(6, b"sitl up: lockstep")),  # a char array
                tx.pack(m.param_value_encode(b"RHC_TICK", 0.02, 9, 40, 3)),
                tx.pack(m.command_long_encode(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0))]
        ref = mavlink.MAVLink(None)
        for buf in bufs:
            want, got = ref.decode(bytearray(buf)), decode_unsigned(buf)
            assert type(got) is type(want)
            assert repr(got.to_dict()) == repr(want.to_dict())  # repr: ODOMETRY's covariances start with NaN
            assert vars(got.get_header()) == vars(want.get_header())
            assert [got.get_msgbuf(), got.get_payload(), got.get_crc(), got.get_signed()] \
                == [want.get_msgbuf(), want.get_payload(), want.get_crc(), want.get_signed()]
        bad = bytearray(bufs[0])
        bad[20] ^= 0xFF
        assert decode_unsigned(bytes(bad)) is None
        unknown = bytearray(bufs[3])
        unknown[7:10] = (0xFF, 0xFF, 0xFF)  # no such message id
        assert decode_unsigned(bytes(unknown)) is None
        assert decode_unsigned(bufs[0][:11]) is None and decode_unsigned(b"\xfe" + bufs[0][1:]) is None  # short; v1
    finally:
        tx.close()


def test_no_two_ports_of_any_two_instances_meet():
    """Sim, SITL, GCS, API and Zenoh ports of instances 0-99 (and the router's): all distinct, so a
    client on one port never hears two vehicles (14540 + i was instance i - 10's GCS port)."""
    from rhcflight.autopilot.bus import ROUTER_PORT, ZENOH_PORT_BASE

    ports = [ROUTER_PORT]
    for i in range(100):
        ports += [link.sim_port(i), link.sitl_port(i), link.gcs_port(i), link.api_port(i), ZENOH_PORT_BASE + i,
                  link.gcs_local_port(i), link.api_local_port(i)]
    assert len(ports) == len(set(ports)) == 701
    assert [link.api_port(i) for i in (0, 9, 10, 99)] == [14540, 14549, 14660, 14749]  # PX4's for the first ten


def test_a_ground_link_answers_every_client_heard_and_drops_a_silent_one():
    """GroundEndpoint on real loopback sockets: the well-known address always gets the packets;
    a client that sent valid MAVLink gets them too, with the same sequence numbers; one silent
    past PEER_TIMEOUT_S no longer does; past MAX_PEERS a new one is refused (counted foreign)."""
    import socket

    socks = []
    for _ in range(3):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
        socks.append(s)
    home, c1, c2 = socks
    ep = link.GroundEndpoint(sysid=7, compid=1, bind=("127.0.0.1", 0), default_peer=home.getsockname())
    ep.PEER_TIMEOUT_S, ep.MAX_PEERS = 0.3, 2
    try:
        port = ep.sock.getsockname()
        c1.sendto(_msg(255, 190).pack(link.mavlink.MAVLink(None)), port)
        t = time.monotonic() + 2
        while (got := ep.receive_one()) is None and time.monotonic() < t:
            time.sleep(0.01)
        data, addr = got
        assert ep.decode(data) and ep.heard(addr, time.monotonic()) and addr == c1.getsockname()
        ep.send(ep.mav.heartbeat_encode(0, 0, 0, 0, 0))
        a, b = home.recv(512), c1.recv(512)
        assert a == b and a[4] == 0  # the same packet, sequence 0, to both
        assert ep.heard(("127.0.0.1", 9), time.monotonic()) and not ep.heard(("127.0.0.1", 10), time.monotonic())
        assert ep.counters.foreign == 1
        time.sleep(0.4)  # both clients fall silent: dropped; a new one takes a place
        assert ep.heard(c2.getsockname(), time.monotonic())
        ep.send(ep.mav.heartbeat_encode(0, 0, 0, 0, 0))
        assert home.recv(512)[4] == 1 and c2.recv(512)[4] == 1
        c1.settimeout(0.2)
        with pytest.raises(socket.timeout):
            c1.recv(512)
    finally:
        ep.close()
        for s in socks:
            s.close()


def _msg(sysid=1, compid=1, seq=0):
    m = link.mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3)
    m._header = link.mavlink.MAVLink_header(m.id, seq=seq, srcSystem=sysid, srcComponent=compid)
    return m


def test_a_peer_watch_tells_a_new_process_from_a_lossy_link():
    strict = link.PeerWatch("controls", strict=True)
    assert strict.see(_msg(seq=10), 0.0) is None  # the first sender: pinned
    assert strict.see(_msg(seq=11), 0.02) is None
    assert "sequence jumped 11 -> 0" in strict.see(_msg(seq=0), 0.04)  # a new process, at once
    assert strict.see(_msg(seq=1), 0.06) is None
    assert "component 9" in strict.see(_msg(compid=9, seq=2), 1.2)  # other ids: another process
    lossy = link.PeerWatch("states")  # loss, duplicates, reordering on the link: tolerated ...
    for t, seq in ((0.0, 5), (0.02, 9), (0.04, 9), (0.06, 7), (0.08, 10)):
        assert lossy.see(_msg(seq=seq), t) is None
    assert "sequence jumped 10 -> 140" in lossy.see(_msg(seq=140), 0.1)  # ... a far jump is not
    assert lossy.see(_msg(seq=141), 0.12) is None
    assert lossy.see(_msg(seq=142), 5.0) is None  # a pause that goes on counting (SIGSTOP): the same one
    assert "after 1.00 s of silence" in lossy.see(_msg(seq=0), 6.0)  # silence, then a restart
    assert lossy.changes == 2


def test_a_signed_packet_outside_the_window_of_the_receivers_clock_is_refused():
    key = bytes(range(32))
    rx = link.listen(0, sysid=1, compid=link.AUTOPILOT_COMPID)
    tx = link.connect(rx.sock.getsockname()[1], sysid=1, compid=link.SITL_COMPID)
    try:
        rx.setup_signing(key, link_id=0)
        tx.setup_signing(key, link_id=1)
        fresh = tx.pack(link.odometry_msg(tx.mav, 0, [2.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
        assert [m.get_type() for m in rx.decode(fresh)] == ["ODOMETRY"]
        tx.mav.signing.timestamp = link.signing_now() + int((link.SIGNING_WINDOW_S + 1) * 1e5)  # ahead of the clock
        ahead = tx.pack(link.odometry_msg(tx.mav, 20_000, [2.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
        assert rx.decode(ahead) == [] and rx.counters.stale_signature == 1 and rx.counters.unsigned == 1
    finally:
        tx.close()
        rx.close()


@pytest.mark.skipif(sys.platform != "linux", reason="SO_MEMINFO and SO_RXQ_OVFL are Linux's")
def test_a_flood_behind_a_full_buffer_is_counted_whole_when_the_link_settles():
    """2,000 datagrams into a 4 KiB buffer, 5 of them read: what the read datagrams report of the
    kernel's drops lags (each carries the count when it was queued); once settled, every datagram
    sent is read, counted dropped by the kernel or counted still queued: the sum is exact."""
    import socket

    ep = link.GroundEndpoint(sysid=7, compid=1, bind=("127.0.0.1", 0), default_peer=("127.0.0.1", 9))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ep.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        ep.count_kernel_drops()
        for _ in range(2000):
            tx.sendto(b"\xfd" + bytes(30), ep.sock.getsockname())
        for _ in range(5):
            assert ep.receive_one() is not None
        c = ep.counters
        lagging = c.kernel_dropped
        ep.settle_counts()
        assert c.kernel_dropped > lagging and c.unread_at_close > 0
        assert c.received + c.kernel_dropped + c.unread_at_close == 2000, c
        assert ep.receive_one() is None  # settled: nothing left queued
    finally:
        ep.close()
        tx.close()
