"""Shared test helpers."""
from numpynerf.config import NeRFConfig

# The settings the small training tests were written for: dense sampling (no occupancy grid),
# a fixed batch, a constant learning rate.  The defaults (the `cpu` preset) suit a 100 px scene.
PLAIN = dict(rays=4096, samples=32, lr=5e-4, lr_final=None, schedule="constant", occupancy=0,
             occupancy_warmup=100, occupancy_decay=0.95, points_per_step=0)


def plain_config(**overrides) -> NeRFConfig:
    """NeRFConfig with PLAIN under `overrides`; an unknown key raises ValueError."""
    return NeRFConfig.preset("cpu", **{**PLAIN, **overrides})
