"""Where the data is: the lookup (flag, then $NUMPYNERF_DATA, then ./data/) and the loaders it picks.

`load_scene` is the one entry of the demos and benchmarks for a NeRF scene (a lego .npz, a
Blender folder, an LLFF capture, an instant-ngp / nerfstudio transforms.json capture, or the
built-in synthetic scene); `load_fox` the one for the 2D lesson's photo.
"""
from __future__ import annotations

import os
from pathlib import Path

from numpynerf.data import scenes
from numpynerf.data.blender import is_blender_folder, load_blender
from numpynerf.data.checks import DataError
from numpynerf.data.images import load_image, sample_image_path
from numpynerf.data.llff import is_llff_folder, load_llff
from numpynerf.data.ngp import is_ngp_folder, load_ngp
from numpynerf.data.npz import downsample, load_lego
from numpynerf.data.object_npz import downsample_K


def locate_data_file(name: str, flag_value=None, flag_name: str = "--image"):
    """Find a data file and say where it came from.

    Lookup order: the explicit flag value (it must exist), else $NUMPYNERF_DATA/<name>
    ($NUMPYNERF_DATA names a folder), else ./data/<name> (relative to the working directory).
    Returns:
        path: Path of the file, or None when it is nowhere.
        source: "<flag_name> flag", "$NUMPYNERF_DATA" or "./data"; None when path is None.
    """
    if flag_value is not None:
        path = Path(flag_value).expanduser()
        if not path.is_file():
            what = "is a folder, not a file" if path.is_dir() else "no such file"
            raise DataError(f"{flag_name} {str(flag_value)!r}: {what}")
        return path, f"{flag_name} flag"
    env = os.environ.get("NUMPYNERF_DATA")
    if env:
        folder = Path(env).expanduser()
        if not folder.is_dir():
            raise DataError(f"$NUMPYNERF_DATA={env!r} is not a folder (it should name the "
                            f"folder that holds {name})")
        if (folder / name).is_file():
            return folder / name, "$NUMPYNERF_DATA"
    local = Path.cwd() / "data" / name
    if local.is_file():
        return local, "./data"
    return None, None


def load_folder(folder: Path, resolution: int, background, capture: dict, flag: str):
    """A scene folder by its layout: Blender (transforms_*.json), LLFF (poses_bounds.npy) or
    instant-ngp / nerfstudio (transforms.json), tried in that order.

    capture: downscale, skip_missing, holdout for the two capture layouts (Blender folders
    follow `resolution`).  Returns (the Scene, the layout's name for the origin line).
    """
    background = (0, 0, 0) if background is None else background
    if is_blender_folder(folder):
        return load_blender(folder, resolution, background=background), "Blender folder"
    holdout = capture.get("holdout", 8)           # a capture's test split: its held-out frames
    if is_llff_folder(folder):
        scene = load_llff(folder, capture.get("downscale", 1), holdout)
        return scene, f"LLFF capture, {scene.W} x {scene.H} px"
    if is_ngp_folder(folder):
        scene = load_ngp(folder, capture.get("downscale", 1), background,
                         capture.get("skip_missing", False), holdout)
        note = f"; {scene.note}" if scene.note else ""
        return scene, f"transforms.json capture, {scene.W} x {scene.H} px{note}"
    raise DataError(f"{flag} {str(folder)!r}: not a scene folder; looked for "
                    "transforms_train.json (Blender), poses_bounds.npy (LLFF) and "
                    "transforms.json (instant-ngp / nerfstudio)")


def load_scene(data=None, resolution: int = 100, synthetic: bool = False, background=None,
               flag: str = "--data", **capture):
    """The training scene, wherever it is: the one loader of the demos and benchmarks.

    Lookup: the `data` flag value (a lego .npz, or a scene folder: Blender, LLFF or
    transforms.json, see load_folder; capture= downscale, skip_missing, holdout), else
    $NUMPYNERF_DATA/lego_200x200.npz, else ./data/lego_200x200.npz, else (or with
    synthetic=True) the built-in synthetic scene (numpynerf.data.scenes).  Images are brought to
    `resolution` px by box filtering (data.downsample), the focal length with them.
    Args:
        background: (3,) colour the Blender folder's RGBA images are composited over (None:
            black, the npz's own background).  An npz is over black already.
    Returns:
        scene: a Scene (numpynerf.data.scene: float32 images, cameras, focal, its space ...).
        origin: one line saying where the scene came from, for the user (also scene.origin).
    """
    if not synthetic and data is not None and Path(data).expanduser().is_dir():
        scene, layout = load_folder(Path(data).expanduser(), resolution, background, capture,
                                    flag)
        scene = scene.replace(origin=f"data: {data}  [{layout}, {flag} flag]")
        return scene, scene.origin
    path, source = (None, None) if synthetic else locate_data_file("lego_200x200.npz", data, flag)
    if path is None:
        note = "" if synthetic else " (no lego_200x200.npz found)"
        scene = scenes.training_scene(H=resolution, W=resolution).replace(
            origin=f"data: built-in synthetic scene at {resolution} px{note}")
        return scene, scene.origin
    scene = load_lego(path)
    if scene.K is not None:                              # one's own object (data/object_npz.py)
        scene = _resized_object(scene, resolution, path, source)
        return scene, scene.origin
    if scene.H != scene.W or scene.H % resolution:
        raise DataError(f"--resolution {resolution}: must divide the stored size "
                        f"{scene.H}x{scene.W} of {path}")
    factor = scene.H // resolution
    (train, focal), (val, _) = (downsample(images, scene.focal, factor)
                                for images in (scene.images_train, scene.images_val))
    scene = scene.replace(images_train=train, images_val=val, focal=focal,
                          origin=f"data: {path}  [{source}]")
    return scene, scene.origin


def _resized_object(scene, resolution: int, path, source):
    """An object npz brought to about `resolution` px on its longer side: blocks of
    k = round(longer side / resolution) pixels (capture makes the sides multiples of 8, or
    the --resolution it was given, so k = 2, 4 or 8 divides them), K / k."""
    long = max(scene.H, scene.W)
    k = max(1, round(long / resolution))
    if scene.H % k or scene.W % k:
        fits = [long // d for d in range(1, long + 1) if scene.H % d == 0 and scene.W % d == 0]
        raise DataError(f"--resolution {resolution}: {path} holds {scene.W} x {scene.H} "
                        f"photos, which blocks of {k} px do not divide; resolutions (the "
                        f"longer side) that do: {', '.join(map(str, fits[:8]))}")
    (train, _), (val, _) = (downsample(images, scene.focal, k)
                            for images in (scene.images_train, scene.images_val))
    K = downsample_K(scene.K, k)
    return scene.replace(images_train=train, images_val=val, K=K, focal=float(K[0, 0]),
                         origin=f"data: {path}  [{source}, your own object, "
                         f"{train.shape[2]} x {train.shape[1]} px]")


def load_fox(flag=None, fallback: str = "photo"):
    """The 2D lesson's image: the --image flag, else fox.jpg ($NUMPYNERF_DATA, ./data).

    Without fox.jpg: fallback "photo" takes matplotlib's sample photo (sample_image_path),
    "synthetic" a made-up 512 x 512 image (field2d.synthetic_image), for benchmarks that must
    not depend on matplotlib's data.
    Returns:
        image: (H, W, 3) float32 in [0, 1].
        origin: one line saying which image it is, for the user.
    """
    path, source = locate_data_file("fox.jpg", flag, "--image")
    if path is not None:
        return load_image(path), f"image: {path}  [{source}]"
    if fallback == "synthetic":
        return scenes.synthetic_image(512, 512), "image: synthetic 512 x 512 (no fox.jpg found)"
    path = sample_image_path()
    return load_image(path), f"image: {path}  [matplotlib's sample data (no fox.jpg found)]"
