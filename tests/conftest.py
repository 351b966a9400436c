"""Fixtures for every test: a private cache folder for prepared images, the demos as modules, and
the small trained runs that several test modules read.  Shared helpers: tests/helpers.py."""
import json
import os

import pytest
from tests.helpers import LLFF_H, LLFF_VIEWS, LLFF_W, TINY_NERF, load_demo


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    """Blender folders cache their prepared arrays ($NUMPYNERF_CACHE, else ~/.cache): tests
    (and the demos they start) write theirs to a temporary folder instead."""
    old = os.environ.get("NUMPYNERF_CACHE")
    os.environ["NUMPYNERF_CACHE"] = str(tmp_path_factory.mktemp("numpynerf_cache"))
    yield
    if old is None:
        os.environ.pop("NUMPYNERF_CACHE", None)
    else:
        os.environ["NUMPYNERF_CACHE"] = old


@pytest.fixture(autouse=True)
def _thread_count():
    """A test that runs a command with --threads (numpynerf.threads.use) leaves the next test
    the process's count and BLAS threads as they were."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from numpynerf import threads
    count = threads._count
    blas = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    yield
    threads._count = count
    if blas and [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"] != blas:
        threadpool_limits(limits=blas[0], user_api="blas")


@pytest.fixture(scope="session")
def fit_fox():
    """demos/fit_fox.py as a module."""
    return load_demo("fit_fox")


@pytest.fixture(scope="session")
def train_lego():
    """demos/train_lego.py as a module."""
    return load_demo("train_lego")


@pytest.fixture(scope="session")
def blender_run(tmp_path_factory):
    """A 32 px Blender folder (train, val and a test split) and a 4-step run on it at 16 px:
    {"folder", "out" (the run's folder), "metrics" (its metrics.json)}."""
    from numpynerf.cli import train as train_cli
    from numpynerf.data import scenes
    from numpynerf.data.blender import save_blender
    root = tmp_path_factory.mktemp("blender_run")
    dataset = scenes.make_scene(n_train=6, n_val=2, n_test=0, H=32, W=32, n_samples=32)
    dataset.update(images_test=dataset["images_val"][::-1], acc_test=dataset["acc_val"][::-1],
                   c2ws_test=dataset["c2ws_val"][::-1])
    folder = save_blender(root / "scene", dataset, splits=("train", "val", "test"))
    out = root / "out"
    tiny = [flag for flag in TINY_NERF if flag not in ("--scene", "synthetic")]   # --data here
    assert train_cli.main(["--data", str(folder), *tiny, "--iters", "4", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    return {"folder": folder, "out": out, "metrics": metrics}


@pytest.fixture(scope="session")
def llff_run(tmp_path_factory):
    """A tiny forward-facing capture (LLFF_VIEWS views of LLFF_H x LLFF_W px) and a 3-step voxel
    run on it, with the settings `train` would use: {"folder", "ckpt" (the field alone), "cfg",
    "trainer"}."""
    from numpynerf.data.lookup import load_scene
    from numpynerf.data.scenes import save_forward_facing
    from numpynerf.train.config import NeRFConfig
    from numpynerf.train.runs import fit_to_scene
    from numpynerf.train.trainer import Trainer
    tiny = dict(voxel_schedule="9:0", samples=24, rays=128, points_per_step=0, micro_batch=0,
                occupancy=8, occupancy_warmup=2, warmup_samples=8)
    root = tmp_path_factory.mktemp("llff_run")
    folder = save_forward_facing(root / "capture", LLFF_VIEWS, LLFF_H, LLFF_W, n_samples=8)[0]
    scene = load_scene(str(folder), downscale=8)[0]
    cfg = fit_to_scene(NeRFConfig.preset("voxels", **tiny), scene)[0]
    trainer = Trainer(cfg, scene)
    for _ in range(3):
        trainer.step()
    trainer.save(root / "field.npz", optimizer=False)
    return {"folder": folder, "ckpt": root / "field.npz", "cfg": cfg, "trainer": trainer}
