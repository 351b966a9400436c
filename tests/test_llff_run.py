"""A forward-facing LLFF folder end to end: NDC rays on by default, train, `eval --split test`
(the held-out frames, rendered to OUT/renders/), `render` along the spiral with the scene's K."""
import json

import imageio.v3 as iio
import numpy as np
import pytest
from tests.helpers import stub_scene

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data.lookup import load_scene
from numpynerf.data.scenes import save_forward_facing, training_scene
from numpynerf.nn.losses import image_psnr
from numpynerf.render.poses import spiral_poses
from numpynerf.render.views import render_view
from numpynerf.train.config import NeRFConfig, data_fingerprint
from numpynerf.train.runs import fit_to_scene, load_field_checkpoint, view_settings
from numpynerf.train.trainer import Trainer

N_VIEWS, H, W = 10, 12, 16
TINY = dict(voxel_schedule="9:0", samples=24, rays=128, points_per_step=0, micro_batch=0,
            occupancy=8, occupancy_warmup=2, warmup_samples=8)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny capture and a 3-step voxel run on it, with the settings `train` would use."""
    root = tmp_path_factory.mktemp("llff_run")
    folder = save_forward_facing(root / "capture", N_VIEWS, H, W, n_samples=8)[0]
    scene = load_scene(str(folder), downscale=8)[0]
    cfg = fit_to_scene(NeRFConfig.preset("voxels", **TINY), scene)[0]
    trainer = Trainer(cfg, scene)
    for _ in range(3):
        trainer.step()
    trainer.save(root / "field.npz", optimizer=False)
    return {"folder": folder, "ckpt": root / "field.npz", "cfg": cfg, "trainer": trainer}


def test_an_llff_folder_trains_in_ndc(run):
    cfg, trainer = run["cfg"], run["trainer"]
    assert (cfg.ndc, cfg.box, cfg.near) == ("on", 1.0, 0.0)
    o, d, _ = trainer.rays.sample_rays(64, np.random.default_rng(0))   # NDC rays
    np.testing.assert_allclose(o[:, 2], -1.0, atol=1e-6)               # on the near face
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)


def test_ndc_is_auto_on_for_llff_only_and_plain_rays_take_the_frustum_box(run):
    scene = load_scene(str(run["folder"]), downscale=8)[0]
    on, said = fit_to_scene(NeRFConfig.preset(), scene)
    off = fit_to_scene(NeRFConfig.preset(ndc="off"), scene)[0]
    assert on.ndc == "on" and said.startswith("rays: NDC") and on.box == 1.0
    assert (off.box, off.near, off.far) == pytest.approx((scene.box, scene.near, scene.far))
    assert fit_to_scene(NeRFConfig.preset(), training_scene(n_train=1, n_val=1, n_test=0, H=4,
                                                            W=4))[0].ndc == "off"
    with pytest.raises(ValueError, match="--ndc on: needs a forward-facing capture"):
        fit_to_scene(NeRFConfig.preset(ndc="on"), stub_scene(near=2.0))


def test_eval_test_split_is_every_8th_frame_and_writes_the_renders(run, tmp_path, capsys):
    assert numpynerf_main(["eval", "--checkpoint", str(run["ckpt"]), "--data",
                           str(run["folder"]), "--downscale", "8", "--split", "test",
                           "--out", str(tmp_path)]) == 0
    assert "test split: the held-out frames 0, 8, 16, ... (--holdout 8)" in capsys.readouterr().out
    m = json.loads((tmp_path / "metrics.json").read_text())
    truths = load_scene(str(run["folder"]), downscale=8)[0].images_val
    assert m["split"] == "test" and m["n_views"] == len(range(0, N_VIEWS, 8)) == len(truths)
    for k, truth in enumerate(truths):                   # renders/k.png is view k, in order
        png = iio.imread(tmp_path / "renders" / f"{k:03d}.png") / np.float32(255)
        assert png.shape == (H, W, 3)
        assert image_psnr(png, truth) == pytest.approx(m["psnr"][k], abs=0.1)


def test_render_follows_the_spiral_with_the_scenes_camera_in_ndc(run, tmp_path):
    assert numpynerf_main(["render", "--checkpoint", str(run["ckpt"]), "--data",
                           str(run["folder"]), "--downscale", "8", "--frames", "2",
                           "--out", str(tmp_path)]) == 0
    field, cfg, occupancy = load_field_checkpoint(run["ckpt"])
    scene = load_scene(str(run["folder"]), downscale=8)[0]
    view = view_settings(cfg, H, W, scene.focal, occupancy, scene.K)
    assert view["ndc"] is not None
    bounds = scene.bounds
    c2w = spiral_poses(np.concatenate([scene.c2ws_train, scene.c2ws_val]),
                       bounds[:, 0].min(), bounds[:, 1].max(), 2)[1]
    expected = (np.clip(render_view(field, c2w, **view)[0], 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(iio.imread(tmp_path / "001.png"), expected)
    assert len(list(tmp_path.glob("*.png"))) == 2


def test_render_refuses_an_orbit_of_a_forward_facing_capture(run, tmp_path, capsys):
    assert numpynerf_main(["render", "--checkpoint", str(run["ckpt"]), "--data",
                           str(run["folder"]), "--downscale", "8", "--path", "orbit",
                           "--out", str(tmp_path)]) == 2
    assert "--path orbit: a forward-facing capture" in capsys.readouterr().err


def test_the_data_fingerprint_includes_the_intrinsics():
    scene = training_scene(n_train=1, n_val=1, n_test=0, H=4, W=4)
    K = np.array([[5.0, 0, 2], [0, 5, 2], [0, 0, 1]])
    moved = K.copy()
    moved[0, 2] = 2.5                                   # same focal, principal point moved
    assert data_fingerprint(scene.replace(K=K)) != data_fingerprint(scene.replace(K=moved))
    assert data_fingerprint(scene.replace(K=K, dist=np.zeros(4))) == \
        data_fingerprint(scene.replace(K=K))


def test_export_maps_an_ndc_field_back_to_the_world_with_the_captures_camera(run):
    from argparse import Namespace

    from numpynerf.cli.export import to_world
    from numpynerf.cli.flags import UsageError
    from numpynerf.render.ndc import NDC, ndc_points
    scene = load_scene(str(run["folder"]), downscale=8)[0]
    ndc = NDC.of_camera(scene.K, scene.H, scene.W)
    world = np.array([[0.1, -0.2, 3.0], [0.3, 0.1, 5.0], [-0.4, 0.2, 1.5]])
    args = Namespace(data=str(run["folder"]), downscale=8, skip_missing=False, holdout=8,
                     checkpoint="field.npz")
    back = to_world(args, run["cfg"], ndc_points(world, ndc.ax, ndc.ay, ndc.near))
    np.testing.assert_allclose(back, world, rtol=1e-5)
    args.data = None
    with pytest.raises(UsageError, match="--data: field.npz is a field in normalised device"):
        to_world(args, run["cfg"], world)
