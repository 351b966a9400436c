"""Tests for numpynerf.cli.export, `python -m numpynerf export`: the surface as a PLY that reads
back, and an NDC field mapped back to the world with the capture's camera."""
import numpy as np
import pytest

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data import scenes
from numpynerf.data.lookup import load_scene
from numpynerf.eval.export import read_ply


def test_export_maps_an_ndc_field_back_to_the_world_with_the_captures_camera(llff_run):
    from argparse import Namespace

    from numpynerf.cli.export import to_world
    from numpynerf.cli.flags import UsageError
    from numpynerf.render.ndc import NDC, ndc_points
    scene = load_scene(str(llff_run["folder"]), downscale=8)[0]
    ndc = NDC.of_camera(scene.K, scene.H, scene.W)
    world = np.array([[0.1, -0.2, 3.0], [0.3, 0.1, 5.0], [-0.4, 0.2, 1.5]])
    args = Namespace(data=str(llff_run["folder"]), downscale=8, skip_missing=False, holdout=8,
                     checkpoint="field.npz")
    back = to_world(args, llff_run["cfg"], ndc_points(world, ndc.ax, ndc.ay, ndc.near))
    np.testing.assert_allclose(back, world, rtol=1e-5)
    args.data = None
    with pytest.raises(UsageError, match="--data: field.npz is a field in normalised device"):
        to_world(args, llff_run["cfg"], world)


def test_export_writes_the_surface_as_a_ply_that_reads_back(tmp_path):
    """A field that is opaque everywhere (density bias 50): its surface is the outer shell of
    the sampling grid, R^3 - (R - 2)^3 cells, coloured by the field."""
    from tests.helpers import plain_config

    from numpynerf.train.trainer import Trainer
    scene = scenes.training_scene(n_train=2, n_val=1, n_test=0, H=8, W=8, n_samples=8)
    trainer = Trainer(plain_config(resolution=8, width=8, trunk_layers=2, skip=0, color_width=4,
                                   density_bias=50.0, box=1.0), scene)
    trainer.save(tmp_path / "ckpt.npz")
    path = tmp_path / "scene.ply"
    assert numpynerf_main(["export", "--checkpoint", str(tmp_path / "ckpt.npz"), "--out",
                           str(path), "--resolution", "12"]) == 0
    xyz, rgb = read_ply(path)
    assert len(xyz) == 12 ** 3 - 10 ** 3
    h = 2.0 / 12                                                # cell size over [-1, 1]^3
    assert np.allclose(np.abs(xyz).max(axis=1), 1 - h / 2, atol=1e-6)   # outermost centres
    sigma, colour, _ = trainer.field.forward(xyz[:5], -xyz[:5] / np.linalg.norm(xyz[:5], axis=1,
                                                                              keepdims=True))
    np.testing.assert_allclose(rgb[:5], colour, atol=0.5 / 255 + 1e-6)      # 8-bit colour
