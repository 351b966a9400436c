"""Tests for numpynerf.train.block_update: a block that sums the workers' gradients into
itself is the update of the summed gradient, to the bit, leaves their buffers clear, and
names what the NaN guard would have found."""
import copy

import numpy as np

from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.optim import Adam, SparseAdam
from numpynerf.nn.rows import add_to_rows
from numpynerf.train.block_update import summed_update, summed_updates


def dense_adam(rng, shape=(300, 7)):
    params = {"w": rng.standard_normal(shape).astype(np.float32),
              "b": rng.standard_normal(shape[1]).astype(np.float32)}
    grads = {k: rng.standard_normal(p.shape).astype(np.float32) for k, p in params.items()}
    return Adam(params, grads, lr=0.01, scales={"b": 0.5})


def test_a_dense_block_sums_the_workers_in_order_and_clears_their_buffers():
    rng = np.random.default_rng(0)
    opt = dense_adam(rng)
    extra = [{k: rng.standard_normal(g.shape).astype(np.float32) for k, g in opt.grads.items()}
             for _ in range(2)]
    twin = copy.deepcopy(opt)
    for k, g in twin.grads.items():                 # the sum a serial step would take
        g += extra[0][k]
        g += extra[1][k]
    twin.step()
    lr = opt.begin_step()
    blocks = [(k, b) for k in opt.params for b in opt.pieces(k, 500)]
    assert len(blocks) > 2
    assert summed_updates(opt, lr, blocks, extra) == []
    for k in opt.params:
        np.testing.assert_array_equal(opt.params[k], twin.params[k], err_msg=k)
        np.testing.assert_array_equal(opt.m[k], twin.m[k], err_msg=k)
        np.testing.assert_array_equal(opt.v[k], twin.v[k], err_msg=k)
        assert not extra[0][k].any() and not extra[1][k].any()


def backward(field, rng, n=2000):
    pts = rng.uniform(-1.4, 1.4, (n, 3)).astype(np.float32)
    dirs = np.tile(np.float32([0, 0, 1]), (n, 1))
    sigma, rgb, cache = field.forward(pts, dirs)
    field.backward(np.ones_like(sigma), np.ones_like(rgb), cache)


def test_a_sparse_block_of_the_union_of_touched_rows_is_the_serial_sum_to_the_bit():
    """A worker's buffer is zero at the rows it did not touch: summing it over the union of
    the rows (the field's, marked with the worker's) is add_to_rows at its own rows."""
    rng = np.random.default_rng(1)
    field = VoxelField(resolution=16, color="mlp", seed=0)
    opt = SparseAdam(field, lr=0.1, dense_lr=0.01)
    backward(field, rng)
    opt.step()
    field.zero_grad()
    backward(field, rng)                            # this process's share
    worker = copy.deepcopy(field)                   # a worker's share: its own rows
    worker.zero_grad()
    backward(worker, rng, 500)
    mine = set(field.touched.tolist())
    assert set(worker.touched.tolist()) - mine and mine - set(worker.touched.tolist())
    serial = copy.deepcopy(opt)                     # field and optimiser, copied together
    for k, g in worker.grads.items():               # block_update.add_gradients, written out
        if k in field.sparse_keys:
            n = len(serial.field.tracker.mask)
            add_to_rows(serial.field.grads[k].reshape(n, -1), worker.touched,
                        worker.grads[k].reshape(n, -1)[worker.touched])
        else:
            serial.field.grads[k] += g
    serial.field.tracker.mark(worker.touched)
    serial.step()
    field.tracker.mark(worker.touched)              # what Workers.run does with defer
    lr = opt.begin_step()
    blocks = [(k, b) for k in opt.params for b in opt.pieces(k, 600)]
    assert summed_updates(opt, lr, blocks, [worker.grads]) == []
    for k in opt.params:
        np.testing.assert_array_equal(field.params[k], serial.field.params[k], err_msg=k)
        state = (opt.blocks[k], serial.blocks[k]) if k in opt.blocks else (opt.v[k], serial.v[k])
        np.testing.assert_array_equal(*state, err_msg=k)
        assert not worker.grads[k].any(), k


def test_the_verdicts_are_the_guards():
    rng = np.random.default_rng(2)
    opt = dense_adam(rng)
    extra = [{k: np.zeros_like(g) for k, g in opt.grads.items()}]
    extra[0]["w"][3, 4] = np.nan
    lr = opt.begin_step()
    assert summed_updates(opt, lr, [("b", slice(0, 7)), ("w", slice(0, 2100))], extra) == [
        "gradient of 'w' is NaN"]
    big = dense_adam(rng)                           # a step past the largest float32
    big.params["w"][:], big.grads["w"][:] = -3e38, 1.0      # each moves by -lr (a first step)
    lr = big.begin_step()
    assert summed_update(big, "b", lr, slice(0, 7)) is None
    with np.errstate(over="ignore"):                # the overflow the verdict is to see
        problem = summed_update(big, "w", lr * 1e40, slice(0, 2100))
    assert problem == "parameter 'w' is inf after the update"
