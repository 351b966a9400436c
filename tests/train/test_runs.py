"""Tests for numpynerf.train.runs: what a configuration builds for a scene."""
import pytest
from tests.helpers import stub_scene

from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import build_occupancy, field_box, fit_to_scene


def test_space_settings_and_the_scene_rules():
    """A capture's space and environment apply unless given; contraction covers [-2, 2]^3
    whatever the box, drops the environment and refuses an importance pass."""
    scene = stub_scene(space="box", environment=16, normalisation="scene normalised: ...",
                       space_bounds={"box": (1.2, 0.1, 3.0), "contract": (2.0, 0.1, 64.0)},
                       layout="transforms.json")
    cfg, said = fit_to_scene(NeRFConfig.preset("voxels"), scene)
    assert (cfg.space, cfg.environment, cfg.box, cfg.near, cfg.far) == ("box", 16, 1.2, 0.1, 3.0)
    assert "capture's aabb_scale" in said and said.startswith("scene normalised")
    given = {"space": "contract"}
    cfg, said = fit_to_scene(NeRFConfig.preset("voxels", **given), scene, given)
    assert (cfg.space, cfg.environment, cfg.box, cfg.far) == ("contract", 0, 2.0, 64.0)
    lego = NeRFConfig.preset("voxels", space="contract")
    assert field_box(lego) == 2.0 and build_occupancy(lego).hi == 2.0 and lego.box == 1.5
    with pytest.raises(ValueError, match="--space contract takes no --importance"):
        NeRFConfig.preset("cpu", space="contract", importance=8)
