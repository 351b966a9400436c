"""benchmarks/llff_synthetic.py: the folders it writes (primitives, the cards under either
texture) are LLFF folders the loader reads as forward-facing, and a folder already there is
kept."""
import numpy as np

from benchmarks import llff_synthetic
from numpynerf.data.llff import load_llff


def test_the_cards_are_written_under_either_texture_and_a_folder_is_kept(tmp_path, capsys):
    images = {}
    for texture in ("stripes", "noise"):
        folder = tmp_path / texture
        assert llff_synthetic.main(["--scene", "cards", "--texture", texture, "--folder",
                                    str(folder), "--width", "32", "--height", "24",
                                    "--views", "4"]) == 0
        scene = load_llff(folder, cache=False)
        assert scene.forward_facing and scene.images_train.shape[1:] == (24, 32, 3)
        images[texture] = np.concatenate([scene.images_train, scene.images_val])
    assert np.abs(images["stripes"] - images["noise"]).mean() > 0.02      # another texture
    llff_synthetic.main(["--scene", "cards", "--texture", "stripes", "--folder",
                         str(tmp_path / "noise"), "--width", "32", "--height", "24"])
    assert "kept as it is" in capsys.readouterr().out
    again = load_llff(tmp_path / "noise", cache=False)
    np.testing.assert_array_equal(np.concatenate([again.images_train, again.images_val]),
                                  images["noise"])
