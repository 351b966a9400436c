"""Tests for numpynerf.train.kinds.hashgrid: the kind's optimiser (sparse Adam moves only the
touched entries, dense Adam the whole table) and a short run of the preset through the Trainer."""
import numpy as np
from tests.helpers import points_and_dirs

from numpynerf.data.scenes import training_scene
from numpynerf.fields.hashgrid import HashGridField
from numpynerf.nn.optim import SparseAdam
from numpynerf.train import kinds
from numpynerf.train.config import NeRFConfig
from numpynerf.train.trainer import Trainer

BOX = 1.5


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
