"""`python -m numpynerf capture` (numpynerf/cli/capture.py), end to end on a scan the project
renders itself (numpynerf/calibration/synthetic.py): an object beside a 10 cm tag, photographed
all around by a phone-like camera with a known K and lens; the camera file holds the truth, so
what is tested is the scan's own work (poses, undistortion, the data set), then a short
training run on the npz it writes."""
import json

import numpy as np
import pytest

from numpynerf.__main__ import main
from numpynerf.calibration import synthetic as syn
from numpynerf.calibration import tags
from numpynerf.calibration.calibrate import Calibration, to_json
from numpynerf.calibration.pnp import c2w_from_pose
from numpynerf.data.lookup import load_scene

pytest.importorskip("cv2", reason="the tag detector is OpenCV's: pip install 'numpynerf[capture]'")

W, H, N_PHOTOS = 400, 300, 12


def rotation_deg(a, b) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """(folder of the scan's JPEGs, camera.json of the true camera, the Views)."""
    folder = tmp_path_factory.mktemp("scan")
    views = syn.scan_views(np.random.default_rng(3), N_PHOTOS, W, H)
    for i, photo in enumerate(views.photos):
        syn.write_jpeg(folder / f"scan_{i:02d}.jpg", photo, orientation=8 if i == 5 else 1)
    away = syn.render_photo(views.K, views.dist, views.rvecs[0], views.ts[0] + [0.4, 0, 0],
                            W, H, boxes=views.boxes)            # the tag out of the frame
    syn.write_jpeg(folder / "scan_zz_no_tag.jpg", away)
    truth = Calibration(K=views.K, dist=views.dist, width=W, height=H, rms_px=0.0,
                        per_view_rms=np.zeros(0), used=[], dropped=[], std={}, iterations=0)
    camera = folder.parent / "camera.json"
    camera.write_text(json.dumps(to_json(truth)))
    return folder, camera, views


@pytest.fixture(scope="module")
def captured(scan, tmp_path_factory):
    folder, camera, views = scan
    out = tmp_path_factory.mktemp("object") / "object.npz"
    code = main(["capture", str(folder), "--camera", str(camera), "--tag-size", "0.1",
                 "--out", str(out), "--resolution", "400", "--object-size", "0.1"])
    assert code == 0
    return out


def test_every_photo_with_the_tag_is_posed_as_the_truth(scan, captured):
    """Poses within 0.2 degrees, and the tag where the truth sees it in the camera's frame
    within 0.5 mm (median; 2 mm at worst: these 400 x 300 photos show the 10 cm tag 30-75 px
    wide, where 0.1 px of corner error is a millimetre of depth); the turned photo included;
    every 8th photo held out.  (The camera's centre, 0.65 m away, moves with the rotation's
    error as well: up to 2.3 mm here.)  benchmarks/capture_synthetic.py measures the same at
    a phone's resolution."""
    _, _, views = scan
    data = np.load(captured)
    truth = np.stack([c2w_from_pose(r, t) for r, t in zip(views.rvecs, views.ts)])
    val = np.arange(N_PHOTOS) % 8 == 0
    assert len(data["c2ws_val"]) == val.sum() and len(data["c2ws_train"]) == (~val).sum()
    got = np.empty_like(truth)
    got[val], got[~val] = data["c2ws_val"], data["c2ws_train"]
    rot = [rotation_deg(a, b) for a, b in zip(truth, got)]
    tag_mm = 1000 * np.linalg.norm(np.linalg.inv(truth)[:, :3, 3]
                                   - np.linalg.inv(got)[:, :3, 3], axis=1)
    assert max(rot) < 0.2, rot                                # measured 0.13
    assert np.median(tag_mm) < 0.5 and tag_mm.max() < 2.0, tag_mm   # 0.5 and 1.4 mm


def test_the_data_set_is_undistorted_and_K_follows_the_resize(scan, captured):
    """The tag's corners found in the data set's own images lie where its pinhole K and
    the photo's pose project them: the photos were undistorted and cropped with K (at
    --resolution 400 the photos keep their pixels; the resize's K: test_undistort)."""
    _, _, views = scan
    data = np.load(captured)
    images, K = data["images_train"], data["K"].astype(np.float64)
    assert images.dtype == np.uint8 and 360 <= max(images.shape[1:3]) <= 400
    assert images.shape[1] % 8 == 0 and abs(K[0, 2] - images.shape[2] / 2) > 1
    corners = tags.tag_corners(views.tags[0].side)             # (4, 3) on the floor
    errors = []
    for image, c2w in zip(images, data["c2ws_train"].astype(np.float64)):
        found = tags.detect(image)
        if 0 not in found.ids:                                 # a tag too small to find
            continue
        w2c = np.linalg.inv(c2w)
        x = corners @ w2c[:3, :3].T + w2c[:3, 3]               # (4, 3) camera frame
        uv = (x / x[:, 2:]) @ K.T
        errors.append(np.abs(found.corners[list(found.ids).index(0)] - uv[:, :2]).max())
    assert len(errors) >= len(images) // 2
    assert np.median(errors) < 0.1 and max(errors) < 0.3, errors
    assert 0 < float(data["near"]) < float(data["far"])
    assert data["c2ws_test"].shape == (60, 4, 4)


def test_the_photo_without_the_tag_is_skipped_with_one_line(scan, tmp_path, capsys):
    folder, camera, _ = scan
    assert main(["capture", str(folder), "--camera", str(camera), "--tag-size", "0.1",
                 "--out", str(tmp_path / "o.npz"), "--resolution", "60"]) == 0
    out = capsys.readouterr().out
    assert "skipped" in out and "scan_zz_no_tag.jpg: no tag found" in out
    assert f"posed {N_PHOTOS} of {N_PHOTOS + 1} photos" in out


def test_training_on_the_scan_learns_the_object(captured, tmp_path):
    """A short run of `train --data object.npz` (300 steps at 48 px) beats, on the held-out
    photos, the best constant colour (their mean)."""
    results = tmp_path / "r.json"
    assert main(["train", "--data", str(captured), "--resolution", "48", "--iters", "300",
                 "--no-video", "--out", str(tmp_path / "run"), "--results", str(results)]) == 0
    psnr = json.loads(results.read_text())["values"]["final_val_psnr"]
    scene, _ = load_scene(str(captured), 48)
    flat = scene.images_val.reshape(-1, 3)
    mse = ((flat - flat.mean(0)) ** 2).mean()
    assert psnr > -10 * np.log10(mse) + 1.5, psnr      # measured 24.1 against 22.1 dB


def test_a_camera_file_that_is_not_one_is_refused_naming_it(scan, tmp_path, capsys):
    folder, _, _ = scan
    bad = tmp_path / "camera.json"
    bad.write_text('{"K": [1, 2]}')
    assert main(["capture", str(folder), "--camera", str(bad), "--tag-size", "0.1",
                 "--out", str(tmp_path / "o.npz")]) == 2
    err = capsys.readouterr().err
    assert f"--camera {bad}" in err and "Traceback" not in err
