"""Tests for numpynerf.view.server: `python -m numpynerf view` in a real browser (headless Chromium
draws the page with software WebGL, the server renders for the browser's camera, SIGTERM stops
it cleanly), and the panel's PSNR curve."""
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from tests.helpers import ROOT, stub_scene

from numpynerf.data import scenes
from numpynerf.render.poses import random_poses
from numpynerf.train.config import NeRFConfig

pytest.importorskip("viser", reason="the viewer extra (viser) is not installed: "
                    'pip install -e ".[viewer]"')
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
NO_CHROMIUM = ("no chromium on PATH (Debian: apt-get install chromium); .ci/run installs it "
               "where it can")


def chromium_screenshot(url: str, shot: Path, profile: Path) -> None:
    subprocess.run([CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader", "--disable-gpu-sandbox",
                    "--disable-background-networking", "--disable-component-update",
                    "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
                    f"--screenshot={shot}", "--window-size=800,600",
                    "--virtual-time-budget=10000", url],
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=True)


def wait_for(lines: list, text: str, seconds: float, server) -> str | None:
    """The first line holding text, waiting up to seconds for the running server to print it."""
    end = time.monotonic() + seconds
    while time.monotonic() < end and (server.poll() is None or not time.sleep(0.5)):
        found = next((line for line in list(lines) if text in line), None)
        if found:
            return found
        time.sleep(0.1)
    return None


@pytest.mark.skipif(CHROMIUM is None, reason=NO_CHROMIUM)
def test_view_draws_in_chromium_renders_and_stops_on_sigterm(tmp_path):
    data = tmp_path / "scene.npz"
    scenes.save_scene(data, scenes.make_scene(n_train=8, n_val=2, n_test=1, H=32, W=32,
                                              n_samples=16))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")]))
    server = subprocess.Popen([sys.executable, "-u", "-m", "numpynerf", "view", "--data",
                               str(data), "--resolution", "32", "--samples", "16", "--port",
                               "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, cwd=tmp_path, env=env)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(server.stdout), daemon=True)
    reader.start()
    try:
        started = wait_for(lines, "viewer at http://", 60, server)
        assert started, "".join(lines)
        url = started.split("viewer at ")[1].split()[0]
        chromium_screenshot(url, tmp_path / "shot.png", tmp_path / "profile")
        rendered = wait_for(lines, "first live render", 10, server)
        server.send_signal(signal.SIGTERM)
        code = server.wait(timeout=10)
    finally:
        if server.poll() is None:
            server.kill()
    assert rendered, "the server logged no live render: " + "".join(lines)
    assert code == 0 and "viewer stopped" in "".join(lines), "".join(lines)
    shot = iio.imread(tmp_path / "shot.png")[..., :3].astype(float)
    canvas = shot[160:560, 20:440]              # the 3D view: below the notice, left of the panel
    assert canvas.std(axis=(0, 1)).max() > 8, "the 3D canvas is blank"


@pytest.fixture(scope="module")
def c2ws():
    return random_poses(5, np.random.default_rng(0))


def test_psnr_curve_has_an_iteration_axis_not_a_time_axis(c2ws):
    """uPlot reads x as seconds since 1970 unless its x scale says time: false."""
    pytest.importorskip("viser")
    from types import SimpleNamespace

    from numpynerf.view.server import Viewer

    calls = {}

    class Gui:                                     # records each add_*; handles take callbacks
        def __getattr__(self, name):
            def add(*args, **kwargs):
                calls[name] = (args, kwargs)
                return SimpleNamespace(value=0, on_update=lambda f: f, on_click=lambda f: f)
            return add

    viewer = Viewer.__new__(Viewer)                # no server: only the panel is built
    viewer.server = SimpleNamespace(gui=Gui())
    viewer.run = SimpleNamespace(cfg=NeRFConfig.preset("voxels"),
                                 scene=stub_scene(c2ws_train=c2ws),
                                 curve=[{"iter": 500, "val_psnr": 18.0},
                                        {"iter": 1000, "val_psnr": 21.5}])
    viewer.add_panel()
    (data, series), options = calls["add_uplot"]
    np.testing.assert_array_equal(data[0], [500, 1000])
    np.testing.assert_array_equal(data[1], [18.0, 21.5])
    assert len(series) == len(data) == 2
    assert options["scales"]["x"]["time"] is False
    assert options["axes"][0]["label"] == "iteration" and len(options["axes"]) == 2
