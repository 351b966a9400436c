"""Tests for numpynerf.cli.view, the view command: without viser it says how to install it; the
cameras of your own object's npz.  The command in a real browser: tests/view/test_server.py."""
import sys


def test_view_without_viser_says_how_to_install(monkeypatch, capsys):
    from numpynerf.cli import view
    monkeypatch.setitem(sys.modules, "viser", None)          # import viser -> ImportError
    monkeypatch.delitem(sys.modules, "numpynerf.view.server", raising=False)
    assert view.main(["--scene", "synthetic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install -e ".[viewer]"' in err[0]


def test_view_of_your_own_object_shows_its_recovered_cameras(tmp_path):
    """`view --data object.npz` (what `capture` writes): the run holds the npz's own K (its
    principal point off the centre) and a frustum pose for every photo."""
    import numpy as np
    from tests.helpers import capture_rig

    from numpynerf.cli import view
    from numpynerf.view.scene import camera_pose
    rng = np.random.default_rng(0)
    c2ws = capture_rig(6, radius=0.4, target=np.array([0.05, 0.0, 0.03])).astype(np.float32)
    K = np.array([[40.0, 0, 17.5], [0, 40.2, 11.0], [0, 0, 1]], np.float32)
    np.savez(tmp_path / "object.npz", images_train=rng.integers(0, 256, (5, 24, 32, 3), np.uint8),
             c2ws_train=c2ws[:5], images_val=rng.integers(0, 256, (1, 24, 32, 3), np.uint8),
             c2ws_val=c2ws[5:], focal=np.float32(40), K=K, scene_box=np.float32(0.1))
    run = view.load_run(view.parse_args(["--data", str(tmp_path / "object.npz"),
                                         "--resolution", "32"]))
    np.testing.assert_allclose(run.K, K)
    poses = [camera_pose(run.K, c2w, 24, 32) for c2w in run.scene.c2ws_train]
    assert len(poses) == 5
    assert all(abs(p["fov"] - 2 * np.arctan(12 / 40.2)) < 1e-5 for p in poses)
