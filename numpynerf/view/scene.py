"""What the viewer draws, as plain functions of the cameras, the field and its samples.

Cameras.  The viewer (viser) places a camera by a unit quaternion q = (w, x, y, z) and a
position t, in the OpenCV convention of numpynerf.render.cameras (+z forward, +x right, +y
down), so a pose is exactly a c2w:
    c2w = [[R(q), t], [0, 1]],     R(q) = the rotation matrix of q      (rotation_from_wxyz)
A frustum is drawn from its vertical field of view and aspect ratio,
    fov = 2 atan(H / (2 f_y)),   aspect = W / H,
as the pyramid from the centre to the four points (+-tan(fov/2) aspect, +-tan(fov/2), 1) s / v
in camera space (v = cbrt(tan(fov/2)^2 aspect / 3) keeps its volume fixed, s the scale):
these are K^-1 [u, v, 1] at the image corners (0, 0), (W, 0), (W, H), (0, H) for a centred
pinhole, so the frustum of a training camera encloses exactly the pixels it saw.

Rays and samples.  A chosen camera's rays go through a regular n x n grid of its pixels
(cameras.pixel_to_ray); their samples are the pipeline's (pipeline.ray_samples, the same
bounds, box and sample count as its views), each kept or skipped by the occupancy grid
(RaySamples.occupied) and with its weight w_i = T_i (1 - exp(-sigma_i delta_i)) of NeRF Eq. 3
(pipeline.sample_weights; a skipped sample has sigma = 0, so w = 0).

The live render is views.render_view at the viewer's camera: H rows (the level of detail),
W = round(H aspect) columns, focal f = H / (2 tan(fov/2)), with the run's view settings
(train.runs.view_settings).  Progressive says which H to render next; RenderBudget keeps the
rendering under a share of the wall time, so that training goes on beside it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from numpynerf.eval.export import SkipEmpty, surface_points
from numpynerf.render.cameras import pixel_to_ray, transform
from numpynerf.render.pipeline import ray_samples, sample_weights
from numpynerf.render.views import depth_to_image, render_view

KEPT, SKIPPED = (230, 70, 40), (150, 150, 150)        # sample colours: kept / skipped (uint8)
LOW, HIGH = np.array([40, 40, 140]), np.array([255, 225, 0])   # weight 0 ... the ray's largest
MODES = ("rgb", "depth", "opacity")


# ---------------------------------------------------------------- cameras
def rotation_from_wxyz(wxyz) -> np.ndarray:
    """R (3, 3) float64 of the unit quaternion q = w + x i + y j + z k (normalised first)."""
    w, x, y, z = np.asarray(wxyz, np.float64) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def wxyz_from_rotation(R) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z), w >= 0, of a rotation matrix R (3, 3).

    From the diagonal, 4 w^2 = 1 + tr R and 4 x^2 = 1 + 2 R_00 - tr R (likewise y, z); the
    largest of the four is taken by its square root (no cancellation), the others from the
    off-diagonal sums and differences, e.g. 4 w x = R_21 - R_12, 4 x y = R_01 + R_10.
    """
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    squares = 1 + np.array([tr, 2 * R[0, 0] - tr, 2 * R[1, 1] - tr, 2 * R[2, 2] - tr])
    k = int(np.argmax(squares))
    big = np.sqrt(squares[k]) / 2                    # the largest |component|
    pairs = np.array([[0, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]],
                      [R[2, 1] - R[1, 2], 0, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]],
                      [R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 0, R[1, 2] + R[2, 1]],
                      [R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 0]])
    q = pairs[k] / (4 * big)                         # 4 q_k q_j / (4 q_k)
    q[k] = big
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def c2w_from_pose(wxyz, position) -> np.ndarray:
    """The camera-to-world (4, 4) float64 of a viewer pose: [[R(q), t], [0, 1]]."""
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = rotation_from_wxyz(wxyz), position
    return c2w


def camera_pose(K, c2w, H: int, W: int) -> dict:
    """A training camera as the viewer places a frustum: fov (vertical, radians), aspect
    (W / H), wxyz (4,) and position (3,) (module docstring)."""
    c2w = np.asarray(c2w, np.float64)
    return {"fov": 2.0 * np.arctan(H / (2.0 * K[1, 1])), "aspect": W / H,
            "wxyz": wxyz_from_rotation(c2w[:3, :3]), "position": c2w[:3, 3].copy()}


def frustum_corners(fov: float, aspect: float, wxyz, position, scale: float) -> np.ndarray:
    """(4, 3) world points of the corners of the frustum the viewer draws, in the order of the
    image corners (0, 0), (W, 0), (W, H), (0, H): camera-space (+-x, +-y, 1) s / v."""
    y = np.tan(fov / 2.0)
    x = y * aspect
    v = np.cbrt(x * y / 3.0)                                      # volume normalisation
    unit = np.array([[-x, -y, 1.0], [x, -y, 1.0], [x, y, 1.0], [-x, y, 1.0]])   # (4, 3)
    return transform(c2w_from_pose(wxyz, position), unit * scale / v)


def frustum_scale(c2ws) -> float:
    """A frustum size that suits the rig: 3% of the median camera distance to the origin (the
    drawn depth is s / v, about 0.1 of that distance for a 40 degree fov)."""
    return 0.03 * float(np.median(np.linalg.norm(np.asarray(c2ws)[:, :3, 3], axis=1)))


# ---------------------------------------------------------------- rays and samples
@dataclass
class CameraSamples:
    """The samples of a camera's rays, as the pipeline takes them.

    Attributes:
        origins, ends: (n, 3) each ray's origin and its point at far (the drawn segment).
        pts: (n, S, 3) the sample points.   kept: (n, S) bool, in an occupied cell.
        weights: (n, S) w_i of NeRF Eq. 3 (0 where skipped).
    """
    origins: np.ndarray
    ends: np.ndarray
    pts: np.ndarray
    kept: np.ndarray
    weights: np.ndarray


def camera_rays(K, c2w, H: int, W: int, n_side: int, dist=None):
    """Rays through the centres of an n_side x n_side grid of cells of the H x W image:
    u = (i + 1/2) W / n_side, v = (j + 1/2) H / n_side.  Returns rays_o, rays_d (n_side^2, 3)
    float32, row by row (cameras.pixel_to_ray)."""
    j, i = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")   # (n, n) each
    uv = np.stack([(i.ravel() + 0.5) * W / n_side, (j.ravel() + 0.5) * H / n_side], axis=1)
    rays_o, rays_d = pixel_to_ray(K, np.asarray(c2w, np.float64), uv, dist)
    return rays_o.astype(np.float32), rays_d.astype(np.float32)


def camera_samples(field, view: dict, K, c2w, H: int, W: int, n_side: int = 12,
                   dist=None) -> CameraSamples:
    """The samples of n_side^2 rays of one camera (module docstring) under the view settings
    `view` (runs.view_settings: near, far, n_samples, box, occupancy, importance); only the
    rays that meet the box are returned."""
    rays_o, rays_d = camera_rays(K, c2w, H, W, n_side, dist)
    s = ray_samples(rays_o, rays_d, view["near"], view["far"], view["n_samples"], view["box"],
                    field=field, importance=view["importance"], occupancy=view["occupancy"])
    keep = s.occupied(view["occupancy"])                                 # None: all kept
    kept = np.ones(s.t.size, bool) if keep is None else np.isin(np.arange(s.t.size), keep)
    return CameraSamples(s.origins, s.origins + s.far[:, None] * s.dirs, s.pts,
                         kept.reshape(s.t.shape), sample_weights(field, s, keep))


def sample_colors(samples: CameraSamples, by: str = "occupancy") -> np.ndarray:
    """(n S, 3) uint8 colour of each sample: by "occupancy", KEPT or SKIPPED; by "weight", kept
    samples from LOW (w = 0) to HIGH (the largest w of its ray), skipped ones SKIPPED."""
    kept = samples.kept.reshape(-1)
    colors = np.empty((kept.size, 3), np.uint8)
    colors[~kept] = SKIPPED
    if by == "occupancy":
        colors[kept] = KEPT
        return colors
    top = samples.weights.max(axis=1, keepdims=True)                      # (n, 1)
    share = (samples.weights / np.maximum(top, 1e-12)).reshape(-1, 1)      # (n S, 1) in [0, 1]
    colors[kept] = np.round(LOW + share[kept] * (HIGH - LOW)).astype(np.uint8)
    return colors


# ---------------------------------------------------------------- occupancy and surface
def occupied_centres(occupancy, max_points: int = 60000) -> np.ndarray:
    """(P, 3) float32 centres lo + (i + 1/2) h of the occupied cells of the grid (every k-th
    of them when there are more than max_points, k the smallest that brings them under)."""
    flat = np.flatnonzero(occupancy.occupied)
    flat = flat[::-(-len(flat) // max_points)] if len(flat) > max_points else flat
    ijk = np.stack(np.unravel_index(flat, occupancy.occupied.shape), axis=1)     # (P, 3)
    return (occupancy.lo + (ijk + 0.5) * occupancy.cell_size).astype(np.float32)


def surface(field, occupancy, box: float, resolution: int = 64):
    """The export command's surface point cloud (eval.export.surface_points, with the grid's
    empty cells skipped as rendering skips them): xyz (M, 3), rgb (M, 3) float32."""
    source = field if occupancy is None else SkipEmpty(field, occupancy)
    return surface_points(source, box, resolution)


# ---------------------------------------------------------------- live render
def viewer_camera(wxyz, position, fov: float, aspect: float, height: int):
    """The viewer's camera as a render: c2w (4, 4), H = height, W = round(H aspect),
    focal = H / (2 tan(fov / 2)) (a centred pinhole with the viewer's vertical fov)."""
    W = max(1, int(round(height * aspect)))
    return c2w_from_pose(wxyz, position), int(height), W, height / (2.0 * np.tan(fov / 2.0))


def render_image(field, view: dict, c2w, H: int, W: int, focal: float, mode: str = "rgb",
                 background=None) -> np.ndarray:
    """(H, W, 3) float32 in [0, 1] of views.render_view at c2w with the view settings `view`
    (runs.view_settings) at H x W px and focal f, centred pinhole; mode "rgb", "depth"
    (views.depth_to_image: near white, far black) or "opacity" (acc); background (3,) in
    [0, 1] replaces the run's (None: keep it)."""
    settings = dict(view, H=H, W=W, focal=focal, K=None, dist=None)
    if background is not None:
        settings["background"] = np.asarray(background, np.float32)
    rgb, depth, acc = render_view(field, c2w, **settings)       # (H, W, 3), (H, W), (H, W)
    if mode == "rgb":
        return rgb
    grey = depth_to_image(depth, acc, view["near"], view["far"]) if mode == "depth" else acc
    return np.repeat(grey[..., None], 3, axis=2).astype(np.float32)


class Progressive:
    """Which image height to render next for one viewer camera: levels[0] as soon as the
    camera moves, each next level once it has been still for still_s seconds, then nothing
    (or, with refresh_s, the finest level again every refresh_s: a field that trains)."""

    def __init__(self, levels=(64, 128, 256), still_s: float = 0.3, refresh_s=None):
        self.levels, self.still_s, self.refresh_s = tuple(levels), still_s, refresh_s
        self.key, self.level, self.changed_at, self.done_at = None, 0, 0.0, 0.0

    def next_height(self, key, now: float) -> int | None:
        """The height to render for the camera `key` (any comparable pose) at time now."""
        if key != self.key:
            self.key, self.level, self.changed_at = key, 0, now
        if self.level >= len(self.levels):
            if self.refresh_s is None or now - self.done_at < self.refresh_s:
                return None
            self.level = len(self.levels) - 1
        if self.level > 0 and now - self.changed_at < self.still_s:
            return None
        return self.levels[self.level]

    def rendered(self, now: float) -> None:
        """The height next_height gave is on screen: go on to the next level."""
        self.level, self.done_at = self.level + 1, now

    def restart(self) -> None:
        """Render again from the coarsest level (a display setting changed)."""
        self.level = 0


class RenderBudget:
    """Renders allowed while their seconds stay within `share` of the wall time since start:
        spent + (the next render's estimate) <= share (now - start),
    the estimate being the last render's seconds per pixel times the next one's pixels (0
    before the first render).  A render is never cut short, so the share can exceed `share`
    by as much as one estimate misses."""

    def __init__(self, share: float = 1.0, clock=time.perf_counter):
        self.share, self.clock, self.start = share, clock, clock()
        self.spent, self.per_pixel = 0.0, 0.0

    def allows(self, pixels: int) -> bool:
        return self.spent + self.per_pixel * pixels <= self.share * (self.clock() - self.start)

    def charge(self, seconds: float, pixels: int) -> None:
        self.spent += seconds
        self.per_pixel = seconds / max(pixels, 1)
