"""The recorder tells the truth: what it did not record is counted and said, in its summary and as
events in the recording; a SIGKILL loses at most half a second of rows; a full disk stops it
cleanly with a readable file and exit 1 naming the cause."""

import os
import signal
import subprocess
import threading
import time

import pytest

from rhcflight.autopilot.telemetry import decode
from rhcflight.ground.playback import read_rows
from rhcflight.ground.station import GroundStation

from ..conftest import BIN, finish_pair, last_json, wait_until


def _events(path) -> list[str]:
    """The text of every row of the recording's ``events`` log."""
    from rerun.chunk import RrdReader

    out = []
    for ch in RrdReader(str(path)).stream().to_chunks():
        if ch.entity_path != "/events":
            continue
        rb = ch.to_record_batch()
        for name in rb.schema.names:
            if name.endswith(":text"):
                out += [v[0] if isinstance(v, list) else v for v in rb.column(rb.schema.names.index(name)).to_pylist()]
    return out


class _Watch:
    """The test's own subscription to the vehicle's telemetry: the latest t_s and seq."""

    def __init__(self, vid: str):
        self.gs = GroundStation(vehicles=[vid])
        self.t, self.seq, self.lock = -1.0, 0, threading.Lock()
        self.sub = self.gs.subscribe(vid, self._on)

    def _on(self, _v, payload):
        s = decode(payload)
        with self.lock:
            self.t, self.seq = max(self.t, s["t_s"]), max(self.seq, s["seq"])

    def close(self):
        self.sub.undeclare()
        self.gs.close()


def _realtime_stack(procs, tmp_path, vid, duration, out="f.rrd"):
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid, "--json")
    ap.wait_for("autopilot up", timeout=60)
    rec = procs.start("rhc-ground", "record", "--out", str(tmp_path / out), "--vehicle", vid)
    rec.wait_for(f"vehicle {vid} seen", timeout=30)
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", str(duration),
                       "--instance", vid, "--json")
    sitl.wait_for("real time starts", timeout=60)
    return ap, rec, sitl


def test_a_sigkill_loses_at_most_half_a_second_of_rows(procs, tmp_path, new_instance):
    vid = str(new_instance())
    w = _Watch(vid)
    try:
        ap, rec, sitl = _realtime_stack(procs, tmp_path, vid, 12)
        time.sleep(5.0)  # the condition: 5 s recorded, then the kill
        with w.lock:
            t_kill = w.t  # the newest sample out when the recorder dies
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        w.close()
    rp = subprocess.run([str(BIN / "rhc-ground"), "repair", str(tmp_path / "f.rrd.part")], capture_output=True,
                        text=True, timeout=120)
    assert rp.returncode == 0, rp.stderr
    t, _ = read_rows(tmp_path / "f.rrd", f"/data/{vid}/X")
    print(f"\nreliability[recorder sigkill]: t_kill={t_kill} last_row={t[-1]} lost_s={t_kill - t[-1]:.3f}")
    assert t_kill > 4.0 and t[-1] >= t_kill - 0.5, (t[-1], t_kill)  # written through every 0.2 s
    finish_pair(procs, ap, sitl)


def test_a_stopped_recorder_counts_and_says_every_sample_it_missed(procs, tmp_path, new_instance):
    """SIGSTOP for 8 s in a real-time flight: the recorder says it stalled, and every sample the
    autopilot published is either in the recording or counted missing in a gap it says."""
    vid = str(new_instance())
    w = _Watch(vid)
    try:
        ap, rec, sitl = _realtime_stack(procs, tmp_path, vid, 16)
        time.sleep(3.0)  # the condition: 3 s recorded, then a stop of 8 s
        os.kill(rec.pid, signal.SIGSTOP)
        time.sleep(8.0)
        os.kill(rec.pid, signal.SIGCONT)
        plant, track = finish_pair(procs, ap, sitl)
        published = track["ground_service"]["telemetry_published"]
        wait_until(lambda: w.seq == published, 10, "every sample at the test's own subscriber")
        last_seq = w.seq
    finally:
        w.close()
    rc, out, err = procs.finish(rec) if rec.poll() is not None else rec.stop()
    assert rc == 0, err
    s = last_json(out)
    assert len(s["stalls"]) == 1 and 7.0 <= s["stalls"][0]["wall_s"] <= 10.0, s["stalls"]
    g = s["gaps"][vid]
    print(f"\nreliability[recorder sigstop]: stalls={s['stalls']} gaps={g} rows={s['rows'][vid]} published={last_seq}")
    assert s["rows"][vid] + g["missing_rows"] == last_seq, (s, last_seq)  # nothing lost silently
    events = _events(tmp_path / "f.rrd")
    assert any("recorder stalled for" in e for e in events), events
    if g["missing_rows"]:
        assert g["gaps"] >= 1 and any("samples missing between" in e for e in events), events


def _can_mount() -> bool:
    return os.geteuid() == 0 and os.path.exists("/bin/mount")


@pytest.mark.skipif(not _can_mount(), reason="needs root to mount a 1.25 MB tmpfs (CI runs as root)")
def test_a_full_disk_stops_the_recorder_with_a_readable_file_and_the_cause(procs, tmp_path, new_instance):
    vid = str(new_instance())
    disk = tmp_path / "small"
    disk.mkdir()
    # 1.25 MB, of which the recorder keeps 512 kB free: full near half the flight (2 MB
    # filled at ~2,955 of 3,000 rows, and a fast flight's larger write-through chunks fit whole)
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1280k", "tmpfs", str(disk)], check=True)
    try:
        ap = procs.start("rhc-autopilot", "--scenario", "example2", "--instance", vid, "--json", "--duration", "60")
        ap.wait_for("autopilot up")
        rec = procs.start("rhc-ground", "record", "--out", str(disk / "f.rrd"), "--vehicle", vid)
        rec.wait_for(f"vehicle {vid} seen", timeout=30)
        sitl = procs.start("rhc-sitl", "--scenario", "example2", "--instance", vid, "--json", "--duration", "60")
        rc_s, _, err_s = procs.finish(sitl, timeout=300)
        assert rc_s == 0, err_s
        procs.finish(ap)
        rec.wait_for("disk full", timeout=60)
        rc, out, err = rec.stop()
        assert rc == 1 and "disk full" in err and "recording stopped" in err, err
        s = last_json(out)
        assert s["stopped"].startswith("disk full") and s["not_recorded"] > 0
        assert (disk / "f.rrd").is_file() and not (disk / "f.rrd.part").exists()
        t, _ = read_rows(disk / "f.rrd", f"/data/{vid}/X")  # readable: the rows up to the stop
        assert len(t) == s["rows"][vid] > 500 and t[-1] < 60.0
        print(f"\nreliability[recorder full disk]: rows={len(t)} not_recorded={s['not_recorded']} last_t={t[-1]} "
              f"stopped={s['stopped']!r}")
        assert len(t) + s["not_recorded"] == 3000  # every tick's sample recorded or counted
        assert any(e.startswith("recording stopped: disk full") for e in _events(disk / "f.rrd"))
        verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(disk / "f.rrd")], capture_output=True,
                                text=True, timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"})
        assert verify.returncode == 0, verify.stderr  # compacted elsewhere and moved back: a whole file
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)  # lazy: detached even if a child holds a file
