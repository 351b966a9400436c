"""benchmarks/bench_viewer.py: training with the viewer attached renders for the browser and
keeps the renders within their share of the wall time."""
import pytest

from numpynerf.data import scenes
from numpynerf.train.config import NeRFConfig

pytest.importorskip("viser", reason='the viewer extra (viser) is not installed: '
                    'pip install -e ".[viewer]"')


def test_training_with_the_viewer_renders_within_its_share():
    from benchmarks import bench_viewer
    cfg = NeRFConfig.preset("voxels", resolution=16, samples=16, rays=256)
    scene = scenes.training_scene(n_train=4, n_val=1, n_test=0, H=16, W=16, n_samples=16)
    plain = bench_viewer.timed_run(cfg, scene, 8)
    viewed = bench_viewer.timed_run(cfg, scene, 8, share=0.5)
    assert plain["iters"] == viewed["iters"] == 8
    assert viewed["frames"] >= 1                     # the simulated browser got live renders
    # the share may overshoot by one render at most: the first (its cost unknown before)
    assert viewed["render_share"] <= 0.5 + viewed["first_render_s"] / viewed["wall_s"]
