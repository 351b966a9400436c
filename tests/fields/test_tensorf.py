"""Tests for numpynerf.fields.tensorf: the VM and CP fields against a plain loop, their backward
against finite differences (float64, every parameter), the L1 and TV gradients, exact
upsampling of nested lattices, and the per-cell density bound behind free pruning; each on a
cube and on an anisotropic lattice with one rank per component.
"""
import numpy as np
import pytest
from tests.helpers import points_and_dirs

from numpynerf.fields.interp import sum_rows
from numpynerf.fields.tensorf import PLANE_AXES, TensoRFField, lattice_corners, scatter_into
from numpynerf.fields.tensorf_layout import lattice_shape, line_key, plane_key
from numpynerf.nn.gradcheck import check_params
from numpynerf.render.occupancy import OccupancyGrid

BOX = 1.5


ANISO = dict(aspect=(1.0, 0.5, 0.25), density_rank=(1, 2, 3), appearance_rank=(2, 1, 3))
SHAPES = {"cube": {}, "aniso": ANISO}


def small_field(mode, color="sh", R=5, seed=0, lattice="cube"):
    """A float64 field with lines and planes of order 1 (products of 0.1-scale entries would
    make every gradient tiny and the check weak); lattice "aniso": 4, 2, 1 cells along
    x, y, z at R = 5 and one rank per component (VM; CP keeps one rank)."""
    head = dict(hidden=6) if color == "mlp" else {}
    options = dict(density_rank=2, appearance_rank=3) | SHAPES[lattice]
    if mode == "cp" and lattice == "aniso":
        options.update(density_rank=2, appearance_rank=3)
    return TensoRFField(R, BOX, mode, color=color, features=4, alpha_init=0.3, init_scale=1.0,
                        seed=seed, dtype=np.float64, **options, **head)


# ---------------------------------------------------------------- plain-loop reference
def interp_loop(values, coords):
    """Multilinear interpolation of values (R, .., R, C) at one point's coordinates in
    [-BOX, BOX] (one per leading axis), corner by corner: the definition."""
    lows, fracs = [], []
    for x, R in zip(coords, values.shape):
        u = min(max((x + BOX) / (2 * BOX) * (R - 1), 0.0), R - 1)
        i0 = min(int(np.floor(u)), R - 2)
        lows.append(i0)
        fracs.append(u - i0)
    out = np.zeros(values.shape[-1])
    for corner in np.ndindex(*(2,) * len(coords)):
        weight = np.prod([f if s else 1 - f for f, s in zip(fracs, corner)])
        out += weight * values[tuple(i + s for i, s in zip(lows, corner))]
    return out


def components_loop(field, name, x):
    """A (K,) at one point: [v^a M^a]_a in VM, v^0 v^1 v^2 in CP."""
    v = [interp_loop(field.params[line_key(name, a)], [x[a]]) for a in range(3)]
    if field.mode == "cp":
        return v[0] * v[1] * v[2]
    M = [interp_loop(field.params[plane_key(name, a)], [x[b], x[c]])
         for a, (b, c) in enumerate(PLANE_AXES)]
    return np.concatenate([v[a] * M[a] for a in range(3)])


@pytest.mark.parametrize("lattice", ["cube", "aniso"])
@pytest.mark.parametrize("mode", ["vm", "cp"])
def test_forward_matches_the_loop(mode, lattice):
    field = small_field(mode, lattice=lattice)
    pts, dirs = points_and_dirs(30, np.random.default_rng(1), margin=0.2)   # some outside
    sigma, rgb, _ = field.forward(pts, dirs)
    z = np.array([components_loop(field, "density", x).sum() for x in pts]) + field.shift
    np.testing.assert_allclose(sigma, np.logaddexp(0, z), rtol=1e-12, atol=1e-14)
    F = np.array([components_loop(field, "appearance", x) for x in pts]) @ field.params["basis"]
    np.testing.assert_allclose(rgb, field.head.forward(F, dirs)[0], rtol=1e-12)
    np.testing.assert_allclose(field.density(pts), sigma, rtol=1e-14)


# ---------------------------------------------------------------- backward
def loss_and_grads(field, pts, dirs, rng):
    """L = sum(dsigma sigma + drgb rgb) for fixed random dsigma, drgb; field.grads filled."""
    dsigma, drgb = rng.standard_normal(len(pts)), rng.standard_normal((len(pts), 3))

    def loss():
        sigma, rgb, _ = field.forward(pts, dirs)
        return float(np.sum(dsigma * sigma) + np.sum(drgb * rgb))
    field.zero_grad()
    field.backward(dsigma, drgb, field.forward(pts, dirs)[2])
    return loss


@pytest.mark.parametrize("mode, color, lattice", [
    ("vm", "sh", "cube"), ("cp", "sh", "cube"), ("vm", "mlp", "cube"), ("cp", "mlp", "cube"),
    ("vm", "sh", "aniso"), ("cp", "sh", "aniso"), ("vm", "rgb", "aniso")])
def test_every_parameter_gradient_matches_finite_differences(mode, color, lattice):
    field = small_field(mode, color, lattice=lattice)
    rng = np.random.default_rng(2)
    pts, dirs = points_and_dirs(40, rng)
    loss = loss_and_grads(field, pts, dirs, rng)
    expected = set(field.grid_keys) | {"basis"}
    assert len(expected) == (13 if mode == "vm" else 7)
    assert expected <= set(field.params) and set(field.params) == set(field.grads)
    result = check_params(loss, field.params, field.grads, n_random=6)   # small arrays: every
    assert result, result.failures                                      # entry on its own
    if color != "mlp":   # smooth: the CS231n bound (the MLP head has kinks), along random
        # directions (an entry of a barely touched vertex has a gradient near rounding noise)
        along = check_params(loss, field.params, field.grads, n_random=6, full=False)
        assert along.max_rel_error < 1e-6
    for key in expected:                                # no parameter is checked vacuously
        assert np.abs(field.grads[key]).max() > 1e-3, key


def test_a_wrong_backward_fails_the_check():
    """Planes read [i_b, i_c]: a backward that scatters into the transposed plane is caught."""
    field = small_field("vm")
    rng = np.random.default_rng(3)
    pts, dirs = points_and_dirs(40, rng)
    loss = loss_and_grads(field, pts, dirs, rng)
    grads = dict(field.grads)
    grads["density.plane.yz"] = field.grads["density.plane.yz"].transpose(1, 0, 2)
    assert not check_params(loss, field.params, grads, n_random=6)


def test_a_plane_scatters_over_its_touched_rows_the_dense_sums_to_the_bit():
    """scatter_into sums a plane's gradient over the rows the points touched (a few of
    R_b R_c): the same numbers, to the bit, as the bincount over every row, which leaves the
    rows no point touched at zero."""
    rng = np.random.default_rng(11)
    shape = (17, 17, 17)
    pts = rng.uniform(-0.3, 0.3, (200, 3)).astype(np.float32)       # a corner of the box only
    _, planes = lattice_corners(pts, shape, BOX)
    dvals = [rng.standard_normal((200, 5)).astype(np.float32) for _ in range(3)]
    grads = [np.full((17, 17, 5), 0.5, np.float32) for _ in range(3)]
    scatter_into(grads, dvals, planes)
    for grad, dval, (idx, w) in zip(grads, dvals, planes):
        dense = 0.5 + sum_rows(dval, idx.ravel(), w, 17 * 17).reshape(17, 17, 5)
        np.testing.assert_array_equal(grad, dense.astype(np.float32))
        assert len(np.unique(idx)) < 17 * 17 / 2                     # the case it is for


def test_an_anisotropic_lattice_has_its_shapes_and_ranks():
    field = small_field("vm", lattice="aniso")
    assert field.shape == (5, 3, 2) == lattice_shape(5, ANISO["aspect"])
    assert field.params["density.line.y"].shape == (3, 2)            # R_y, r_1
    assert field.params["density.plane.xz"].shape == (5, 2, 2)       # R_x, R_z, r_1
    assert field.params["appearance.plane.xy"].shape == (5, 3, 3)    # R_x, R_y, r_2
    assert field.params["basis"].shape[0] == 6                        # K = 2 + 1 + 3
    with pytest.raises(ValueError, match="one rank for all three"):
        TensoRFField(5, BOX, "cp", density_rank=(1, 2, 3))


def test_l1_gradient_is_sign_over_size_and_checks():
    field = small_field("vm", lattice="aniso")
    field.l1 = 0.5
    field.zero_grad()
    value = field.regularize(weight=2.0)
    density = [field.params[k] for k in field.grid_keys if k.startswith("density")]
    assert value == pytest.approx(sum(np.abs(p).mean() for p in density))
    line = field.params["density.line.x"]
    np.testing.assert_allclose(field.grads["density.line.x"], np.sign(line) / line.size)
    assert not field.grads["appearance.plane.xy"].any()              # density only

    def loss():
        return sum(np.abs(p).mean() for p in density)
    keys = [k for k in field.grid_keys if k.startswith("density")]
    assert check_params(loss, {k: field.params[k] for k in keys}, field.grads)


def test_total_variation_of_lines_and_planes_checks():
    """TV on each line (along its axis) and plane (along both): value and gradient (FD)."""
    field = small_field("vm", lattice="aniso")
    field.tv = {"density": 0.7, "appearance": 0.2}
    field.zero_grad()
    value = field.regularize(weight=1.5)

    def tv(p):
        return sum(np.sum(np.diff(p, axis=a) ** 2) for a in range(p.ndim - 1)) / p.size

    def loss():
        return 1.5 * sum((0.7 if k.startswith("density") else 0.2) * tv(field.params[k])
                         for k in field.grid_keys)
    assert value == pytest.approx(loss(), rel=1e-12)
    assert np.abs(field.grads["appearance.plane.xy"]).max() > 1e-3
    result = check_params(loss, {k: field.params[k] for k in field.grid_keys}, field.grads)
    assert result, result.failures


# ---------------------------------------------------------------- coarse to fine
@pytest.mark.parametrize("lattice", ["cube", "aniso"])
@pytest.mark.parametrize("mode", ["vm", "cp"])
def test_nested_upsampling_keeps_the_field(mode, lattice):
    field = small_field(mode, R=5, lattice=lattice)
    pts, dirs = points_and_dirs(200, np.random.default_rng(4))
    sigma, rgb, _ = field.forward(pts, dirs)
    field.upsample(9)                                                 # 4 -> 8 intervals
    assert field.R == 9 and field.shape == lattice_shape(9, field.aspect)
    assert field.params["density.line.x"].shape[0] == 9
    assert all(field.grads[k].shape == field.params[k].shape for k in field.params)
    sigma2, rgb2, _ = field.forward(pts, dirs)
    np.testing.assert_allclose(sigma2, sigma, rtol=1e-12)
    np.testing.assert_allclose(rgb2, rgb, rtol=1e-12)
    other = small_field(mode, R=5)
    other.upsample(8)                                                 # 4 -> 7: not nested
    assert np.abs(other.forward(pts, dirs)[0] - sigma).max() > 1e-3


# ---------------------------------------------------------------- free pruning
@pytest.mark.parametrize("lattice", ["cube", "aniso"])
@pytest.mark.parametrize("mode", ["vm", "cp"])
def test_cell_density_bounds_sigma_in_every_cell(mode, lattice):
    field = small_field(mode, R=5, lattice=lattice)
    n = 8                                                             # (R - 1) divides n
    axis = np.linspace(-BOX, BOX, n + 1)
    lattice = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    z = field.lattice_density(n + 1).ravel() + field.shift
    np.testing.assert_allclose(np.logaddexp(0, z), field.density(lattice), rtol=1e-12)
    rng = np.random.default_rng(5)
    cells = rng.integers(0, n, (500, 3))
    pts = -BOX + (cells + rng.random((500, 3))) * (2 * BOX / n)       # a point inside each
    bound = field.cell_density(n)[cells[:, 0], cells[:, 1], cells[:, 2]]
    assert (field.density(pts) <= bound * (1 + 1e-12)).all()
    grid = OccupancyGrid(n, -BOX, BOX, delta=0.05, threshold=0.01)
    field.update_occupancy(grid)
    assert grid.updates == 1
    np.testing.assert_array_equal(grid.density, field.cell_density(n).astype(np.float32))
    with pytest.raises(ValueError, match="not the field's box"):
        field.update_occupancy(OccupancyGrid(n, -1.0, 1.0))
