"""benchmarks/forward_rows.py: speed_vs_accuracy's forward-facing rows -- the capture, written
once, and each row configured as `train` configures an LLFF folder."""
import pytest

from benchmarks import forward_rows
from benchmarks import speed_vs_accuracy as sva
from numpynerf.data.scenes import make_scene, save_scene


def test_the_forward_rows_are_configured_as_train_configures_an_llff_folder(tmp_path):
    """--group forward: the cards written once in OUT, each row set up by api.configure (NDC,
    the photos' lattice for tensorf-ndc, a cube for the cube row)."""
    args = sva.parse_args(["--group", "forward", "--out", str(tmp_path)])
    forward_rows.prepare(args, tmp_path)
    _, H, W = forward_rows.CARDS
    assert args.forward_data == str(tmp_path / f"cards_{W}x{H}")
    scene, label = forward_rows.scene_of(args, {})
    assert scene.forward_facing and label == f"forward-facing cards_{W}x{H}, {W} x {H} px"
    aspects = {}
    for name, (preset, settings) in forward_rows.FORWARD_CONFIGS.items():
        cfg = forward_rows.api.configure(scene, preset, settings).cfg
        assert cfg.ndc == "on", name
        aspects[name] = getattr(cfg.model, "tensorf_aspect", None)
    assert aspects["forward: tensorf 129^3 cube"] == "1,1,1"
    default = forward_rows.api.configure(scene, None, {}).cfg    # what train gives the folder
    assert (default.lr, default.lr_final) == (0.1, 0.05) and default.ndc == "on"
    assert aspects["forward: tensorf-ndc (LLFF default, lr 0.1)"] != "1,1,1"


def test_forward_data_that_is_not_forward_facing_is_refused(tmp_path):
    save_scene(tmp_path / "lego.npz", make_scene(n_train=2, n_val=1, n_test=1, H=100, W=100,
                                                 n_samples=8))
    args = sva.parse_args(["--forward-data", str(tmp_path / "lego.npz")])
    with pytest.raises(ValueError, match="not a forward-facing LLFF capture"):
        forward_rows.scene_of(args, {})
