"""The recording in Rerun's web viewer, in a real Chromium (headless, software-rendered), as a user
without a display opens it (README): every plot of the default blueprint shows its data. Skipped
with a message where Chromium or Playwright is absent (`.ci/run` installs Chromium; Playwright is
in the test extra)."""

import json
import os
import shutil
import signal
import socket
import subprocess
import time

import numpy as np
import pytest

from rhcflight.autopilot.config import FlightConfig
from rhcflight.autopilot.tick import ControllerTick
from rhcflight.common import link
from rhcflight.common.scenario import ScenarioSpec, example2
from rhcflight.common.settings import ControllerSettings
from rhcflight.ground import rerun_binary, rerun_env
from rhcflight.ground.recorder import FlightRecorder
from rhcflight.sitl.simulator import SitlConfig, Simulator

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: What Chromium needs here: no sandbox as root, no network beyond loopback (the machine's closed
#: network refuses its background connections), WebGL by SwiftShader (no GPU).
CHROMIUM_ARGS = ["--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1600, "height": 1000}


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _record(path, ticks: int = 750) -> None:
    """Example 2's first 15 s, the default controller, recorded as the ground station records it."""
    spec = ScenarioSpec(example2(), ControllerSettings())
    tk = ControllerTick(FlightConfig.of(spec), clock=lambda: 0.0)
    sim = Simulator(SitlConfig(spec))
    rec = FlightRecorder(str(path), ["1"])
    for k in range(ticks):
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
        rec.add("1", json.loads(json.dumps(tk.sample(ans, seq=k + 1))))  # as it comes over Zenoh
    rec.flush()
    rec.close()


def _line_pixels(img: np.ndarray, box) -> int:
    """Strongly coloured pixels (a plotted line; the viewer's background, grid and text are grey)
    in ``box`` = (x0, y0, x1, y1) fractions of the image, the legend's corner left out."""
    h, w, _ = img.shape
    x0, y0, x1, y1 = box
    x0 += 0.25 * (x1 - x0)  # the legend sits at the plot's lower left
    part = img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w), :3].astype(int)
    return int(((part.max(axis=2) - part.min(axis=2)) > 80).sum())


@pytest.mark.process
def test_every_plot_shows_its_data_in_the_web_viewer_in_chromium(tmp_path):
    if CHROMIUM is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install chromium; .ci/run installs it)")
    pytest.importorskip("playwright.sync_api", reason="Playwright is not installed (the test extra)")

    rrd = tmp_path / "flight.rrd"
    _record(rrd)
    web, grpc = _free_ports(2)
    viewer = subprocess.Popen([rerun_binary(), str(rrd), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
                               str(web), "--port", str(grpc)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=rerun_env(), start_new_session=True)
    try:
        counts, shot = _look(web, grpc, tmp_path)
        assert viewer.poll() is None  # the viewer served the whole time
    finally:
        os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait(timeout=10)
    # the radius (one line) and the forces (two) drawn across their plots, and |e| as before
    assert counts["radius"] > 150 and counts["forces"] > 300 and counts["error"] > 150, (counts, str(shot))


def _look(web: int, grpc: int, tmp_path):
    """Chromium on the viewer's page until the plots are drawn (at most 90 s): the coloured
    pixels of each plot, and the last screenshot."""
    from PIL import Image
    from playwright import sync_api

    url = f"http://127.0.0.1:{web}?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    # the right column (column shares 3:2) holds five plots under the 36-px top bar
    top, bottom = 36 / VIEWPORT["height"], 1.0 - 36 / VIEWPORT["height"]
    rows = np.linspace(top, bottom, 6)
    boxes = {name: (0.61, rows[k] + 0.03, 0.99, rows[k + 1] - 0.03)
             for k, name in enumerate(("radius", "forces", "error", "compute", "disturbance"))}
    shot = tmp_path / "viewer.png"
    counts: dict = {}
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:  # the server up, the page loaded, the data drawn
                try:
                    page.goto(url, timeout=20_000)
                    break
                except sync_api.Error:
                    time.sleep(0.5)
            while time.monotonic() < deadline:
                time.sleep(2.0)
                page.screenshot(path=str(shot))
                img = np.asarray(Image.open(shot).convert("RGB"))
                counts = {name: _line_pixels(img, box) for name, box in boxes.items()}
                if counts["radius"] > 150 and counts["forces"] > 300 and counts["error"] > 150:
                    break
        finally:
            browser.close()
    return counts, shot
