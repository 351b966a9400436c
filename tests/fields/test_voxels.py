"""Tests for numpynerf.fields.voxels.VoxelField: the whole forward/backward against finite
differences w.r.t. every parameter (float64, on the cube and on a fitted box that is not a
cube), the post-activated density and its shift, the touched-row bookkeeping, chunks, extremes,
TV through regularize, upsampling and pruning."""
import numpy as np
import pytest

from numpynerf.fields.lattice import density_shift
from numpynerf.fields.total_variation import total_variation
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.gradcheck import check_params
from numpynerf.render.occupancy import OccupancyGrid

BOX = 1.5
MODELS = [("rgb", {}), ("sh", {"degree": 1}), ("sh", {"degree": 2}),
          ("mlp", {"features": 4, "hidden": 8, "L_d": 1})]
IDS = ["rgb", "sh1", "sh2", "mlp"]


def make_field(color="rgb", R=4, seed=0, dtype=np.float64, **options):
    """A field with random grids; alpha_init 0.5 at delta 1 gives shift 0 (softplus' ~ 1/2)."""
    field = VoxelField(R, BOX, color, alpha_init=0.5, delta=1.0, seed=seed, dtype=dtype,
                       **options)
    rng = np.random.default_rng(seed)
    for key in field.sparse_keys:
        field.params[key][...] = rng.standard_normal(field.params[key].shape)
    return field


def batch(n, rng, dtype=np.float64):
    pts = rng.uniform(-BOX, BOX, (n, 3)).astype(dtype)
    dirs = rng.standard_normal((n, 3))
    return pts, (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(dtype)


def linear_loss(field, pts, dirs, a, b):
    """L = sum a sigma + sum b rgb, and its backward into field.grads."""
    sigma, rgb, cache = field.forward(pts, dirs)
    field.zero_grad()
    field.backward(a, b, cache)
    return float(np.sum(a * sigma) + np.sum(b * rgb))


# ---------------------------------------------------------------- gradients
@pytest.mark.parametrize("color, options", MODELS, ids=IDS)
def test_grad_voxel_field_wrt_every_parameter(color, options):
    rng = np.random.default_rng(1)
    field = make_field(color, **options)
    pts, dirs = batch(25, rng)
    a, b = rng.standard_normal(25), rng.standard_normal((25, 3))
    linear_loss(field, pts, dirs, a, b)
    grads = {k: g.copy() for k, g in field.grads.items()}

    def loss():
        sigma, rgb, _ = field.forward(pts, dirs)
        return float(np.sum(a * sigma) + np.sum(b * rgb))
    result = check_params(loss, field.params, grads, full=False, n_random=8)
    assert result, result.failures[:3]
    assert result.max_rel_error < 1e-6
    assert set(grads) == set(field.params)


def test_wrong_post_activation_derivative_fails():
    """A backward that forgets softplus' (uses dsigma as draw) must fail the check."""
    rng = np.random.default_rng(2)
    field = make_field("rgb")
    pts, dirs = batch(20, rng)
    a, b = rng.standard_normal(20), np.zeros((20, 3))
    sigma, _, (idx, w, z, head_cache) = field.forward(pts, dirs)
    field.zero_grad()
    field.backward(a, b, (idx, w, np.full_like(z, 50.0), head_cache))   # s(50) = 1, not s(z)
    wrong = {k: g.copy() for k, g in field.grads.items()}
    result = check_params(lambda: float(np.sum(a * field.forward(pts, dirs)[0])),
                          {"density": field.params["density"]}, wrong, full=True)
    assert not result


# ---------------------------------------------------------------- the density
def test_shift_gives_alpha_init_and_density_matches_forward():
    rng = np.random.default_rng(3)
    for alpha_init, delta in [(1e-6, 0.02), (1e-2, 0.05), (0.5, 1.0)]:
        field = VoxelField(8, BOX, "rgb", alpha_init=alpha_init, delta=delta, dtype=np.float64)
        pts, dirs = batch(10, rng)
        sigma = field.density(pts)
        np.testing.assert_allclose(-np.expm1(-sigma * delta), alpha_init, rtol=1e-9)
        np.testing.assert_array_equal(field.forward(pts, dirs)[0], sigma)
    assert density_shift(0.5, 1.0) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="alpha_init"):
        density_shift(1.0, 0.1)


def test_post_activation_makes_a_surface_sharper_than_a_voxel():
    """raw linear across one voxel: sigma = softplus(raw) is ~0 on one side, large on the other."""
    field = VoxelField(2, BOX, "rgb", alpha_init=0.5, delta=1.0, dtype=np.float64)
    field.params["density"][0], field.params["density"][1] = -40.0, 40.0     # x = -box .. box
    x = np.linspace(-BOX, BOX, 9)
    sigma = field.density(np.stack([x, 0 * x, 0 * x], axis=1))
    assert sigma[:3].max() < 1e-8 and sigma[-3:].min() > 20


# ---------------------------------------------------------------- bookkeeping
def test_chunks_give_the_full_batch_gradient_and_touched_rows():
    rng = np.random.default_rng(4)
    pts, dirs = batch(40, rng)
    a, b = rng.standard_normal(40), rng.standard_normal((40, 3))
    whole, chunked = make_field("mlp", features=3, hidden=4), make_field("mlp", features=3, hidden=4)
    linear_loss(whole, pts, dirs, a, b)
    chunked.zero_grad()
    for i in (slice(0, 15), slice(15, 40)):                     # forward, backward, next chunk
        _, _, cache = chunked.forward(pts[i], dirs[i])
        chunked.backward(a[i], b[i], cache)
    for k in whole.grads:
        np.testing.assert_allclose(chunked.grads[k], whole.grads[k], rtol=1e-12, atol=1e-14)
    assert len(np.unique(chunked.touched)) == len(chunked.touched)   # each row once,
    np.testing.assert_array_equal(np.sort(chunked.touched), whole.touched)  # in any order


def test_touched_rows_and_zero_grad():
    rng = np.random.default_rng(5)
    field = make_field("sh", R=6, degree=1)
    pts = np.array([[0.01, 0.02, -0.03]])                       # one point: its 8 corners
    linear_loss(field, pts, batch(1, rng)[1], np.ones(1), np.ones((1, 3)))
    assert len(field.touched) == 8
    nonzero = np.flatnonzero(np.abs(field.grads["color"]).reshape(6 ** 3, -1).sum(axis=1))
    assert set(nonzero) <= set(field.touched)
    field.zero_grad()
    assert len(field.touched) == 0
    assert not any(g.any() for g in field.grads.values())


def test_extremes_stay_finite_in_float32():
    field = VoxelField(4, BOX, "sh", degree=1, alpha_init=1e-6)
    field.params["density"][...] = 1e4                          # sigma ~ 1e4
    field.params["density"][0] = -1e4                           # sigma ~ 0
    corners = np.array([[s * BOX, t * BOX, u * BOX] for s in (-1, 1) for t in (-1, 1)
                        for u in (-1, 1)], np.float32)
    pts = np.concatenate([corners, corners * 1.001, [[0.0, 0.0, 0.0]]]).astype(np.float32)
    dirs = np.tile(np.array([[0, 0, 1]], np.float32), (len(pts), 1))
    sigma, rgb, cache = field.forward(pts, dirs)
    field.backward(np.ones(len(pts), np.float32), np.ones((len(pts), 3), np.float32), cache)
    assert np.isfinite(sigma).all() and np.isfinite(rgb).all() and (sigma >= 0).all()
    assert all(np.isfinite(g).all() for g in field.grads.values())
    assert sigma.max() > 1e3 and sigma.min() < 1e-6


# ---------------------------------------------------------------- hooks
@pytest.mark.parametrize("where", ["all", "touched"])
def test_regularize_adds_the_tv_gradient(where):
    rng = np.random.default_rng(6)
    pts, dirs = batch(5, rng)
    field = make_field("rgb", R=5, tv_density=0.3, tv_color=0.2, tv_vertices=where)
    linear_loss(field, pts, dirs, np.zeros(5), np.zeros((5, 3)))    # touches rows, adds 0
    vertices = None if where == "all" else field.touched.copy()
    value = field.regularize(2.0)
    grads = {k: field.grads[k].copy() for k in field.sparse_keys}

    def tv():                                   # the regulariser over the same vertex set
        return sum(total_variation(field.params[k].reshape(5 ** 3, -1), 5, None, 2.0 * w,
                                   vertices)
                   for k, w in (("density", 0.3), ("color", 0.2)))
    assert value == pytest.approx(tv(), rel=1e-12) and value > 0
    params = {k: field.params[k] for k in field.sparse_keys}
    result = check_params(tv, params, grads, full=False, n_random=6)
    assert result, result.failures[:3]
    if where == "touched":                      # the +x, +y, +z neighbours joined touched
        assert len(field.touched) > len(vertices) and set(vertices) <= set(field.touched)
    else:
        assert len(field.touched) == 5 ** 3


def test_upsample_keeps_a_linear_field_and_resets_gradients():
    rng = np.random.default_rng(7)
    field = VoxelField(3, BOX, "rgb", alpha_init=0.5, delta=1.0, dtype=np.float64)
    a = np.linspace(-BOX, BOX, 3)
    X, Y, Z = np.meshgrid(a, a, a, indexing="ij")
    field.params["density"][...] = 0.7 * X - 0.2 * Y + 0.1 * Z
    field.params["color"][...] = np.stack([X, Y, Z], axis=-1)
    pts, dirs = batch(50, rng)
    sigma, rgb, _ = field.forward(pts, dirs)
    field.upsample(7)
    assert field.params["density"].shape == (7, 7, 7) and field.grads["color"].shape == (7, 7, 7, 3)
    sigma2, rgb2, _ = field.forward(pts, dirs)
    np.testing.assert_allclose(sigma2, sigma, rtol=1e-12)
    np.testing.assert_allclose(rgb2, rgb, rtol=1e-12)
    assert len(field.touched) == 0 and not field.grads["density"].any()


def test_upsample_to_a_nested_lattice_keeps_a_sharp_density():
    """33 -> 65 vertices (interp.nested): sigma = softplus(raw + shift) of a sharp sphere of
    raw density is the same function after upsample, to float32 rounding."""
    rng = np.random.default_rng(9)
    field = VoxelField(33, BOX, "rgb", alpha_init=0.01)
    a = np.linspace(-BOX, BOX, 33)
    X, Y, Z = np.meshgrid(a, a, a, indexing="ij")
    field.params["density"][...] = np.where(X ** 2 + Y ** 2 + Z ** 2 < 0.8 ** 2, 12.0, -4.0)
    pts = rng.uniform(-BOX, BOX, (20000, 3)).astype(np.float32)
    sigma = field.density(pts)
    field.upsample(65)
    assert field.params["density"].dtype == np.float32
    np.testing.assert_allclose(field.density(pts), sigma, rtol=1e-5, atol=1e-6)


def test_occupied_cells_and_fill_occupancy():
    R = 5
    field = VoxelField(R, BOX, "rgb", alpha_init=1e-6, dtype=np.float64)
    assert not field.occupied_cells(R - 1, 0.01, 0.05).any()    # transparent start: empty
    field.params["density"][2, 2, 2] = 30.0                    # one dense vertex at the centre
    occupied = field.occupied_cells(R - 1, 0.01, 0.05)
    assert occupied[1:3, 1:3, 1:3].all() and occupied.sum() == 8   # the 8 voxels around it
    grid = OccupancyGrid(8, -BOX, BOX, delta=0.05, threshold=0.01, adaptive=False)
    field.fill_occupancy(grid)
    assert grid.updates == 1 and grid.query(np.zeros((1, 3), np.float32))[0]
    assert not grid.query(np.full((1, 3), 1.2, np.float32))[0]
    # any point whose density is visibly opaque lies in an occupied cell
    rng = np.random.default_rng(8)
    pts = rng.uniform(-BOX, BOX, (5000, 3)).astype(np.float32)
    opaque = -np.expm1(-field.density(pts) * 0.05) > 0.01
    assert opaque.any() and grid.query(pts)[opaque].all()
    with pytest.raises(ValueError, match="box"):
        field.fill_occupancy(OccupancyGrid(8, -1.0, 1.0))


def test_one_occupancy_refresh_counts_one_update():
    """OccupancyGrid.updates counts refreshes, whichever field refreshes the grid: the voxel
    field's update_occupancy (free pruning) and the queried OccupancyGrid.update both add 1."""
    field = make_field(R=5)
    grid = OccupancyGrid(4, -BOX, BOX)
    queried = OccupancyGrid(4, -BOX, BOX)
    rng = np.random.default_rng(0)
    for n in range(1, 4):
        field.update_occupancy(grid, rng)
        queried.update(field.density, rng, fraction=1.0)
        assert grid.updates == queried.updates == n


def test_adaptive_occupancy_keeps_the_densest_cells_of_a_transparent_scene():
    field = VoxelField(5, BOX, "rgb", alpha_init=1e-6, dtype=np.float64)
    field.params["density"][2, 2, 2] = 3.0                     # denser, but still transparent
    fixed = OccupancyGrid(4, -BOX, BOX, delta=0.05, threshold=0.01, adaptive=False)
    adaptive = OccupancyGrid(4, -BOX, BOX, delta=0.05, threshold=0.01, adaptive=True)
    field.fill_occupancy(fixed)
    field.fill_occupancy(adaptive)
    assert not fixed.occupied.any()
    assert adaptive.occupied[1:3, 1:3, 1:3].all() and adaptive.occupied.sum() == 8


def test_an_empty_batch_is_a_no_op():
    field = make_field("mlp", features=3, hidden=4)
    sigma, rgb, cache = field.forward(np.zeros((0, 3)), np.zeros((0, 3)))
    field.zero_grad()
    field.backward(sigma, rgb, cache)
    assert sigma.shape == (0,) and rgb.shape == (0, 3) and len(field.touched) == 0


def fitted_field(shape_lo, shape_hi, R=5, new_R=9, seed=0):
    """A float64 field on the cube, fitted to [shape_lo, shape_hi] and upsampled, random grids."""
    field = VoxelField(R, 1.5, "sh", alpha_init=0.5, delta=1.0, dtype=np.float64, degree=1)
    field.upsample(new_R, shape_lo, shape_hi)
    rng = np.random.default_rng(seed)
    for key in field.sparse_keys:
        field.params[key][...] = rng.standard_normal(field.params[key].shape)
    return field


def field_loss(field, pts, dirs, a, b, backward=False) -> float:
    """L = sum a sigma + sum b rgb; with backward, dL/dparams into field.grads (cleared first)."""
    sigma, rgb, cache = field.forward(pts, dirs)
    if backward:
        field.zero_grad()
        field.backward(a, b, cache)
    return float(np.sum(a * sigma) + np.sum(b * rgb))


def test_grad_of_a_field_on_an_anisotropic_box_against_finite_differences():
    field = fitted_field([-0.6, -1.4, 0.1], [0.7, 0.2, 0.5])
    assert len(set(field.shape)) == 3 and field.fitted              # three different counts
    rng = np.random.default_rng(1)
    pts = rng.uniform(field.lo, field.hi, (30, 3))
    dirs = rng.standard_normal((30, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    a, b = rng.standard_normal(30), rng.standard_normal((30, 3))
    field_loss(field, pts, dirs, a, b, backward=True)
    grads = {k: g.copy() for k, g in field.grads.items()}
    result = check_params(lambda: field_loss(field, pts, dirs, a, b), field.params, grads,
                          full=False, n_random=6)
    assert result and result.max_rel_error < 1e-6, result.failures[:3]
    rows = field.params["density"].reshape(-1, 1)                   # TV on the anisotropic grid
    tv_grad = np.zeros_like(rows)
    total_variation(rows, field.shape, tv_grad)
    result = check_params(lambda: total_variation(rows, field.shape), {"density": rows},
                          {"density": tv_grad}, full=False, n_random=4)
    assert result and result.max_rel_error < 1e-6, result.failures[:3]
    direct = sum(np.sum(np.diff(field.params["density"], axis=k) ** 2) for k in range(3))
    assert total_variation(rows, field.shape) == pytest.approx(direct / rows.size, rel=1e-12)
