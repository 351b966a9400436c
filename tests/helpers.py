"""What several test modules share (a helper only one module uses stays in that module):

    the repository and its programs   ROOT, load_demo, TINY_NERF, ONE_THREAD, error_lines
    small runs and made-up scenes     plain_config, tiny_trainer, small_voxels, tiny_fit_config,
                                      stub_scene, known_scene, axis_poses, LLFF_*
    bad data                          expect_error
    points, cameras, lattices         random_points, points_and_dirs, lattice_vertices,
                                      random_c2ws, capture_rig
    fields and grids to render        AnalyticModel, lego_camera_rays, half_empty_grid,
                                      foggy_voxels
    failures injected                 nan_in_field_gradient, FullDisk, no_temporaries

Imported as `from tests.helpers import ...` (tests/ is a package; pytest puts the repository
root on sys.path).  Fixtures (the demos as modules, small trained runs) are in tests/conftest.py.
"""
import builtins
import errno
import importlib.util
import io
import os
from pathlib import Path

import numpy as np
import pytest

from numpynerf.data.checks import DataError
from numpynerf.data.scene import Scene
from numpynerf.data.scenes import SceneField
from numpynerf.fields.field2d import Field2D
from numpynerf.fields.voxels import VoxelField
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.poses import look_at
from numpynerf.train.config import NeRFConfig
from numpynerf.train.fit2d import FitConfig
from numpynerf.train.trainer import Trainer

ROOT = Path(__file__).resolve().parent.parent          # the repository


# ---------------------------------------------------------------- the repository's programs
def load_demo(name):
    """demos/NAME.py as a module (demos/ is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"demo_{name}", ROOT / "demos" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# `train` (or demos/train_lego.py) flags for a NeRF of a few hundred parameters on the 16 x 16
# synthetic scene: a few milliseconds a step.
TINY_NERF = ["--scene", "synthetic", "--preset", "cpu-dense", "--resolution", "16", "--rays",
             "64", "--samples", "8", "--width", "16", "--trunk-layers", "2", "--skip", "0",
             "--color-width", "8", "--eval-every", "1000", "--no-video"]
# the environment of a subprocess whose run must not depend on the BLAS's thread count
ONE_THREAD = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def error_lines(capsys) -> list:
    """stderr less the progress bars (one line a step when it is not a terminal)."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.strip() and " [" not in line[:10]]


# ---------------------------------------------------------------- small runs, made-up scenes
# The settings the small training tests were written for: dense sampling (no occupancy grid),
# a fixed batch, a constant learning rate.  The defaults (the `cpu` preset) suit a 100 px scene.
PLAIN = dict(rays=4096, samples=32, lr=5e-4, lr_final=None, schedule="constant", occupancy=0,
             occupancy_warmup=100, occupancy_decay=0.95, points_per_step=0)


def plain_config(**overrides) -> NeRFConfig:
    """NeRFConfig with PLAIN under `overrides`; an unknown key raises ValueError."""
    return NeRFConfig.preset("cpu", **{**PLAIN, **overrides})


def tiny_trainer(scene, **kw):
    """A Trainer of a NeRF MLP of a few hundred parameters on a 16 px scene (plain_config)."""
    cfg = dict(resolution=16, rays=64, samples=8, width=16, trunk_layers=2, skip=0, color_width=8)
    return Trainer(plain_config(**{**cfg, **kw}), scene)


def small_voxels(**kw):
    """The voxels preset shrunk to a 24 px scene: 7^3 -> 13^3 at step 6 -> 25^3 at step 12
    (nested lattices: R' - 1 a multiple of R - 1)."""
    base = dict(resolution=24, iters=20, voxel_schedule="7:0,13:6,25:12", samples=48,
                rays=512, points_per_step=6000, occupancy=16, occupancy_warmup=3,
                occupancy_every=2, eval_every=1000)
    return NeRFConfig.preset("voxels", **{**base, **kw})


def tiny_fit_config(**kw):
    """A FitConfig of the 2D fit small enough for a 16 x 16 image in milliseconds."""
    return FitConfig(**{**dict(iters=3, batch=64, L=2, width=8, layers=1, eval_every=1000), **kw})


def stub_scene(**fields):
    """A Scene (numpynerf.data.scene) with `fields`, the rest made up: black 4 x 4 images, one
    per training camera (default: the identity) and one validation view, focal 4.  For tests of
    what reads a scene's other fields (its space, layout, box, cameras)."""
    c2ws = fields.pop("c2ws_train", np.eye(4, dtype=np.float32)[None])
    views = dict(images_train=np.zeros((len(c2ws), 4, 4, 3), np.float32), c2ws_train=c2ws,
                 images_val=np.zeros((1, 4, 4, 3), np.float32),
                 c2ws_val=np.eye(4, dtype=np.float32)[None], focal=4.0)
    return Scene(**{**views, **fields})


def axis_poses(n, z=4.0):
    """(n, 4, 4) float32 cameras on the z axis, z, z + 0.5, ..."""
    c2ws = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    c2ws[:, 2, 3] = z + 0.5 * np.arange(n)
    return c2ws


def known_scene(**fields) -> Scene:
    """Two 4 x 6 (H x W) training views with known pixels, one validation view, focal 5.5
    (the pinned data fingerprints of tests/train/test_config.py are this scene's)."""
    views = dict(images_train=(np.arange(2 * 4 * 6 * 3).reshape(2, 4, 6, 3) / 143)
                 .astype(np.float32), c2ws_train=axis_poses(2),
                 images_val=np.zeros((1, 4, 6, 3), np.float32), c2ws_val=axis_poses(1, 5.0),
                 focal=5.5)
    return Scene(**{**views, **fields})


# the forward-facing capture of conftest's llff_run: views, height and width (px)
LLFF_VIEWS, LLFF_H, LLFF_W = 10, 12, 16


# ---------------------------------------------------------------- bad data
def expect_error(fn, *args, contains=()):
    """Call fn(*args), require a DataError whose message holds every string in contains."""
    with pytest.raises(DataError) as info:
        fn(*args)
    message = str(info.value)
    for part in contains:
        assert str(part) in message, message
    return message


# ---------------------------------------------------------------- points, cameras, lattices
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
    """n cameras at distance `radius` from `target` looking at it (or, outward, away): a
    hand-held capture's poses, before its normalisation."""
    rng = np.random.default_rng(seed)
    c2ws = []
    for _ in range(n):
        a, e = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.0)
        eye = target + radius * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                                          np.sin(e)])
        c2ws.append(look_at(eye, 2 * eye - target if outward else target))
    return np.stack(c2ws)


# ---------------------------------------------------------------- fields and grids to render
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


# ---------------------------------------------------------------- failures injected
def nan_in_field_gradient(monkeypatch, steps):
    """Field2D.backward writes NaN into '0.W' at the given steps (one backward per step)."""
    real, calls = Field2D.backward, []

    def backward(self, drgb, cache):
        real(self, drgb, cache)
        calls.append(1)
        if len(calls) in steps:
            self.grads["0.W"].flat[0] = np.nan
    monkeypatch.setattr(Field2D, "backward", backward)


def nan_in_nerf_gradient(monkeypatch, field_class, key: str, first: int):
    """field_class.backward (a NeRF field's: dsigma, drgb, cache) fills grads[key] with NaN from
    its `first`-th call on (one backward per step when a step is one micro-batch)."""
    real, calls = field_class.backward, []

    def backward(self, dsigma, drgb, cache):
        real(self, dsigma, drgb, cache)
        calls.append(1)
        if len(calls) >= first:
            self.grads[key][...] = np.nan
    monkeypatch.setattr(field_class, "backward", backward)


class FullDisk:
    """A disk that fills up, simulated: builtins.open and io.open are wrapped so that a file
    opened for writing takes a few bytes and then raises OSError(ENOSPC) (or another errno), as
    a real disk does mid-write; every writer of numpynerf (numpy, imageio, Pillow, matplotlib,
    json) opens its files through them.

    Files opened for writing whose name starts with `prefix` get `budget` bytes, then
    OSError(code); the first `after` such files are written whole (earlier, successful saves)."""

    def __init__(self, monkeypatch, prefix=".", code=errno.ENOSPC, budget=100, after=0):
        self.real, self.prefix, self.code = builtins.open, prefix, code
        self.budget, self.after, self.refused = budget, after, 0
        monkeypatch.setattr(builtins, "open", self.open)
        monkeypatch.setattr(io, "open", self.open)

    def open(self, file, mode="r", *args, **kwargs):
        f = self.real(file, mode, *args, **kwargs)
        if not any(c in mode for c in "wax+") or not isinstance(file, (str, os.PathLike)) \
                or not Path(file).name.startswith(self.prefix):
            return f
        if self.after:
            self.after -= 1
            return f
        return Filling(f, self)


class Filling:
    """A file on a FullDisk: writes go through until the budget is spent, then ENOSPC."""

    def __init__(self, f, disk: FullDisk):
        self._f, self._disk = f, disk

    def write(self, data):
        left = self._disk.budget
        if len(data) > left:
            self._f.write(data[:left])
            self._f.flush()
            self._disk.budget, self._disk.refused = 0, self._disk.refused + 1
            raise OSError(self._disk.code, os.strerror(self._disk.code))
        self._disk.budget -= len(data)
        return self._f.write(data)

    def fileno(self):                     # no file descriptor: writers must call write()
        raise io.UnsupportedOperation("fileno")

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def no_temporaries(folder) -> bool:
    """No hidden file (an atomic write's temporary) left anywhere under folder."""
    return not [p for p in Path(folder).rglob(".*") if p.is_file()]
