"""Fleet alignment over Zenoh: N SITL + autopilot pairs in lockstep, one recording."""

import json

from rhcflight.ground.playback import entity_rows

from .conftest import run_script


def test_three_vehicles_align_and_survive_losing_one(tmp_path):
    out = tmp_path / "fleet.rrd"
    p = run_script("rhc-ground", "fleet", "--n", "3", "--graph", "ring", "--duration", "75", "--kill", "2@45",
                   "--out", str(out), "--json", timeout=600)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["kept_constraints"]
    spread = dict((t, v) for t, v in s["phase_spread"])
    assert spread[0.0] > 2.0  # they start 2.4 rad apart
    assert min(v for t, v in spread.items() if t < 45) < 0.05  # all three lined up before the kill
    assert s["phase_spread_final"] < 0.05  # and the two left stay lined up
    assert any("neighbour 2 gone: dropped from the alignment" in e for e in s["events"])
    assert set(s["vehicles"]) == {"0", "1"}
    for v in s["vehicles"].values():
        assert v["radius_violation_m"] <= 1e-3 and v["force_violation_n"] <= 1e-6 and v["qp_failures"] == 0
    rows = entity_rows(out)
    assert rows["/data/0/X"] == rows["/data/1/X"] == 3750
    assert 0 < rows["/data/2/X"] < 3750


def test_two_vehicles_align_through_a_router(tmp_path):
    p = run_script("rhc-ground", "fleet", "--n", "2", "--duration", "60", "--router", "--out",
                   str(tmp_path / "f.rrd"), "--json", timeout=600)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["zenoh"] == "router" and s["kept_constraints"]
    assert s["phase_spread_final"] < 0.05


def _read_phases(slot) -> None:
    """The forked reader: exits 0 only if every read was one whole write, in order, to the last."""
    import sys

    last, reads = 0, 0
    while True:
        got = slot.read()
        if got is not None:
            seq, beta0, t = got
            if t != 2.0 * beta0 or seq < last:
                sys.exit(1)
            last, reads = seq, reads + 1
            if beta0 == 199_999.0:
                sys.exit(0 if reads > 10 else 2)


def test_the_phase_slot_gives_the_reader_whole_phases_across_the_fork():
    """The fleet phase's shared memory (autopilot/service.py ``PhaseSlot``), written 200,000 times
    by this process while a forked reader reads it: every read is one whole write (``t = 2 beta0``
    for each one written), in order, and the reader sees the last write."""
    import multiprocessing

    from rhcflight.autopilot.service import PhaseSlot

    slot = PhaseSlot()
    assert slot.read() is None  # nothing written yet
    reader = multiprocessing.get_context("fork").Process(target=_read_phases, args=(slot,))
    reader.start()
    try:
        for k in range(200_000):
            slot.write(float(k), 2.0 * k)
        reader.join(60)
        assert reader.exitcode == 0, reader.exitcode
    finally:
        if reader.is_alive():
            reader.kill()
            reader.join()
    assert slot.read()[1:] == (199_999.0, 399_998.0)
