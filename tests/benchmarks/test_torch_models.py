"""The benchmarks' PyTorch baseline (benchmarks/torch_models.py): the same model, rays and loss
as numpynerf's Trainer.  Skipped where PyTorch is not installed (it is never a dependency)."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tests.helpers import plain_config  # noqa: E402

from benchmarks import torch_models as tm  # noqa: E402
from numpynerf.data.scenes import training_scene  # noqa: E402
from numpynerf.train.loop import train  # noqa: E402
from numpynerf.train.trainer import Trainer  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return training_scene(n_train=4, n_val=1, n_test=0, H=16, W=16, n_samples=32, seed=0)


def small_config(**kw):
    return plain_config(**{**dict(resolution=16, rays=64, samples=8, width=32, trunk_layers=3,
                                  skip=2, color_width=16, micro_batch=0, lr=5e-3,
                                  density_activation="relu"), **kw})


def test_torch_copy_matches_the_numpy_field_at_init(scene):
    run = tm.TorchRun(small_config(), scene)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.5, 1.5, (257, 3)).astype(np.float32)
    dirs = rng.standard_normal((257, 3)).astype(np.float32)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sigma, rgb = run.field.forward(pts, dirs)[:2]
    with torch.no_grad():
        sigma_t, rgb_t = run.model(torch.from_numpy(pts), torch.from_numpy(dirs))
    np.testing.assert_allclose(sigma_t.numpy(), sigma, atol=1e-5)
    np.testing.assert_allclose(rgb_t.numpy(), rgb, atol=1e-6)
    assert tm.n_params(run.model) == run.field.n_params


@pytest.mark.parametrize("grid, background", [(0, (0.0, 0.0, 0.0)), (8, (1.0, 1.0, 1.0))])
def test_first_step_loss_is_the_trainers(scene, grid, background):
    """Same seed, same rays, same samples, same initial weights: the same batch MSE (before the
    update).  With a grid the rays are clipped to the box, so some miss it: their loss is
    (background - target)^2, counted as the Trainer counts it."""
    cfg = small_config(occupancy=grid, background=background, warmup_samples=8,
                       points_per_step=0)
    run = tm.TorchRun(cfg, scene)
    assert run.step() == pytest.approx(Trainer(cfg, scene).step(), rel=1e-5)


@pytest.mark.parametrize("schedule", [{}, dict(schedule="exponential", lr_final=2e-4, iters=30)])
def test_loop_trains_it_in_step_with_the_trainer(scene, schedule):
    """Driven by numpynerf.train.loop.train, in 16-ray chunks, it follows the Trainer's losses step
    by step (same rays, samples, lr schedule and Adam; only float32 rounding differs), and
    evaluate() scores a copy of its weights as the Trainer scores its own."""
    cfg = small_config(samples=16, **schedule)
    run, trainer = tm.TorchRun(cfg, scene, micro_batch=16), Trainer(cfg, scene)
    losses, trainer_losses = [], []
    assert train(run, iters=30, on_step=lambda r, loss: losses.append(loss)) == "iters"
    train(trainer, iters=30, on_step=lambda r, loss: trainer_losses.append(loss))
    np.testing.assert_allclose(losses, trainer_losses, rtol=1e-3)
    psnr, image = run.evaluate()
    assert psnr == pytest.approx(trainer.evaluate()[0], abs=0.01)
    assert run.iteration == 30 and run.rays_seen == 30 * 64 and run.train_s > 0
    assert run.samples_per_ray == 16.0 and image.shape == (16, 16, 3)
    weights = tm.NeRFTorch.from_numpy(run.field).state_dict()   # the scored copy = the model
    for name, value in run.model.state_dict().items():
        np.testing.assert_allclose(weights[name].numpy(), value.numpy(), atol=1e-7)
