"""What several test modules share: the repository root, a small training configuration, a
made-up scene, the check that a loader refuses bad data with a clear message, random points and
cameras, and the small fields and grids the render tests draw.  Imported as
`from tests.helpers import ...` (tests/ is a package; pytest puts the repository root on
sys.path).  A helper only one test module uses stays in that module."""
from pathlib import Path

import numpy as np
import pytest

from numpynerf.data.checks import DataError
from numpynerf.data.scene import Scene
from numpynerf.data.scenes import SceneField
from numpynerf.fields.voxels import VoxelField
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.poses import look_at
from numpynerf.train.config import NeRFConfig

ROOT = Path(__file__).resolve().parent.parent          # the repository

# The settings the small training tests were written for: dense sampling (no occupancy grid),
# a fixed batch, a constant learning rate.  The defaults (the `cpu` preset) suit a 100 px scene.
PLAIN = dict(rays=4096, samples=32, lr=5e-4, lr_final=None, schedule="constant", occupancy=0,
             occupancy_warmup=100, occupancy_decay=0.95, points_per_step=0)


def plain_config(**overrides) -> NeRFConfig:
    """NeRFConfig with PLAIN under `overrides`; an unknown key raises ValueError."""
    return NeRFConfig.preset("cpu", **{**PLAIN, **overrides})


def stub_scene(**fields):
    """A Scene (numpynerf.data.scene) with `fields`, the rest made up: black 4 x 4 images, one
    per training camera (default: the identity) and one validation view, focal 4.  For tests of
    what reads a scene's other fields (its space, layout, box, cameras)."""
    c2ws = fields.pop("c2ws_train", np.eye(4, dtype=np.float32)[None])
    views = dict(images_train=np.zeros((len(c2ws), 4, 4, 3), np.float32), c2ws_train=c2ws,
                 images_val=np.zeros((1, 4, 4, 3), np.float32),
                 c2ws_val=np.eye(4, dtype=np.float32)[None], focal=4.0)
    return Scene(**{**views, **fields})


def expect_error(fn, *args, contains=()):
    """Call fn(*args), require a DataError whose message holds every string in contains."""
    with pytest.raises(DataError) as info:
        fn(*args)
    message = str(info.value)
    for part in contains:
        assert str(part) in message, message
    return message


# ---------------------------------------------------------------- points, poses, lattices
def random_points(n, rng, margin=0.0, box=1.5):
    """(n, 3) points uniform in the cube [-box - margin, box + margin]^3 (float64)."""
    return rng.uniform(-box - margin, box + margin, (n, 3))


def points_and_dirs(n, rng, margin=0.0, box=1.5):
    """random_points and n unit view directions: a field's inputs."""
    pts = random_points(n, rng, margin, box)
    dirs = rng.standard_normal((n, 3))
    return pts, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def lattice_vertices(lo, hi, shape):
    """(Rx, Ry, Rz, 3) vertex positions of a grid over the box [lo, hi]."""
    axes = [np.linspace(lo[a], hi[a], shape[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


# ---------------------------------------------------------------- fields, grids, cameras to render
class AnalyticModel(SceneField):
    """The synthetic scene's field, behind the field interface; counts the points it sees."""

    def __init__(self):
        self.points = 0

    def forward(self, pts, dirs):
        self.points += len(pts)
        return super().forward(pts, dirs)


def lego_camera_rays(H=24):
    """The rays (H^2, 3) float32 of an H x H camera with the lego's field of view (focal 1.39 H)
    at (2.5, -2.5, 2), looking at the origin."""
    K = intrinsics(1.39 * H, H, H)
    o, d = get_rays(H, H, K, look_at(np.array([2.5, -2.5, 2.0])))
    return o.astype(np.float32), d.astype(np.float32)


def half_empty_grid(rng, R=4, box=1.0):
    """A grid over [-box, box]^3 whose cells are occupied at random (about half)."""
    grid = OccupancyGrid(R, -box, box)
    grid.occupied = rng.random((R, R, R)) < 0.5
    grid.updates = 1
    return grid


def foggy_voxels(rng, scale=3.0, dtype=np.float64, R=6, box=1.0):
    """A VoxelField on [-box, box]^3 with random grids: patches of fog and of dense matter,
    colours sigmoid(N(0, 2)) spread over (0, 1)."""
    field = VoxelField(R, box, "rgb", alpha_init=0.05, dtype=dtype)
    field.params["density"][...] = rng.normal(0, scale, field.params["density"].shape)
    field.params["color"][...] = rng.normal(0, 2, field.params["color"].shape)
    return field


def random_c2ws(n, rng):
    """(n, 4, 4) float32 valid camera-to-world matrices: rotation (det +1) and translation."""
    q, r = np.linalg.qr(rng.standard_normal((n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]  # (n, 3, 3) unique Q
    q[np.linalg.det(q) < 0, :, 0] *= -1                              # flip one axis: det +1
    c2ws = np.tile(np.eye(4), (n, 1, 1))                             # (n, 4, 4)
    c2ws[:, :3, :3], c2ws[:, :3, 3] = q, rng.standard_normal((n, 3)) * 4
    return c2ws.astype(np.float32)


RIG_TARGET = np.array([3.0, -2.0, 5.0])


def capture_rig(n=12, radius=7.0, target=RIG_TARGET, seed=0, outward=False):
    """n cameras at distance `radius` from `target` looking at it (or, outward, away)."""
    rng = np.random.default_rng(seed)
    c2ws = []
    for _ in range(n):
        a, e = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.0)
        eye = target + radius * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                                          np.sin(e)])
        c2ws.append(look_at(eye, 2 * eye - target if outward else target))
    return np.stack(c2ws)


def axis_poses(n, z=4.0):
    """(n, 4, 4) float32 cameras on the z axis, z, z + 0.5, ..."""
    c2ws = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    c2ws[:, 2, 3] = z + 0.5 * np.arange(n)
    return c2ws


def known_scene(**fields) -> Scene:
    """Two 4 x 6 (H x W) training views with known pixels, one validation view, focal 5.5."""
    views = dict(images_train=(np.arange(2 * 4 * 6 * 3).reshape(2, 4, 6, 3) / 143)
                 .astype(np.float32), c2ws_train=axis_poses(2),
                 images_val=np.zeros((1, 4, 6, 3), np.float32), c2ws_val=axis_poses(1, 5.0),
                 focal=5.5)
    return Scene(**{**views, **fields})
