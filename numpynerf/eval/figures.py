"""Writers for the results people look at: PNG images, GIFs, curves, strips, JSON.

Every writer goes through numpynerf.files.atomic_write (a temporary file, then `os.replace`), so
a killed run never leaves a half-written figure or JSON behind.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")            # files only, no screen needed
import imageio.v3 as iio  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from numpynerf.eval import probe  # noqa: E402
from numpynerf.files import atomic_write  # noqa: E402


def to_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) or (H, W) floats in [0, 1] -> uint8 (clipped)."""
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path, image: np.ndarray) -> None:
    """Write an (H, W, 3) / (H, W) float image in [0, 1] (or uint8) as PNG."""
    data = image if image.dtype == np.uint8 else to_uint8(image)
    _save_encoded(path, data, ".png")


def save_gif(path, frames, fps: int = 15) -> None:
    """Write a looping GIF from a list of (H, W, 3) float/uint8 frames."""
    data = np.stack([f if f.dtype == np.uint8 else to_uint8(f) for f in frames])
    _save_encoded(path, data, ".gif", duration=1000 / fps, loop=0)


def _save_encoded(path, data: np.ndarray, extension: str, **options) -> None:
    """Encode in memory, then write the bytes: the encoder never sees the disk (a full disk
    fails one plain write, of a size the message can name)."""
    encoded = iio.imwrite("<bytes>", data, extension=extension, **options)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(encoded), extension, size=len(encoded))


def save_json(path, obj) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, default=float)
            f.write("\n")
    atomic_write(path, write, ".json")


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def command_line(argv) -> str:
    """The command as a user would type it: `python -m numpynerf ...` for the package's own
    commands (argv[0] is then the path of numpynerf/__main__.py), `python -m benchmarks.NAME
    ...` for a benchmark (argv[0]: benchmarks/NAME.py in the benchmarks package), else
    `python SCRIPT ...`."""
    words = list(argv)
    path = Path(words[0]) if words else None
    if path is not None and path.parts[-2:] == ("numpynerf", "__main__.py"):
        words[0:1] = ["-m", "numpynerf"]
    elif path is not None and path.parts[-2:-1] == ("benchmarks",) and path.suffix == ".py" \
            and (path.parent / "__init__.py").is_file():
        words[0:1] = ["-m", f"benchmarks.{path.stem}"]
    return " ".join(["python", *words])


def save_result(path, values: dict, image=None) -> None:
    """A measured result for the README: a small JSON under docs/results/ (and a small PNG).

    `values` holds the headline numbers (the README quotes them and names the file; a test
    checks that they agree).  Added: the command line that measured them, the date, the
    machine (CPU model, cores, the cores this process may use, thread limits, load average),
    its speed (eval.probe: matmul GFLOP/s and copy GB/s at the run's start, when the run
    probed then, and now), the process's peak resident memory so far and the numpy version.  `image`, if given, is
    written beside the JSON as the same name with .png (e.g. for docs/make_teaser.py).
    """
    import datetime
    import platform
    import resource
    import sys
    path = Path(path)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024        # KiB on Linux
    cpu = next((line.split(":", 1)[1].strip() for line in _read_lines("/proc/cpuinfo")
                if line.startswith("model name")), platform.processor())
    save_json(path, {"values": values, "command": command_line(sys.argv),
                     "date": datetime.date.today().isoformat(),
                     "machine": {"cpu": cpu, "cores": os.cpu_count(),
                                 "cores_usable": len(os.sched_getaffinity(0)),
                                 "threads": {k: os.environ[k] for k in THREAD_VARS
                                             if k in os.environ},
                                 "load_1min": round(os.getloadavg()[0], 2),
                                 "speed": probe.machine_speed()},
                     "peak_rss_mb": round(peak_mb, 1),
                     "numpy": np.__version__})
    if image is not None:
        save_png(path.with_suffix(".png"), image)


def _read_lines(path) -> list:
    try:
        with open(path) as f:
            return f.readlines()
    except OSError:
        return []


def _save_fig(fig, path) -> None:
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight",
                                                   format="png"), ".png")
    finally:
        plt.close(fig)


def plot_curves(path, curves: dict, xlabel: str, ylabel: str = "PSNR (dB)", title: str = "",
                xscale: str = "linear") -> None:
    """curves: label -> (x list, y list); one line each.  xscale: "linear" or "log"."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, (x, y) in curves.items():
        ax.plot(x, y, label=label, marker="." if len(x) < 30 else None)
    ax.set_xscale(xscale)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    _save_fig(fig, path)


def image_strip(path, images, titles, ncols: int | None = None) -> None:
    """A row (or grid with ncols) of images with a title over each."""
    n = len(images)
    ncols = ncols or n
    nrows = (n + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 2.8 * nrows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, img, title in zip(axes.ravel(), images, titles):
        ax.imshow(np.clip(img, 0, 1), cmap="gray" if img.ndim == 2 else None)
        ax.set_title(title, fontsize=9)
    _save_fig(fig, path)


def _draw_frustum(ax, c2w, scale: float, color: str) -> None:
    """A camera as a small pyramid: its centre joined to the corners of an image plane at
    depth scale along its +z axis (OpenCV: the camera looks along +z)."""
    corners = np.array([[-1, -1, 1.5], [1, -1, 1.5], [1, 1, 1.5], [-1, 1, 1.5]]) * scale / 1.5
    o, R = c2w[:3, 3], c2w[:3, :3]
    w = corners @ R.T + o                                   # (4, 3) corners in world space
    for k in range(4):
        ax.plot(*np.stack([o, w[k]]).T, color=color, lw=0.8)
        ax.plot(*np.stack([w[k], w[(k + 1) % 4]]).T, color=color, lw=0.8)


def _equal_axes(ax, points) -> None:
    """Limits of a 3D axes: a cube around points (P, 3), so that lengths are not distorted."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-6) * 1.05
    for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        set_lim(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")


def _rays_of_camera(c2ws, rays_o, camera):
    """(index of the camera, (N,) bool: the rays that start at its centre).

    camera None: the camera whose centre is nearest to the first ray's origin.
    """
    centres = c2ws[:, :3, 3]                                             # (M, 3)
    if camera is None:
        camera = int(np.argmin(np.linalg.norm(centres - rays_o[0], axis=1)))
    gap = np.linalg.norm(rays_o - centres[camera], axis=1)               # (N,)
    return camera, gap <= 1e-4 * max(1.0, float(np.linalg.norm(centres[camera])))


def _plot_all_cameras(ax, c2ws, rays_o, rays_d, length: float) -> None:
    """Panel 1: every camera centre and its optical axis (the ray through the image centre, its
    +z axis) up to the point nearest the origin; the given rays up to their last sample."""
    centres, axes = c2ws[:, :3, 3], c2ws[:, :3, 2]                       # (M, 3) each
    reach = np.clip(-np.einsum("mj,mj->m", centres, axes), 0, length)   # (M,) t nearest 0
    for o, d, t in zip(centres, axes, reach):
        ax.plot(*np.stack([o, o + t * d]).T, color="tab:blue", lw=0.5, alpha=0.6)
    for o, d in zip(rays_o, rays_d):
        ax.plot(*np.stack([o, o + length * d]).T, color="tab:orange", lw=0.4, alpha=0.6)
    ax.scatter(*centres.T, s=6, color="black", depthshade=False, label="camera centres")
    _equal_axes(ax, np.concatenate([centres, centres + length * axes]))
    ax.set_title(f"{len(c2ws)} cameras and their optical axes (blue), {len(rays_o)} sampled "
                 "rays (orange)", fontsize=9)


def _plot_one_camera(ax, c2w, rays_o, pts, kept, length: float) -> None:
    """Panel 2: one camera, its rays and their samples coloured by the occupancy grid."""
    _draw_frustum(ax, c2w, 0.08 * length, "tab:blue")
    for o, far in zip(rays_o, pts[:, -1]):
        ax.plot(*np.stack([o, far]).T, color="tab:blue", lw=0.3, alpha=0.4)
    flat = pts.reshape(-1, 3)                                            # (n * S, 3)
    if kept is None:
        ax.scatter(*flat.T, s=2, color="tab:red", depthshade=False, label="samples")
    else:
        keep = kept.reshape(-1)
        ax.scatter(*flat[~keep].T, s=1, color="0.6", alpha=0.5, depthshade=False,
                   label="skipped (empty space)")
        ax.scatter(*flat[keep].T, s=4, color="tab:red", depthshade=False,
                   label="kept by the occupancy grid")
    ax.legend(loc="upper left", fontsize=8, markerscale=3)
    _equal_axes(ax, np.concatenate([c2w[None, :3, 3], c2w[None, :3, 3] + length * c2w[None, :3, 2],
                                    flat]))
    z = c2w[:3, 2]
    ax.view_init(elev=20, azim=float(np.degrees(np.arctan2(z[1], z[0]))) + 90)  # side view


def plot_rays(path, c2ws, rays_o, rays_d, pts, kept=None, camera=None) -> None:
    """The rays figure of the NeRF assignment: cameras, rays and samples, in two 3D panels.

    Left: every camera centre (dots) and its optical axis, and the given rays, as thin lines.
    Right: one camera (a pyramid), its rays among the given ones and their sample points,
    coloured by whether the occupancy grid kept them for the MLP or skipped them as empty
    space, e.g. kept = grid.query(pts.reshape(-1, 3)).reshape(pts.shape[:2]).
    Args:
        c2ws: (M, 4, 4) camera-to-world, OpenCV (the camera looks along +z).
        rays_o, rays_d: (N, 3) origins and unit directions.   pts: (N, S, 3) samples on them.
        kept: (N, S) bool, True where a sample reaches the MLP; None: every dot one colour.
        camera: index into c2ws of the right panel's camera; None: the first ray's camera.
    """
    c2ws, rays_o, rays_d, pts = (np.asarray(a, np.float64) for a in (c2ws, rays_o, rays_d, pts))
    kept = None if kept is None else np.asarray(kept, bool)
    camera, mine = _rays_of_camera(c2ws, rays_o, camera)
    length = float(np.linalg.norm(pts[:, -1] - rays_o, axis=1).max())   # far end of the samples
    fig = plt.figure(figsize=(12, 6))
    _plot_all_cameras(fig.add_subplot(1, 2, 1, projection="3d"), c2ws, rays_o, rays_d, length)
    right = fig.add_subplot(1, 2, 2, projection="3d")
    _plot_one_camera(right, c2ws[camera], rays_o[mine], pts[mine],
                     None if kept is None else kept[mine], length)
    share = "" if kept is None or not mine.any() else f", {kept[mine].mean():.0%} kept"
    right.set_title(f"camera {camera}: {int(mine.sum())} rays x {pts.shape[1]} samples{share}",
                    fontsize=9)
    _save_fig(fig, path)
