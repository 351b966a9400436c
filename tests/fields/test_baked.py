"""fields/baked.py: a TensoRF's density read trilinearly from its vertex values is the field's
own density (exactly in float64; to float32 rounding in a trained-size float32 field), its
baked appearance features give the field's colour, and the baked field renders what the
field renders."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from numpynerf.fields.baked import BakedDensity, bake, vertex_features
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.fields.voxels import VoxelField
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.views import for_rendering, render_rays
from tests.helpers import lattice_vertices, lego_camera_rays, points_and_dirs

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
    neither the field's own density nor its colour is asked for once baked with the grid."""
    field = TensoRFField(33, BOX, "vm", density_rank=4, appearance_rank=6, alpha_init=0.01,
                         init_scale=0.5, seed=5, dtype=np.float32)
    grid = OccupancyGrid(32, -BOX, BOX, delta=0.02)
    field.update_occupancy(grid)
    o, d = lego_camera_rays(16)
    kwargs = dict(occupancy=grid, box=BOX, weight_threshold=threshold, chunk=64)
    ref = render_rays(field, o, d, 2.0, 6.0, 64, threads=1, **kwargs)
    assert 0.05 < ref["acc"].mean() < 0.95
    baked = {n: for_rendering(field, n, occupancy=grid) for n in (1, 2)}
    assert baked[1].features is not None
    np.testing.assert_array_equal(baked[2].features.rows, baked[1].features.rows)
    monkeypatch.setattr(field, "density", None)                      # no longer asked for
    monkeypatch.setattr(field, "forward", None)
    monkeypatch.setattr(field, "color", None)     # 33 vertices on 32 cells: every corner baked
    out = {n: render_rays(baked[n], o, d, 2.0, 6.0, 64, threads=n, **kwargs) for n in (1, 2)}
    for key in ("rgb", "acc"):
        np.testing.assert_allclose(out[1][key], ref[key], atol=2e-5)
        np.testing.assert_array_equal(out[2][key], out[1][key])


def test_the_memory_estimate_counts_the_baked_grid():
    """FieldMemory.baked is the most bake makes: the grid, the index of its baked appearance
    and the features of every vertex (all of them reached here), and 0 where bake would not
    bake."""
    from numpynerf.train.config import NeRFConfig
    from numpynerf.train.kinds.tensorf import tensorf_memory
    from numpynerf.train.runs import build_field
    cfg = NeRFConfig.preset("tensorf", tensorf_schedule="17:0,33:5")
    field = build_field(cfg)
    field.upsample(33)
    grid = OccupancyGrid(32, -cfg.box, cfg.box, delta=0.02)
    grid.occupied = np.ones(grid.shape, bool)                        # every vertex reached
    baked = bake(field, occupancy=grid)
    C = field.params["basis"].shape[1]
    assert tensorf_memory(cfg.model).baked == baked.grid.nbytes + baked.features.index.nbytes \
        + baked.features.rows.nbytes == (2 + C) * 4 * 33 ** 3
    huge = cfg.replace(tensorf_schedule="17:0,33:5,513:10,1025:20")
    assert tensorf_memory(huge.model).baked == 0


def grid_with_a_blob(n=8, box=BOX):
    """An n^3 occupancy grid over the box with a 3 x 3 x 1 block of occupied cells (at z
    cell 2: on the anisotropic lattice, 2 cells a vertex along z, its cells' upper corners
    lie 2 cells from it)."""
    grid = OccupancyGrid(n, -box, box, delta=0.02)
    occupied = np.zeros(grid.shape, bool)
    occupied[1:4, 2:5, 2] = True
    grid.occupied = occupied
    return grid


@pytest.mark.parametrize("lattice", ["cube", "aniso"])
@pytest.mark.parametrize("mode", ["vm", "cp"])
def test_the_baked_features_give_the_fields_colour(mode, lattice):
    """float64: F at the vertices is A B at the vertex positions (the field's own colour
    there), every corner of every lattice cell that meets an occupied cell is baked (on the
    anisotropic lattice, coarser than the grid along z, by a wider dilation), and the
    trilinear read of F gives the field's colour at points of the occupied cells, none of
    them taking the field's; a point whose cell has a corner not baked takes the field's
    colour itself, to the bit."""
    field, grid = field_of(mode, lattice, R=17), grid_with_a_blob()
    baked = bake(field, occupancy=grid)
    feats = baked.features
    assert feats is not None and 0 < len(feats.rows) < np.prod(field.shape)
    vertices = np.flatnonzero(feats.index >= 0)
    assert corners_of_cells_meeting(grid, field.shape) <= set(vertices.tolist())
    at = lattice_vertices([-BOX] * 3, [BOX] * 3, field.shape).reshape(-1, 3)[vertices]
    dirs = np.tile([[0.0, 0.0, 1.0]], (len(at), 1))
    np.testing.assert_allclose(field.head.forward(vertex_features(field, vertices), dirs)[0],
                               field.color(at, dirs), rtol=1e-12, atol=1e-12)
    rng = np.random.default_rng(3)
    cells = np.argwhere(grid.occupied)[rng.integers(9, size=500)]
    inside = -BOX + (cells + rng.random((500, 3))) * grid.cell_size    # in occupied cells
    dirs = points_and_dirs(500, rng)[1]
    assert (feats.index[trilinear_cells(field, inside)] >= 0).all()  # all from the features
    np.testing.assert_allclose(baked.color(inside, dirs), field.color(inside, dirs),
                               rtol=1e-10, atol=1e-12)
    far = np.array([[BOX - 0.01] * 3, [0.0, -BOX + 0.01, BOX - 0.01]])   # no baked corner
    mixed = np.concatenate([far, inside[:3]])
    mixed_dirs = points_and_dirs(5, rng)[1]
    out = baked.color(mixed, mixed_dirs)
    assert (feats.index[trilinear_cells(field, far)] < 0).any(axis=0).all()
    np.testing.assert_array_equal(out[:2], field.color(far, mixed_dirs[:2]))
    np.testing.assert_allclose(out[2:], field.color(inside[:3], mixed_dirs[2:]), rtol=1e-10,
                               atol=1e-12)
    np.testing.assert_allclose(baked.forward(inside, dirs)[1], field.color(inside, dirs),
                               rtol=1e-10, atol=1e-12)


def corners_of_cells_meeting(grid, shape, box=BOX):
    """Brute force: the flat corner vertices of every lattice cell (of `shape` vertices on
    [-box, box]^3) whose closed box meets an occupied cell of the grid."""
    g = np.broadcast_to(grid.cell_size, (3,))
    x = [np.linspace(-box, box, n) for n in shape]
    out = set()
    for cell in np.ndindex(*(n - 1 for n in shape)):
        span = [slice(int((x[a][cell[a]] + box) // g[a]),
                      int((x[a][cell[a] + 1] + box) // g[a]) + 1) for a in range(3)]
        if grid.occupied[tuple(span)].any():
            out.update(int(np.ravel_multi_index(tuple(np.add(cell, d)), shape))
                       for d in np.ndindex(2, 2, 2))
    return out


def trilinear_cells(field, pts):
    """The (8, P) corner vertices of pts' cells on the field's lattice."""
    from numpynerf.fields.interp import trilinear_corners
    return trilinear_corners(pts, field.shape, -field.box, field.box)[0]


def test_the_features_are_baked_only_with_a_grid_and_room_for_them():
    """No occupancy grid, or no room beside the density grid in max_bytes: the density alone
    (the colour the field's); the rows are the same to the bit on any threads."""
    field, grid = field_of("vm", "cube", R=17), grid_with_a_blob()
    assert bake(field).features is None
    density = 8 * 17 ** 3                                            # float64 vertex values
    with_all = bake(field, occupancy=grid)
    need = density + 4 * 17 ** 3 + with_all.features.rows.nbytes
    assert bake(field, max_bytes=need - 1, occupancy=grid).features is None
    assert bake(field, max_bytes=need, occupancy=grid).features is not None
    with ThreadPoolExecutor(3) as pool:
        np.testing.assert_array_equal(bake(field, map=pool.map, occupancy=grid).features.rows,
                                      with_all.features.rows)
