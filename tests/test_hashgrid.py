"""Tests for numpynerf.fields.hashgrid: the levels, the hash against the paper's uint32 formula,
the encoding against a plain loop, its backward (dense and hashed levels, collisions) and the
whole field's against central differences in float64, the sparse Adam step, and training."""
import numpy as np
import pytest

from numpynerf.data.scenes import training_scene
from numpynerf.train import kinds
from numpynerf.fields.hashgrid import (HashGridField, encode, encode_backward, hash_corners,
                                       level_corners, level_resolutions)
from numpynerf.fields.interp import TouchedRows
from numpynerf.nn.gradcheck import check_backward, check_params
from numpynerf.nn.optim import SparseAdam
from numpynerf.train.config import NeRFConfig
from numpynerf.train.trainer import Trainer

BOX = 1.5


def tiny_field(color="sh", seed=0, dtype=np.float64):
    """L = 3 levels N = 2, 4, 8 with T = 64: level 0 dense (27 entries), 1 and 2 hashed (125
    and 729 vertices into 64 entries: collisions).  Table entries of order 1 (the paper's
    1e-4 start would make the check weak)."""
    head = dict(hidden=6, L_d=1) if color == "mlp" else {}
    return HashGridField(levels=3, table_log2=6, features=2, min_res=2, max_res=8, width=8,
                         box=BOX, color=color, geo_features=4, alpha_init=0.3, init_scale=1.0,
                         seed=seed, dtype=dtype, **head)


def points_and_dirs(n, rng):
    pts = rng.uniform(-BOX, BOX, (n, 3))
    dirs = rng.standard_normal((n, 3))
    return pts, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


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


def test_sparse_adam_moves_only_the_touched_entries_and_zero_grad_clears_them():
    rng = np.random.default_rng(5)
    field = HashGridField(levels=2, table_log2=10, min_res=4, max_res=32, width=8,
                          dtype=np.float32)
    opt = kinds.get("hashgrid").optimizer(
        field, 0.01, NeRFConfig.preset("hashgrid", hash_adam="sparse").model)
    assert isinstance(opt, SparseAdam)
    before = field.params["table"].copy()
    pts, dirs = points_and_dirs(5, rng)
    sigma, rgb, cache = field.forward(pts.astype(np.float32), dirs.astype(np.float32))
    field.backward(np.ones_like(sigma), np.ones_like(rgb), cache)
    opt.step()
    moved = np.flatnonzero(np.any(field.params["table"] != before, axis=1))
    assert 0 < len(moved) <= 2 * 8 * 5 and set(moved) <= set(field.touched)
    opt.zero_grad()
    assert not field.grads["table"].any() and len(field.touched) == 0


def test_a_few_steps_on_the_synthetic_scene_lower_the_loss():
    """The preset shrunk to a 20 px scene: 25 steps raise a validation view's PSNR by > 2 dB
    (12.1 -> 14.7 and 15.0 dB with seeds 0 and 1) and lower the batch loss."""
    scene = training_scene(n_train=6, n_val=1, n_test=1, H=20, W=20, n_samples=32)
    cfg = NeRFConfig.preset("hashgrid", resolution=20, samples=32, rays=256,
                            points_per_step=4000, occupancy=16, occupancy_warmup=10,
                            occupancy_every=5, hash_levels=4, hash_table_log2=12,
                            hash_max_res=64)
    trainer = Trainer(cfg, scene)
    before = trainer.evaluate(1)[0]
    losses = [trainer.step() for _ in range(25)]
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])
    assert trainer.evaluate(1)[0] > before + 2


def test_dense_adam_updates_the_whole_table_and_the_field_declares_no_sparse_rows():
    rng = np.random.default_rng(6)
    kind = kinds.get("hashgrid")
    settings = NeRFConfig.preset("hashgrid", hash_adam="dense").model
    field = kind.build(NeRFConfig.preset("hashgrid", hash_levels=2, hash_table_log2=10,
                                         hash_max_res=32, hash_adam="dense").model, BOX, 0)
    opt = kind.optimizer(field, 0.01, settings)
    assert not hasattr(field, "sparse_keys") and not isinstance(opt, SparseAdam)
    pts, dirs = points_and_dirs(5, rng)
    sigma, rgb, cache = field.forward(pts.astype(np.float32), dirs.astype(np.float32))
    field.backward(np.ones_like(sigma), np.ones_like(rgb), cache)
    before = field.params["table"].copy()
    opt.step()                                       # first step: lr sign(g) where g != 0
    moved = np.any(field.params["table"] != before, axis=1)
    np.testing.assert_array_equal(moved, np.any(field.grads["table"] != 0, axis=1))
