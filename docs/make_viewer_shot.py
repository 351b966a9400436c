"""Make docs/viewer.png: the viewer (python -m numpynerf view) on lego, in headless Chromium.

    python docs/make_viewer_shot.py [--checkpoint CKPT] [--iters 1500]

Without --checkpoint it first trains the voxel preset for --iters steps on
$NUMPYNERF_DATA/lego_200x200.npz into /tmp/numpynerf_viewer_shot/ (a few minutes on a CPU).
Then it starts the viewer on a free port, opens it in Debian's chromium (software WebGL),
saves a 1000 x 700 screenshot as a palette PNG and stops the viewer.  Needs the viewer extra
(viser) and chromium.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from PIL import Image

from numpynerf.files import atomic_write

ROOT = Path(__file__).resolve().parents[1]
RUN = Path(tempfile.gettempdir()) / "numpynerf_viewer_shot"


def lego() -> str:
    path = Path(os.environ.get("NUMPYNERF_DATA", ROOT / "data")) / "lego_200x200.npz"
    if not path.is_file():
        raise SystemExit(f"error: {path}: no lego data (set $NUMPYNERF_DATA)")
    return str(path)


def train(iters: int) -> Path:
    """A short voxel run on lego; returns its field.npz."""
    subprocess.run([sys.executable, "-m", "numpynerf", "train", "--data", lego(), "--iters",
                    str(iters), "--out", str(RUN), "--no-video"], check=True, cwd=ROOT)
    return RUN / "field.npz"


def screenshot(url: str, path: Path, size=(1000, 700)) -> None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                        "--enable-unsafe-swiftshader", "--disable-gpu-sandbox",
                        "--disable-background-networking", "--disable-component-update",
                        "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
                        f"--screenshot={path}", f"--window-size={size[0]},{size[1]}",
                        "--virtual-time-budget=40000", url], check=True, timeout=180,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", help="a run's field.npz (default: train one)")
    p.add_argument("--iters", type=int, default=1500)
    p.add_argument("--out", default=str(ROOT / "docs" / "viewer.png"))
    args = p.parse_args(argv)
    ckpt = args.checkpoint or train(args.iters)
    server = subprocess.Popen([sys.executable, "-u", "-m", "numpynerf", "view", "--data", lego(),
                               "--checkpoint", str(ckpt), "--port", "0"], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    threading.Thread(target=lambda: lines.extend(server.stdout), daemon=True).start()
    try:
        while not any("viewer at" in line for line in lines):
            if server.poll() is not None:
                raise SystemExit("".join(lines))
            time.sleep(0.2)
        url = next(line for line in lines if "viewer at" in line).split()[2]
        with tempfile.TemporaryDirectory() as tmp:
            screenshot(url, Path(tmp) / "shot.png")
            image = Image.open(Path(tmp) / "shot.png").convert("RGB")
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=20)
    print("".join(line for line in lines if "render" in line), end="")
    small = image.quantize(colors=128, method=Image.Quantize.MEDIANCUT)   # a palette: < 300 KB
    atomic_write(args.out, lambda tmp: small.save(tmp, format="PNG", optimize=True), ".png")
    print(f"{args.out}: {image.size[0]} x {image.size[1]} px, "
          f"{os.path.getsize(args.out) // 1024} KB, pixel std {np.asarray(image).std():.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
