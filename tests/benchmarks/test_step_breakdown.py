"""benchmarks/step_breakdown.py: exclusive stage times (with a fake clock: exact, no sleeps),
scoped stages, wrappers removed afterwards; a tiny run of each grid field whose stages cover
its step."""
import types

import numpy as np
import pytest

from benchmarks import step_breakdown
from numpynerf.data.scenes import training_scene
from numpynerf.fields import hashgrid, tensorf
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


def test_a_scoped_stage_is_timed_only_inside_its_scope_and_a_name_may_come_from_the_call():
    """leaf(n) advances n ticks and is timed, as 'leaf <n>', only inside 'outer'; called from
    'side' (unscoped) or from no stage, its ticks are its caller's, or nobody's."""
    clock, box = FakeClock(), types.SimpleNamespace()
    box.leaf = clock.advance

    def outer():
        clock.advance(1)
        box.leaf(2)
        box.leaf(4)

    def side():
        clock.advance(8)
        box.leaf(16)
    box.outer, box.side = outer, side
    timer = step_breakdown.StageTimer(clock)
    timer.wrap(box, "leaf", lambda n: f"leaf {n}", inside=("outer",))
    timer.wrap(box, "outer", "outer")
    timer.wrap(box, "side", "side")
    box.outer()
    box.side()
    box.leaf(32)
    timer.undo()
    assert timer.seconds == {"leaf 2": 2, "leaf 4": 4, "outer": 1, "side": 24}
    assert timer.calls == {"leaf 2": 1, "leaf 4": 1, "outer": 1, "side": 1}


def test_default_warmup_is_200_steps_past_the_last_upsample_or_the_occupancy_warmup():
    """The numbers bench_nerf's docstring and --help quote."""
    warmups = {name: step_breakdown.default_warmup(NeRFConfig.preset(name))
               for name in ("voxels", "tensorf", "hashgrid")}
    assert warmups == {"voxels": 2200, "tensorf": 500, "hashgrid": 210}
    assert all(NeRFConfig.preset(name).field in step_breakdown.FIELDS for name in warmups)


def test_against_voxels_and_the_headline():
    """Ratios of time per step and per field sample over the voxel run's; none without one."""
    def res(field, step_ms, points):
        return {"field": field, "step_ms": step_ms, "step_ns_per_sample": 1e6 * step_ms / points,
                "R": None, "rays_per_step": 100, "field_points_per_step": points,
                "ms_per_step": {"other": step_ms}, "peak_rss_mb": 1, "warmup": 0,
                "ns_per_sample": {"other": 1e6 * step_ms / points}}
    done = {"voxels": res("voxels", 50.0, 12000), "tensorf": res("tensorf", 200.0, 12000),
            "hashgrid": res("hashgrid", 150.0, 4000)}
    step_breakdown.against_voxels(done)
    assert "against_voxels" not in done["voxels"]
    assert done["tensorf"]["against_voxels"] == {"config": "voxels", "step": 4.0,
                                                 "per_sample": 4.0}
    assert step_breakdown.headline(done["hashgrid"])["against_voxels"] == {
        "config": "voxels", "step": 3.0, "per_sample": 9.0}
    alone = {"tensorf": res("tensorf", 200.0, 12000)}
    step_breakdown.against_voxels(alone)
    assert "against_voxels" not in alone["tensorf"]


def check_covers_the_step(res, stages):
    """Every stage >= 0 (what no wrapper saw too), the stages sum to the step, ns per sample is
    ms per step over the field samples, and each of `stages` took time."""
    ms, ns = res["ms_per_step"], res["ns_per_sample"]
    assert all(v >= 0 for k, v in ms.items() if k != "other"), ms
    assert ms["other"] >= -1e-9 * res["step_ms"]
    assert np.isclose(sum(ms.values()), res["step_ms"])
    assert set(ns) == set(ms)
    for stage, v in ms.items():
        assert np.isclose(ns[stage] * res["field_points_per_step"], 1e6 * v)
    for stage in stages:
        assert ms[stage] > 0, stage
    assert res["rays_per_step"] > 0 and res["field_points_per_step"] > 0
    assert res["peak_rss_mb"] > 0


TINY = dict(resolution=16, samples=24, rays=256, points_per_step=3000, occupancy=8,
            occupancy_warmup=2, occupancy_every=2, iters=20)


def tiny_trainer(preset, warmup, **overrides):
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    trainer = Trainer(NeRFConfig.preset(preset, **TINY, **overrides), scene)
    for _ in range(warmup):
        trainer.step()
    return trainer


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


def test_tensorf_breakdown_times_its_parts_in_the_training_pass_only():
    """Past the upsample and the occupancy warm-up (the faint drop's density pass runs): the
    line and plane gathers are timed in the training forward alone, twice per forward call
    (density, appearance), not in the density pass of the faint drop."""
    trainer = tiny_trainer("tensorf", 3, tensorf_schedule="9:0,17:2", tensorf_density_rank=2,
                           tensorf_appearance_rank=4)
    assert trainer.field.R == 17 and not trainer.warming_up
    functions = (tensorf.read_lines, tensorf.scatter_into, tensorf.basis_forward)
    res = step_breakdown.breakdown(trainer, 4)
    assert (tensorf.read_lines, tensorf.scatter_into, tensorf.basis_forward) == functions
    assert "forward" not in vars(trainer.field.head) and "_update" not in vars(trainer.opt)
    check_covers_the_step(res, (
        "corners (line, plane vertices)", "line gathers", "plane gathers", "products v M",
        "basis matrix F = A B", "SH head", "line scatters", "plane scatters",
        "field forward (rest)", "faint drop (density pass)", "occupancy refresh",
        "optimiser: lines, planes", "optimiser: basis, head", "NaN guard"))
    calls = res["calls_per_step"]
    assert calls["line gathers"] == calls["plane gathers"] == 2 * calls["field forward (rest)"]
    assert calls["line scatters"] == calls["plane scatters"] == 2 * calls["field backward (rest)"]


def test_tensorf_stages_against_its_memory_floor(monkeypatch):
    """Each stage's ms over the floor's (the floor's bytes over the copy bandwidth, here a
    fixed 10 GB/s), in the breakdown and its headline."""
    from benchmarks import bench_scaling
    monkeypatch.setattr(bench_scaling, "copy_bandwidth", lambda: 1e10)
    trainer = tiny_trainer("tensorf", 3, tensorf_schedule="9:0,17:2", tensorf_density_rank=2,
                           tensorf_appearance_rank=4)
    res = step_breakdown.breakdown(trainer, 2)
    res.update(R=trainer.field.R, warmup=3, **step_breakdown.against_floor(trainer, res))
    floor = bench_scaling.tensorf_floor_bytes(trainer, res["field_points_per_step"])
    assert res["floor"] == floor and np.isclose(res["floor_ms"], floor["total_bytes"] / 1e7)
    assert np.isclose(res["step_over_floor"], res["step_ms"] / res["floor_ms"])
    assert set(res["over_floor"]) == set(res["ms_per_step"])
    for stage, ms in res["ms_per_step"].items():
        assert np.isclose(res["over_floor"][stage] * res["floor_ms"], ms), stage
    head = step_breakdown.headline(res)
    assert head["step_over_floor"] == round(res["step_over_floor"], 2)
    assert head["over_floor"]["plane scatters"] == round(res["over_floor"]["plane scatters"], 2)
    step_breakdown.print_report({"tensorf": res})           # the table with its floor column


def test_hashgrid_breakdown_times_its_parts_in_the_training_pass_only():
    """Dense and hashed levels; the occupancy refresh queries the density (encoding and MLP)
    and that stays with the refresh: one MLP forward and one encoding per training forward."""
    trainer = tiny_trainer("hashgrid", 3, hash_levels=2, hash_table_log2=8, hash_min_res=4,
                           hash_max_res=16, hash_hidden=8)
    assert trainer.field.dense_levels() == [True, False]
    functions = (hashgrid.hash_corners, hashgrid.encode, hashgrid.sum_rows)
    res = step_breakdown.breakdown(trainer, 4)
    assert (hashgrid.hash_corners, hashgrid.encode, hashgrid.sum_rows) == functions
    assert "forward" not in vars(trainer.field.mlp)
    assert "compact" not in vars(trainer.field.tracker)
    check_covers_the_step(res, (
        "corners (dense levels)", "corners + hash (hashed levels)", "table gathers (all levels)",
        "MLP forward", "MLP backward", "SH head", "scatter: touched rows",
        "scatter: row sums", "occupancy refresh", "optimiser: table",
        "optimiser: MLP, head"))
    calls = res["calls_per_step"]
    forwards = calls["field forward (rest)"]
    assert calls["MLP forward"] == calls["table gathers (all levels)"] == forwards
    assert calls["corners (dense levels)"] == calls["corners + hash (hashed levels)"] == forwards
    assert calls["MLP backward"] == calls["scatter: row sums"] == forwards
