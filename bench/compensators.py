"""``make compensators``: the worked examples of ``docs/compensators.md`` (issue 28), measured now.

Each design (autopilot/compensator_designs.py: LQI, LQG on the positions, the LQR with a lead-lag
filter on the radius, an LQG with integrators on the measured radius and phase (order 8), the LQG
with a direct term) is saved as the ``.npz`` file ``rhc-sim --compensator`` reads, into
``--out`` (default ``out/compensators``), and flown on Example 2 for 40 s: nominal, and with mass
x1.2 and no disturbance filter. The mass rows give the final radius and phase errors of the true
state against the commanded circle (integral action: offset-free). Every row is one
``rhc-sim --compensator FILE`` flight (``--json``); the command is printed with it. Then a new
radius at 25 s with the compensator's integrators carried over against reset (``carry_rows``, in
one process). Last, the
LQI flown by rhc-autopilot and rhc-sitl in real time (instance 90) with a new radius commanded
over MAVLink: its deadline misses and compute time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from rhcflight.autopilot.compensated_rhc import CompensatorRHC
from rhcflight.autopilot.compensator_designs import (lead_lag_compensator, lqg_compensator, lqg_integral_compensator,
                                                     lqi_compensator)
from rhcflight.autopilot.synthesis import lqr
from rhcflight.common.reference import linearize_polar
from rhcflight.common.scenario import ControllerSettings, example2


def lqg_direct(A, B, Q, R):
    """The LQG with a tenth of the LQR's position gain fed through (``D != 0``)."""
    return lqg_compensator(A, B, Q, R, D=0.1 * lqr(A, B, Q, R)[0][:, :3])


DESIGNS = {"lqi": lqi_compensator, "lqg": lqg_compensator, "lead-lag": lead_lag_compensator,
           "lqg-integral": lqg_integral_compensator, "lqg-direct": lqg_direct}


def save(out: Path) -> dict[str, Path]:
    """Each design for Example 2's circle as ``out/NAME.npz`` (A, B, C, D and the measured ``output``)."""
    st = ControllerSettings()
    A, B = linearize_polar(example2().circle)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, design in DESIGNS.items():
        c = design(A, B, st.Q, st.R)
        paths[name] = out / f"{name}.npz"
        np.savez(paths[name], A=c.Ak, B=c.Bk, C=c.Ck, D=c.Dk, output=c.C)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/compensators", help="where the .npz files go")
    args = ap.parse_args(argv)
    exe = Path(sys.executable).parent / "rhc-sim"
    print("| design | plant | r_min m | floor violation m | force violation N | converged s | cost | final e_r m "
          "| final e_beta rad | QP fails | tick p50 ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, path in save(Path(args.out)).items():
        for plant in ((), ("--mass-scale", "1.2")):
            argv = ["--scenario", "example2", "--duration", "40", "--compensator", str(path), *plant, "--json",
                    "--trace", str(Path(args.out) / f"{name}{'_m12' if plant else ''}.csv")]
            r = subprocess.run([str(exe), *argv], capture_output=True, text=True, check=True)
            s = json.loads(r.stdout.strip().splitlines()[-1])
            tr = np.loadtxt(Path(args.out) / f"{name}{'_m12' if plant else ''}.csv", delimiter=",", skiprows=1)
            c = example2().circle
            er = tr[-1, 4] - c.rho
            eb = float(np.remainder(tr[-1, 5] - c.state(tr[-1, 0])[1] + np.pi, 2 * np.pi) - np.pi)
            conv = "never" if s["converged_s"] is None else f"{s['converged_s']:.2f}"
            print(f"| {name} | {'mass x1.2' if plant else 'nominal'} | {s['r_min']:.3f} | {s['radius_violation_m']:.4f} | "
                  f"{s['force_violation_n']:.3f} | {conv} | {s['cost']:.2f} | {er:+.4f} | {eb:+.4f} | "
                  f"{s['qp_failures']} | {s['compute_ms']['p50']:.2f} |")
            print(f"  rhc-sim {' '.join(argv)}", file=sys.stderr)
    carry_rows()
    realtime_row(Path(args.out) / "lqi.npz", Path(sys.executable).parent)
    return 0


class AtRest(CompensatorRHC):
    """The compensator's RHC as it was before its integrators were carried over a new circle."""

    def carry_from(self, old) -> None:
        pass


def carry_rows(at_s: float = 25.0, duration_s: float = 60.0) -> list[dict]:
    """A new radius at ``at_s`` for a 20% heavier vehicle (in one process, ``ground.harness.fly``):
    the compensator's integrators carried over (what the controller does) against reset (a fresh
    controller of the new circle taking over, as before): the radius error integrated after the
    switch and when it last left 2 cm."""
    import dataclasses

    from rhcflight.common.scenario import PlantSettings
    from rhcflight.ground.harness import fly

    st = ControllerSettings(estimator="none")  # a compensator's flight: its own observer, no filter
    sc = dataclasses.replace(example2(), duration_s=duration_s)
    A, B = linearize_polar(sc.circle)
    rows = []
    print("\nA new radius at 25 s, mass x1.2: the compensator's integrators carried over or reset")
    print("| design | radius m | integrators | integral of abs(e_r) after, m s | within 2 cm from, s |")
    print("|---|---|---|---|---|")
    for name in ("lqi", "lqg-integral"):
        comp = DESIGNS[name](A, B, st.Q, st.R)
        for rho in (1.8, 2.2):
            new = sc.circle.retarget(rho, sc.circle.xi, at_s)
            for mode in ("carried", "reset"):
                ctrl = (CompensatorRHC if mode == "carried" else AtRest)(sc.circle, st, comp)
                log = fly(sc, st, plant=PlantSettings(mass_scale=1.2), controller=ctrl,
                          reference_changes=[(at_s, new)])
                after = log.t >= at_s
                e = np.abs(log.Z[:, 0] - rho)
                out = np.nonzero(after & (e > 0.02))[0]
                r = {"design": name, "rho": rho, "mode": mode, "int_abs_e": float(e[after].sum() * st.tick_s),
                     "within_2cm_s": float(log.t[out[-1] + 1]) if out.size else at_s}
                rows.append(r)
                print(f"| {name} | {rho} | {mode} | {r['int_abs_e']:.3f} | {r['within_2cm_s']:.2f} |")
    return rows


def realtime_row(path: Path, bin_dir: Path, instance: int = 90) -> None:
    """rhc-autopilot and rhc-sitl in real time, Example 2 for 20 s with the LQI, a new radius
    (``CIRC_RADIUS`` 1.8 m over MAVLink, rebuilt on the builder thread) at 8 s: the deadline misses
    and the compute time the autopilot's summary reports."""
    import time

    from pymavlink import mavutil

    from rhcflight.common.link import autopilot_sysid, gcs_port

    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port(instance)}", source_system=255, source_component=190)
    common = ("--scenario", "example2", "--realtime", "--instance", str(instance), "--json")
    ap = subprocess.Popen([str(bin_dir / "rhc-autopilot"), *common, "--compensator", str(path), "--no-zenoh"],
                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    sitl = subprocess.Popen([str(bin_dir / "rhc-sitl"), *common, "--duration", "20"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0, sent = time.monotonic(), False
        while sitl.poll() is None and time.monotonic() - t0 < 120:
            gcs.recv_match(blocking=True, timeout=0.5)
            if not sent and time.monotonic() - t0 > 8.0:
                gcs.mav.param_set_send(autopilot_sysid(instance), 1, b"CIRC_RADIUS", 1.8,
                                       mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                sent = True
    finally:
        sitl.kill() if sitl.poll() is None else None
        ap.terminate()
        out, _ = ap.communicate(timeout=60)
        gcs.close()
    s = json.loads(out.strip().splitlines()[-1])
    print(f"\nreal time, lqi, CIRC_RADIUS 1.8 at 8 s: {s['deadline_misses']} deadline misses in {s['ticks']} ticks, "
          f"compute p50 {s['compute_ms']['p50']:.2f} ms, p99 {s['compute_ms']['p99']:.2f} ms, max "
          f"{s['compute_ms']['max']:.2f} ms, fallbacks {s['qp_failures']}, final error {s['final_error']:.4f}")


if __name__ == "__main__":
    sys.exit(main())
