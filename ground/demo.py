"""``rhc-ground demo``: the whole stack as separate processes, one flight, recorded.

1. starts ``rhc-autopilot``, ``rhc-ground record`` and ``rhc-sitl`` (lockstep by default; the sim
   link signed with a fresh random key in a 0600 file unless ``--no-signing``; with ``--secure``
   every Zenoh session authenticated and access-controlled, :mod:`rhcflight.ground.secure`);
2. while it flies, sends an invalid circle (rho off the floor), which must be rejected, and at
   ``--second-circle-at`` s a second circle (rho = 1.5 m), which must be accepted;
3. waits for the flight to end, stops the recorder with SIGTERM (it writes a complete ``.rrd``),
   ends anything still running by its PID;
4. prints the flight summary (plant fields from the SITL, tracking fields from the autopilot) and
   how to open the recording.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

from rhcflight.common import link
from rhcflight.autopilot.bus import default_endpoint
from rhcflight.common.summary import PLANT_FIELDS, merge
from rhcflight.autopilot.telemetry import decode

from . import console_script
from .launch import Launcher, flight_key, gcs_key
from .secure import write_secure_configs
from .station import CommandRejected, GroundStation, NoReply

__all__ = ["run_demo"]

INVALID_CIRCLE = {"rho": 0.5, "xi": 0.7}  # inside the obstacle: must be refused
SECOND_CIRCLE = {"rho": 1.5, "xi": 0.7}


def _say(text: str) -> None:
    print(f"rhc-ground demo: {text}", file=sys.stderr, flush=True)


def _secure_options(args, keydir, i: int):
    """``(autopilot's, recorder's Zenoh options, operator's config)``: with ``--secure``, fresh
    passwords and access control for every Zenoh session and the GCS and API ports signed."""
    if not args.secure:
        return [], [], None
    st = write_secure_configs(keydir, [i])
    key_file, passphrase = gcs_key(keydir)  # the autopilot obeys only signed commands there
    _say(f"ground-station ports {link.gcs_port(i)} and {link.api_port(i)} signed: commands are obeyed only "
         f"when signed; in MAVProxy `signing key {passphrase}` (the key is sha256 of it, in {key_file}, 0600, "
         f"for this flight)")
    return (["--zenoh-config", str(st.vehicles[i]), "--gcs-signing-key", str(key_file)],
            ["--zenoh-config", str(st.viewer), "--connect", default_endpoint(i)], str(st.operator))


def _wait_for_the_vehicle(gs, vid: str, ap, recorder) -> None:
    """The vehicle answers on Zenoh and the recorder sees it (its subscription declared there)
    before the first tick: otherwise the first samples may go out before it is matched."""
    deadline = time.monotonic() + 30
    while True:
        try:
            gs.command(vid, "status", b"", timeout=1.0)
            break
        except NoReply:
            if ap.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the autopilot never answered on Zenoh: {ap.stderr_text[-300:]}") from None
    recorder.wait_for(f"vehicle {vid} seen", timeout=30)
    time.sleep(0.3)  # the recorder's subscription reaches the vehicle's session (no event to wait for)


def _send_circles(args, gs, vid: str, latest: dict, sitl, events: list) -> bool:
    """While the SITL flies: the invalid circle at half the second one's time (it must be
    refused), the second circle at its time (it must be accepted). False if either went wrong."""
    ok = True
    sent_invalid = sent_second = False
    while sitl.poll() is None:
        t = latest["t"]
        if not sent_invalid and t >= 0.5 * args.second_circle_at:
            sent_invalid = True
            try:
                gs.command(vid, "circle", INVALID_CIRCLE)
                events.append(f"t={t:.2f} s: invalid circle {INVALID_CIRCLE} was ACCEPTED (wrong)")
                ok = False
            except CommandRejected as exc:
                events.append(f"t={t:.2f} s: circle {INVALID_CIRCLE} rejected as it must be: {exc}")
        if not sent_second and t >= args.second_circle_at:
            sent_second = True
            try:
                ack = gs.command(vid, "circle", SECOND_CIRCLE)
                events.append(f"t={t:.2f} s: circle {SECOND_CIRCLE} accepted, trim forces "
                              f"{[round(f, 4) for f in ack['trim_forces_n']]} N from t={ack['effective_from_s']:.2f} s")
            except (CommandRejected, NoReply) as exc:
                events.append(f"t={t:.2f} s: second circle failed: {exc}")
                ok = False
        time.sleep(0.005)  # the loop's pace (it follows the telemetry's time)
    if not (sent_invalid and sent_second):
        events.append("the flight ended before both circle commands were sent")
        ok = False
    return ok


def run_demo(args) -> int:
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    i, vid = args.instance, str(args.instance)
    mode = ["--realtime"] if args.realtime else []
    common = ["--scenario", args.scenario, "--instance", str(i), "--duration", f"{args.duration:g}", *mode]
    events: list[str] = []
    with tempfile.TemporaryDirectory(prefix="rhc-demo-") as keydir, Launcher() as launch:
        if not args.no_signing:  # the sim link signed with a fresh key per flight (0600)
            common += ["--signing-key", str(flight_key(keydir))]
        ap_zen, rec_zen, gs_cfg = _secure_options(args, keydir, i)
        ap = launch.start("rhc-autopilot", *common, "--json", *ap_zen, name="autopilot")
        recorder = launch.start("rhc-ground", "record", "--out", str(out), "--vehicle", vid, *rec_zen,
                                name="recorder")
        recorder.wait_for("recording", timeout=30)
        gs = GroundStation([default_endpoint(i)], config_file=gs_cfg)
        latest = {"t": -1.0}
        sub = gs.subscribe(vid, lambda _v, payload: latest.__setitem__("t", decode(payload)["t_s"]))
        _wait_for_the_vehicle(gs, vid, ap, recorder)
        sitl = launch.start("rhc-sitl", *common, "--json", name="sitl")
        _say(f"flying {args.scenario} for {args.duration:g} s ({'real time' if args.realtime else 'lockstep'})")
        ok = _send_circles(args, gs, vid, latest, sitl, events)
        sub.undeclare()
        gs.close()
        sitl.finish(timeout=60)
        ap.finish(timeout=60)
        time.sleep(0.3)  # the last telemetry samples are in flight to the recorder
        recorder.stop(timeout=120)
        for p in (sitl, ap, recorder):
            if p.returncode != 0:
                ok = False
                events.append(f"{p.name} exited with {p.returncode}: {p.stderr_text.strip().splitlines()[-1:]}")
        plant, track, rec = sitl.summary(), ap.summary(), recorder.summary()
    # plant fields from the SITL's true state, everything else from the autopilot
    summary = merge(track, {k: plant[k] for k in PLANT_FIELDS},
                    {"sitl_link": plant["link"], "recording": str(out), "recorded_rows": rec["rows"].get(vid, 0),
                     "zenoh": "secure" if args.secure else "open", "events": events})
    _print(args, summary, out, rec["rows"].get(vid, 0), track["ticks"])
    return 0 if ok else 1


def _print(args, summary: dict, out: Path, rows: int, ticks: int) -> None:
    for e in summary["events"]:
        _say(e)
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            if k != "events":
                print(f"{k:>20}: {v}")
    bin_dir = os.path.relpath(os.path.dirname(console_script("rerun")))  # .venv/bin, as the user typed make
    print(f"\nrecording: {out}  ({rows} telemetry rows, {ticks} ticks flown)\n"
          f"  open it on a desktop:       {bin_dir}/rerun {out}\n"
          f"  or in a browser (no display): {bin_dir}/rerun {out} --serve-web --bind 127.0.0.1   then open the URL "
          f"it prints (with its ?url= part)\n"
          f"  redraw the paper's figures: {bin_dir}/rhc-ground plot {out} --out out/figures", file=sys.stderr)
