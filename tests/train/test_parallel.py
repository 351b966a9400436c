"""Tests for numpynerf.train.parallel: a step's rays shared among forked workers give the
gradient of the whole batch (every field kind), a run is the same for the same worker count
and seed, and one worker is the serial step."""
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from numpynerf import threads
from numpynerf.data.scenes import training_scene
from numpynerf.nn.optim import blocks_of
from numpynerf.train import parallel
from numpynerf.train.config import NeRFConfig
from numpynerf.train.parallel import Workers
from numpynerf.train.shared_memory import is_shared, shared_array
from numpynerf.train.trainer import Trainer

pytestmark = pytest.mark.skipif(not parallel.can_fork(), reason="no fork on this platform")

KINDS = {
    "tensorf": dict(tensorf_schedule="9:0", tensorf_density_rank=2, tensorf_appearance_rank=4),
    "voxels": dict(voxel_schedule="9:0"),
    "hashgrid": dict(hash_levels=3, hash_table_log2=10, hash_max_res=32),
    "cpu": dict(width=16, trunk_layers=2, skip=0, color_width=8),
}


@pytest.fixture(scope="module")
def scene():
    return training_scene(n_train=4, n_val=1, n_test=1, H=12, W=12, n_samples=16)


def trainer_of(preset, scene, n, **kw):
    cfg = NeRFConfig.preset(preset, resolution=12, samples=16, rays=256, points_per_step=0,
                            occupancy=8, occupancy_warmup=2, occupancy_every=2, seed=4,
                            **{**KINDS[preset], **kw})
    with threadpool_limits(limits=None):         # the BLAS's limits put back afterwards
        threads.use(n)                           # as --threads n: the field is prepared
        try:
            trainer = Trainer(cfg, scene)
        finally:
            threads.use(None)
    trainer.workers.close()
    trainer.workers = Workers(n)                 # n workers whatever the cores (taskset -c 0)
    return trainer


def batch_gradient(trainer):
    """The gradient of one batch of rays without jitter (so any split renders the same
    samples), summed over the workers; (loss, grads copy)."""
    settings = trainer.render_settings
    trainer.render_settings = lambda rng=None: dict(settings(rng), perturb=False)
    rays_o, rays_d, target = trainer.rays.sample_rays(256, np.random.default_rng(0))
    trainer.zero_grad()
    sq_sum, _ = trainer.workers.run(trainer, rays_o, rays_d, target, len(target))
    trainer.render_settings = settings
    return sq_sum, {k: g.copy() for k, g in trainer.field.grads.items()}


@pytest.mark.parametrize("preset", sorted(KINDS))
def test_two_workers_give_the_whole_batch_gradient(preset, scene):
    """Every field kind: the sum of two workers' gradients is the one-worker gradient of the
    same rays (float32 rounding: the sums run in another order), the loss too."""
    serial, shared = trainer_of(preset, scene, 1), trainer_of(preset, scene, 2)
    for t in (serial, shared):
        for _ in range(3):                       # past the occupancy grid's first refresh
            t.step()
    for k, p in serial.field.params.items():     # the same parameters and grid in both
        shared.field.params[k][...] = p
    for name in ("density", "occupied", "updates"):
        setattr(shared.occupancy, name, np.copy(getattr(serial.occupancy, name)))
    loss1, g1 = batch_gradient(serial)
    loss2, g2 = batch_gradient(shared)
    assert len(shared.workers.procs) == 1
    assert loss2 == pytest.approx(loss1, rel=1e-5)
    for k in g1:
        scale = np.abs(g1[k]).max() + 1e-12
        assert np.abs(g2[k] - g1[k]).max() <= 1e-4 * scale, k
    assert any(np.abs(g).max() > 0 for g in g2.values())
    shared.workers.close()


def test_the_same_seed_and_worker_count_give_the_same_run_to_the_bit(scene):
    runs = []
    for _ in range(2):
        t = trainer_of("tensorf", scene, 2)
        losses = [t.step() for _ in range(6)]
        runs.append((losses, {k: p.copy() for k, p in t.field.params.items()}))
        t.workers.close()
    assert runs[0][0] == runs[1][0]
    for k in runs[0][1]:
        assert np.array_equal(runs[0][1][k], runs[1][1][k]), k


def test_one_worker_is_the_serial_step(scene):
    """Workers(1) forks nothing and draws from the run's own generator, as one core did."""
    t = trainer_of("tensorf", scene, 1)
    state = t.rng.bit_generator.state
    t.step()
    assert t.workers.procs == [] and t.rng.bit_generator.state != state


def test_small_batches_stay_on_one_worker():
    w = Workers(2)
    assert w.shares(100) == [(0, 100)]
    assert w.shares(1000) == [(0, 500), (500, 1000)]


def test_parameters_live_in_shared_memory_and_a_replaced_array_is_moved_there(scene):
    t = trainer_of("tensorf", scene, 2, tensorf_schedule="5:0,9:2")
    assert all(is_shared(p) for p in t.field.params.values())
    for _ in range(4):                           # past the upsample at step 2
        t.step()
    assert t.field.R == 9 and all(is_shared(p) for p in t.field.params.values())
    assert len(t.workers.procs) == 1
    t.workers.close()
    assert t.workers.procs == []
    assert is_shared(shared_array(np.zeros(3))) and not is_shared(np.zeros(3))


def test_adams_blocks_are_shared_out_at_the_nearest_boundaries():
    blocks = [("a", slice(0, 10)), ("a", slice(10, 20)), ("b", slice(0, 10)),
              ("b", slice(10, 20))]
    assert parallel.split_blocks(blocks, 2) == [blocks[:2], blocks[2:]]
    assert parallel.split_blocks(blocks[:2], 2) == [blocks[:1], blocks[1:2]]
    assert parallel.split_blocks(blocks[:1], 2) == [[], blocks[:1]] or \
        parallel.split_blocks(blocks[:1], 2) == [blocks[:1], []]
    runs = parallel.split_blocks([("c", slice(0, 7))] * 9, 3)
    assert [len(r) for r in runs] == [3, 3, 3]
    assert [b for run in runs for b in run] == [("c", slice(0, 7))] * 9


@pytest.mark.parametrize("touched", [300, 20000])
def test_a_sparse_adams_runs_cover_its_rows_once_and_share_each_grid_out(touched):
    """A voxel grid's SparseAdam after a step touching `touched` rows: Workers.adam_runs
    covers every touched row of each grid once, no piece holds much more than 1 /
    (ADAM_RUNS n) of its grid's numbers (or ADAM_MIN_BLOCK), and each process gets about
    half of each grid that is large enough to cut, the density's rows of one number as
    well as the colour's of three."""
    from numpynerf.fields.voxels import VoxelField
    from numpynerf.nn.optim import SparseAdam
    field = VoxelField(resolution=48, seed=0)
    opt, workers = SparseAdam(field, lr=0.1), Workers(2)
    field.tracker.mark(np.random.default_rng(0).choice(48 ** 3, touched, replace=False))
    opt.begin_step()
    runs = workers.adam_runs(opt)
    assert len(runs) == 2
    blocks = [kb for run in runs for kb in run]
    for k in opt.blocks:
        cover = np.sort(np.concatenate([opt.step_rows[b] for j, b in blocks if j == k]))
        assert np.array_equal(cover, np.sort(opt.step_rows)), k
        total = touched * opt.rows_view(opt.params[k]).shape[1]
        share = max(total // (parallel.ADAM_RUNS * 2), parallel.ADAM_MIN_BLOCK)
        assert max(opt.block_numbers(j, b) for j, b in blocks if j == k) < 2 * share
        halves = [sum(opt.block_numbers(j, b) for j, b in run if j == k) for run in runs]
        assert sum(halves) == total
        if total >= 2 * share * parallel.ADAM_RUNS:           # cut into pieces: an even split
            assert min(halves) >= 0.3 * total, k
    assert sum(opt.block_numbers(*kb) for kb in blocks) == touched * (1 + 3)
    workers.close()


def test_adam_on_threads_is_the_serial_update_to_the_bit():
    """Workers.adam_step splits every array into blocks over threads: the same numbers."""
    from numpynerf.nn.optim import Adam
    rng = np.random.default_rng(1)
    shapes = {"planes": (3, 300, 300, 4), "basis": (12, 27), "b": (5,)}
    runs = []
    for n in (1, 3):
        params = {k: rng.standard_normal(s).astype(np.float32) for k, s in shapes.items()}
        grads = {k: np.zeros_like(p) for k, p in params.items()}
        opt, workers = Adam(params, grads, lr=0.01, scales={"basis": 0.05}), Workers(n)
        draws = np.random.default_rng(2)
        for _ in range(3):
            for g in grads.values():
                g[...] = draws.standard_normal(g.shape)
            workers.adam_step(opt)
        workers.close()
        runs.append(params)
        rng = np.random.default_rng(1)               # the same start for the next count
    assert len(blocks_of(3 * 300 * 300 * 4, parallel.ADAM_BLOCK)) > 1
    for k in shapes:
        assert np.array_equal(runs[0][k], runs[1][k]), k


def test_the_tensorf_refresh_in_slabs_on_threads_is_the_whole_one_to_the_bit():
    from numpynerf.fields.tensorf import TensoRFField
    workers = Workers(2)
    for mode in ("vm", "cp"):
        field = TensoRFField(resolution=17, mode=mode, density_rank=3, appearance_rank=4, seed=1)
        assert np.array_equal(field.cell_density(16), field.cell_density(16, workers.map, 3))
    assert workers.map(lambda x: x * x, [1, 2, 3]) == [1, 4, 9]
    workers.close()


def test_a_resumed_parallel_run_is_the_straight_run_to_the_bit(scene, tmp_path):
    """Two workers, the same seed: 3 steps, a checkpoint, a fresh trainer resumed from it and
    3 more steps end where 6 straight steps do (the workers' streams come from the run's
    generator, which the checkpoint keeps)."""
    straight = trainer_of("tensorf", scene, 2)
    for _ in range(6):
        straight.step()
    first = trainer_of("tensorf", scene, 2)
    for _ in range(3):
        first.step()
    first.save(tmp_path / "checkpoint.npz")
    resumed = trainer_of("tensorf", scene, 2)
    resumed.restore(tmp_path / "checkpoint.npz")
    for _ in range(3):
        resumed.step()
    assert len(resumed.workers.procs) == 1
    for k, p in straight.field.params.items():
        assert np.array_equal(p, resumed.field.params[k]), k
    for t in (straight, first, resumed):
        t.workers.close()


def test_sparse_adam_on_threads_is_the_serial_update_to_the_bit(monkeypatch):
    """A voxel field's SparseAdam split into blocks of touched rows over threads."""
    monkeypatch.setattr(parallel, "ADAM_BLOCK", 4096)         # many blocks on a small grid
    from numpynerf.fields.voxels import VoxelField
    from numpynerf.nn.optim import SparseAdam
    runs = []
    for n in (1, 2):
        field = VoxelField(resolution=48, seed=0)
        opt, workers = SparseAdam(field, lr=0.1, dense_lr=0.01), Workers(n)
        draws = np.random.default_rng(3)
        for _ in range(3):
            field.zero_grad()
            pts = draws.uniform(-1.4, 1.4, (20000, 3)).astype(np.float32)
            dirs = np.tile(np.float32([0, 0, 1]), (len(pts), 1))
            sigma, rgb, cache = field.forward(pts, dirs)
            field.backward(np.ones_like(sigma), np.ones_like(rgb), cache)
            workers.adam_step(opt)
        assert len(opt.pieces("color", parallel.ADAM_BLOCK)) > 1
        workers.close()
        runs.append({k: p.copy() for k, p in field.params.items()})
    for k in runs[0]:
        assert np.array_equal(runs[0][k], runs[1][k]), k


KILLED = """
import os, signal, sys
sys.path.insert(0, {root!r})
from tests.train.test_parallel import trainer_of
from numpynerf import threads
from numpynerf.data.scenes import training_scene
scene = training_scene(n_train=4, n_val=1, n_test=1, H=12, W=12, n_samples=16)
t = trainer_of("tensorf", scene, 2)
t.step()
print(t.workers.procs[0].pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def gone(pid: int) -> bool:
    """True once the process has ended (a zombie waiting for its reaper counts as ended)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line for line in f)
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc")
def test_a_worker_ends_when_the_training_process_is_killed():
    import subprocess
    import sys
    import time
    from pathlib import Path
    root = str(Path(__file__).resolve().parents[2])
    out = subprocess.run([sys.executable, "-c", KILLED.format(root=root)], capture_output=True,
                         text=True, timeout=120, cwd=root)
    pid = int(out.stdout.split()[0])
    deadline = time.time() + 10
    while not gone(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert gone(pid), f"worker {pid} outlived its killed training process"


def test_a_killed_worker_is_a_one_line_machine_fault(scene, capsys):
    """A worker killed between steps (the machine out of memory, say): the next step raises
    WorkerFault, which a command prints in one line with the machine-fault exit code."""
    import os
    import signal
    from numpynerf import errors
    t = trainer_of("tensorf", scene, 2)
    t.step()
    os.kill(t.workers.procs[0].pid, signal.SIGKILL)
    t.workers.procs[0].join(timeout=5)
    code = errors.run(t.step)
    err = capsys.readouterr().err.strip()
    assert code == errors.EXIT_MACHINE and "\n" not in err
    assert "worker process killed" in err and "--threads 1" in err
    assert t.workers.procs == []                  # closed; the next step forks anew
    t.step()
    assert len(t.workers.procs) == 1
    t.workers.close()


def test_workers_refuse_a_field_not_in_shared_memory(scene):
    """A trainer built for one worker has its field in private memory: more workers later
    would train an MLP's layers on arrays the workers never see, so they refuse to start."""
    threads.use(1)
    try:
        trainer = Trainer(NeRFConfig.preset("cpu", resolution=12, samples=16, rays=256,
                                            points_per_step=0, seed=4, **KINDS["cpu"]), scene)
    finally:
        threads.use(None)
    trainer.workers = Workers(2)
    if trainer.workers.n < 2:
        pytest.skip("no second worker here (a daemonic process)")
    with pytest.raises(RuntimeError, match="not in shared memory"):
        trainer.step()
    trainer.workers.close()


@pytest.mark.parametrize("preset, kw", [("tensorf", {"tensorf_schedule": "5:0,9:3"}),
                                        ("cpu", {}), ("voxels", {"voxel_schedule": "5:0,9:3"}),
                                        ("hashgrid", {})])
def test_adam_on_the_worker_processes_is_the_same_update_to_the_bit(preset, kw, scene,
                                                                     monkeypatch):
    """A large Adam is shared with the worker processes (Workers.adam_step), its blocks
    summing the workers' gradients (train/block_update.py): 6 steps end with
    the same parameters and Adam state as with Adam in this process alone -- TensoRF and the
    voxel grid across an upsample (new arrays, a fresh Adam state, the workers forked again);
    the voxel grid's and the hash table's SparseAdam with its touched rows and per-row step
    counts (its blocks [m | v | t_v]), blocks of rows cut small so that both processes get
    some."""
    monkeypatch.setattr(parallel, "ADAM_BLOCK", 64)
    monkeypatch.setattr(parallel, "ADAM_MIN_BLOCK", 64)
    runs = []
    for limit in (0, 1 << 62):                   # every Adam on the processes, then none
        monkeypatch.setattr(parallel, "ADAM_PROCESSES", limit)
        trainer, used = trainer_of(preset, scene, 2, **kw), []
        real, adam_step, summed = trainer.workers.adam_in_processes, trainer.workers.adam_step, []

        def adam(opt, t):
            used.append(real(opt, t))
            summed.append(trainer.workers.pending is not None)   # left to Adam's blocks
            return adam_step(opt, t)
        trainer.workers.adam_step = adam
        for _ in range(6):
            trainer.step()
        trainer.workers.close()
        assert all(used) if limit == 0 else not any(used)
        assert summed == used
        assert len(used) == 6 and (preset not in ("tensorf", "voxels") or trainer.field.R == 9)
        runs.append([{k: a.copy() for k, a in d.items()}
                     for d in (trainer.field.params, trainer.opt.m, trainer.opt.v,
                               getattr(trainer.opt, "blocks", {}))])
    for a, b in zip(*runs):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("preset, n", [("voxels", 3), ("tensorf", 3), ("hashgrid", 2)])
def test_sums_in_adams_blocks_through_a_skipped_step_are_the_sums_here(preset, n, scene,
                                                                       monkeypatch):
    """The workers' gradients summed in Adam's blocks on the processes -- three buffers in
    worker order with n = 3 -- through a step skipped for a NaN loss (nothing summed: the
    workers clear their own at the next share): 6 steps end with the parameters of the same
    run summed here, with Adam on threads, to the bit."""
    monkeypatch.setattr(parallel, "ADAM_BLOCK", 64)
    monkeypatch.setattr(parallel, "ADAM_MIN_BLOCK", 64)
    runs = []
    for limit in (0, 1 << 62):
        monkeypatch.setattr(parallel, "ADAM_PROCESSES", limit)
        trainer, summed = trainer_of(preset, scene, n), []
        end_step, adam_step = trainer.end_step, trainer.workers.adam_step
        trainer.end_step = lambda loss, *a: end_step(np.nan if trainer.iteration == 2 else loss,
                                                     *a)
        trainer.workers.adam_step = lambda opt, t: (summed.append(
            trainer.workers.pending is not None), adam_step(opt, t))[1]
        for _ in range(6):
            trainer.step()
        trainer.workers.close()
        assert trainer.guard.skipped == 1 and trainer.opt.t == 5
        assert len(trainer.workers.shares(trainer.rays_now())) == n
        assert summed == [limit == 0] * 5
        runs.append({k: p.copy() for k, p in trainer.field.params.items()})
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


@pytest.mark.parametrize("preset", ["tensorf", "voxels"])
def test_a_nan_that_adams_blocks_find_undoes_the_step(preset, scene, monkeypatch):
    """A NaN in a worker's gradient, summed in Adam's blocks on the processes, is found
    there: the step is undone to the guard's last good copy and named; the workers' buffers
    are clear, and the next step trains on."""
    monkeypatch.setattr(parallel, "ADAM_PROCESSES", 0)
    trainer = trainer_of(preset, scene, 2)
    for _ in range(2):
        trainer.step()
    check = trainer.guard.check
    key = sorted(trainer.field.grads)[0]

    def poisoned(loss, step, grads=True):
        rows = trainer.workers.pending[0]         # the worker's touched rows (None: dense)
        buf = trainer.workers.grads[0][key]
        if rows is None:
            buf.flat[0] = np.nan
        else:
            buf.reshape(len(trainer.field.tracker.mask), -1)[rows[0]] = np.nan
        return check(loss, step, grads)
    trainer.guard.check = poisoned
    t = trainer.opt.t
    trainer.step()
    assert trainer.guard.last_problem == f"step 3: gradient of {key!r} is NaN"
    assert trainer.guard.skipped == 1 and trainer.opt.t == trainer.guard.good_t <= t
    for k, p in trainer.field.params.items():
        np.testing.assert_array_equal(p.reshape(trainer.guard.good[f"params/{k}"].shape),
                                      trainer.guard.good[f"params/{k}"], err_msg=k)
    assert all(not g.any() for g in trainer.workers.grads[0].values())
    trainer.guard.check, t = check, trainer.opt.t
    trainer.step()
    assert trainer.guard.bad_in_a_row == 0 and trainer.opt.t == t + 1
    trainer.workers.close()


@pytest.mark.parametrize("preset", ["tensorf", "voxels"])
def test_a_refresh_on_the_worker_processes_is_the_one_process_refresh_to_the_bit(preset, scene):
    """Workers.refresh: the cells computed in slabs by the worker processes (after the first
    parallel step has forked them) are those of the refresh in this process, to the bit;
    8 steps with the grid refreshed every 2 give the same run either way."""
    runs = []
    for processes in (True, False):
        trainer, used = trainer_of(preset, scene, 2), []
        real = trainer.workers.refresh
        trainer.workers.refresh = lambda t: used.append(processes and real(t)) or used[-1]
        for _ in range(8):
            trainer.step()
        if processes:
            grid = trainer.occupancy
            here = (trainer.field.cell_density(grid.R, trainer.workers.map, 2)
                    if preset == "tensorf" else trainer.field.cell_density(grid.shape))
            assert real(trainer) and np.array_equal(grid.density, here)
        trainer.workers.close()
        assert len(used) == 4 and all(used) == processes
        assert trainer.occupancy.updates == 4 + processes          # + the check's refresh
        runs.append({k: a.copy() for k, a in trainer.field.params.items()})
        runs.append(trainer.occupancy.density.copy())
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[2][k], err_msg=k)
    np.testing.assert_array_equal(runs[1], runs[3])


def test_a_refresh_the_workers_cannot_take_is_left_to_the_caller(scene):
    """No workers running yet, or a field without slabs: Workers.refresh does nothing."""
    for preset in ("tensorf", "hashgrid"):
        trainer = trainer_of(preset, scene, 2)
        assert not trainer.workers.refresh(trainer)            # not forked yet
        trainer.step()
        assert trainer.workers.procs and trainer.workers.refresh(trainer) == (
            preset == "tensorf")                               # a hash grid has no slabs
        trainer.workers.close()
