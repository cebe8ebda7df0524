"""Telemetry to Rerun: one recording per flight, timeline ``sim_time``, a default blueprint.

Layout, per vehicle ``<id>`` (every telemetry sample is one row of each per-tick entity):

- ``floor/wall``, ``floor/obstacle`` (static circles r_max, r_min); ``floor/<id>/keepouts``,
  ``floor/<id>/inclusion`` (the flight's fences, logged when they change); ``floor/<id>/vehicle`` and
  ``floor/<id>/reference`` (pose: point and heading arrow), ``floor/<id>/plan`` (predicted
  path), ``floor/<id>/path`` (the whole path, written when the recording closes, decimated to at
  most :data:`PATH_POINTS` points);
- ``series/<id>/radius``, ``series/<id>/forces``, ``series/<id>/error``, ``series/<id>/compute_ms``,
  ``series/<id>/disturbance`` (the estimator's: radial N, tangential N, N m);
- ``data/<id>/X`` (measured), ``data/<id>/X_est`` (estimated), ``data/<id>/X_ref``,
  ``data/<id>/forces_n``, ``data/<id>/trim_n``, ``data/<id>/disturbance_n`` (the raw numbers, from
  which ``rhc-ground plot`` redraws the paper's figures), ``data/<id>/fences`` (``fences_json``:
  the telemetry's ``fences`` as JSON, at each change);
- ``events`` (text log: commands, mode changes).

Rerun's 2D view draws +y downward; the floor entities are logged with y negated so that the
view looks like the paper's figures (y up). The ``data/`` entities keep the true frame.
Rows are buffered and sent in columns (``send_columns``): ``rr.log`` per sample would cost more
than a lockstep tick.

The recorder tells the truth about what it did not record: every sample carries the autopilot's
``seq``, so a gap (samples dropped on the way, a recorder stopped by SIGSTOP or starved) is
counted and written as a warning in ``events``; so is a stall of the recorder itself, and an
autopilot restart (its ``seq`` starts again). Rows are written through to the file at every
:meth:`FlightRecorder.sync` (the recorder's loop: every 0.2 s), so a SIGKILL loses at most that.
On a disk with less than :data:`DISK_RESERVE_BYTES` free it stops recording (:class:`DiskFull`)
and finishes the file it has: compacted elsewhere and moved back when that fits, else the
streamed file itself, which every reader here reads.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rhcflight.common.vehicle import MVWT, VehicleParams

from . import console_script, rerun_env

__all__ = ["FlightRecorder", "DiskFull", "blueprint", "streaming_path", "finish_recording", "DISK_RESERVE_BYTES"]

APP_ID = "rhcflight"
#: The whole-path strip written at close keeps at most this many points per vehicle (decimated
#: evenly: a long flight's recorder must not grow with its length).
PATH_POINTS = 10_000
#: Free bytes the recorder keeps on its disk: below it, it stops (a lockstep flight streams up to
#: ~1 MB a second, so a 0.2 s flush is well inside it, and Rerun never meets a full disk mid-write).
DISK_RESERVE_BYTES = 512 * 1024
#: How long a write-through may take before it counts as a failed write, s.
SYNC_TIMEOUT_S = 5.0


class DiskFull(OSError):
    """The recording's disk is (nearly) full, or a write failed: the message names the cause."""


def streaming_path(path: Path) -> Path:
    """Where a recording of ``path`` is streamed while it runs (``flight.rrd`` -> ``flight.rrd.part``)."""
    return path.with_name(path.name + ".part")


def free_bytes(path: Path) -> int:
    """Bytes an unprivileged writer may still use on the filesystem of ``path``."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def finish_recording(part: Path, out: Path) -> None:
    """Compact a streamed recording into ``out`` with its footer (``rerun rrd optimize``).

    Also the repair step for a recorder that was killed: its ``.part`` file holds every row
    flushed before the kill (``rhc-ground repair FILE.part``).

    Raises
    ------
    RuntimeError
        When the rerun CLI fails; the ``.part`` file is then kept.
    """
    tmp = out.with_name(out.name + ".tmp")
    p = subprocess.run([console_script("rerun"), "rrd", "optimize", str(part), "-o", str(tmp)],
                       capture_output=True, text=True, timeout=600, env=rerun_env())
    if p.returncode != 0:
        raise RuntimeError(f"rerun rrd optimize {part} failed: {p.stderr.strip()[-500:]}; {part} is kept")
    os.replace(tmp, out)
    part.unlink()


def finish_recording_copy(part: Path, out: Path) -> None:
    """``rerun rrd optimize`` of ``part`` into ``out``, keeping ``part`` (RuntimeError on failure)."""
    p = subprocess.run([console_script("rerun"), "rrd", "optimize", str(part), "-o", str(out)],
                       capture_output=True, text=True, timeout=600, env=rerun_env())
    if p.returncode != 0:
        raise RuntimeError(f"rerun rrd optimize {part} failed: {p.stderr.strip()[-500:]}")


def blueprint(vehicles: list[str], params: VehicleParams = MVWT) -> rrb.Blueprint:
    """The default layout: the floor and the events on the left, five plots per vehicle on the
    right. The radius and forces plots open on the floor's and the fans' whole range (``[0,
    r_max]`` m, ``[0, f_max]`` N; zoomable): left to fit themselves, they opened at [-1, 1] in
    the web viewer in Chromium, their data off-screen (issue 29)."""
    radius_axis = rrb.ScalarAxis(range=(0.0, params.r_max), zoom_lock=False)
    forces_axis = rrb.ScalarAxis(range=(0.0, params.f_max), zoom_lock=False)
    series = []
    for v in vehicles:
        series += [rrb.TimeSeriesView(origin=f"series/{v}/radius", name=f"{v}: radius [m]", axis_y=radius_axis),
                   rrb.TimeSeriesView(origin=f"series/{v}/forces", name=f"{v}: forces [N]", axis_y=forces_axis),
                   rrb.TimeSeriesView(origin=f"series/{v}/error", name=f"{v}: |e|"),
                   rrb.TimeSeriesView(origin=f"series/{v}/compute_ms", name=f"{v}: compute [ms]"),
                   rrb.TimeSeriesView(origin=f"series/{v}/disturbance", name=f"{v}: est. disturbance [N, N m]")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial2DView(origin="floor", name="floor (y up)"),
                         rrb.TextLogView(origin="events", name="events"), row_shares=[3, 1]),
            rrb.Vertical(*series),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _circle(r: float, n: int = 256) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a)]


class FlightRecorder:
    """Buffers telemetry samples (from any thread) and writes them to an ``.rrd`` file."""

    def __init__(self, path: str, vehicles: list[str], params: VehicleParams = MVWT, *,
                 recording_id: str | None = None, extra_sinks=()):
        self.vehicles = list(vehicles)
        self.path = Path(path)
        self.part = streaming_path(self.path)
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        bp = blueprint(self.vehicles, params)
        # Streamed without the footer: Rerun keeps the footer's per-chunk index in memory until the
        # file closes (it grew ~0.2 kB per telemetry row here); close() writes it by compacting.
        self.rec.set_sinks(rr.FileSink(str(self.part), write_footer=False), *extra_sinks, default_blueprint=bp)
        self._lock = threading.Lock()
        self._rows: dict[str, list] = {v: [] for v in self.vehicles}
        self._paths: dict[str, list] = {v: [] for v in self.vehicles}
        self._stride: dict[str, int] = {v: 1 for v in self.vehicles}
        self._events: list[tuple[float, str, str]] = []
        self.counts: dict[str, int] = {v: 0 for v in self.vehicles}
        self._last_mode: dict[str, str] = {}
        self._last_circle: dict[str, dict] = {}
        self._last_fences: dict[str, dict] = {}
        self._fence_rows: list[tuple[str, float, dict]] = []  # (vehicle, t, fences) at each change
        self._last_seq: dict[str, int] = {}
        self._last_t: dict[str, float] = {}
        #: what was not recorded, per vehicle: gaps in ``seq`` and the samples they lost, restarts
        self.gaps: dict[str, dict] = {v: {"gaps": 0, "missing_rows": 0, "restarts": 0} for v in self.vehicles}
        self.stalls: list[dict] = []  # the recorder's own stalls (wall s)
        self.not_recorded = 0  # samples that came after the recording stopped (a full disk)
        self.sync_timeouts = 0
        self.stopped: str | None = None
        self.rec.log("floor/wall", rr.LineStrips2D([_circle(params.r_max)], colors=[80, 80, 80]), static=True)
        self.rec.log("floor/obstacle", rr.LineStrips2D([_circle(params.r_min)], colors=[200, 60, 60]), static=True)

    def add(self, vehicle: str, sample: dict) -> None:
        """One telemetry sample (a decoded dict); thread-safe."""
        with self._lock:
            if vehicle not in self._rows:
                return
            if self.stopped is not None:
                self.not_recorded += 1
                return
            self._check_seq(vehicle, sample)
            self._rows[vehicle].append(sample)
            mode, circle = sample["mode"], sample["circle"]
            if self._last_mode.get(vehicle) != mode:
                self._events.append((sample["t_s"], "INFO", f"{vehicle}: mode {mode}"))
                self._last_mode[vehicle] = mode
            if self._last_circle.get(vehicle) not in (None, circle):
                self._events.append((sample["t_s"], "INFO", f"{vehicle}: circle rho={circle['rho']:g} xi={circle['xi']:g}"))
            self._last_circle[vehicle] = circle
            fences = sample.get("fences")
            if fences is not None and self._last_fences.get(vehicle) != fences:
                self._fence_rows.append((vehicle, sample["t_s"], fences))
                self._last_fences[vehicle] = fences

    def _check_seq(self, vehicle: str, sample: dict) -> None:
        seq, t = int(sample.get("seq", 0)), float(sample["t_s"])
        last = self._last_seq.get(vehicle)
        if seq > 0 and last is not None:
            g = self.gaps[vehicle]
            if seq > last + 1:
                g["gaps"] += 1
                g["missing_rows"] += seq - last - 1
                self._events.append((t, "WARN", f"{vehicle}: {seq - last - 1} samples missing between t="
                                     f"{self._last_t[vehicle]:.2f} and {t:.2f} s (lost on the way, or the "
                                     f"recorder stalled)"))
            elif seq <= last:
                g["restarts"] += 1
                self._events.append((t, "WARN", f"{vehicle}: the autopilot restarted (telemetry sequence {last} -> "
                                     f"{seq})"))
        if seq > 0:
            self._last_seq[vehicle], self._last_t[vehicle] = seq, t

    def note_stall(self, wall_s: float) -> None:
        """The recorder itself was stopped or starved for ``wall_s`` (its loop saw the gap)."""
        with self._lock:
            self.stalls.append({"wall_s": round(wall_s, 3)})
            t = max(self._last_t.values(), default=0.0)
            self._events.append((t, "WARN", f"recorder stalled for {wall_s:.1f} s of wall time"))

    def check_disk(self) -> None:
        """:class:`DiskFull` when the recording's disk has less than :data:`DISK_RESERVE_BYTES` free."""
        free = free_bytes(self.part.parent)
        if free < DISK_RESERVE_BYTES:
            raise DiskFull(f"disk full: {free // 1024} kB free on {self.part.parent} (the recorder keeps "
                           f"{DISK_RESERVE_BYTES // 1024} kB)")

    def sync(self) -> None:
        """Write everything sent so far through to the file (a SIGKILL then loses nothing of it);
        :class:`DiskFull` when the write fails."""
        try:
            self.rec.flush(timeout_sec=SYNC_TIMEOUT_S)
        except RuntimeError as exc:
            free = free_bytes(self.part.parent)
            if free < DISK_RESERVE_BYTES:
                raise DiskFull(f"disk full: write to {self.part} failed ({exc}; {free // 1024} kB free)") from None
            self.sync_timeouts += 1  # a slow viewer sink, not the file: the rows go on

    def stop(self, cause: str) -> None:
        """Record nothing more: the rows not yet written and every sample that still comes are
        counted in :attr:`not_recorded`; one last event says why (written into the disk's
        reserve, with the paths)."""
        with self._lock:
            self.stopped = cause
            self.not_recorded += sum(len(r) for r in self._rows.values())
            self._rows = {v: [] for v in self.vehicles}
            t = max(self._last_t.values(), default=0.0)
            self._events.append((t, "ERROR", f"recording stopped: {cause}"))
        self.flush()
        for v, path in self._paths.items():
            if path:
                self.rec.log(f"floor/{v}/path", rr.LineStrips2D([np.array(path) * [1.0, -1.0]], colors=[30, 30, 30]),
                             static=True)
        try:
            self.rec.flush(timeout_sec=SYNC_TIMEOUT_S)
        except RuntimeError:
            pass  # the disk is full indeed: the file ends at its last write-through

    def flush(self) -> None:
        """Send the buffered rows as columns."""
        with self._lock:
            batches = {v: rows for v, rows in self._rows.items() if rows}
            self._rows = {v: [] for v in self.vehicles}
            events, self._events = self._events, []
            fence_rows, self._fence_rows = self._fence_rows, []
        rec = self.rec
        for v, t, fences in fence_rows:
            self._log_fences(v, t, fences)
        for v, rows in batches.items():
            n = len(rows)
            t = np.array([s["t_s"] for s in rows])
            idx = [rr.TimeColumn("sim_time", duration=t)]
            X = np.array([s["X"] for s in rows])
            Xr = np.array([s["X_ref"] for s in rows])
            Z = np.array([s["Z"] for s in rows])
            Zr = np.array([s["Z_ref"] for s in rows])
            F = np.array([s["forces_n"] for s in rows])
            T = np.array([s["trim_n"] for s in rows])
            Xe = np.array([s["X_est"] for s in rows])
            D = np.array([s["disturbance_n"] for s in rows])
            E = Z - Zr
            E[:, 1:3] = np.mod(E[:, 1:3] + np.pi, 2 * np.pi) - np.pi
            flip = np.array([1.0, -1.0])  # y up on screen
            heading = 0.25 * np.c_[np.cos(X[:, 2]), np.sin(X[:, 2])] * flip
            ones = [1] * n
            rec.send_columns(f"floor/{v}/vehicle", idx, [
                *rr.Points2D.columns(positions=X[:, :2] * flip, radii=[0.06] * n, colors=[[30, 30, 30]] * n).partition(ones),
            ])
            rec.send_columns(f"floor/{v}/heading", idx,
                             rr.Arrows2D.columns(origins=X[:, :2] * flip, vectors=heading).partition(ones))
            rec.send_columns(f"floor/{v}/reference", idx, [
                *rr.Points2D.columns(positions=Xr[:, :2] * flip, radii=[0.05] * n, colors=[[40, 110, 220]] * n).partition(ones),
            ])
            strips = [np.asarray(s["plan_xy"], dtype=float).reshape(-1, 2) * flip for s in rows]
            rec.send_columns(f"floor/{v}/plan", idx, rr.LineStrips2D.columns(strips=strips).partition(ones))
            rec.send_columns(f"series/{v}/radius", idx, rr.Scalars.columns(scalars=Z[:, 0]))
            rec.send_columns(f"series/{v}/forces", idx, rr.Scalars.columns(scalars=F))
            rec.send_columns(f"series/{v}/error", idx, rr.Scalars.columns(scalars=np.linalg.norm(E, axis=1)))
            rec.send_columns(f"series/{v}/compute_ms", idx,
                             rr.Scalars.columns(scalars=np.array([s["compute_ms"] for s in rows])))
            rec.send_columns(f"series/{v}/disturbance", idx, rr.Scalars.columns(scalars=D))
            for name, arr in (("X", X), ("X_est", Xe), ("X_ref", Xr), ("forces_n", F), ("trim_n", T),
                              ("disturbance_n", D)):
                rec.send_columns(f"data/{v}/{name}", idx, rr.Scalars.columns(scalars=arr))
            # every stride-th row of the path, the stride doubling past PATH_POINTS: bounded memory
            stride = self._stride[v]
            keep = (self.counts[v] + np.arange(n)) % stride == 0
            self._paths[v].extend(X[keep, :2].tolist())
            if len(self._paths[v]) > PATH_POINTS:
                self._paths[v] = self._paths[v][::2]
                self._stride[v] = 2 * stride
            self.counts[v] += n
        if events:
            t = np.array([e[0] for e in events])
            rec.send_columns("events", [rr.TimeColumn("sim_time", duration=t)],
                             rr.TextLog.columns(text=[e[2] for e in events], level=[e[1] for e in events]))

    def _log_fences(self, v: str, t: float, fences: dict) -> None:
        """The fences from ``t`` on: drawn on the floor (y up, as the floor view), and as data."""
        self.rec.set_time("sim_time", duration=t)
        flip = np.array([1.0, -1.0])
        keep = [_circle(r, 96) * flip + [x, -y] for x, y, r in fences.get("keepouts") or ()]
        self.rec.log(f"floor/{v}/keepouts", rr.LineStrips2D(keep, colors=[230, 120, 20]))
        inc = fences.get("inclusion")
        self.rec.log(f"floor/{v}/inclusion", rr.LineStrips2D(
            [_circle(inc[2], 192) * flip + [inc[0], -inc[1]]] if inc else [], colors=[40, 160, 60]))
        self.rec.log(f"data/{v}/fences", rr.AnyValues(fences_json=json.dumps(fences)))

    def close(self) -> None:
        """Finish the recording into :attr:`path`. After a :class:`DiskFull` the file is finished
        with what it holds (see the module docstring)."""
        if self.stopped is None:
            self.flush()
            for v, path in self._paths.items():
                if path:
                    self.rec.log(f"floor/{v}/path", rr.LineStrips2D([np.array(path) * [1.0, -1.0]],
                                                                      colors=[30, 30, 30]), static=True)
            self.rec.flush()
            self.rec.disconnect()
            finish_recording(self.part, self.path)
            return
        # a full disk: the streamed file is whole up to its last write-through; compact it where
        # there is room and move it back if that fits, else keep it as it is (readable, no footer).
        # (A sink that met the full disk may never finish disconnecting: it is not waited for long.)
        t = threading.Thread(target=self.rec.disconnect, daemon=True)
        t.start()
        t.join(SYNC_TIMEOUT_S)
        with tempfile.TemporaryDirectory(prefix="rhc-rec-") as tmp:
            compact = Path(tmp) / self.path.name
            try:
                finish_recording_copy(self.part, compact)
                room = free_bytes(self.part.parent) + self.part.stat().st_size
                if compact.stat().st_size < room:
                    self.part.unlink()
                    shutil.move(str(compact), str(self.path))
                    return
            except (RuntimeError, OSError):
                pass
        os.replace(self.part, self.path)
