"""benchmarks/step_breakdown.py: exclusive stage times (with a fake clock: exact, no sleeps),
wrappers removed afterwards."""
import types

import numpy as np
import pytest
import step_breakdown

from numpynerf.data.scenes import training_scene
from numpynerf.render import pipeline, volrend
from numpynerf.train.config import NeRFConfig
from numpynerf.train.trainer import Trainer


class FakeClock:
    """A clock that moves only when told: clock() reads it, advance(dt) moves it (integer
    ticks, so every sum of times is exact)."""

    def __init__(self):
        self.now = 0

    def __call__(self):
        return self.now

    def advance(self, dt):
        self.now += dt


def test_a_stage_excludes_the_wrapped_stages_it_calls():
    """outer spends 10 + 5 ticks itself around two inner calls of 20; inner is also called on
    its own: inner gets its 3 calls, outer its own 15, not 55."""
    clock, box = FakeClock(), types.SimpleNamespace()
    box.inner = lambda: clock.advance(20)

    def outer():
        clock.advance(10)
        box.inner()
        clock.advance(5)
        box.inner()
    box.outer = outer
    originals = (box.inner, box.outer)
    timer = step_breakdown.StageTimer(clock)
    timer.wrap(box, "inner", "inner")
    timer.wrap(box, "outer", "outer")
    box.outer()
    box.inner()
    timer.undo()
    assert timer.seconds == {"inner": 60, "outer": 15}
    assert (box.inner, box.outer) == originals


def test_exclusive_time_three_levels_deep_and_through_an_exception():
    """a -> b -> c, c raising: each stage gets its own ticks (a 1 + 2, b 4, c 8), a's exclude
    b's whole call (c included), and the exception reaches the caller."""
    clock, box = FakeClock(), types.SimpleNamespace()

    def a():
        clock.advance(1)
        try:
            box.b()
        finally:
            clock.advance(2)

    def b():
        clock.advance(4)
        box.c()

    def c():
        clock.advance(8)
        raise RuntimeError("c failed")
    box.a, box.b, box.c = a, b, c
    timer = step_breakdown.StageTimer(clock)
    for name in "abc":
        timer.wrap(box, name, name)
    with pytest.raises(RuntimeError, match="c failed"):
        box.a()
    timer.undo()
    assert timer.seconds == {"a": 3, "b": 4, "c": 8}
    assert sum(timer.seconds.values()) == clock.now


def test_voxel_step_breakdown_covers_the_step_and_leaves_nothing_patched():
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    cfg = NeRFConfig.preset("voxels", resolution=16, voxel_schedule="8:0", samples=24,
                            rays=256, points_per_step=3000, occupancy=8, occupancy_warmup=2,
                            occupancy_every=2)
    trainer = Trainer(cfg, scene)
    for _ in range(3):
        trainer.step()
    functions = (pipeline.ray_samples, volrend.volrend, pipeline.RaySamples.occupied)
    res = step_breakdown.breakdown(trainer, 3)
    assert (pipeline.ray_samples, volrend.volrend, pipeline.RaySamples.occupied) == functions
    assert "step" not in vars(trainer.opt) and "check" not in vars(trainer.guard)
    ms = res["ms_per_step"]
    for stage in ("occupancy test", "gather + colour (field forward)", "volrend",
                  "scatter (field backward)", "optimiser", "NaN guard"):
        assert ms[stage] > 0, stage
    assert np.isclose(sum(ms.values()), res["step_ms"])
    assert res["rays_per_step"] > 0 and res["field_points_per_step"] > 0
    assert res["peak_rss_mb"] > 0
