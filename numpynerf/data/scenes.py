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
around the origin and look at it (poses.py; OpenCV convention, as in the lego data).  Images
are made with the project's own render path (views.render_rays) over a black background, so the data
set is exactly what a perfect NeRF with this field would render.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from numpynerf.data.scene import Scene
from numpynerf.fields.base import Field
from numpynerf.files import atomic_save
from numpynerf.render import views
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.poses import look_at, random_poses, sphere_poses
from numpynerf.render.rays import ray_box_interval

SIGMA_MAX = 50.0          # density inside a primitive
SHARPNESS = 100.0         # 1 / length: sigma goes from 12% to 88% over 4 / SHARPNESS = 0.04
MARGIN = 12.0 / SHARPNESS  # beyond this distance sigma_k < SIGMA_MAX * e^-12: treated as 0
OPAQUE_DEPTH = 20.0 / SIGMA_MAX  # 0.4: a ray this deep in a solid has tau >= 10, T <= e^-10
AMBIENT = 0.4             # share of the albedo a face turned away from the light keeps
LIGHT = (np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0])).astype(np.float32)
NEAR, FAR = 2.0, 6.0               # ray bounds of the lego data
FOCAL_PER_WIDTH = 1.3888889       # lego: 1111.11 px at 800 px (277.78 at 200)
TEST_ELEVATION = 30.0             # degrees, of the 60 poses on a circle (c2ws_test)
FF_DISTANCE = 3.0                 # forward-facing capture: the centre camera's distance
FF_FOCAL_PER_WIDTH = 0.8          # its focal length: a 64-degree horizontal field of view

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


def _distance_and_light(prim: Primitive, x: np.ndarray):
    """Signed distance sd (M,) and n . l (M,) at points x (M, 3) relative to the centre.

    Sphere: sd = ||x|| - r,  n = x / ||x||.
    Box: q = |x| - h,  sd = ||max(q, 0)|| + min(max_j q_j, 0),  n = sign(x_j) e_j for the face
    whose slab is nearest, j = argmax_j q_j (the first such j on a tie, so n is one unit axis).
    """
    if prim.kind == "sphere":
        norm = np.sqrt(np.einsum("mj,mj->m", x, x))                # (M,)
        return norm - np.float32(prim.size), (x @ LIGHT) / np.maximum(norm, np.float32(1e-9))
    q = np.abs(x) - _half_size(prim)                               # (M, 3), > 0 outside a slab
    q_max = np.maximum(np.maximum(q[:, 0], q[:, 1]), q[:, 2])      # (M,)
    q_out = np.maximum(q, 0)                                       # (M, 3)
    sd = np.sqrt(np.einsum("mj,mj->m", q_out, q_out)) + np.minimum(q_max, 0)
    s = np.where(x < 0, -LIGHT, LIGHT)                             # (M, 3), sign(x_j) l_j
    # Nested where, not q.argmax(axis=1): that is ~4x slower over an axis of length 3.
    n_dot_l = np.where(q[:, 0] == q_max, s[:, 0], np.where(q[:, 1] == q_max, s[:, 1], s[:, 2]))
    return sd, n_dot_l


def _add_primitive(prim: Primitive, x, idx, sigma, rgb) -> None:
    """Write sigma_k and c_k into sigma[idx], rgb[idx] where primitive k is denser.

    Args:
        x: (M, 3) float32 points relative to the primitive's centre.
        idx: (M,) their positions in sigma (P,) and rgb (P, 3), updated in place.
    """
    sd, n_dot_l = _distance_and_light(prim, x)                     # (M,) each
    # sigmoid(-s sd) = 1 / (1 + exp(s sd)); in G_k, s sd <= 12 sqrt(3): exp cannot overflow.
    sigma_k = np.float32(SIGMA_MAX) / (1 + np.exp(np.float32(SHARPNESS) * sd))
    denser = sigma_k > sigma[idx]                                  # strict: ties keep the first
    shade = AMBIENT + (1 - AMBIENT) * np.maximum(n_dot_l[denser], 0)   # (m,)
    sigma[idx[denser]] = sigma_k[denser]
    rgb[idx[denser]] = shade[:, None] * np.float32(prim.albedo)    # (m, 1) * (3,)


def _in_region(prim: Primitive, x: np.ndarray) -> np.ndarray:
    """(M,) bool, x (M, 3) relative to the centre lies in G_k: the box grown by MARGIN, or
    the ball of radius r + MARGIN.  G_k holds every point with sd_k <= MARGIN."""
    if prim.kind == "sphere":
        return np.einsum("mj,mj->m", x, x) <= np.float32((prim.size + MARGIN) ** 2)
    return np.all(np.abs(x) <= _half_size(prim) + np.float32(MARGIN), axis=1)


def scene_density_color(pts: np.ndarray):
    """Density and colour of the scene at points (formulas in the module docstring).

    Primitive k is evaluated only inside its region G_k (see _in_region); outside, its
    sigma_k < SIGMA_MAX e^-12 is taken as 0.  Overlaps: the densest primitive gives sigma and
    colour; on a tie the first in PRIMITIVES wins.
    Args:
        pts: (P, 3) world points.
    Returns:
        sigma: (P,) float32 >= 0.    rgb: (P, 3) float32 in [0, 1] (0 where sigma is 0).
    """
    pts = np.asarray(pts, dtype=np.float32)
    sigma = np.zeros(len(pts), dtype=np.float32)
    rgb = np.zeros((len(pts), 3), dtype=np.float32)
    for prim in PRIMITIVES:
        x = pts - np.float32(prim.centre)                          # (P, 3), (3,) broadcast
        near = np.flatnonzero(_in_region(prim, x))
        _add_primitive(prim, x[near], near, sigma, rgb)
    return sigma, rgb


def _sphere_chord(rays_o, rays_d, centre, radius):
    """Entry and exit (N,) of unit rays through a ball; exit = -inf where a ray misses.

    |o + t d - c|^2 = r^2  ->  t = -b -+ sqrt(b^2 - |o - c|^2 + r^2),  b = d . (o - c).
    """
    oc = rays_o - np.asarray(centre)                                 # (N, 3)
    b = np.einsum("nj,nj->n", rays_d, oc)                           # (N,)
    disc = b * b - np.einsum("nj,nj->n", oc, oc) + radius ** 2
    root = np.sqrt(np.maximum(disc, 0))
    return -b - root, np.where(disc > 0, -b + root, -np.inf)


def _primitive_intervals(rays_o, rays_d, grow: float):
    """Entry and exit depths (K, N) of the rays through every primitive grown by `grow`.

    Boxes: the box c +- (h + grow).  Spheres: the ball of radius r + grow.  exit <= entry
    where a ray misses.  With grow = MARGIN this is each primitive's region G_k.
    """
    centres = np.array([prim.centre for prim in PRIMITIVES], dtype=rays_d.dtype)   # (K, 3)
    halves = np.stack([_half_size(prim) for prim in PRIMITIVES]) + grow             # (K, 3)
    entry, exit_ = ray_box_interval(rays_o, rays_d, (centres - halves)[:, None],   # (K, 1, 3)
                                    (centres + halves)[:, None])     # (K, N) each
    for k, prim in enumerate(PRIMITIVES):
        if prim.kind == "sphere":
            entry[k], exit_[k] = _sphere_chord(rays_o, rays_d, prim.centre, prim.size + grow)
    return entry, exit_


def scene_interval(rays_o, rays_d, near=NEAR, far=FAR):
    """Where each ray can see the scene: [t_enter, t_exit] within [near, far].

    t_enter: the first entry into a region G_k (sigma is 0 before).  t_exit: the last exit
    from the regions, or sooner: OPAQUE_DEPTH past the entry into a solid (sd <= 0) that the
    ray crosses for at least OPAQUE_DEPTH.  There sigma >= SIGMA_MAX / 2, so tau >= 10 and
    T <= e^-10: what lies behind cannot show.
    Args:
        rays_o, rays_d: (N, 3) origins and unit directions.
    Returns:
        t_enter, t_exit: (N,) float32; t_exit <= t_enter where the ray meets nothing.
    """
    t_lo, t_hi = _primitive_intervals(rays_o, rays_d, MARGIN)       # (K, N) each
    hit = t_hi > np.maximum(t_lo, near)                              # (K, N)
    t_enter = np.maximum(np.where(hit, t_lo, np.inf).min(axis=0), near)     # (N,)
    t_exit = np.minimum(np.where(hit, t_hi, -np.inf).max(axis=0), far)      # (N,)
    entry, exit_ = _primitive_intervals(rays_o, rays_d, 0.0)        # (K, N): the solids
    opaque = (exit_ - entry >= OPAQUE_DEPTH) & (entry >= near)       # (K, N)
    t_stop = np.where(opaque, entry + OPAQUE_DEPTH, np.inf).min(axis=0)     # (N,)
    return t_enter.astype(np.float32), np.minimum(t_exit, t_stop).astype(np.float32)


class SceneField(Field):
    """The synthetic scene as a field (numpynerf.fields.base): the analytic sigma and colour of
    scene_density_color, view-independent, with no parameters.  Rendered by the same
    pipeline as every learned field (numpynerf.render.views), so the data set is exactly what a
    perfect field would render."""

    params: dict = {}
    grads: dict = {}

    def forward(self, pts, dirs):
        sigma, rgb = scene_density_color(pts)
        return sigma, rgb, None

    def density(self, pts):
        return scene_density_color(pts)[0]


def render_scene_rays(rays_o, rays_d, n_samples: int = 64, near=NEAR, far=FAR):
    """Render rays of the scene over black (NeRF Eq. 3), no jitter, no early termination.

    The S samples are stratified (bin starts) over [t_enter, t_exit] of scene_interval, not
    over [near, far]: the same image, since sigma is 0 before and invisible behind, at a much
    finer spacing (64 samples over the ~0.7 units a ray spends there, on average, beat 256
    over [2, 6]).  Rays that meet no primitive are black with acc = 0 and cost nothing.
    Args:
        rays_o, rays_d: (N, 3) origins and unit directions.
        n_samples: S.
    Returns:
        rgb: (N, 3) float32.   acc: (N,) float32, the opacity 1 - T_{S+1} of each ray.
    """
    rays_o, rays_d = rays_o.astype(np.float32), rays_d.astype(np.float32)
    t_enter, t_exit = scene_interval(rays_o, rays_d, near, far)
    out = views.render_rays(SceneField(), rays_o, rays_d, t_enter, t_exit, n_samples,
                            chunk=len(rays_d) or 1, t_stop=0.0, group=n_samples)
    return out["rgb"], out["acc"]


def render_scene_view(H: int, W: int, focal: float, c2w: np.ndarray, n_samples: int = 64,
                      chunk: int = 8192):
    """One H x W view of the scene, `chunk` rays at a time so memory stays bounded.

    Returns:
        rgb: (H, W, 3) float32 in [0, 1].   acc: (H, W) float32 opacity.
    """
    rays_o, rays_d = get_rays(H, W, intrinsics(focal, H, W), np.asarray(c2w, np.float64))
    rgb = np.empty((H * W, 3), dtype=np.float32)
    acc = np.empty(H * W, dtype=np.float32)
    for i in range(0, H * W, chunk):
        rgb[i:i + chunk], acc[i:i + chunk] = render_scene_rays(rays_o[i:i + chunk],
                                                         rays_d[i:i + chunk], n_samples)
    return rgb.reshape(H, W, 3), acc.reshape(H, W)                  # row-major: v * W + u


def make_scene(n_train=100, n_val=10, n_test=60, H=100, W=100, focal=None, n_samples=64,
               seed=0) -> dict:
    """The synthetic data set as the arrays of a lego npz (see data.load_lego), deterministic in
    seed: a plain dict of uint8 images as a file would hold them, what save_scene and
    blender.save_blender write (and tests edit and write back); training_scene makes the Scene
    that training reads from it.

    Train and val cameras are random_poses from one Generator(seed); the n_test poses lie on a
    circle at TEST_ELEVATION.  Images are render_scene_view at n_samples per ray (stratified, no
    jitter, no supersampling; the samples span only the part of the ray that meets the scene).
    At the default 64 samples a pixel differs from a 1024-sample render by 0.1-0.2 / 255 on
    average, by more than 5 / 255 at ~1% of pixels (colour edges); 128 samples halve that.
    Measured on a shared 2-core CPU (one core used): 4.4-4.7 s for 100 + 10 views at
    100 x 100 (the 60 test poses cost nothing), 0.1 s for 16 + 2 views at 32 x 32; time grows
    with H * W * n_samples.  Pure: callers may cache the result.
    Returns:
        dict with images_train (n_train, H, W, 3) uint8, c2ws_train (n_train, 4, 4) float32,
        images_val, c2ws_val (same for n_val), c2ws_test (n_test, 4, 4) float32,
        focal: float (default FOCAL_PER_WIDTH * W, like lego's 277.78 px at 200 px),
        near: 2.0, far: 6.0, and the ground-truth opacities acc_train (n_train, H, W),
        acc_val (n_val, H, W) float32.
    """
    focal = FOCAL_PER_WIDTH * W if focal is None else float(focal)
    rng = np.random.default_rng(seed)
    data = {"c2ws_train": random_poses(n_train, rng), "c2ws_val": random_poses(n_val, rng),
            "c2ws_test": sphere_poses(np.linspace(0.0, 360.0, n_test, endpoint=False),
                                      np.full(n_test, TEST_ELEVATION)),
            "focal": focal, "near": NEAR, "far": FAR}
    for split in ("train", "val"):
        c2ws = data[f"c2ws_{split}"]
        images = np.empty((len(c2ws), H, W, 3), dtype=np.uint8)
        acc = np.empty((len(c2ws), H, W), dtype=np.float32)
        for m, c2w in enumerate(c2ws):
            rgb, acc[m] = render_scene_view(H, W, focal, c2w, n_samples)
            images[m] = np.rint(np.clip(rgb, 0.0, 1.0) * 255)         # [0, 1] -> 0..255
        data[f"images_{split}"], data[f"acc_{split}"] = images, acc
    return data


def scene_bounds(c2w: np.ndarray) -> tuple:
    """(near, far): the depth range (camera z) of the corners of every primitive's box, the
    bounds an LLFF capture records per view (there: of the COLMAP points it sees)."""
    centres = np.array([prim.centre for prim in PRIMITIVES])                   # (K, 3)
    halves = np.stack([_half_size(prim) for prim in PRIMITIVES])                # (K, 3)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # (8, 3)
    corners = (centres[:, None] + signs[None] * halves[:, None]).reshape(-1, 3)  # (8K, 3)
    z = (corners - c2w[:3, 3]) @ np.asarray(c2w, np.float64)[:3, 2]           # (8K,)
    return float(z.min()), float(z.max())


def forward_facing_poses(n_views: int, distance: float = FF_DISTANCE,
                         spread=(0.6, 0.35), elevation: float = 20.0) -> np.ndarray:
    """(n_views, 4, 4) float64 cameras of a forward-facing capture of the scene.

    The centre camera sits at `distance` from the origin (azimuth 0, `elevation` degrees),
    looking at it; the others on a filled ellipse of half-axes `spread` (right, up) in its
    image plane (a sunflower: radius sqrt((k + 0.5) / n), angle k x the golden angle), each
    looking at the origin too, as a hand-held capture circles its subject a little.
    """
    centre = sphere_poses([0.0], [elevation], distance)[0].astype(np.float64)
    k = np.arange(n_views)
    radius, angle = np.sqrt((k + 0.5) / n_views), k * np.pi * (3.0 - np.sqrt(5.0))
    right, down = centre[:3, 0], centre[:3, 1]
    eyes = centre[:3, 3] + (spread[0] * radius * np.cos(angle))[:, None] * right \
        - (spread[1] * radius * np.sin(angle))[:, None] * down            # (n_views, 3)
    return np.stack([look_at(eye) for eye in eyes])


def forward_facing_capture(n_views: int = 20, H: int = 378, W: int = 504, focal=None,
                           n_samples: int = 64) -> dict:
    """The scene seen by forward_facing_poses, as an LLFF capture would record it.

    Returns a dict: images (n_views, H, W, 3) uint8 (render_scene_view over black), c2ws
    (n_views, 4, 4) float64, bounds (n_views, 2) (scene_bounds of each view), focal (default
    FF_FOCAL_PER_WIDTH * W: a 64-degree horizontal field of view, as the paper's phones).
    """
    focal = FF_FOCAL_PER_WIDTH * W if focal is None else float(focal)
    c2ws = forward_facing_poses(n_views)
    images = np.stack([np.rint(np.clip(render_scene_view(H, W, focal, c2w, n_samples)[0], 0, 1)
                               * 255) for c2w in c2ws]).astype(np.uint8)
    bounds = np.array([scene_bounds(c2w) for c2w in c2ws])
    return {"images": images, "c2ws": c2ws, "bounds": bounds, "focal": focal}


def save_forward_facing(folder, n_views: int = 20, H: int = 378, W: int = 504,
                        factor: int = 8, n_samples: int = 64):
    """Write forward_facing_capture as an LLFF folder (data.llff.save_llff): poses_bounds.npy
    (axes down, right, backwards; hwf at factor x (H, W)) and images_<factor>/.  Returns
    (the folder as a Path, the capture dict)."""
    from numpynerf.data.llff import save_llff
    capture = forward_facing_capture(n_views, H, W, n_samples=n_samples)
    return save_llff(folder, capture["images"], capture["c2ws"], capture["focal"],
                     capture["bounds"], factor), capture


def save_scene(path, data: dict) -> None:
    """Write a make_scene dict as an .npz that data.load_lego reads (extra keys are kept)."""
    arrays = {key: np.asarray(value) for key, value in data.items()}
    arrays["focal"] = np.asarray(data["focal"], dtype=np.float64)   # () like the lego file
    atomic_save(path, lambda f: np.savez_compressed(f, **arrays), ".npz")


def training_scene(**kwargs) -> Scene:
    """make_scene(**kwargs) as a Scene ready for training.Trainer, layout "synthetic": float32
    images in [0, 1], its poses, focal, ray bounds 2, 6 and true opacities acc_train, acc_val."""
    data = make_scene(**kwargs)
    images = {key: data[key].astype(np.float32) / np.float32(255)
              for key in ("images_train", "images_val")}
    return Scene(**images, c2ws_train=data["c2ws_train"], c2ws_val=data["c2ws_val"],
                 c2ws_test=data["c2ws_test"], focal=data["focal"], near=data["near"],
                 far=data["far"], acc_train=data["acc_train"], acc_val=data["acc_val"],
                 layout="synthetic")


def synthetic_image(H: int = 64, W: int = 64) -> np.ndarray:
    """A synthetic target: smooth colour gradients, a sharp-edged disc and a stripe band.

    Returns (H, W, 3) float32 in [0, 1].  Used by the tests and when no photo is available.
    """
    y, x = np.meshgrid(np.linspace(0, 1, H), np.linspace(0, 1, W), indexing="ij")   # (H, W)
    img = np.stack([x, y, 0.5 + 0.5 * np.sin(2 * np.pi * (x + y))], axis=-1)       # (H, W, 3)
    disc = (x - 0.35) ** 2 + (y - 0.4) ** 2 < 0.2 ** 2
    img[disc] = [0.9, 0.2, 0.1]
    band = (np.abs(y - 0.8) < 0.06) & (np.floor(x * 8) % 2 == 0)
    img[band] = [0.05, 0.05, 0.3]
    return img.astype(np.float32)
