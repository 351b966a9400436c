"""Tests for numpynerf.train.worker: a worker's part of an Adam step is the optimiser's own
update, given the step's state; failures come back as replies.  The worker processes
themselves (serve, over pipes): tests/train/test_parallel.py."""
import copy

import numpy as np
import pytest

from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.optim import Adam, SparseAdam
from numpynerf.train.worker import adam_blocks, clear_gradients, guarded


def backward(field, rng):
    """One backward pass of random points into the field's gradients (some rows touched)."""
    field.zero_grad()
    pts = rng.uniform(-1.4, 1.4, (3000, 3)).astype(np.float32)
    dirs = np.tile(np.float32([0, 0, 1]), (len(pts), 1))
    sigma, rgb, cache = field.forward(pts, dirs)
    field.backward(np.ones_like(sigma), np.ones_like(rgb), cache)


def test_a_forked_copys_blocks_given_the_step_state_are_the_optimisers_own_step():
    """A copy of a SparseAdam made before the step (as a fork is: its t, step count and
    touched rows stale), given step_state() and the touched rows, updates its blocks exactly
    as the optimiser's own step does -- the grids' touched rows and the dense head."""
    rng = np.random.default_rng(0)
    field = VoxelField(resolution=24, color="mlp", seed=0)       # grids and a dense head
    opt = SparseAdam(field, lr=lambda t: 0.1 / t, dense_lr=lambda t: 0.01 * t)  # lr(t) moves
    for _ in range(2):
        backward(field, rng)
        opt.step()
    backward(field, rng)
    twin = copy.deepcopy(opt)     # its own arrays, compared afterwards (a deep copy of m, v:
                                  # not views of its blocks, as a fork's are; blocks compared)
    lr = opt.begin_step()
    rows = np.zeros(opt.n_rows + 5, np.int64)      # the shared array the rows come in
    rows[:len(opt.step_rows)] = opt.step_rows
    blocks = [(k, b) for k in opt.params for b in opt.pieces(k, 4096)]
    assert len(blocks) > len(opt.params)           # several blocks of the grids' rows
    reply = adam_blocks(twin, opt.step_state(), lr, blocks, len(opt.step_rows), rows)
    for k, b in blocks:
        opt.update_block(k, lr, b)
    assert reply == ("ok", []) and twin.t == opt.t
    assert set(opt.params) - set(opt.blocks)        # a dense head as well as the grids
    for k in opt.params:
        np.testing.assert_array_equal(twin.params[k], opt.params[k], err_msg=k)
        state = (twin.blocks[k], opt.blocks[k]) if k in opt.blocks else (twin.v[k], opt.v[k])
        np.testing.assert_array_equal(*state, err_msg=k)


def test_a_dense_adams_blocks_take_the_step_count_and_starts():
    rng = np.random.default_rng(1)
    params = {"w": rng.standard_normal((40, 7)).astype(np.float32)}
    grads = {"w": rng.standard_normal((40, 7)).astype(np.float32)}
    opt = Adam(params, grads, lr=0.01)
    opt.step()
    opt.reset(["w"])                               # start["w"] = 1: its own bias correction
    twin = copy.deepcopy(opt)
    twin.t, twin.start = 0, {}                     # stale: what set_step_state must mend
    lr = opt.begin_step()
    assert adam_blocks(twin, opt.step_state(), lr, [("w", slice(0, 280))]) == ("ok", [])
    opt.update_block("w", lr)
    assert twin.t == 2 and twin.start == {"w": 1}
    np.testing.assert_array_equal(twin.params["w"], opt.params["w"])


def test_failures_come_back_as_replies():
    def fails(kind):
        raise kind("no room")
    assert guarded(lambda: None) == ("ok",)
    assert guarded(fails, MemoryError) == ("memory", "no room")
    assert guarded(fails, ValueError) == ("error", "ValueError: no room")
    field = VoxelField(resolution=8, seed=0)
    opt = SparseAdam(field, lr=0.1)
    backward(field, np.random.default_rng(2))
    lr = opt.begin_step()
    bad = adam_blocks(copy.deepcopy(opt), opt.step_state(), lr, [("nowhere", slice(0, 1))])
    assert bad[0] == "error" and "nowhere" in bad[1]


def test_clear_gradients_clears_the_touched_rows():
    field = VoxelField(resolution=8, seed=0)
    backward(field, np.random.default_rng(3))
    assert any(np.abs(g).max() > 0 for g in field.grads.values()) and len(field.touched)
    clear_gradients(field)
    assert all(not g.any() for g in field.grads.values()) and len(field.touched) == 0


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__, "-q"]))
