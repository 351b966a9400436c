"""Tests for numpynerf.train.kinds.kind, what every field kind promises: its memory estimate
counts the parameters of the field it builds exactly."""
from numpynerf.train.config import NeRFConfig


def test_the_field_estimates_count_the_parameters_exactly():
    for name, settings in [("cpu", {}), ("cs180", {}), ("voxels", {"voxel_schedule": "17:0"}),
                           ("voxels", {"voxel_schedule": "9:0", "voxel_color": "mlp"})]:
        cfg = NeRFConfig.preset(name, **settings)
        field = cfg.kind.build(cfg.model, cfg.box, cfg.seed)
        assert cfg.kind.memory(cfg.model).params == sum(p.nbytes for p in field.params.values())
