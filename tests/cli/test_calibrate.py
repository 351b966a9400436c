"""`python -m numpynerf calibrate` (numpynerf/cli/calibrate.py) on photos the project renders
itself (numpynerf/calibration/synthetic.py): a sheet of six 6 cm tags seen from tilted
angles by a phone-like camera with a known K and lens, as JPEGs with EXIF, among them one
stored turned (EXIF orientation 6), one blurred and one without a tag."""
import json

import numpy as np
import pytest

from numpynerf.__main__ import main
from numpynerf.calibration import synthetic as syn
from numpynerf.calibration.projection import project

pytest.importorskip("cv2", reason="the tag detector is OpenCV's: pip install 'numpynerf[capture]'")

W, H, N_PHOTOS = 480, 360, 16


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """(folder of JPEGs, the Views they were rendered from, the sheet's layout file)."""
    folder = tmp_path_factory.mktemp("calibration")
    views = syn.calibration_views(np.random.default_rng(7), N_PHOTOS, W, H)
    for i, photo in enumerate(views.photos):
        turned = 6 if i == 3 else 1                  # stored as a phone stores a portrait
        syn.write_jpeg(folder / f"IMG_{i:02d}.jpg", photo, orientation=turned, focal_35mm=26)
    syn.write_jpeg(folder / "IMG_blur.jpg", syn.blurred(views.photos[0], 12.0))
    K, dist = views.K, views.dist
    floor = syn.render_photo(K, dist, views.rvecs[1], views.ts[1] + [0.3, 0, 0], W, H)
    syn.write_jpeg(folder / "IMG_floor.jpg", floor)            # the sheet out of view
    layout = folder.parent / "layout.json"
    layout.write_text(json.dumps({str(t.id): list(t.centre) for t in views.tags}))
    return folder, views, layout


def displacement(K, dist, width, height):
    """(P, 2) where the lens moves a lattice of points over the central 80% of the image
    (where the photos put tags; the image's very corners hold none), px."""
    u, v = np.meshgrid(np.linspace(0.1, 0.9, 9) * width, np.linspace(0.1, 0.9, 7) * height)
    X = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1],
                  np.ones(u.size)], 1)
    intr = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    return project(X, np.zeros(3), np.zeros(3), intr, dist) - np.stack([u.ravel(),
                                                                         v.ravel()], 1)


def run(folder, tmp_path, capsys, *extra):
    out = tmp_path / "camera.json"
    assert main(["calibrate", str(folder), "--tag-size", "0.06", "--out", str(out),
                 *extra]) == 0
    return json.loads(out.read_text()), capsys.readouterr().out


@pytest.mark.parametrize("layout, tol_K, tol_lens_px", [("none", 1e-2, None),
                                                        ("file", 5e-3, 0.5),
                                                        ("auto", 5e-3, 0.5)])
def test_calibration_recovers_the_camera(photos, tmp_path, capsys, layout, tol_K, tol_lens_px):
    """K within 1% of the truth from single tags (0.64% measured); with the sheet's layout,
    given or found from the photos (the default), within 0.5% (0.24%) and the lens's
    displacement within half a pixel."""
    folder, views, layout_file = photos
    flag = {"none": ["--layout", "none"], "file": ["--layout", str(layout_file)],
            "auto": []}[layout]
    camera, out = run(folder, tmp_path, capsys, *flag)
    assert ("sheet found: 6 tags" in out) == (layout == "auto")
    assert (camera["layout"] is None) == (layout == "none")
    K = np.array(camera["K"])
    err = np.abs(K[[0, 1, 0, 1], [0, 1, 2, 2]] - views.K[[0, 1, 0, 1], [0, 1, 2, 2]])
    assert (err / views.K[0, 0]).max() < tol_K, (K, views.K)
    assert (camera["width"], camera["height"]) == (W, H)
    assert camera["rms_px"] < 0.1
    if tol_lens_px is not None:
        lens = displacement(K, np.array(camera["distortion"]), W, H)
        truth = displacement(views.K, views.dist, W, H)
        assert np.abs(lens - truth).max() < tol_lens_px
    assert "skipped" in out and "IMG_floor.jpg: no tag found" in out
    assert "IMG_blur.jpg" in out and "EXIF focal length" in out
    assert "IMG_03.jpg" in " ".join(camera["views_used"])       # the turned photo counts
    assert sorted(camera["photos_without_tags"]) == ["IMG_blur.jpg", "IMG_floor.jpg"]


def test_photos_of_two_sizes_and_no_photos_are_refused_in_one_line(photos, tmp_path, capsys):
    folder, views, _ = photos
    other = tmp_path / "mixed"
    other.mkdir()
    for name in ("IMG_00.jpg", "IMG_01.jpg"):
        (other / name).write_bytes((folder / name).read_bytes())
    syn.write_jpeg(other / "small.jpg", views.photos[2][::2, ::2])
    code = main(["calibrate", str(other), "--tag-size", "0.06", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 1 and "2 sizes" in errors[0]
    assert "Traceback" not in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["calibrate", str(empty), "--tag-size", "0.06", "--out",
                 str(tmp_path / "c.json")]) == 2
    assert "no photos" in capsys.readouterr().err


def test_a_bad_layout_file_is_refused_naming_it(photos, tmp_path, capsys):
    folder, _, _ = photos
    bad = tmp_path / "layout.json"
    bad.write_text('{"0": [1]}')
    assert main(["calibrate", str(folder), "--tag-size", "0.06", "--out", str(tmp_path / "c"),
                 "--layout", str(bad)]) == 2
    assert f"--layout {bad}" in capsys.readouterr().err
