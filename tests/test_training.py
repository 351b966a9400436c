"""NeRF training on a tiny synthetic scene: it learns, and checkpoint -> resume is exact."""
import numpy as np
import pytest
from tests.helpers import plain_config

from numpynerf.data.scenes import training_scene
from numpynerf.train.checkpoint import CheckpointError
from numpynerf.train.trainer import Trainer


@pytest.fixture(scope="module")
def tiny_scene():
    scene = training_scene(n_train=16, n_val=2, n_test=2, H=32, W=32, n_samples=64, seed=0)
    return scene


def tiny_config(**kw):
    base = dict(resolution=32, rays=512, samples=24, width=64, trunk_layers=3, skip=2, color_width=32,
                lr=5e-3, iters=200, micro_batch=256, density_activation="softplus")
    base.update(kw)
    return plain_config(**base)


def test_training_raises_validation_psnr(tiny_scene):
    trainer = Trainer(tiny_config(), tiny_scene)
    before, _ = trainer.evaluate()
    for _ in range(150):
        trainer.step()
    after, _ = trainer.evaluate()
    assert after > before + 6.0, (before, after)


def test_micro_batching_gives_the_full_batch_gradient(tiny_scene):
    """Chunks of 64 rays and one chunk of 512 accumulate the same gradient (float32 rounding)."""
    grads = []
    for mb in (64, 512):
        trainer = Trainer(tiny_config(micro_batch=mb), tiny_scene)
        trainer.opt.step = lambda: None                            # keep the parameters fixed
        trainer.step()
        grads.append({k: g.copy() for k, g in trainer.field.grads.items()})
    for k in grads[0]:
        scale = max(1e-8, np.abs(grads[1][k]).max())
        assert np.abs(grads[0][k] - grads[1][k]).max() <= 1e-4 * scale, k


def test_resume_is_bit_identical(tiny_scene, tmp_path):
    cfg = dict(rays=128, iters=6, width=16, trunk_layers=2, skip=0, color_width=8)
    straight = Trainer(tiny_config(**cfg), tiny_scene)
    for _ in range(6):
        straight.step()
    first = Trainer(tiny_config(**cfg), tiny_scene)
    for _ in range(3):
        first.step()
    first.save(tmp_path / "ckpt.npz")
    resumed = Trainer(tiny_config(**cfg), tiny_scene)
    resumed.restore(tmp_path / "ckpt.npz")
    for _ in range(3):
        resumed.step()
    assert resumed.iteration == straight.iteration == 6
    for k in straight.field.params:
        np.testing.assert_array_equal(resumed.field.params[k], straight.field.params[k])
        np.testing.assert_array_equal(resumed.opt.m[k], straight.opt.m[k])
        np.testing.assert_array_equal(resumed.opt.v[k], straight.opt.v[k])
    assert resumed.opt.t == straight.opt.t
    assert resumed.rng.bit_generator.state == straight.rng.bit_generator.state


def test_foreign_checkpoint_refused_with_both_fingerprints(tiny_scene, tmp_path):
    a = Trainer(tiny_config(width=16, trunk_layers=2, skip=0, color_width=8), tiny_scene)
    a.save(tmp_path / "a.npz")
    b = Trainer(tiny_config(width=32, trunk_layers=2, skip=0, color_width=8), tiny_scene)
    with pytest.raises(CheckpointError) as err:
        b.restore(tmp_path / "a.npz")
    msg = str(err.value)
    assert a.cfg.fingerprint() in msg and b.cfg.fingerprint() in msg
