"""Finding tags: detection on rendered photos against their true corners, the tags dropped and
why, photos skipped, EXIF orientation and focal, and the one line when OpenCV is missing."""
import sys
import types

import numpy as np
import pytest

from numpynerf.calibration import synthetic as sy
from numpynerf.calibration import tags
from numpynerf.calibration.projection import rotation_vector
from numpynerf.data.checks import DataError
from numpynerf.errors import UsageError

W, H = 480, 360
# measured on these renders (sharp, the default phone lens): mean 0.03 px, max 0.09 px;
# OpenCV's cornerSubPix alone: mean 0.21 px, biased inwards (tags.refine_corners)
MAX_CORNER_ERROR, MEAN_CORNER_ERROR = 0.15, 0.05


@pytest.fixture(scope="module")
def views():
    pytest.importorskip("cv2")
    return sy.calibration_views(np.random.default_rng(3), 3, W, H)


def floor_photo(width=W, height=H):
    """A photo of the bare floor (no tag: NumPy only)."""
    rvec, t = sy.look_at_pose([0.3, -0.2, 0.4], [0.0, 0.0, 0.0])
    K, dist = sy.phone_camera(width, height)
    return sy.render_photo(K, dist, rvec, t, width, height, supersample=1)


def in_frame(corners, margin=tags.BORDER_PX + 1.0):
    """(M,) whether each tag's (M, 4, 2) corners lie inside the photo by margin px."""
    return np.all((corners > margin) & (corners < np.array([W, H]) - margin), axis=(1, 2))


def test_every_tag_in_frame_is_found_with_its_id_and_sub_pixel_corners(views):
    errors = []
    for photo, rvec, t in zip(views.photos, views.rvecs, views.ts):
        truth = sy.true_corners(views.K, views.dist, rvec, t, views.tags)   # (6, 4, 2)
        detection = tags.detect(photo)
        ids = [tag.id for tag, inside in zip(views.tags, in_frame(truth)) if inside]
        assert set(ids) <= set(detection.ids.tolist()), (ids, detection.ids)
        assert detection.corners.shape == (len(detection), 4, 2)
        errors.append(np.linalg.norm(detection.corners - truth[detection.ids], axis=2))
    errors = np.concatenate(errors)
    assert errors.size >= 40
    assert errors.max() < MAX_CORNER_ERROR and errors.mean() < MEAN_CORNER_ERROR, \
        (errors.max(), errors.mean())


def test_the_scans_tag_is_found_from_every_side():
    """scan_views: the object never hides the tag (scan.py poses every photo by it)."""
    pytest.importorskip("cv2")
    views = sy.scan_views(np.random.default_rng(5), 6, 320, 240, supersample=2)
    for photo, rvec, t in zip(views.photos, views.rvecs, views.ts):
        detection = tags.detect(photo)
        assert detection.ids.tolist() == [0]
        truth = sy.true_corners(views.K, views.dist, rvec, t, views.tags)[0]
        assert np.abs(detection.corners[0] - truth).max() < 0.25    # small tags: 15-45 px


def test_the_corners_come_in_the_chapters_order_top_left_first():
    """From above, the tag's top (+y) up in the photo: TL, TR, BR, BL go clockwise from the
    top-left on the screen, as tags.tag_corners lists them."""
    pytest.importorskip("cv2")
    K = sy.pinhole(300.0, 300.0, 80.0, 60.0)
    rvec, t = rotation_vector(np.diag([1.0, -1.0, -1.0])), np.array([0.0, 0.0, 0.5])
    tag = sy.Tag(7, (0.0, 0.0), 0.1)
    photo = sy.render_photo(K, None, rvec, t, 160, 120, [tag])
    detection = tags.detect(photo)
    assert detection.ids.tolist() == [7]
    corners = detection.corners[0]
    assert corners[0, 0] < corners[1, 0] and corners[0, 1] < corners[3, 1]     # TL, TR, BL
    np.testing.assert_allclose(corners, sy.true_corners(K, None, rvec, t, [tag])[0], atol=0.05)


def test_a_tag_cut_off_by_the_frame_is_not_kept():
    pytest.importorskip("cv2")
    K, dist = sy.phone_camera(W, H)
    sheet = [sy.Tag(3 * r + c, (0.08 * (c - 1), 0.04 - 0.08 * r), 0.06)
             for r in range(2) for c in range(3)]
    rvec, t = sy.look_at_pose([0.0, -0.15, 0.25], [0.08, 0.0, 0.0])    # the sheet's right end
    truth = sy.true_corners(K, dist, rvec, t, sheet)
    inside = np.all((truth > 0) & (truth < [W, H]), axis=2)           # (6, 4) corner in frame
    cut = [tag.id for tag, k in zip(sheet, inside) if k.any() and not k.all()]
    assert cut, "the view should cut a tag"
    detection = tags.detect(sy.render_photo(K, dist, rvec, t, W, H, sheet, supersample=2))
    assert not set(cut) & set(detection.ids.tolist())
    assert set(detection.ids.tolist()) == {tag.id for tag, k in zip(sheet, inside) if k.all()}


def test_a_corner_near_the_border_drops_its_tag_with_a_reason():
    pytest.importorskip("cv2")
    K = sy.pinhole(300.0, 300.0, 80.0, 60.0)
    rvec = rotation_vector(np.diag([1.0, -1.0, -1.0]))
    tag = sy.Tag(2, (0.0, 0.0), 0.1)              # 60 px; its left corners at u = 50
    for cx, kept in ((80.0, True), (30.0 + tags.BORDER_PX - 3, False)):
        K[0, 2] = cx
        photo = sy.render_photo(K, None, rvec, [0.0, 0.0, 0.5], 160, 120, [tag], supersample=2)
        detection = tags.detect(photo)
        assert (detection.ids.tolist() == [2]) is kept
        if not kept:                            # OpenCV's own limit is 3 px: it reports it
            line = f"id 2: a corner within {tags.BORDER_PX} px of the border (cut off?)"
            assert detection.dropped == [line]


def test_two_tags_with_one_id_are_both_dropped_and_unwanted_ids_ignored():
    pytest.importorskip("cv2")
    K = sy.pinhole(300.0, 300.0, 80.0, 60.0)
    rvec, t = rotation_vector(np.diag([1.0, -1.0, -1.0])), np.array([0.0, 0.0, 0.6])
    twins = [sy.Tag(4, (-0.08, 0.0), 0.06), sy.Tag(4, (0.0, 0.0), 0.06),
             sy.Tag(9, (0.08, 0.0), 0.06)]
    photo = sy.render_photo(K, None, rvec, t, 160, 120, twins, supersample=2)
    detection = tags.detect(photo)
    assert detection.ids.tolist() == [9]
    assert detection.dropped == ["id 4: seen 2 times in one photo, kept neither"]
    assert len(tags.detect(photo, ids_wanted=[0, 1, 2, 3])) == 0
    assert tags.detect(photo, ids_wanted=range(5)).dropped == detection.dropped


def test_find_tags_skips_photos_without_a_tag_and_counts_them(tmp_path, views):
    paths = []
    for name, image in [("sheet.jpg", views.photos[0]),
                        ("blurred.jpg", sy.blurred(views.photos[0], 10.0)),
                        ("floor.jpg", floor_photo(160, 120))]:
        sy.write_jpeg(tmp_path / name, image)
        paths.append(tmp_path / name)
    empty = tags.detect(np.asarray(sy.blurred(views.photos[0], 10.0)))
    assert len(empty) == 0 and empty.corners.shape == (0, 4, 2)
    search = tags.find_tags(paths, ids=range(6))
    assert [found.path.name for found in search.found] == ["sheet.jpg"]
    assert search.found[0].size == (W, H) and len(search.found[0].detection) >= 4
    assert search.skipped == [f"{tmp_path / 'blurred.jpg'}: no tag found",
                              f"{tmp_path / 'floor.jpg'}: no tag found"]
    assert search.summary().startswith("tags found in 1 of 3 photos")
    (tmp_path / "notes.jpg").write_text("not a photo\n")
    with pytest.raises(DataError, match="notes.jpg: not a photo"):
        tags.find_tags(paths + [tmp_path / "notes.jpg"])


@pytest.mark.parametrize("orientation", [6, 8, 3])
def test_read_photo_turns_the_pixels_upright_by_the_exif_orientation(tmp_path, orientation):
    upright = floor_photo()
    path = tmp_path / "portrait.jpg"
    sy.write_jpeg(path, upright, orientation=orientation, focal_35mm=26)
    photo = tags.read_photo(path)
    assert photo.orientation == orientation and photo.size == (W, H)
    assert np.abs(photo.image.astype(float) - upright).mean() < 1.5      # JPEG's loss
    assert photo.focal_guess_px == pytest.approx(26 * np.hypot(W, H) / 43.27)
    assert "FocalLengthIn35mmFilm 26 mm" in photo.focal_source


def test_read_photo_focal_from_the_pixel_pitch_first_and_none_without_exif(tmp_path):
    image = np.full((60, 80, 3), 128, np.uint8)
    sy.write_jpeg(tmp_path / "pitch.jpg", image, focal_mm=4.2, focal_35mm=26,
                  pixels_per_mm=15.0)
    photo = tags.read_photo(tmp_path / "pitch.jpg")
    assert photo.focal_guess_px == pytest.approx(4.2 * 15.0) and "FocalLength 4.2 mm" in \
        photo.focal_source
    sy.write_jpeg(tmp_path / "bare.jpg", image)
    bare = tags.read_photo(tmp_path / "bare.jpg")
    assert bare.focal_guess_px is None and bare.orientation == 1


def test_a_file_that_is_not_a_photo_is_one_line_naming_it(tmp_path):
    fake = tmp_path / "notes.jpg"
    fake.write_text("not a photo\n")
    with pytest.raises(DataError, match="notes.jpg: not a photo PIL can read"):
        tags.read_photo(fake)
    with pytest.raises(DataError, match="missing.jpg: photo not found"):
        tags.read_photo(tmp_path / "missing.jpg")


def test_detect_refuses_an_image_that_is_not_uint8_rgb():
    pytest.importorskip("cv2")
    with pytest.raises(DataError, match=r"shape \(4, 5, 3\) dtype float64; expected"):
        tags.detect(np.zeros((4, 5, 3)))


def test_require_opencv_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "cv2", None)                  # import cv2 fails
    with pytest.raises(UsageError) as info:
        tags.require_opencv("calibrate")
    assert str(info.value) == ("calibrate needs OpenCV's ArUco detector: "
                               "pip install 'numpynerf[capture]'")
    monkeypatch.setitem(sys.modules, "cv2", types.SimpleNamespace(__version__="4.5.1"))
    with pytest.raises(UsageError, match="OpenCV >= 4.7 .* this is OpenCV 4.5.1"):
        tags.require_opencv("scan")


def test_tag_corners_follow_the_chapters_convention():
    np.testing.assert_array_equal(tags.tag_corners(2.0), [[-1, 1, 0], [1, 1, 0], [1, -1, 0],
                                                          [-1, -1, 0]])


def test_an_unknown_dictionary_lists_the_known_ones():
    pytest.importorskip("cv2")
    assert tags.dictionary_of("4x4_50").markerSize == 4
    with pytest.raises(UsageError, match="'4x4_51' is not one of: 4x4_50, 4x4_100"):
        tags.dictionary_of("4x4_51")
    assert "apriltag_36h11" in tags.DICTIONARIES
