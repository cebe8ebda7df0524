"""The autopilot's MAVLink parameters: one table, read from and written to the flight through the
same command layer as the Zenoh commands (:class:`rhcflight.autopilot.commands.CommandHandler`).

Pure (no sockets). Names are at most 16 characters (MAVLink's ``param_id``); values travel as
float32 with the MAVLink type REAL32 or INT32 (ints cast to float: the ``PARAM_ENCODE_C_CAST``
convention ArduPilot and MAVProxy use). The index of a parameter is its place in :data:`PARAMS`.

======================  =======  ======  =====================================================
name                    type     unit    meaning
======================  =======  ======  =====================================================
``CIRC_RADIUS``         REAL32   m       the reference circle's radius ``rho``
``CIRC_RATE``           REAL32   rad/s   its angular rate ``xi`` (> 0 counter-clockwise in x-y)
``CIRC_PHASE``          REAL32   rad     its phase ``beta0`` at t = 0
``CTRL_TYPE``           INT32            0 RHC, 1 LQR
``RHC_MODEL``           INT32            0 LTV, 1 LTI
``RHC_HORIZON``         REAL32   s       horizon T
``RHC_DT_PRED``         REAL32   s       prediction step
``Q_R`` ... ``Q_THDOT`` REAL32           the cost's Q diagonal (r, beta, theta, rdot, betadot, thetadot)
``R_FS``, ``R_FP``      REAL32   1/N^2   the cost's R diagonal
``EST_TYPE``            INT32            0 none, 1 Kalman filter (offset-free)
``KF_BIAS_RATE``        REAL32           the filter's bias random walk, (m/s^2)/sqrt(s)
``KF_FORCE_RATE``       REAL32           its floor-force random walk, (m/s^2)/sqrt(s)
``KF_ACCEL_STD``        REAL32           its process noise on the rates, (m/s^2)/sqrt(s)
``FS_STALE_TICKS``      INT32    ticks   real time: ticks without a state before the open-loop failsafe (read only)
======================  =======  ======  =====================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

__all__ = ["Param", "PARAMS", "REAL32", "INT32", "param_index", "param_values", "read_param_file", "STALE_TICKS"]

#: MAV_PARAM_TYPE values.
INT32, REAL32 = 6, 9
#: Real time: this many ticks without a new state is a stale link (the open-loop failsafe).
STALE_TICKS = 5

_Q_NAMES = ("Q_R", "Q_BETA", "Q_THETA", "Q_RDOT", "Q_BETADOT", "Q_THDOT")


@dataclass(frozen=True)
class Param:
    """One parameter: its name, MAVLink type, unit, and how it reads from a ``ControllerTick``;
    ``settable`` False for a read-only one."""

    name: str
    kind: int
    unit: str
    get: Callable
    settable: bool = True


def _q(i):
    return lambda tk: tk.settings.q_diag[i]


def _r(i):
    return lambda tk: tk.settings.r_diag[i]


PARAMS: tuple[Param, ...] = (
    Param("CIRC_RADIUS", REAL32, "m", lambda tk: tk.circle.rho),
    Param("CIRC_RATE", REAL32, "rad/s", lambda tk: tk.circle.xi),
    Param("CIRC_PHASE", REAL32, "rad", lambda tk: tk.circle.beta0),
    Param("CTRL_TYPE", INT32, "", lambda tk: 0 if tk.settings.controller == "rhc" else 1),
    Param("RHC_MODEL", INT32, "", lambda tk: 0 if tk.settings.model == "ltv" else 1),
    Param("RHC_HORIZON", REAL32, "s", lambda tk: tk.settings.horizon_s),
    Param("RHC_DT_PRED", REAL32, "s", lambda tk: tk.settings.dt_pred_s),
    *(Param(n, REAL32, "", _q(i)) for i, n in enumerate(_Q_NAMES)),
    Param("R_FS", REAL32, "1/N^2", _r(0)),
    Param("R_FP", REAL32, "1/N^2", _r(1)),
    Param("EST_TYPE", INT32, "", lambda tk: 1 if tk.settings.estimator == "kf" else 0),
    Param("KF_BIAS_RATE", REAL32, "", lambda tk: tk.settings.kf.bias_rate),
    Param("KF_FORCE_RATE", REAL32, "", lambda tk: tk.settings.kf.force_rate),
    Param("KF_ACCEL_STD", REAL32, "", lambda tk: tk.settings.kf.accel_std),
    Param("FS_STALE_TICKS", INT32, "ticks", lambda tk: STALE_TICKS, settable=False),
)
_BY_NAME = {p.name: i for i, p in enumerate(PARAMS)}
assert all(len(p.name) <= 16 for p in PARAMS)  # a table invariant, not input validation


def param_index(name: str) -> int | None:
    """The index of ``name`` in :data:`PARAMS`, or None."""
    return _BY_NAME.get(name)


def read_param_file(path) -> list[tuple[int, str, float]]:
    """``(line number, name, value)`` of a parameter file in MAVProxy's ``param save`` format:
    one ``NAME VALUE`` a line (whitespace or a comma between), ``#`` comments, blank lines.

    Raises ValueError naming the file, the line and what is wrong with it (the values themselves
    are checked when they are set, by the same rules as ``PARAM_SET``).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"--params {str(path)!r}: {exc.strerror}") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise ValueError(f"--params {str(path)!r} line {n}: expected 'NAME VALUE', got {line!r}")
        name, raw = parts
        if param_index(name) is None:
            raise ValueError(f"--params {str(path)!r} line {n}: unknown parameter {name!r}")
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"--params {str(path)!r} line {n}: {name} value {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"--params {str(path)!r} line {n}: {name} value {raw!r} is not finite")
        out.append((n, name, value))
    return out


def param_values(tick) -> list[tuple[str, float, int]]:
    """``(name, value, type)`` of every parameter, in index order, read from a ControllerTick."""
    return [(p.name, float(p.get(tick)), p.kind) for p in PARAMS]
