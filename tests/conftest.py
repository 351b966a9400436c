"""Shared test helpers."""
import os

import pytest

from numpynerf.train.config import NeRFConfig

# The settings the small training tests were written for: dense sampling (no occupancy grid),
# a fixed batch, a constant learning rate.  The defaults (the `cpu` preset) suit a 100 px scene.
PLAIN = dict(rays=4096, samples=32, lr=5e-4, lr_final=None, schedule="constant", occupancy=0,
             occupancy_warmup=100, occupancy_decay=0.95, points_per_step=0)


def plain_config(**overrides) -> NeRFConfig:
    """NeRFConfig with PLAIN under `overrides`; an unknown key raises ValueError."""
    return NeRFConfig.preset("cpu", **{**PLAIN, **overrides})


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


def stub_scene(**fields):
    """A Scene (numpynerf.data.scene) with `fields`, the rest made up: black 4 x 4 images, one
    per training camera (default: the identity) and one validation view, focal 4.  For tests of
    what reads a scene's other fields (its space, layout, box, cameras)."""
    import numpy as np

    from numpynerf.data.scene import Scene
    c2ws = fields.pop("c2ws_train", np.eye(4, dtype=np.float32)[None])
    views = dict(images_train=np.zeros((len(c2ws), 4, 4, 3), np.float32), c2ws_train=c2ws,
                 images_val=np.zeros((1, 4, 4, 3), np.float32),
                 c2ws_val=np.eye(4, dtype=np.float32)[None], focal=4.0)
    return Scene(**{**views, **fields})
