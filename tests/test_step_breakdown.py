"""benchmarks/step_breakdown.py: exclusive stage times, wrappers removed afterwards."""
import time
import types

import numpy as np
import step_breakdown

from numpynerf.data.scenes import training_scene
from numpynerf.render import pipeline, volrend
from numpynerf.train.config import NeRFConfig
from numpynerf.train.trainer import Trainer


def test_a_stage_excludes_the_wrapped_stages_it_calls():
    box = types.SimpleNamespace()
    box.inner = lambda: time.sleep(0.02)
    box.outer = lambda: (time.sleep(0.01), box.inner())
    timer = step_breakdown.StageTimer()
    timer.wrap(box, "inner", "inner")
    timer.wrap(box, "outer", "outer")
    box.outer()
    timer.undo()
    assert 0.02 <= timer.seconds["inner"] < 0.03
    assert 0.01 <= timer.seconds["outer"] < 0.02                 # its own 10 ms, not 30


def test_voxel_step_breakdown_covers_the_step_and_leaves_nothing_patched():
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    cfg = NeRFConfig.preset("voxels", resolution=16, voxel_schedule="8:0", samples=24,
                            rays=256, points_per_step=3000, occupancy=8, occupancy_warmup=2,
                            occupancy_every=2)
    trainer = Trainer(cfg, scene)
    for _ in range(3):
        trainer.step()
    functions = (pipeline.sample_rays, volrend.volrend, pipeline.RaySamples.occupied)
    res = step_breakdown.breakdown(trainer, 3)
    assert (pipeline.sample_rays, volrend.volrend, pipeline.RaySamples.occupied) == functions
    assert "step" not in vars(trainer.opt) and "check" not in vars(trainer.guard)
    ms = res["ms_per_step"]
    for stage in ("occupancy test", "gather + colour (field forward)", "volrend",
                  "scatter (field backward)", "optimiser", "NaN guard"):
        assert ms[stage] > 0, stage
    assert np.isclose(sum(ms.values()), res["step_ms"])
    assert res["rays_per_step"] > 0 and res["field_points_per_step"] > 0
    assert res["peak_rss_mb"] > 0
