"""benchmarks/voxel_plateau.py: variants parsed with clear errors; a checkpoint continued."""
import numpy as np
import pytest

from benchmarks import voxel_plateau
from numpynerf.data.scenes import training_scene
from numpynerf.train.config import NeRFConfig
from numpynerf.train.trainer import Trainer


def test_variants_are_typed_and_bad_ones_are_named():
    assert voxel_plateau.parse_variants("lr=0.1,acc_entropy=0;lr=0.03") == [
        {"lr": 0.1, "acc_entropy": 0.0}, {"lr": 0.03}]
    with pytest.raises(ValueError, match="'lrr=0.1' is not setting=value"):
        voxel_plateau.parse_variants("lrr=0.1")
    with pytest.raises(ValueError, match="lr='fast' is not a float"):
        voxel_plateau.parse_variants("lr=fast")
    with pytest.raises(ValueError, match="no variant"):
        voxel_plateau.parse_variants(" ; ")


def test_each_variant_continues_the_same_checkpoint_at_its_constant_lr(tmp_path):
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    cfg = NeRFConfig.preset("voxels", resolution=16, voxel_schedule="8:0", samples=24,
                            rays=256, points_per_step=3000, occupancy=8, occupancy_warmup=2,
                            occupancy_every=2, schedule="exponential", lr_final=0.01, iters=8)
    tr = Trainer(cfg, scene)
    for _ in range(8):
        tr.step()
    tr.save(tmp_path / "ckpt.npz")
    rows = [voxel_plateau.continue_run(tmp_path / "ckpt.npz", scene, {"lr": lr}, 0.3)
            for lr in (0.02, 0.2)]
    for row, lr in zip(rows, (0.02, 0.2)):
        assert row["steps"] > 0 and row["train_s"] >= 0.3
        assert row["lr_at_end"] == pytest.approx(lr)                # constant, not the old decay
        assert np.isfinite(row["val_psnr"]) and 0 < row["val_ssim"] <= 1
