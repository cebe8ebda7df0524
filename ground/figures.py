"""The paper's figures for one flight, from plain arrays (a one-process log or a recording).

- :func:`state_figure`: Cartesian state and fan forces against time, reference dashed
  (as the paper's Figs. 3, 5, 7, 9);
- :func:`floor_figure`: the floor in x-y with the outer wall and the obstacle, the path, and the
  vehicle and the reference drawn at t = 0, 5 and 20 s, fan-force cones (Figs. 4, 6, 8, 10);
- :func:`estimation_figure`: the estimator against the truth (a one-process flight knows both):
  the estimated disturbance against time, and the estimated and the measured state's error from
  the true one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.vehicle import VehicleParams, polar_to_cartesian

__all__ = ["FlightTrace", "state_figure", "floor_figure", "estimation_figure", "write_figures"]


@dataclass(frozen=True)
class FlightTrace:
    """What the figures need: tick times, Cartesian states, applied forces, and the reference."""

    t: np.ndarray  # (k,)
    X: np.ndarray  # (k, 6) Cartesian
    forces: np.ndarray  # (k, 2) applied, N
    X_ref: np.ndarray  # (k, 6) Cartesian reference
    F_ref: np.ndarray  # (k, 2) trim forces, N
    params: VehicleParams
    title: str
    #: the flight's fences and when each set began: ``[(t_s, {"keepouts": [[x, y, r], ...],
    #: "inclusion": [x, y, r] | None}), ...]`` (floor frame, m)
    fences: tuple = ()

    @classmethod
    def from_arrays(cls, t, X, forces, circles: list[ReferenceCircle], title: str, keepouts=(),
                    inclusion=None) -> "FlightTrace":
        t = np.asarray(t, dtype=float)
        Zr = np.array([c.state(tk) for c, tk in zip(circles, t)])
        F_ref = np.array([c.trim_forces for c in circles])
        fences = ((0.0, {"keepouts": [list(k) for k in keepouts], "inclusion": inclusion}),) if (
            keepouts or inclusion is not None) else ()
        return cls(t, np.asarray(X, float), np.asarray(forces, float), polar_to_cartesian(Zr), F_ref,
                   circles[0].params, title, fences)


def _plt():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on a flight machine or in CI
    import matplotlib.pyplot as plt

    return plt


def state_figure(tr: FlightTrace, path) -> Path:
    """x, y, theta (mod 2 pi), the radius with the floor, and both fan forces against time; the
    reference dashed."""
    plt = _plt()
    fig, axes = plt.subplots(6, 1, figsize=(7, 10.5), sharex=True)
    labels = ["x [m]", "y [m]", "theta mod 2pi [rad]"]
    for i, ax in enumerate(axes[:3]):
        a, b = tr.X[:, i], tr.X_ref[:, i]
        if i == 2:
            a, b = np.mod(a, 2 * np.pi), np.mod(b, 2 * np.pi)
            ax.plot(tr.t, a, "k.", ms=1.5, label="vehicle")
            ax.plot(tr.t, b, ".", color="tab:blue", ms=1.0, label="reference")
        else:
            ax.plot(tr.t, a, "k-", lw=1.2, label="vehicle")
            ax.plot(tr.t, b, "--", color="tab:blue", lw=1.0, label="reference")
        ax.set_ylabel(labels[i])
    ax = axes[3]  # the radius: how close the flight comes to the obstacle (r_min) and the wall (r_max)
    ax.plot(tr.t, np.hypot(tr.X[:, 0], tr.X[:, 1]), "k-", lw=1.2)
    ax.plot(tr.t, np.hypot(tr.X_ref[:, 0], tr.X_ref[:, 1]), "--", color="tab:blue", lw=1.0)
    for bound in (tr.params.r_min, tr.params.r_max):
        ax.axhline(bound, color="tab:red", lw=0.6, ls=":")
    ax.set_ylabel("r [m]")
    for j, (ax, name) in enumerate(zip(axes[4:], ("F_s [N]", "F_p [N]"))):
        ax.plot(tr.t, tr.forces[:, j], "k-", lw=1.2)
        ax.plot(tr.t, tr.F_ref[:, j], "--", color="tab:blue", lw=1.0)
        ax.axhline(tr.params.f_max, color="tab:red", lw=0.6, ls=":")
        ax.axhline(0.0, color="tab:red", lw=0.6, ls=":")
        ax.set_ylabel(name)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(tr.title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _draw_vehicle(ax, x, y, th, fs, fp, p: VehicleParams, face: str, label: str) -> None:
    """A triangle pointing along the heading, with a cone per fan proportional to its force."""
    L = 0.18
    c, s = np.cos(th), np.sin(th)
    body = np.array([[L, 0.0], [-0.6 * L, 0.5 * L], [-0.6 * L, -0.5 * L]])
    R = np.array([[c, -s], [s, c]])
    pts = body @ R.T + [x, y]
    ax.fill(pts[:, 0], pts[:, 1], facecolor=face, edgecolor="k", lw=0.8, zorder=5)
    for side, f in ((-1.0, fs), (1.0, fp)):  # starboard is to the right of the heading
        base = np.array([-0.6 * L, side * 0.3 * L]) @ R.T + [x, y]
        tail = base - (0.25 * f / p.f_max) * np.array([c, s])
        ax.plot([base[0], tail[0]], [base[1], tail[1]], color="tab:orange", lw=2.0, zorder=4)
    ax.annotate(label, (x, y), textcoords="offset points", xytext=(6, 6), fontsize=8)


def _draw_fences(ax, fences, ang) -> None:
    """Every keep-out the flight had (filled; the later sets labelled with their start time) and
    its inclusion circles (dashed)."""
    for j, (t0, f) in enumerate(fences):
        when = "" if t0 <= 0.0 else f" (from {t0:g} s)"
        for i, (x, y, r) in enumerate(f.get("keepouts") or ()):
            ax.fill(x + r * np.cos(ang), y + r * np.sin(ang), color="tab:orange", alpha=0.35, ec="tab:orange",
                    lw=1.0, label=f"keep-outs{when}" if i == 0 else None)
        inc = f.get("inclusion")
        if inc:
            ax.plot(inc[0] + inc[2] * np.cos(ang), inc[1] + inc[2] * np.sin(ang), "--", color="tab:green", lw=1.0,
                    label=f"inclusion{when}")


def floor_figure(tr: FlightTrace, path, snapshots=(0.0, 5.0, 20.0)) -> Path:
    """The floor (wall r_max, obstacle r_min), the fences, the path, and snapshots of vehicle and
    reference."""
    plt = _plt()
    p = tr.params
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    ang = np.linspace(0, 2 * np.pi, 400)
    ax.plot(p.r_max * np.cos(ang), p.r_max * np.sin(ang), "k-", lw=1.5, label=f"wall r = {p.r_max:g} m")
    ax.fill(p.r_min * np.cos(ang), p.r_min * np.sin(ang), color="0.85", ec="k", lw=1.0,
            label=f"obstacle r = {p.r_min:g} m")
    _draw_fences(ax, tr.fences, ang)
    ax.plot(tr.X_ref[:, 0], tr.X_ref[:, 1], "--", color="tab:blue", lw=0.8, label="reference")
    ax.plot(tr.X[:, 0], tr.X[:, 1], "k-", lw=1.0, label="vehicle path")
    for ts in snapshots:
        if ts > tr.t[-1] + 1e-9:
            continue
        k = int(np.argmin(np.abs(tr.t - ts)))
        _draw_vehicle(ax, *tr.X_ref[k, :3], *tr.F_ref[k], p, "white", f"{ts:g} s")
        _draw_vehicle(ax, *tr.X[k, :3], *tr.forces[k], p, "0.25", f"{ts:g} s")
    ax.set_aspect("equal")
    ax.set_xlim(-p.r_max * 1.1, p.r_max * 1.1)
    ax.set_ylim(-p.r_max * 1.1, p.r_max * 1.1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(tr.title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(tr: FlightTrace, out_dir, stem: str) -> list[Path]:
    """Both figures into ``out_dir`` as ``<stem>_state.png`` and ``<stem>_floor.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [state_figure(tr, out / f"{stem}_state.png"), floor_figure(tr, out / f"{stem}_floor.png")]


def estimation_figure(t, Z_true, Z_est, Z_meas, disturbance_n, path, title: str) -> Path:
    """The estimated disturbance (radial N, tangential N, N m) against time, and ``|r|`` and
    ``theta`` errors of the estimate and of the measurement from the true state."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    D = np.asarray(disturbance_n, dtype=float)
    for j, name in enumerate(("radial [N]", "tangential [N]", "torque [N m]")):
        axes[0].plot(t, D[:, j], lw=1.0, label=name)
    axes[0].set_ylabel("est. disturbance")
    axes[0].legend(loc="upper right", fontsize=7)
    for ax, i, name in ((axes[1], 0, "r error [m]"), (axes[2], 2, "theta error [rad]")):
        em = np.asarray(Z_meas)[:, i] - np.asarray(Z_true)[:, i]
        ee = np.asarray(Z_est)[:, i] - np.asarray(Z_true)[:, i]
        if i == 2:
            em, ee = np.mod(em + np.pi, 2 * np.pi) - np.pi, np.mod(ee + np.pi, 2 * np.pi) - np.pi
        ax.plot(t, em, ".", color="0.6", ms=1.0, label="measured - true")
        ax.plot(t, ee, "k-", lw=0.8, label="estimated - true")
        ax.set_ylabel(name)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
