"""Writers for the results people look at: PNG images, GIFs, curves, strips, JSON.

Every writer goes through a temporary file and `os.replace`, so a killed run never leaves a
half-written figure or JSON behind.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")            # files only, no screen needed
import imageio.v3 as iio         # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np               # noqa: E402


def _atomic(path, write, suffix):
    """Call write(tmp_path) then move tmp_path onto path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)             # mkstemp makes 0600 files; outputs are for reading
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) or (H, W) floats in [0, 1] -> uint8 (clipped)."""
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path, image: np.ndarray) -> None:
    """Write an (H, W, 3) / (H, W) float image in [0, 1] (or uint8) as PNG."""
    data = image if image.dtype == np.uint8 else to_uint8(image)
    _atomic(path, lambda tmp: iio.imwrite(tmp, data, extension=".png"), ".png")


def save_gif(path, frames, fps: int = 15) -> None:
    """Write a looping GIF from a list of (H, W, 3) float/uint8 frames."""
    data = np.stack([f if f.dtype == np.uint8 else to_uint8(f) for f in frames])
    _atomic(path, lambda tmp: iio.imwrite(tmp, data, extension=".gif",
                                          duration=1000 / fps, loop=0), ".gif")


def save_json(path, obj) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, default=float)
            f.write("\n")
    _atomic(path, write, ".json")


def _save_fig(fig, path) -> None:
    _atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"), ".png")
    plt.close(fig)


def plot_curves(path, curves: dict, xlabel: str, ylabel: str = "PSNR (dB)", title: str = "") -> None:
    """curves: label -> (x list, y list); one line each."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, (x, y) in curves.items():
        ax.plot(x, y, label=label, marker="." if len(x) < 30 else None)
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


def plot_rays(path, c2ws, rays_o, rays_d, pts, scale: float = 0.4) -> None:
    """Cameras (as small pyramids), rays and their samples of one batch, in 3D.

    c2ws: (M, 4, 4);  rays_o, rays_d: (R, 3);  pts: (R, S, 3), R <= ~100.
    """
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    corners = np.array([[-1, -1, 1.5], [1, -1, 1.5], [1, 1, 1.5], [-1, 1, 1.5]]) * scale / 1.5
    for c2w in c2ws:
        o, R = c2w[:3, 3], c2w[:3, :3]
        w = corners @ R.T + o                                   # (4, 3) frustum corners
        for k in range(4):
            ax.plot(*np.stack([o, w[k]]).T, color="tab:blue", lw=0.5)
            ax.plot(*np.stack([w[k], w[(k + 1) % 4]]).T, color="tab:blue", lw=0.5)
    far = pts[:, -1]
    for o, f in zip(rays_o, far):
        ax.plot(*np.stack([o, f]).T, color="tab:orange", lw=0.4, alpha=0.6)
    ax.scatter(*pts.reshape(-1, 3).T, s=1, color="black")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.set_title(f"{len(c2ws)} cameras, {len(rays_o)} rays x {pts.shape[1]} samples")
    _save_fig(fig, path)
