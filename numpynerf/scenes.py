"""The built-in synthetic scene: a toy lego of boxes and spheres with known ground truth.

It lets demos/train_lego.py run without the lego data, and gives tests a scene whose density,
colour and images are known exactly.  Everything is analytic:

    sd_k(x)    signed distance to primitive k (< 0 inside)
                 box:    q = |x - c| - h,  sd = ||max(q, 0)|| + min(max_j q_j, 0)
                 sphere: sd = ||x - c|| - r
    sigma_k(x) = SIGMA_MAX * sigmoid(-SHARPNESS * sd_k(x))     a slightly smoothed solid
    sigma(x)   = max_k sigma_k(x),  c(x) = c_k(x) of that k     densest wins; ties: first k
    c_k(x)     = albedo_k * (AMBIENT + (1 - AMBIENT) * max(n_k(x) . l, 0))

c_k is Lambertian shading under one fixed light l, baked in: it depends on the position only,
never on the viewing direction, so a NeRF can fit it exactly; it only makes faces visible.
n_k is the outward normal (for a box, of the face whose slab is nearest).

All primitives lie in [-1.2, 1.2]^3, world z is up.  Cameras sit on a sphere of radius 4.03
around the origin and look at it (OpenCV convention, as in the lego data).  Images are made
with the project's own renderer (render.volrend) over a black background, so the data set is
exactly what a perfect NeRF with this field would render.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from numpynerf.cameras import get_rays, intrinsics
from numpynerf.rays import deltas, sample_along_rays
from numpynerf.render import volrend

SIGMA_MAX = 50.0          # density inside a primitive
SHARPNESS = 100.0         # 1 / length: sigma goes from 12% to 88% over 4 / SHARPNESS = 0.04
MARGIN = 12.0 / SHARPNESS  # beyond this distance sigma_k < SIGMA_MAX * e^-12: treated as 0
AMBIENT = 0.4             # share of the albedo a face turned away from the light keeps
LIGHT = np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0])   # (3,) unit
NEAR, FAR, RADIUS = 2.0, 6.0, 4.03  # ray bounds and camera distance of the lego data
FOCAL_PER_WIDTH = 1.3888889       # lego: 1111.11 px at 800 px (277.78 at 200)
TEST_ELEVATION = 30.0             # degrees, of the 60 poses on a circle (c2ws_test)

Primitive = namedtuple("Primitive", "name kind centre size albedo")
# size: (3,) half-extents of a box, or the radius of a sphere.  Order matters for ties only.
PRIMITIVES = (
    Primitive("plate", "box", (0.0, 0.0, -0.55), (1.0, 0.75, 0.07), (0.75, 0.75, 0.75)),
    Primitive("red block", "box", (-0.45, -0.25, -0.28), (0.35, 0.3, 0.2), (0.9, 0.15, 0.1)),
    Primitive("yellow block", "box", (0.35, 0.3, -0.18), (0.3, 0.3, 0.3), (0.95, 0.8, 0.1)),
    Primitive("blue pillar", "box", (0.7, -0.45, 0.22), (0.09, 0.09, 0.7), (0.15, 0.35, 0.9)),
    Primitive("green ball", "sphere", (-0.45, -0.25, 0.17), 0.25, (0.2, 0.8, 0.3)),
    Primitive("pink ball", "sphere", (0.35, 0.3, 0.37), 0.25, (0.85, 0.25, 0.75)),
)


def _half_size(prim: Primitive) -> np.ndarray:
    """(3,) float32 half-extents of the primitive's axis-aligned bounding box."""
    return np.broadcast_to(np.asarray(prim.size, dtype=np.float32), (3,))


def _distance_and_normal(prim: Primitive, x: np.ndarray):
    """Signed distance sd (M,) and outward normal n (M, 3) at points x (M, 3) relative to c."""
    if prim.kind == "sphere":
        norm = np.linalg.norm(x, axis=1)                           # (M,)
        normal = x / np.maximum(norm, 1e-9)[:, None]               # (M, 1) broadcast
        return norm - prim.size, normal
    q = np.abs(x) - _half_size(prim)                               # (M, 3), > 0 outside a slab
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)           # (M,)
    sd = outside + np.minimum(q.max(axis=1), 0.0)                  # (M,)
    axis = q.argmax(axis=1)                                        # (M,) nearest face's axis
    normal = np.zeros_like(x)
    rows = np.arange(len(x))
    normal[rows, axis] = np.where(x[rows, axis] < 0, -1.0, 1.0)    # +-e_axis
    return sd, normal


def scene_density_color(pts: np.ndarray, sharpness: float = SHARPNESS):
    """Density and colour of the scene at points (formulas in the module docstring).

    Each primitive is evaluated only inside its bounding box grown by MARGIN (elsewhere its
    sigma_k < SIGMA_MAX e^-12 is taken as 0), which skips most of the work.

    Args:
        pts: (P, 3) world points.
        sharpness: 1 / length of the sigmoid edge; larger is a harder surface.
    Returns:
        sigma: (P,) float32 >= 0.    rgb: (P, 3) float32 in [0, 1] (0 where sigma is 0).
    """
    pts = np.asarray(pts, dtype=np.float32)
    sigma = np.zeros(len(pts), dtype=np.float32)
    rgb = np.zeros((len(pts), 3), dtype=np.float32)
    for prim in PRIMITIVES:
        x = pts - np.asarray(prim.centre, dtype=np.float32)        # (P, 3), (3,) broadcast
        near = np.flatnonzero(np.all(np.abs(x) <= _half_size(prim) + MARGIN, axis=1))
        sd, normal = _distance_and_normal(prim, x[near])           # (M,), (M, 3)
        # sigmoid(-s sd) = 1 / (1 + exp(s sd)); exp is safe: |sd| <= MARGIN * sqrt(3) here.
        sigma_k = SIGMA_MAX / (1.0 + np.exp(sharpness * sd))       # (M,)
        denser = sigma_k > sigma[near]                             # strict: ties keep the first
        idx = near[denser]
        shade = AMBIENT + (1 - AMBIENT) * np.maximum(normal[denser] @ LIGHT, 0.0)   # (m,)
        sigma[idx] = sigma_k[denser]
        rgb[idx] = shade[:, None] * np.asarray(prim.albedo)        # (m, 1) * (3,)
    return sigma, rgb


def scene_interval(rays_o: np.ndarray, rays_d: np.ndarray, near=NEAR, far=FAR):
    """Where each ray can meet the scene: [t_enter, t_exit] within [near, far].

    Slab method per primitive box (grown by MARGIN): t_lo = max_j min(t1_j, t2_j),
    t_hi = min_j max(t1_j, t2_j), t_{1,2} = (c -+ h - o) / d; then the union over primitives.
    Args:
        rays_o, rays_d: (N, 3) origins and unit directions.
    Returns:
        t_enter, t_exit: (N,) float32; t_exit <= t_enter where the ray meets nothing.
    """
    d = np.where(np.abs(rays_d) < 1e-12, 1e-12, rays_d)             # no division by 0
    t_enter = np.full(len(d), np.inf)
    t_exit = np.full(len(d), -np.inf)
    for prim in PRIMITIVES:
        half = _half_size(prim) + MARGIN
        t1 = (np.asarray(prim.centre) - half - rays_o) / d          # (N, 3)
        t2 = (np.asarray(prim.centre) + half - rays_o) / d          # (N, 3)
        t_lo = np.maximum(np.minimum(t1, t2).max(axis=1), near)     # (N,)
        t_hi = np.minimum(np.maximum(t1, t2).min(axis=1), far)      # (N,)
        hit = t_hi > t_lo
        t_enter[hit] = np.minimum(t_enter[hit], t_lo[hit])
        t_exit[hit] = np.maximum(t_exit[hit], t_hi[hit])
    return t_enter.astype(np.float32), t_exit.astype(np.float32)


def render_rays(rays_o, rays_d, n_samples: int = 128, near=NEAR, far=FAR):
    """Render rays of the scene with volrend over black (NeRF Eq. 3), no jitter.

    The S samples are stratified (bin starts) over [t_enter, t_exit] of scene_interval, not
    over [near, far]: the same result, since sigma is 0 outside, at a finer spacing.
    Rays that meet no primitive are black with acc = 0 and cost nothing.
    Args:
        rays_o, rays_d: (N, 3) float32 origins and unit directions.
        n_samples: S.
    Returns:
        rgb: (N, 3) float32.   acc: (N,) float32, the opacity 1 - T_{S+1} of each ray.
    """
    rgb = np.zeros((len(rays_d), 3), dtype=np.float32)
    acc = np.zeros(len(rays_d), dtype=np.float32)
    t_enter, t_exit = scene_interval(rays_o, rays_d, near, far)
    hit = np.flatnonzero(t_exit > t_enter)
    if hit.size == 0:
        return rgb, acc
    t, pts = sample_along_rays(rays_o[hit].astype(np.float32), rays_d[hit].astype(np.float32),
                               t_enter[hit], t_exit[hit], n_samples, perturb=False)
    sigma, color = scene_density_color(pts.reshape(-1, 3))          # (N_hit * S, ...)
    out, _ = volrend(sigma.reshape(t.shape), color.reshape(t.shape + (3,)),  # (N_hit, S[, 3])
                     deltas(t, t_exit[hit]))
    rgb[hit], acc[hit] = out["rgb"], out["acc"]
    return rgb, acc


def render_image(H: int, W: int, focal: float, c2w: np.ndarray, n_samples: int = 128,
                 chunk: int = 8192):
    """One H x W view of the scene, `chunk` rays at a time so memory stays bounded.

    Returns:
        rgb: (H, W, 3) float32 in [0, 1].   acc: (H, W) float32 opacity.
    """
    rays_o, rays_d = get_rays(H, W, intrinsics(focal, H, W), np.asarray(c2w, np.float64))
    rgb = np.empty((H * W, 3), dtype=np.float32)
    acc = np.empty(H * W, dtype=np.float32)
    for i in range(0, H * W, chunk):
        rgb[i:i + chunk], acc[i:i + chunk] = render_rays(rays_o[i:i + chunk],
                                                         rays_d[i:i + chunk], n_samples)
    return rgb.reshape(H, W, 3), acc.reshape(H, W)                  # row-major: v * W + u


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world of a camera at `eye` looking at `target` (OpenCV: +z forward, +y down).

        z = (target - eye) / ||.||,   x = z cross up / ||.|| (right),   y = z cross x (down)
    so world `up` appears up in the image, and [x | y | z] is a rotation (x cross y = z).
    Args:
        eye, target, up: (3,) world points / direction; up must not be parallel to z.
    Returns:
        c2w: (4, 4) float64, [[x, y, z, eye], [0, 0, 0, 1]].
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)          # columns x, y, z
    c2w[:3, 3] = eye
    return c2w


def sphere_poses(azimuth_deg, elevation_deg, radius: float = RADIUS) -> np.ndarray:
    """(N, 4, 4) float32 cameras at the given angles (N,) on a sphere, looking at the origin.

    eye = radius (cos e cos a, cos e sin a, sin e): elevation e above the z = 0 plane.
    """
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)      # (N,) each
    eyes = radius * np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)
    c2ws = np.empty((len(eyes), 4, 4), dtype=np.float32)
    for i, eye in enumerate(eyes):
        c2ws[i] = look_at(eye)
    return c2ws


def random_poses(n: int, rng: np.random.Generator, elevation_deg=(10.0, 60.0)) -> np.ndarray:
    """(n, 4, 4) float32 cameras spread uniformly over a zone of the upper hemisphere.

    Uniform on the sphere's surface: azimuth ~ U[0, 360), sin(elevation) ~ U[sin lo, sin hi].
    """
    lo, hi = np.sin(np.radians(elevation_deg))
    azimuth = rng.uniform(0.0, 360.0, size=n)
    elevation = np.degrees(np.arcsin(rng.uniform(lo, hi, size=n)))
    return sphere_poses(azimuth, elevation)


def make_scene(n_train=100, n_val=10, n_test=60, H=100, W=100, focal=None, n_samples=128,
               seed=0) -> dict:
    """The synthetic data set in the lego npz layout (see data.load_lego), deterministic in seed.

    Train and val cameras are random_poses from one Generator(seed); the n_test poses lie on a
    circle at TEST_ELEVATION.  Images are render_image at n_samples per ray (stratified, no
    jitter, no supersampling; the samples span only the part of the ray that meets the scene).
    Time on one core of a 2-core CPU: about 4 s for 100 + 10 views at 100 x 100 (60 test
    poses cost nothing), 0.1 s for 16 views at 32 x 32.  Pure: callers may cache the result.
    Returns:
        dict with images_train (n_train, H, W, 3) uint8, c2ws_train (n_train, 4, 4) float32,
        images_val, c2ws_val (same for n_val), c2ws_test (n_test, 4, 4) float32,
        focal: float (default FOCAL_PER_WIDTH * W, like lego's 277.78 px at 200 px),
        near: 2.0, far: 6.0, and the ground-truth opacities acc_train (n_train, H, W),
        acc_val (n_val, H, W) float32.
    """
    focal = FOCAL_PER_WIDTH * W if focal is None else float(focal)
    rng = np.random.default_rng(seed)
    scene = {"c2ws_train": random_poses(n_train, rng), "c2ws_val": random_poses(n_val, rng),
             "c2ws_test": sphere_poses(np.linspace(0.0, 360.0, n_test, endpoint=False),
                                       np.full(n_test, TEST_ELEVATION)),
             "focal": focal, "near": NEAR, "far": FAR}
    for split in ("train", "val"):
        c2ws = scene[f"c2ws_{split}"]
        images = np.empty((len(c2ws), H, W, 3), dtype=np.uint8)
        acc = np.empty((len(c2ws), H, W), dtype=np.float32)
        for m, c2w in enumerate(c2ws):
            rgb, acc[m] = render_image(H, W, focal, c2w, n_samples)
            images[m] = np.rint(np.clip(rgb, 0.0, 1.0) * 255)         # [0, 1] -> 0..255
        scene[f"images_{split}"], scene[f"acc_{split}"] = images, acc
    return scene


def save_scene(path, scene: dict) -> None:
    """Write a make_scene dict as an .npz that data.load_lego reads (extra keys are kept)."""
    arrays = {key: np.asarray(value) for key, value in scene.items()}
    arrays["focal"] = np.asarray(scene["focal"], dtype=np.float64)   # () like the lego file
    np.savez_compressed(path, **arrays)
