"""Where a training step's time goes: exclusive wall time per stage, by wrapping functions.

bench_nerf.py uses it for the grid fields (voxels, tensorf, hashgrid), whose steps have few
matrix products to count FLOPs of: the time goes to memory traffic (gathers, scatters, row
updates), so the useful report is which stage spends it.  Each stage is a set of functions
(pipeline stages, the optimiser, the guard, a field's own parts) replaced for the duration of
the measurement by a timed wrapper; a stage's time excludes the wrapped stages called inside
it (the volume rendering of the faint-sample pass counts as volrend, not as the faint drop),
and "other" is what no wrapper saw.

Exclusive time.  Each wrapped call reads the clock on entry and exit, dt = t_exit - t_entry,
and keeps a running sum `inner` of the dt of the wrapped calls made inside it (a stack, one
entry per open call); its stage gets dt - inner, and its own dt joins its caller's inner.  The
clock is a parameter (time.perf_counter by default), so the arithmetic is tested with a fake
clock.

The stages.  Every field shares the pipeline's (pixels, depths, occupancy test, faint drop,
field forward, volrend, field backward, regulariser, optimiser, NaN guard, occupancy refresh);
FIELDS says, per field kind, what its forward, backward and regulariser are called and which
of its own functions are stages of their own:
    voxels    none: forward = gather + colour, backward = scatter, regulariser = TV
    tensorf   corners, line and plane gathers, the products v M, the basis matrix F = A B, the
              SH head, line and plane scatters; L1; Adam on the lines and planes, and on the
              basis and head
    hashgrid  corners (+ the hash, on hashed levels), the table gathers, the MLP forward and
              backward, the SH head, the scatter (dy per level, touched rows, row sums); Adam
              on the table, and on the MLP and head
A field's own stages are timed only inside the training forward and backward (`inside`): the
density-only passes of the faint drop and of an occupancy refresh call the same functions, and
that time stays with those stages (as a voxel grid's density pass, which has no inner stages).
What the forward and backward do besides their wrapped parts (softplus, sums, the table's
+= of the scatter's sums) is "field forward (rest)" / "field backward (rest)".
"""
from __future__ import annotations

import multiprocessing
import resource
import time
from contextlib import contextmanager
from dataclasses import asdict
from typing import Callable, NamedTuple

from benchmarks import common
from numpynerf.fields import hashgrid, tensorf
from numpynerf.fields.color_heads import SHHead
from numpynerf.render import pipeline
from numpynerf.train.trainer import Trainer


class StageTimer:
    """Exclusive seconds per stage name, summed over every call of the wrapped functions, and
    the number of timed calls per stage.

    clock: () -> seconds, read on entry to and exit from each wrapped call.
    """

    def __init__(self, clock=time.perf_counter):
        self.seconds, self.calls, self._open, self._patches = {}, {}, [], []
        self.clock = clock

    def wrap(self, owner, attr: str, stage, inside=None) -> None:
        """Replace owner.attr (a module function, a method or a bound method) by a timed call.

        stage: the stage's name, or a function of the call's arguments that returns it.
        inside: None, or stage names: the call is timed only while one of them is open;
            elsewhere it runs untimed, and its time is its caller's.
        """
        fn = getattr(owner, attr)
        name_of = stage if callable(stage) else (lambda *args, **kwargs: stage)

        def timed(*args, **kwargs):
            if inside is not None and not any(name in inside for name, _ in self._open):
                return fn(*args, **kwargs)
            name = name_of(*args, **kwargs)
            t0 = self.clock()
            self._open.append([name, 0.0])            # [stage, dt of the wrapped calls inside]
            try:
                return fn(*args, **kwargs)
            finally:
                dt, (_, inner) = self.clock() - t0, self._open.pop()
                self.seconds[name] = self.seconds.get(name, 0.0) + dt - inner
                self.calls[name] = self.calls.get(name, 0) + 1
                if self._open:
                    self._open[-1][1] += dt           # the caller's stage excludes this time
        self._patches.append((owner, attr, owner.__dict__.get(attr, _MISSING)))
        setattr(owner, attr, timed)

    def undo(self) -> None:
        for owner, attr, old in reversed(self._patches):
            if old is _MISSING:
                delattr(owner, attr)                  # an instance attribute we added
            else:
                setattr(owner, attr, old)
        self._patches.clear()


_MISSING = object()


class FieldStages(NamedTuple):
    """How one field kind's step is broken down (module docstring).

    forward, backward, regularizer: the stage names of pipeline.field_forward,
        pipeline.field_backward and field.regularize (what is left of them once the field's
        own stages are taken out).
    inner: field -> [(owner, attribute, stage)], the field's own stages, timed inside its
        forward and backward only.
    groups: None (one "optimiser" stage), or (field, key) -> the stage of the optimiser's
        update of array `key`.
    """
    forward: str
    backward: str
    regularizer: str
    inner: Callable = lambda field: []
    groups: Callable | None = None


def head_stages(head) -> list:
    """A colour head's forward and backward, one stage."""
    name = "SH head" if isinstance(head, SHHead) else "colour head"
    return [(head, "forward", name), (head, "backward", name)]


def tensorf_inner(field) -> list:
    """TensoRF's module functions (found by name at call time, so wrapped there) and head."""
    products = "products v M" if field.mode == "vm" else "products v v v"
    return [(tensorf, "lattice_corners", "corners (line, plane vertices)"),
            (tensorf, "read_lines", "line gathers"), (tensorf, "read_planes", "plane gathers"),
            *[(tensorf, name, products) for name in ("vm_components", "cp_components",
                                                     "vm_backward", "cp_backward")],
            (tensorf, "basis_forward", "basis matrix F = A B"),
            (tensorf, "basis_backward", "basis matrix F = A B"),
            *head_stages(field.head),
            (tensorf, "scatter_into",                 # grads: 3 lines (R, r) or planes (R, R, r)
             lambda grads, *_: "line scatters" if grads[0].ndim == 2 else "plane scatters")]


def hashgrid_inner(field) -> list:
    """The hash grid's encoding (per level: dense or hashed), MLP, head and scatter."""
    def corners(pts, N, T, box):
        return "corners + hash (hashed levels)" if (N + 1) ** 3 > T else "corners (dense levels)"
    return [(hashgrid, "hash_corners", "corners: stacking the levels"),
            (hashgrid, "level_corners", corners),
            (hashgrid, "encode", "table gathers (all levels)"),
            (field.mlp, "forward", "MLP forward"), (field.mlp, "backward", "MLP backward"),
            *head_stages(field.head),
            (hashgrid, "encode_backward", "scatter: dy per level"),
            (field.tracker, "compact", "scatter: touched rows"),
            (hashgrid, "sum_rows", "scatter: row sums")]


REST = ("field forward (rest)", "field backward (rest)")
FIELDS = {
    "voxels": FieldStages("gather + colour (field forward)", "scatter (field backward)", "TV"),
    "tensorf": FieldStages(*REST, "L1", tensorf_inner, lambda field, key: (
        "optimiser: lines, planes" if key in field.grid_keys else "optimiser: basis, head")),
    "hashgrid": FieldStages(*REST, "regularizer (none)", hashgrid_inner, lambda field, key: (
        "optimiser: table" if key == "table" else "optimiser: MLP, head")),
}
OTHER_FIELD = FieldStages("field forward", "field backward", "regularizer")


def trainer_stages(trainer) -> list:
    """(owner, attribute, stage, inside) of one Trainer.step, in the order a step runs them."""
    spec, field = FIELDS.get(trainer.cfg.field, OTHER_FIELD), trainer.field
    stages = [(trainer.rays, "sample_rays", "pixels"),
              (pipeline, "ray_samples", "depths (stratified, box clip)"),
              (pipeline.RaySamples, "occupied", "occupancy test"),
              (pipeline, "drop_faint", "faint drop (density pass)"),
              (pipeline, "field_forward", spec.forward),
              (pipeline, "volrend", "volrend"),
              (pipeline, "weights_from_density", "volrend"),       # the faint pass's weights
              (pipeline, "volrend_backward", "volrend"),
              (pipeline, "field_backward", spec.backward),
              (field, "regularize", spec.regularizer),
              (trainer.opt, "zero_grad", "optimiser"),
              (trainer.opt, "step", "optimiser"),
              (trainer.guard, "check", "NaN guard"),
              (trainer.guard, "accept", "NaN guard"),
              (trainer, "maybe_update_occupancy", "occupancy refresh")]
    stages = [stage + (None,) for stage in stages]
    stages += [stage + ((spec.forward, spec.backward),) for stage in spec.inner(field)]
    if spec.groups is not None:                      # Adam's update of one array: _update(k,
        def group(key, *_):                          # lr), SparseAdam's sparse_step(k, ...)
            return spec.groups(field, key)
        stages += [(trainer.opt, attr, group, None) for attr in ("_update", "sparse_step")
                   if hasattr(trainer.opt, attr)]
    return stages


def default_warmup(cfg, margin: int = 200) -> int:
    """Untimed steps before a breakdown: `margin` steps past the field's last upsample (coarse
    to fine), or past the occupancy warm-up for a field that never grows."""
    return max([at for _, at in cfg.kind.stages(cfg.model)] + [cfg.occupancy_warmup]) + margin


@contextmanager
def timed_stages(trainer, clock=time.perf_counter):
    """with timed_stages(trainer) as timer: ... -- timer.seconds after the block."""
    timer = StageTimer(clock)
    for owner, attr, stage, inside in trainer_stages(trainer):
        timer.wrap(owner, attr, stage, inside)
    try:
        yield timer
    finally:
        timer.undo()


def rss_mb() -> float | None:
    """The process's resident memory now (VmRSS, Linux), or None where unknown."""
    try:
        with open("/proc/self/status") as f:
            line = next(line for line in f if line.startswith("VmRSS:"))
    except (OSError, StopIteration):
        return None
    return int(line.split()[1]) / 1024                                   # kB -> MB


def breakdown(trainer, steps: int, clock=time.perf_counter) -> dict:
    """Time `steps` trainer.step() calls by stage (clock as StageTimer's).  Returns ms per step
    and ns per field sample by stage (with 'other'), the totals, timed calls per step by stage,
    rays and field points per step,
    (none when no sample reached the field), and the process's peak RSS (since it started)."""
    points0, rays0 = trainer.points_seen, trainer.rays_seen
    with timed_stages(trainer, clock) as timer:
        t0 = clock()
        for _ in range(steps):
            trainer.step()
        total = clock() - t0
    ms = {k: 1e3 * v / steps for k, v in timer.seconds.items()}
    ms["other"] = 1e3 * total / steps - sum(ms.values())
    points = (trainer.points_seen - points0) / steps
    per_sample = 1e6 / points if points else None                      # ms/step -> ns/sample
    return {"ms_per_step": ms, "step_ms": 1e3 * total / steps, "steps": steps,
            "calls_per_step": {k: n / steps for k, n in timer.calls.items()},
            "ns_per_sample": {k: v * per_sample for k, v in ms.items()} if points else {},
            "step_ns_per_sample": 1e3 * total / steps * per_sample if points else None,
            "rays_per_step": (trainer.rays_seen - rays0) / steps,
            "field_points_per_step": points,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


# ---------------------------------------------------------------- a preset, broken down
def run_preset(name: str, data=None, synthetic: bool = False, warmup: int | None = None,
               steps: int = 50) -> dict:
    """Train preset `name` for `warmup` steps (default_warmup when None) on the data
    (lookup.load_scene), then time `steps` by stage.  Returns {'config', 'data', 'breakdown':
    breakdown()'s dict with the field, R, warm-up, samples per ray, parameters, occupancy, the
    RSS at the start}; the trainer is dropped (its memory freed for the next config)."""
    from numpynerf.train import api    # here: render_worker imports StageTimer from older packages
    setup = api.load(data, name, synthetic=synthetic)           # the data's scene box
    cfg, origin = setup.cfg, setup.scene.origin
    print("\n".join(setup.lines))
    rss_at_start = rss_mb()
    trainer = Trainer(cfg, setup.scene)
    warmup = default_warmup(trainer.cfg) if warmup is None else warmup
    print(f"[{name}] {cfg.kind.banner(cfg.model)}: {warmup} training steps, then {steps} timed "
          "by stage ...", flush=True)
    for _ in range(warmup):
        trainer.step()
    res = breakdown(trainer, steps)
    sparse = getattr(trainer.field, "sparse_keys", ())          # rows touched: SparseAdam's
    res.update(field=cfg.field, R=getattr(trainer.field, "R", None), warmup=warmup,
               samples_per_ray=trainer.samples_now(), sec_per_step=res["step_ms"] / 1e3,
               n_params=trainer.field.n_params, rss_mb_at_start=rss_at_start,
               occupied_fraction=getattr(trainer.occupancy, "occupied_fraction", None),
               touched_rows=len(trainer.field.touched) if sparse else None)
    if cfg.field == "tensorf":
        res.update(against_floor(trainer, res))
    print(f"[{name}] {res['step_ms']:.1f} ms/step{_at(res)}: {res['rays_per_step']:.0f} rays x "
          f"{res['samples_per_ray']} samples, {res['field_points_per_step']:.0f} reached the "
          f"field ({common.fmt(res['step_ns_per_sample'], '.0f')} ns each); peak RSS "
          f"{res['peak_rss_mb']:.0f} MB", flush=True)
    return {"config": asdict(cfg), "data": origin, "breakdown": res}


def against_floor(trainer, res: dict) -> dict:
    """TensoRF: the step's memory floor (bench_scaling.tensorf_floor_bytes over the copy
    bandwidth probed now) and each stage's ms over it: which stages alone pass a multiple of
    the floor.  The stages' times include the timing wrappers' own cost."""
    from benchmarks.bench_scaling import tensorf_floor_bytes
    floor = tensorf_floor_bytes(trainer, res["field_points_per_step"])
    floor_ms = 1e3 * floor["total_bytes"] / bandwidth_apart()
    return {"floor": floor, "floor_ms": floor_ms, "step_over_floor": res["step_ms"] / floor_ms,
            "over_floor": {k: v / floor_ms for k, v in res["ms_per_step"].items()}}


def bandwidth_apart() -> float:
    """bench_scaling.copy_bandwidth() in a forked process, so that its arrays (512 MB) stay
    out of this process's peak RSS, which the breakdowns report; here, without fork."""
    from benchmarks import bench_scaling
    if "fork" not in multiprocessing.get_all_start_methods():
        return bench_scaling.copy_bandwidth()
    ctx = multiprocessing.get_context("fork")
    results = ctx.Queue()
    proc = ctx.Process(target=lambda: results.put(bench_scaling.copy_bandwidth()), daemon=True)
    proc.start()
    try:
        return common.collect(results, [proc], "the copy bandwidth's process")[0]
    finally:
        proc.join(timeout=10)


def _at(res: dict) -> str:
    return "" if res["R"] is None else f" at R = {res['R']}"


def against_voxels(done: dict) -> None:
    """Adds res['against_voxels'] to every breakdown in done (name -> breakdown dict) but the
    first voxel one, when there is one: its time per step and per field sample over that's."""
    base = next((k for k, res in done.items() if res["field"] == "voxels"), None)
    for name, res in done.items():
        if base is not None and name != base:
            ns, ns_base = res["step_ns_per_sample"], done[base]["step_ns_per_sample"]
            res["against_voxels"] = {"config": base,
                                     "step": res["step_ms"] / done[base]["step_ms"],
                                     "per_sample": ns / ns_base if ns and ns_base else None}


def headline(res: dict) -> dict:
    """The numbers of one breakdown a page quotes (rounded)."""
    values = {"step_ms": round(res["step_ms"], 1), "R": res["R"],
              "rays_per_step": round(res["rays_per_step"]),
              "field_points_per_step": round(res["field_points_per_step"]),
              "ms_per_step": {k: round(v, 1) for k, v in res["ms_per_step"].items()},
              "step_ns_per_sample": _rounded(res["step_ns_per_sample"]),
              "ns_per_sample": {k: round(v) for k, v in res["ns_per_sample"].items()},
              "peak_rss_mb": round(res["peak_rss_mb"]), "warmup": res["warmup"]}
    if "floor_ms" in res:
        values.update(floor_ms=round(res["floor_ms"], 2),
                      step_over_floor=round(res["step_over_floor"], 2),
                      over_floor={k: round(v, 2) for k, v in res["over_floor"].items()})
    if "against_voxels" in res:
        values["against_voxels"] = {k: v if k == "config" else _rounded(v, 2)
                                    for k, v in res["against_voxels"].items()}
    return values


def _rounded(x, digits=None):
    return None if x is None else round(x, digits)


def print_report(done: dict) -> None:
    """Each breakdown's stages (name -> breakdown dict), per step and per field sample; then
    each against the voxel one."""
    for name, res in done.items():
        ns, floor = res["ns_per_sample"], res.get("over_floor")
        rows = [[stage, f"{ms:.1f}", common.fmt(ns.get(stage), ".0f"),
                 f"{100 * ms / res['step_ms']:.0f}%"] + ([f"{floor[stage]:.2f}"] if floor else [])
                for stage, ms in sorted(res["ms_per_step"].items(), key=lambda kv: -kv[1])]
        rows.append(["step", f"{res['step_ms']:.1f}", common.fmt(res["step_ns_per_sample"], ".0f"),
                     "100%"] + ([f"{res['step_over_floor']:.2f}"] if floor else []))
        common.print_table(rows, ["stage", "ms/step", "ns/sample", "share"]
                           + ([f"x floor ({res['floor_ms']:.2f} ms)"] if floor else []),
                           title=f"{name}: one step{_at(res)} after {res['warmup']} steps, "
                                 f"{res['rays_per_step']:.0f} rays, "
                                 f"{res['field_points_per_step']:.0f} field samples; peak RSS "
                                 f"{res['peak_rss_mb']:.0f} MB (the process's)")
    for name, res in done.items():
        vs = res.get("against_voxels")
        if vs is not None:
            base = done[vs["config"]]
            print(f"{name} / {vs['config']}: {vs['step']:.2f}x the time per step "
                  f"({res['step_ms']:.1f} / {base['step_ms']:.1f} ms), "
                  f"{common.fmt(vs['per_sample'], '.2f')}x per field sample "
                  f"({common.fmt(res['step_ns_per_sample'], '.0f')} / "
                  f"{common.fmt(base['step_ns_per_sample'], '.0f')} ns)")
