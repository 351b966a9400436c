"""fields/baked.py: a TensoRF's density read trilinearly from its vertex values is the field's
own density (exactly in float64; to float32 rounding in a trained-size float32 field), and
the baked field renders what the field renders."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from numpynerf.fields.baked import BakedDensity, bake
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.fields.voxels import VoxelField
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.views import for_rendering, render_rays
from tests.helpers import lego_camera_rays, points_and_dirs

BOX = 1.5
ANISO = dict(aspect=(1.0, 0.5, 0.25), density_rank=(1, 2, 3), appearance_rank=(2, 1, 3))


def field_of(mode, lattice, dtype=np.float64, R=9, seed=0):
    """Lines and planes of order 1 (init_scale 1), so that the density varies a lot."""
    options = ANISO if lattice == "aniso" and mode == "vm" else dict(density_rank=2,
                                                                      appearance_rank=3)
    if lattice == "aniso" and mode == "cp":
        options = dict(options, aspect=ANISO["aspect"])
    return TensoRFField(R, BOX, mode, alpha_init=0.3, init_scale=1.0, seed=seed, dtype=dtype,
                        **options)


@pytest.mark.parametrize("lattice", ["cube", "aniso"])
@pytest.mark.parametrize("mode", ["vm", "cp"])
def test_the_baked_density_is_the_fields_density(mode, lattice):
    """float64: the trilinear read of the vertex values equals sigma everywhere in the box
    (z is trilinear on each cell), clamped outside it as the field clamps; forward's sigma
    is the baked density, its rgb the field's."""
    field = field_of(mode, lattice)
    baked = bake(field)
    assert isinstance(baked, BakedDensity) and baked.grid.shape == field.shape
    pts, dirs = points_and_dirs(2000, np.random.default_rng(1), margin=0.2)   # some outside
    np.testing.assert_allclose(baked.density(pts), field.density(pts), rtol=1e-12)
    sigma, rgb, _ = baked.forward(pts, dirs)
    np.testing.assert_array_equal(sigma, baked.density(pts))
    np.testing.assert_array_equal(rgb, field.color(pts, dirs))
    assert baked.params is field.params and baked.box == field.box     # the field's own
    with pytest.raises(TypeError, match="renders only"):
        baked.backward(sigma, rgb, None)


@pytest.mark.parametrize("mode", ["vm", "cp"])
def test_an_anisotropic_lattice_bakes_alike_in_any_slabs(mode):
    """R = 33 on the anisotropic lattice (33 x 17 x 9 vertices): the vertex values in 1, 2 and
    5 slabs of x-rows (each plane's rows of a slab: i0 R_z .. i1 R_z of xz, i0 R_y .. of xy)
    agree, and the slabbed grid reads back the field's density."""
    field = field_of(mode, "aniso", R=33)
    one = field.vertex_density(slabs=1)
    for slabs in (2, 5):
        np.testing.assert_allclose(field.vertex_density(slabs=slabs), one, rtol=1e-12,
                                   atol=1e-12)
    pts, _ = points_and_dirs(2000, np.random.default_rng(6))
    np.testing.assert_allclose(bake(field, slabs=5).density(pts), field.density(pts),
                               rtol=1e-12)


def test_a_float32_field_of_trained_size_bakes_to_its_rounding_and_alike_on_any_threads():
    """A float32 VM field at 65 per side, ranks 16 (the preset's sizes, smaller R): within
    float32 rounding of sigma (relative 1e-5 at these magnitudes), and the same grid to the
    bit whatever the threads (the slabs do not depend on them)."""
    field = TensoRFField(65, BOX, "vm", density_rank=16, appearance_rank=8, init_scale=0.3,
                         seed=3, dtype=np.float32)
    pts, _ = points_and_dirs(5000, np.random.default_rng(2))
    pts = pts.astype(np.float32)
    baked = bake(field)
    assert baked.grid.dtype == np.float32
    sigma = field.density(pts)
    np.testing.assert_allclose(baked.density(pts), sigma, rtol=1e-5, atol=1e-6 * sigma.max())
    with ThreadPoolExecutor(3) as pool:
        np.testing.assert_array_equal(bake(field, map=pool.map).grid, baked.grid)


def test_bake_leaves_fields_without_a_lattice_and_grids_over_the_limit_alone():
    voxels = VoxelField(5, 1.5)
    assert bake(voxels) is voxels
    field = field_of("vm", "cube")
    assert bake(field, max_bytes=8 * 9 ** 3 - 1) is field            # float64: 8 B a vertex
    assert isinstance(bake(field, max_bytes=8 * 9 ** 3), BakedDensity)
    assert bake(bake(field)).field is field                          # baked once


@pytest.mark.parametrize("threshold", [1e-4, 0.0])
def test_a_baked_field_renders_the_fields_view(threshold, monkeypatch):
    """render_rays with an occupancy grid, with the faint-sample drop (the tensorf preset's
    1e-4: the density pass, then the colour alone) and without (the baked forward): the
    pixels are the field's to float32 rounding, the same to the bit on 1 and 2 threads, and
    the field's own density is never asked for once baked."""
    field = TensoRFField(33, BOX, "vm", density_rank=4, appearance_rank=6, alpha_init=0.01,
                         init_scale=0.5, seed=5, dtype=np.float32)
    grid = OccupancyGrid(32, -BOX, BOX, delta=0.02)
    field.update_occupancy(grid)
    o, d = lego_camera_rays(16)
    kwargs = dict(occupancy=grid, box=BOX, weight_threshold=threshold, chunk=64)
    ref = render_rays(field, o, d, 2.0, 6.0, 64, threads=1, **kwargs)
    assert 0.05 < ref["acc"].mean() < 0.95
    baked = {n: for_rendering(field, n) for n in (1, 2)}
    monkeypatch.setattr(field, "density", None)                      # no longer asked for
    monkeypatch.setattr(field, "forward", None)
    out = {n: render_rays(baked[n], o, d, 2.0, 6.0, 64, threads=n, **kwargs) for n in (1, 2)}
    for key in ("rgb", "acc"):
        np.testing.assert_allclose(out[1][key], ref[key], atol=2e-5)
        np.testing.assert_array_equal(out[2][key], out[1][key])


def test_the_memory_estimate_counts_the_baked_grid():
    """FieldMemory.baked is the grid bake makes, and 0 where bake would not bake."""
    from numpynerf.train.config import NeRFConfig
    from numpynerf.train.kinds.tensorf import tensorf_memory
    from numpynerf.train.runs import build_field
    cfg = NeRFConfig.preset("tensorf", tensorf_schedule="17:0,33:5")
    field = build_field(cfg)
    field.upsample(33)
    assert tensorf_memory(cfg.model).baked == bake(field).grid.nbytes == 4 * 33 ** 3
    huge = cfg.replace(tensorf_schedule="17:0,33:5,513:10,1025:20")
    assert tensorf_memory(huge.model).baked == 0
