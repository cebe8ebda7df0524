"""Reading a flight back from its ``.rrd`` (``rerun.chunk.RrdReader``): rows, blueprint, figures."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from rhcflight.common.vehicle import MVWT

from .figures import FlightTrace

__all__ = ["read_rows", "read_fences", "entity_rows", "blueprint_entities", "trace_from_recording", "vehicles_in"]


def _chunks(path):
    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"recording {str(p)!r} does not exist")
    return RrdReader(str(p)).stream().to_chunks()


def entity_rows(path) -> dict[str, int]:
    """Number of rows per entity path in a recording (blueprint chunks are not in it)."""
    rows: dict[str, int] = defaultdict(int)
    for ch in _chunks(path):
        rows[ch.entity_path] += ch.num_rows
    return dict(rows)


def blueprint_entities(path) -> list[str]:
    """Entity paths of the recording's default blueprint (empty when it has none)."""
    from rerun.chunk import RrdReader

    r = RrdReader(str(path))
    out = set()
    for store in r.blueprints():
        out |= {ch.entity_path for ch in r.stream(store=store).to_chunks()}
    return sorted(out)


def read_rows(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t, values)`` of a Scalars entity, sorted by ``sim_time``; values of shape (n, k)."""
    ts, vals = [], []
    for ch in _chunks(path):
        if ch.entity_path != entity:
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        if "sim_time" not in names or "Scalars:scalars" not in names:
            continue
        # durations are in ns (not always whole microseconds): read them as integers
        ts += (rb.column(names.index("sim_time")).to_numpy().astype("int64") * 1e-9).tolist()
        vals += rb.column(names.index("Scalars:scalars")).to_pylist()
    if not ts:
        raise ValueError(f"recording {str(path)!r} has no rows of {entity}")
    order = np.argsort(ts, kind="stable")
    return np.asarray(ts)[order], np.asarray(vals, dtype=float)[order]


def vehicles_in(path) -> list[str]:
    return sorted({e.split("/")[2] for e in entity_rows(path) if e.startswith("/data/") and e.endswith("/X")})


def trace_from_recording(path, vehicle: str | None = None) -> FlightTrace:
    """The figures' input from a recording's ``data/<id>/...`` entities."""
    vs = vehicles_in(path)
    if not vs:
        raise ValueError(f"recording {str(path)!r} holds no vehicle telemetry (no /data/<id>/X)")
    v = vehicle if vehicle is not None else vs[0]
    if v not in vs:
        raise ValueError(f"vehicle {v!r} is not in the recording (it has {vs})")
    t, X = read_rows(path, f"/data/{v}/X")
    _, Xr = read_rows(path, f"/data/{v}/X_ref")
    _, F = read_rows(path, f"/data/{v}/forces_n")
    _, T = read_rows(path, f"/data/{v}/trim_n")
    return FlightTrace(t, X, F, Xr, T, MVWT, f"{Path(path).stem}: vehicle {v}", read_fences(path, v))


def read_fences(path, vehicle: str) -> tuple:
    """The fence sets of a vehicle's flight, ``((t_s, fences), ...)`` by time: the recorder's
    ``data/<id>/fences`` rows (the telemetry's ``fences``), the sets with none left out."""
    import json

    rows = []
    for ch in _chunks(path):
        if ch.entity_path != f"/data/{vehicle}/fences":
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        t = rb.column(names.index("sim_time")).to_numpy().astype("int64") * 1e-9
        rows += [(float(tk), json.loads(v[0])) for tk, v in zip(t, rb.column(names.index("fences_json")).to_pylist())]
    rows.sort(key=lambda r: r[0])
    return tuple((t, f) for t, f in rows if f.get("keepouts") or f.get("inclusion"))
