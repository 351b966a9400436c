"""Tests for numpynerf.fields.hashgrid: the levels, the hash against the paper's uint32 formula,
the encoding against a plain loop, its backward (dense and hashed levels, collisions) and the
whole field's against central differences in float64."""
import numpy as np
import pytest
from tests.helpers import points_and_dirs

from numpynerf.fields.hashgrid import (HashGridField, encode, encode_backward, hash_corners,
                                       level_corners, level_resolutions)
from numpynerf.fields.interp import TouchedRows
from numpynerf.nn.gradcheck import check_backward, check_params

BOX = 1.5


def tiny_field(color="sh", seed=0, dtype=np.float64):
    """L = 3 levels N = 2, 4, 8 with T = 64: level 0 dense (27 entries), 1 and 2 hashed (125
    and 729 vertices into 64 entries: collisions).  Table entries of order 1 (the paper's
    1e-4 start would make the check weak)."""
    head = dict(hidden=6, L_d=1) if color == "mlp" else {}
    return HashGridField(levels=3, table_log2=6, features=2, min_res=2, max_res=8, width=8,
                         box=BOX, color=color, geo_features=4, alpha_init=0.3, init_scale=1.0,
                         seed=seed, dtype=dtype, **head)



def test_levels_grow_geometrically_from_n_min_to_n_max():
    assert level_resolutions(16, 16, 512)[0] == 16 and level_resolutions(16, 16, 512)[-1] == 512
    assert level_resolutions(3, 2, 8) == [2, 4, 8]
    assert level_resolutions(1, 16, 512) == [16]
    with pytest.raises(ValueError, match="N_min <= N_max"):
        level_resolutions(4, 64, 32)


def test_entries_are_in_range_the_vertex_on_dense_levels_and_the_papers_hash_else():
    rng = np.random.default_rng(0)
    field = tiny_field()
    assert field.dense_levels() == [True, False, False]
    pts = rng.uniform(-BOX, BOX, (40, 3))
    for N, dense in zip(field.resolutions, field.dense_levels()):
        entries, w = level_corners(pts, N, field.T, BOX)
        size = (N + 1) ** 3 if dense else field.T
        assert entries.min() >= 0 and entries.max() < size
        np.testing.assert_allclose(w.sum(axis=0), 1, rtol=1e-12)
        for p in range(len(pts)):                                   # the definition, per corner
            u = np.clip((pts[p] + BOX) / (2 * BOX) * N, 0, N)
            i0 = np.minimum(np.floor(u).astype(int), N - 1)
            for k, (a, b, c) in enumerate(np.ndindex(2, 2, 2)):
                i, j, l = int(i0[0] + a), int(i0[1] + b), int(i0[2] + c)
                if dense:
                    expected = (i * (N + 1) + j) * (N + 1) + l
                else:                                               # uint32 arithmetic, mod T
                    h = (i * 1) ^ ((j * 2654435761) % 2 ** 32) ^ ((l * 805459861) % 2 ** 32)
                    expected = (h % 2 ** 32) % field.T
                assert entries[k, p] == expected


def test_the_encoding_matches_a_plain_loop():
    rng = np.random.default_rng(1)
    field = tiny_field()
    pts, _ = points_and_dirs(7, rng)
    idx, w = hash_corners(pts, field.resolutions, field.offsets, field.T, BOX)
    y = encode(field.params["table"], idx, w, field.levels)
    table = field.params["table"]
    for p in range(len(pts)):
        for level, N in enumerate(field.resolutions):
            entries, weights = level_corners(pts[p:p + 1], N, field.T, BOX)
            expected = sum(weights[k, 0] * table[field.offsets[level] + entries[k, 0]]
                           for k in range(8))
            np.testing.assert_allclose(y[p, 2 * level:2 * level + 2], expected, rtol=1e-12)


def encoding_pair(field, pts):
    """forward(table) -> (y, cache), backward(dy, cache) -> (dtable,) for check_backward."""
    idx, w = hash_corners(pts, field.resolutions, field.offsets, field.T, BOX)

    def forward(table):
        return encode(table, idx, w, field.levels), None

    def backward(dy, cache):
        dtable = np.zeros((field.n_rows, 2))
        rows, sums = encode_backward(dy, idx, w, TouchedRows(field.n_rows))
        dtable[rows] = sums
        return (dtable,)
    return forward, backward, idx


def test_encoding_backward_matches_finite_differences_with_collisions():
    rng = np.random.default_rng(2)
    field = tiny_field()
    pts, _ = points_and_dirs(60, rng)
    forward, backward, idx = encoding_pair(field, pts)
    hashed = idx[:, 60:]                                            # levels 1 and 2
    vertices = [level_corners(pts, N, 10 ** 9, BOX)[0] for N in field.resolutions[1:]]
    assert sum(len(np.unique(v)) for v in vertices) > len(np.unique(hashed))   # collisions
    result = check_backward(forward, backward, [field.params["table"]], full=True)
    assert result, result.failures[:3]
    assert result.max_rel_error < 1e-6


def test_a_backward_that_drops_colliding_gradients_fails_the_check():
    rng = np.random.default_rng(3)
    field = tiny_field()
    pts, _ = points_and_dirs(60, rng)
    forward, _, idx = encoding_pair(field, pts)
    _, w = hash_corners(pts, field.resolutions, field.offsets, field.T, BOX)

    def overwriting(dy, cache):                                     # = instead of +=
        dtable = np.zeros((field.n_rows, 2))
        dvals = dy.reshape(60, 3, 2).transpose(1, 0, 2).reshape(180, 2)
        for k in range(8):
            dtable[idx[k]] = w[k][:, None] * dvals
        return (dtable,)
    assert not check_backward(forward, overwriting, [field.params["table"]], full=True)


@pytest.mark.parametrize("color", ["sh", "mlp"])
def test_field_backward_matches_finite_differences_for_every_parameter(color):
    rng = np.random.default_rng(4)
    field = tiny_field(color)
    pts, dirs = points_and_dirs(30, rng)
    dsigma, drgb = rng.standard_normal(30), rng.standard_normal((30, 3))

    def loss():
        sigma, rgb, _ = field.forward(pts, dirs)
        return float(np.sum(dsigma * sigma) + np.sum(drgb * rgb))
    field.zero_grad()
    field.backward(dsigma, drgb, field.forward(pts, dirs)[2])
    result = check_params(loss, field.params, field.grads, n_random=4)
    assert result, result.failures[:3]
    np.testing.assert_allclose(field.density(pts), field.forward(pts, dirs)[0], rtol=1e-12)
