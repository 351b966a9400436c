"""Tests for numpynerf.train.shared_memory: a shared array is the same numbers in a forked
process; a shared field refers to its shared arrays everywhere (an MLP's layers too);
reshare moves what a field replaced and an Adam's state (a SparseAdam's blocks too); a replica
has its own gradients."""
import multiprocessing

import numpy as np
import pytest

from numpynerf.fields.mlp import NeRFMLP
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.nn.optim import Adam
from numpynerf.train import parallel
from numpynerf.train.shared_memory import (is_shared, replica, reshare, share_field,
                                           shared_array)


def small_mlp():
    return NeRFMLP(L_x=2, L_d=1, width=8, depth=2, skip=None, color_width=4, seed=0)


@pytest.mark.skipif(not parallel.can_fork(), reason="no fork on this platform")
def test_a_forked_process_writes_into_the_same_numbers():
    a = shared_array(np.arange(6, dtype=np.float32).reshape(2, 3))
    proc = multiprocessing.get_context("fork").Process(target=a.__imul__, args=(2,))
    proc.start()
    proc.join(timeout=30)
    assert proc.exitcode == 0
    np.testing.assert_array_equal(a, 2 * np.arange(6).reshape(2, 3))
    assert is_shared(a) and is_shared(a[1:]) and is_shared(a.reshape(-1))
    assert not is_shared(np.zeros(3)) and not is_shared(a.copy())


def test_a_shared_mlp_computes_with_its_shared_arrays():
    """Every reference to a parameter or gradient (the dicts and the layers') is the shared
    copy: writing the dict's array changes what the field computes."""
    field = share_field(small_mlp())
    assert field.in_shared_memory
    assert all(is_shared(a) for d in (field.params, field.grads) for a in d.values())
    rng = np.random.default_rng(0)
    pts, dirs = (rng.uniform(-1, 1, (5, 3)).astype(np.float32) for _ in range(2))
    for p in field.params.values():
        p[...] = 0
    np.testing.assert_array_equal(field.forward(pts, dirs)[1], 0.5)   # the layers read them
    for p in field.params.values():
        p[...] = rng.normal(0, 0.5, p.shape)
    sigma, rgb, cache = field.forward(pts, dirs)
    field.backward(np.ones_like(sigma), np.ones_like(rgb), cache)
    assert all(np.abs(g).max() > 0 for g in field.grads.values())   # the layers wrote them
    twin = replica(field, {k: shared_array(np.zeros_like(g)) for k, g in field.grads.items()})
    assert all(twin.params[k] is p for k, p in field.params.items())
    assert all(twin.grads[k] is not g for k, g in field.grads.items())


def test_reshare_moves_replaced_arrays_and_a_dense_adams_state():
    field = share_field(TensoRFField(resolution=5, density_rank=2, appearance_rank=3, seed=1))
    field.upsample(9)                                   # new lines, planes and gradients
    assert not all(is_shared(p) for p in field.params.values())
    opt = Adam(field.params, field.grads, lr=0.01)
    assert opt.shares_state and not any(is_shared(m) for m in opt.m.values())
    values = {k: p.copy() for k, p in field.params.items()}
    reshare(field, opt)
    for d in (field.params, field.grads, opt.m, opt.v):
        assert all(is_shared(a) for a in d.values())
    for k, p in field.params.items():                  # the same numbers, now shared
        np.testing.assert_array_equal(p, values[k])
    assert opt.params is field.params and opt.grads is field.grads


def test_reshare_moves_a_sparse_adams_blocks_with_their_views():
    """SparseAdam's state is its per-row blocks [m | v | t_v] (m, v and steps are views into
    them) and the dense arrays' m and v: all moved into shared memory, the numbers kept, the
    views then views of the shared blocks."""
    from numpynerf.fields.voxels import VoxelField
    from numpynerf.nn.optim import SparseAdam
    field = share_field(VoxelField(5, 1.0, "rgb"))
    opt = SparseAdam(field, lr=0.1)
    for k, block in opt.blocks.items():
        block[...] = np.arange(block.size).reshape(block.shape)
    before = {k: b.copy() for k, b in opt.blocks.items()}
    reshare(field, opt)
    assert opt.shares_state and all(is_shared(b) for b in opt.blocks.values())
    for k, block in opt.blocks.items():
        np.testing.assert_array_equal(block, before[k])
        assert np.shares_memory(opt.m[k], block) and np.shares_memory(opt.steps[k], block)
        C = opt.m[k].size // len(block)
        np.testing.assert_array_equal(opt.v[k].reshape(len(block), C), block[:, C:2 * C])
    for d in (opt.m, opt.v, field.params):
        assert all(is_shared(a) for a in d.values())
