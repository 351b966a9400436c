"""Scene normalisation of a hand-held capture: where the scene is, how big, and the ray bounds.

A capture's poses come in the units and the origin COLMAP happened to pick.  The field covers
a fixed box around the origin, so the cameras are moved and scaled first (rotations kept):

    centre   p = argmin_p sum_i ||P_i (p - o_i)||^2,   P_i = I - z_i z_i^T
             the point closest, in least squares, to every camera's optical axis (o_i the
             centre of camera i, z_i its unit viewing direction, the OpenCV +z column of its
             c2w; P_i projects onto the plane across that axis, so ||P_i (p - o_i)|| is the
             distance of p from the axis).  Setting the gradient to 0:
                 (sum_i P_i) p = sum_i P_i o_i          (3 x 3, solved once)
    scale    s = 1 / mean_i ||o_i - p||: the cameras sit at mean distance 1 from the centre
    poses    o_i' = s (o_i - p),  R_i' = R_i                   (c2w stays OpenCV)

Then, with d_i = ||o_i'|| the cameras' distances from the centre:

    near     0.1 min_i d_i   (nothing is closer to a camera than a tenth of its distance)
    contract (mip-NeRF 360, render/contraction.py): the unit ball, inside the cameras' ring,
             holds the object; the field covers the contracted world, box 2;
             far = 64 max_i d_i, where contract() is within 1/64 of radius 2 (less than one
             cell of a 129^3 grid over [-2, 2]^3: 4/128 = 1/32)
    box      a bounded box of half-size b = aabb_scale / (2 * 0.33 D), D = mean_i ||o_i - p||
             in the file's units: instant-ngp scales a transforms.json by 0.33 so that the
             object fits its unit cube (half-size 1/2) and aabb_scale multiplies that cube;
             far = max_i d_i + sqrt(3) b, the farthest corner from the farthest camera.
             An LLFF capture gives the object's radius r in its own units instead (from
             its per-view depth bounds, data/llff.object_radius): b = s r.

Which space.  A capture trains in the bounded box with a learned colour per direction behind
it (SPACE, ENVIRONMENT_ROWS; fields/environment.py), chosen by measurement on ngp_fox at
--downscale 8 (135 x 240), 3 minutes of training each, two runs side by side on one core each
(docs/results/fox_space_*_3min.json; validation PSNR / SSIM over the 7 held-out frames):
    box 20.87 / 0.546  vs  contract 20.09 / 0.495      (822 and 828 steps)
    box + environment 20.69 / 0.535  vs  contract 19.89 / 0.487      (612 and 620 steps)
    box + environment 20.93 / 0.542  vs  box 20.76 / 0.540      (782 and 805 steps)
The contraction spends half of each axis of the grid on the background, so the object gets
half the cells a bounded box of the same R gives it; on this capture the room behind the fox
is a wall about as far as the cameras, which the box (aabb_scale 4) already holds.
--space contract keeps the unbounded alternative.

A removed background.  Photos whose background was cut out and filled with one colour (white,
as llff_milk ships) have nothing behind the object to learn: a learned environment map starts
grey and takes thousands of steps to reach white at the colour head's learning rate, and the
field fills the box with white fog meanwhile.  So when at least BORDER_SHARE of the pixels
on every photo's border (a BORDER-pixel frame) lie within BORDER_TOLERANCE of one colour
(their median over all photos), that colour is the scene's fixed background and the capture
learns no environment (border_background, with_removed_background).

Guards (DataError, one line naming the file): the optical axes all parallel (sum_i P_i
singular: no point is closest), the centre behind more than half of the cameras
(z_i . (p - o_i) <= 0: the cameras look away from each other), and bounds that are not
finite or have near <= 0 or far <= near.
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.checks import DataError
from numpynerf.render.contraction import CONTRACTED_BOX

NGP_SCALE = 0.33        # instant-ngp's scale of a transforms.json's positions
NEAR_SHARE = 0.1        # near = NEAR_SHARE * the nearest camera's distance from the centre
FAR_CONTRACTED = 64.0   # contract: far = FAR_CONTRACTED * the farthest camera's distance
SPACE = "box"           # a capture's default space, and the rows of its environment map:
ENVIRONMENT_ROWS = 16   # measured on the fox against the contraction (docs/results/fox_space_*)
BORDER = 2              # a removed background: the frame of pixels looked at,
BORDER_SHARE = 0.95     # the share of them that must match one colour in every photo,
BORDER_TOLERANCE = 0.04  # within this (max over R, G, B; colours in [0, 1])


def axes_centre(c2ws, where: str) -> np.ndarray:
    """p (3,) float64: the point closest to every optical axis (least squares, see above).

    c2ws: (N, 4, 4) OpenCV camera-to-world.  Raises DataError (naming `where`) when the axes
    are parallel or p lies behind more than half of the cameras."""
    c2ws = np.asarray(c2ws, np.float64)
    z, o = c2ws[:, :3, 2], c2ws[:, :3, 3]                              # (N, 3) each
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    P = np.eye(3) - z[:, :, None] * z[:, None, :]                      # (N, 3, 3) projectors
    A, b = P.sum(axis=0), np.einsum("nij,nj->i", P, o)
    if np.linalg.cond(A) > 1e8:
        raise DataError(f"{where}: the cameras' optical axes are all parallel; no point is "
                        "closest to them (a capture must look at a common scene)")
    p = np.linalg.solve(A, b)
    behind = int(np.sum(np.einsum("nj,nj->n", z, p - o) <= 0))
    if 2 * behind > len(c2ws):
        raise DataError(f"{where}: the cameras point away from each other: the point nearest "
                        f"to all optical axes is behind {behind} of {len(c2ws)} cameras")
    return p


def check_bounds(near: float, far: float, where: str) -> None:
    """DataError unless 0 < near < far, both finite."""
    if not (np.isfinite(near) and np.isfinite(far) and 0 < near < far):
        raise DataError(f"{where}: absurd ray bounds near {near!r}, far {far!r}; expected "
                        "finite 0 < near < far")


def normalise_capture(c2ws, where: str, aabb_scale=None, radius=None) -> tuple:
    """The capture moved to its centre and scaled (module docstring).

    Args:
        c2ws: (N, 4, 4) OpenCV camera-to-world, in the file's units (every frame).
        aabb_scale: the file's aabb_scale (None: 1), for the bounded box.
        radius: the object's radius in the file's units (an LLFF capture): the bounded box
            is then [-s radius, s radius]^3, whatever aabb_scale.
    Returns:
        centre (3,), scale s, and a function that maps (M, 4, 4) c2ws to the normalised
        frame (float32), and bounds {"contract": (box, near, far), "box": (box, near, far)}.
    """
    c2ws = np.asarray(c2ws, np.float64)
    centre = axes_centre(c2ws, where)
    dist = np.linalg.norm(c2ws[:, :3, 3] - centre, axis=1)             # (N,) file units
    if not np.all(np.isfinite(dist)) or dist.mean() <= 0:
        raise DataError(f"{where}: the cameras' distances from their centre are not finite "
                        "and positive")
    scale = 1.0 / dist.mean()
    d = dist * scale                                                    # (N,) mean 1
    near = NEAR_SHARE * d.min()
    b = (1.0 if aabb_scale is None else float(aabb_scale)) / (2 * NGP_SCALE * dist.mean()) \
        if radius is None else float(radius) * scale
    bounds = {"contract": (CONTRACTED_BOX, near, FAR_CONTRACTED * d.max()),
              "box": (b, near, d.max() + np.sqrt(3) * b)}
    for box, lo, hi in bounds.values():
        check_bounds(lo, hi, where)

    def move(m):
        out = np.array(m, np.float64)
        out[:, :3, 3] = (out[:, :3, 3] - centre) * scale
        return out.astype(np.float32)
    return centre, scale, move, bounds


def capture_scene_keys(c2ws_all, where: str, aabb_scale=None, space: str = SPACE,
                       radius=None):
    """The Scene fields of a normalised capture (data/scene.py): (move, keys) with keys, the
    keyword arguments of Scene, space, environment (the rows of the learned background behind
    the box), space_bounds, box, near, far (of `space`) and normalisation (one line for the
    user); move maps c2ws.  radius: as normalise_capture."""
    centre, scale, move, bounds = normalise_capture(c2ws_all, where, aabb_scale, radius)
    box, near, far = bounds[space]
    line = (f"scene normalised: centre ({', '.join(f'{c:.3g}' for c in centre)}) = the point "
            f"nearest the optical axes, scale {scale:.4g} (cameras at mean distance 1)")
    return move, {"space": space, "environment": ENVIRONMENT_ROWS, "space_bounds": bounds,
                  "box": box, "near": near, "far": far, "normalisation": line}


def border_background(images) -> np.ndarray | None:
    """The one colour (3,) float32 of a removed background, or None (module docstring).

    images: (N, H, W, 3) float32 in [0, 1], the photos (H, W > 2 BORDER)."""
    images = np.asarray(images)
    frame = np.concatenate([images[:, :BORDER].reshape(len(images), -1, 3),
                            images[:, -BORDER:].reshape(len(images), -1, 3),
                            images[:, :, :BORDER].reshape(len(images), -1, 3),
                            images[:, :, -BORDER:].reshape(len(images), -1, 3)], axis=1)
    colour = np.median(frame.reshape(-1, 3), axis=0)                   # (3,)
    close = np.abs(frame - colour).max(axis=2) <= BORDER_TOLERANCE     # (N, border pixels)
    return colour.astype(np.float32) if close.mean(axis=1).min() >= BORDER_SHARE else None


def with_removed_background(keys: dict, images) -> dict:
    """A capture's Scene fields (capture_scene_keys' keys) with a removed background
    (border_background): background, environment 0 and a phrase on the normalisation line;
    unchanged when the photos (the training images) show a real background."""
    colour = border_background(images)
    if colour is None:
        return keys
    rgb = ", ".join(f"{c:.2f}" for c in colour)
    return dict(keys, background=tuple(float(c) for c in colour), environment=0,
                normalisation=f"{keys['normalisation']}; background removed: every photo's "
                f"border is one colour ({rgb}), the fixed --background; no environment map")
