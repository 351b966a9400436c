"""What many test modules share: a small training configuration, a made-up scene, and the check
that a loader refuses bad data with a clear message.  Imported as `from tests.helpers import ...`
(tests/ is a package; pytest puts the repository root on sys.path)."""
import numpy as np
import pytest

from numpynerf.data.checks import DataError
from numpynerf.data.scene import Scene
from numpynerf.train.config import NeRFConfig

# The settings the small training tests were written for: dense sampling (no occupancy grid),
# a fixed batch, a constant learning rate.  The defaults (the `cpu` preset) suit a 100 px scene.
PLAIN = dict(rays=4096, samples=32, lr=5e-4, lr_final=None, schedule="constant", occupancy=0,
             occupancy_warmup=100, occupancy_decay=0.95, points_per_step=0)


def plain_config(**overrides) -> NeRFConfig:
    """NeRFConfig with PLAIN under `overrides`; an unknown key raises ValueError."""
    return NeRFConfig.preset("cpu", **{**PLAIN, **overrides})


def stub_scene(**fields):
    """A Scene (numpynerf.data.scene) with `fields`, the rest made up: black 4 x 4 images, one
    per training camera (default: the identity) and one validation view, focal 4.  For tests of
    what reads a scene's other fields (its space, layout, box, cameras)."""
    c2ws = fields.pop("c2ws_train", np.eye(4, dtype=np.float32)[None])
    views = dict(images_train=np.zeros((len(c2ws), 4, 4, 3), np.float32), c2ws_train=c2ws,
                 images_val=np.zeros((1, 4, 4, 3), np.float32),
                 c2ws_val=np.eye(4, dtype=np.float32)[None], focal=4.0)
    return Scene(**{**views, **fields})


def expect_error(fn, *args, contains=()):
    """Call fn(*args), require a DataError whose message holds every string in contains."""
    with pytest.raises(DataError) as info:
        fn(*args)
    message = str(info.value)
    for part in contains:
        assert str(part) in message, message
    return message
