"""Tests for numpynerf.train.trainer: NeRF training on a tiny synthetic scene learns, micro-batches
give the full batch's gradient, checkpoint -> resume is exact, a foreign checkpoint is refused,
the dynamic batch follows the occupancy grid, and the options end to end."""
import numpy as np
import pytest
from tests.helpers import plain_config, tiny_trainer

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
        trainer.workers.adam_step = lambda *args: None                # keep the parameters fixed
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


@pytest.fixture(scope="module")
def small_scene():
    from numpynerf.data.scenes import training_scene
    scene = training_scene(n_train=8, n_val=1, n_test=2, H=24, W=24, n_samples=32)
    return scene


def test_dynamic_batch_keeps_the_mlp_points_per_step_near_the_target(small_scene):
    """points_per_step: rays per step = target / (MLP samples per ray of the last step), at
    most cfg.rays (and at least 256): the MLP's work per step stays near the target while the
    samples per ray change (8 in the warm-up, 32 candidates after it, fewer as cells empty)."""
    from numpynerf.train.trainer import Trainer
    cfg = dict(resolution=24, rays=4096, samples=32, warmup_samples=8, width=16, trunk_layers=2, skip=0,
               color_width=8, occupancy=16, occupancy_warmup=3, occupancy_every=1, points_per_step=4000,
               density_activation="softplus", occupancy_threshold=0.3, lr=5e-3)
    tr = Trainer(plain_config(**cfg), small_scene)
    assert tr.rays_now() == 500                          # warm-up: 8 samples/ray, all kept
    seen = []
    for _ in range(8):
        n_rays, before = tr.rays_now(), tr.points_seen
        tr.step()
        seen.append((n_rays, tr.points_seen - before))
    for (n_rays, points), (next_rays, _) in zip(seen, seen[1:]):
        spr = points / n_rays
        assert next_rays == min(4096, max(256, round(4000 / spr)))
    assert tr.rays_seen == sum(n for n, _ in seen)
    assert tr.samples_per_ray == tr.points_seen / tr.rays_seen
    assert len({n for n, _ in seen}) > 1                 # the batch followed the grid
    assert abs(np.median([p for _, p in seen]) - 4000) < 0.25 * 4000


def test_grid_and_importance_train_save_resume_and_render(small_scene, tmp_path):
    """The options end to end: train with grid + importance, checkpoint, resume, render CLI."""
    from numpynerf.cli.render import main as render_main
    from numpynerf.train.trainer import Trainer
    cfg = dict(resolution=24, rays=256, samples=16, importance=8, width=32, trunk_layers=2, skip=0,
               color_width=16, occupancy=16, occupancy_warmup=4, occupancy_every=2, lr=5e-3,
               density_activation="softplus", occupancy_threshold=0.3,   # high: empties cells early
               points_per_step=3000)                                # and a dynamic batch
    a = Trainer(plain_config(**cfg), small_scene)
    for _ in range(8):
        loss = a.step()
    assert np.isfinite(loss) and a.occupancy.updates == 3
    assert a.occupancy.occupied_fraction < 1.0
    assert a.points_seen < 8 * 256 * 24                      # samples were dropped before the MLP
    a.save(tmp_path / "ckpt.npz")
    b = Trainer(plain_config(**cfg), small_scene)
    b.restore(tmp_path / "ckpt.npz")
    np.testing.assert_array_equal(b.occupancy.occupied, a.occupancy.occupied)
    a.step(), b.step()
    for k in a.field.params:
        np.testing.assert_array_equal(a.field.params[k], b.field.params[k])
    np.savez(tmp_path / "poses.npz", c2ws=small_scene.c2ws_test,
             focal=small_scene.focal * 200 / 24)
    assert render_main(["--checkpoint", str(tmp_path / "ckpt.npz"), "--poses", str(tmp_path / "poses.npz"),
                        "--out", str(tmp_path / "frames"), "--depth"]) == 0
    assert (tmp_path / "frames" / "video.gif").exists() and (tmp_path / "frames" / "depth_001.png").exists()


def test_large_views_are_scored_at_a_preview_size_while_training_whole_at_the_end():
    """evaluate(max_pixels): a 24 x 32 scene scored at 12 x 16 against its box-filtered
    images; the first view comes back at full size for the progress figures."""
    from numpynerf.data.npz import downsample
    from numpynerf.train import trainer as trainer_module
    scene = training_scene(n_train=3, n_val=2, n_test=1, H=24, W=32, n_samples=16)
    trainer = tiny_trainer(scene, resolution=24)
    trainer.step()
    psnr, first = trainer.evaluate(1, max_pixels=200)
    assert trainer.last_metrics["factor"] == 2 and first.shape == (24, 32, 3)
    assert trainer.last_accs.shape == (1, 12, 16) and trainer.last_truths.shape == (1, 12, 16, 3)
    small = trainer.render_view(scene.c2ws_val[0], 2)[0]
    truth = downsample(scene.images_val[:1], scene.focal, 2)[0][0]
    assert psnr == pytest.approx(-10 * np.log10(np.mean((small - truth) ** 2)), abs=1e-3)
    assert np.array_equal(first[::2, ::2], small)
    whole, view = trainer.evaluate()
    assert trainer.last_metrics["factor"] == 1 and view.shape == (24, 32, 3)
    assert trainer_module.preview_factor(1080, 1920, 400 * 400) == 4
    assert trainer_module.preview_factor(400, 400, 400 * 400) == 1
    assert trainer_module.preview_factor(800, 800, 400 * 400) == 2


def test_the_guard_copies_on_the_workers_the_trainer_has_now(tiny_scene):
    """The NaN guard's copies of the good state go through Trainer.map, the current workers'
    map: a trainer handed other workers (bench_scaling swaps them) copies on theirs."""
    from numpynerf.train.parallel import Workers

    class Counting(Workers):
        def map(self, fn, items):
            self.calls += 1
            return [fn(item) for item in items]

    trainer = Trainer(tiny_config(micro_batch=0), tiny_scene)
    trainer.step()
    trainer.workers = counting = Counting(1)
    counting.calls = 0
    trainer.step()                                    # accepted: the guard copies its state
    assert counting.calls >= 1
    assert trainer.map(lambda x: 2 * x, [1, 2]) == [2, 4] and counting.calls >= 2
