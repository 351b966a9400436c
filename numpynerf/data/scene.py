"""A scene: the posed images a NeRF trains on, its cameras and what the data says of its space.

Every loader builds one (numpynerf.data.lookup.load_scene picks the loader): the lego npz,
a Blender folder, an LLFF capture, a transforms.json capture and the built-in synthetic
scene.  Training, evaluation, rendering and the viewer read its fields; nothing else about a
data set's layout reaches them.

Cameras are OpenCV camera-to-world matrices (+z forward, +y down, +x right), pixel centres at
+0.5; a scene without K has the centred pinhole K = [[f, 0, W/2], [0, f, H/2], [0, 0, 1]].
Fields that a layout does not have are None (a capture has no test poses; the npz no K).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

LAYOUTS = ("npz", "blender", "llff", "transforms.json", "synthetic")


@dataclass
class Scene:
    """The training, validation and test views of one scene, and its space.

    Images and cameras:
        images_train: (N, H, W, 3) float32 in [0, 1].   c2ws_train: (N, 4, 4) float32.
        images_val: (V, H, W, 3) float32 in [0, 1].     c2ws_val: (V, 4, 4) float32.
        c2ws_test: (T, 4, 4) float32 test poses (the npz's and Blender's; None for a capture,
            whose test split is its held-out frames: the validation views).
        images_test: (T, H, W, 3) float32, when the data has them (a Blender test split).
        focal: float, the focal length in pixels at H x W (fx when K is given).
        K: (3, 3) intrinsics (a capture: fx, fy, cx, cy), or None for the centred pinhole.
        dist: (4,) lens distortion k1, k2, p1, p2 (OpenCV's model, transforms.json), or None.
    The space (None: the configuration's own setting is kept, numpynerf.train.runs):
        near, far: the data's ray bounds.   box: the scene box half-size b, [-b, b]^3.
        forward_facing: an LLFF capture, whose rays go to NDC (render/ndc.py).
        space, environment, space_bounds: a normalised capture (data/capture.py): the space
            it chose ("box" or "contract"), the rows of its learned background, and
            {space: (box, near, far)} for each space.
        normalisation: one line saying how a capture was centred and scaled.
        background: (R, G, B) of a capture whose photos' background was removed (one colour
            at every border, data/capture.border_background), else None.
    Where it came from:
        layout: one of LAYOUTS.   origin: one line for the user (file, flag, layout).
        holdout: a capture's every holdout-th frame from 0 is held out (val = test), or None.
        note: what the loader wants the user to know (skipped frames), or None.
        cache: the cache entry of prepared images (numpynerf.data.cache), or None.
    Render paths and the capture's own records:
        c2ws_spiral: (F, 4, 4) an LLFF capture's spiral video path.
        c2ws_orbit: (F, 4, 4) a transforms.json capture's orbit video path.
        bounds: (N_all, 2) an LLFF capture's per-image (near, far) depth bounds, scaled.
        capture_frame: (c2w_mean, s), the recentring of an LLFF capture (llff.capture_poses).
        aabb_scale: a transforms.json capture's aabb_scale, or None.
        acc_train, acc_val: (N, H, W) float32 true opacities (the synthetic scene only).
    """
    images_train: np.ndarray
    c2ws_train: np.ndarray
    images_val: np.ndarray
    c2ws_val: np.ndarray
    focal: float
    c2ws_test: np.ndarray | None = None
    images_test: np.ndarray | None = None
    K: np.ndarray | None = None
    dist: np.ndarray | None = None
    near: float | None = None
    far: float | None = None
    box: float | None = None
    forward_facing: bool = False
    space: str | None = None
    environment: int | None = None
    space_bounds: dict | None = None
    normalisation: str | None = None
    background: tuple | None = None
    layout: str = "npz"
    origin: str = ""
    holdout: int | None = None
    note: str | None = None
    cache: object = None
    c2ws_spiral: np.ndarray | None = None
    c2ws_orbit: np.ndarray | None = None
    bounds: np.ndarray | None = None
    capture_frame: tuple | None = None
    aabb_scale: float | None = None
    acc_train: np.ndarray | None = None
    acc_val: np.ndarray | None = None

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"Scene: layout must be one of {LAYOUTS}, got {self.layout!r}")
        self.focal = float(self.focal)

    @property
    def H(self) -> int:
        """Image height in pixels (every split has the same size)."""
        return int(np.shape(self.images_train)[1])

    @property
    def W(self) -> int:
        """Image width in pixels."""
        return int(np.shape(self.images_train)[2])

    @property
    def is_capture(self) -> bool:
        """A photo capture (LLFF or transforms.json): its held-out frames are its test split."""
        return self.layout in ("llff", "transforms.json")

    @property
    def video_path(self) -> np.ndarray | None:
        """The poses of the novel-view video: the test poses, else a capture's own path."""
        return next((p for p in (self.c2ws_test, self.c2ws_spiral, self.c2ws_orbit)
                     if p is not None), None)

    def replace(self, **changes) -> "Scene":
        """A copy with `changes` (dataclasses.replace)."""
        return dataclasses.replace(self, **changes)
