"""Tests for numpynerf.train.kinds.tensorf: the preset trains coarse to fine through the Trainer
and resumes bit-identically; the memory estimate counts the field's parameters."""
import numpy as np
import pytest

from numpynerf.data.scenes import training_scene
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.train.config import NeRFConfig
from numpynerf.train.trainer import Trainer


# ---------------------------------------------------------------- through the Trainer
def test_the_preset_trains_coarse_to_fine_and_resumes_bit_identically(tmp_path):
    scene = training_scene(n_train=8, n_val=1, n_test=2, H=24, W=24, n_samples=32)
    cfg = NeRFConfig.preset("tensorf", resolution=24, iters=12, tensorf_schedule="9:0,17:4",
                            tensorf_density_rank=4, tensorf_appearance_rank=6, samples=48,
                            rays=512, points_per_step=4000, occupancy=16, occupancy_warmup=3,
                            occupancy_every=2, eval_every=1000, lr=0.1, tensorf_alpha_init=0.1)
    with pytest.raises(ValueError, match="9 -> 16 vertices is not nested"):
        cfg.replace(tensorf_schedule="9:0,16:4")
    trainer = Trainer(cfg, scene)
    untrained = trainer.evaluate()[0]
    for _ in range(12):
        trainer.step()
    assert trainer.field.R == 17 and trainer.occupancy.updates >= 1    # upsampled at step 4
    assert trainer.evaluate()[0] > untrained + 0.5
    trainer.save(tmp_path / "ckpt.npz")
    resumed = Trainer(cfg, scene)
    resumed.restore(tmp_path / "ckpt.npz")
    assert resumed.field.R == 17
    for _ in range(3):
        assert trainer.step() == resumed.step()
    for key, p in trainer.field.params.items():
        np.testing.assert_array_equal(resumed.field.params[key], p)


def test_the_memory_estimate_counts_the_fields_parameters_and_refuses_a_huge_schedule():
    from numpynerf.train import resources
    for kw in ({}, dict(tensorf_mode="cp", tensorf_density_rank=48, tensorf_appearance_rank=144),
               dict(tensorf_color="mlp", tensorf_schedule="17:0,33:4")):
        cfg = NeRFConfig.preset("tensorf", **kw)
        s, need = cfg.model, cfg.kind.memory(cfg.model)
        R = int(s.tensorf_schedule.split(",")[-1].split(":")[0])
        field = TensoRFField(R, 1.5, s.tensorf_mode, s.tensorf_density_rank,
                             s.tensorf_appearance_rank, s.tensorf_color, s.tensorf_features)
        assert need.params == 4 * field.n_params, kw
        assert need.saved == 3 * need.params and need.training > 7 * need.params
    huge = NeRFConfig.preset("tensorf", tensorf_schedule="33:0,4097:5")   # ~22 GB of planes
    parts = resources.training_memory(huge, n_pixels=100 * 100 * 100)
    with pytest.raises(resources.MemoryFault, match="the last R of --tensorf-schedule"):
        resources.check_memory(parts, "this run", available=8 * 2 ** 30)
