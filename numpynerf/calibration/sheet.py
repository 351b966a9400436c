"""The sheet's layout found from the photos: where each tag lies relative to the others.

A printed sheet (or a screen) holds its tags rigidly, so in every photo that shows tags i and
j together, tag j sits at the same place in tag i's frame.  A first calibration with every
tag its own target gives each tag's pose in each photo, (R_i, t_i): X_camera = R_i X + t_i.
Tag j's centre in tag i's frame, and its turn about the sheet's normal, are then

    p_ij = R_i^T (t_j - t_i)          (x, y; z ~ 0 when both lie on the sheet)
    R_ij = R_i^T R_j,   theta_ij = atan2(R_ij[1, 0], R_ij[0, 0])   (R_ij[2, 2] ~ 1)

With i the reference tag (the one seen in most photos), the median of p_ij and theta_ij over
the photos is tag j's place on the sheet: a layout as `--layout` gives it, found instead of
measured.  It is used only when it holds: every tag's estimates within SPREAD (a share of the
tag's side) of their median and TURN degrees of each other, z within SPREAD of the sheet, and
at least MIN_PHOTOS photos with both tags; otherwise (tags lying loose, moved between photos)
the tags stay their own targets.  The calibration then runs again, one view per photo
(targets.tag_views): 4 corners a tag for one pose, which fixes the camera far better
(docs/captures.md: K within 0.225% -> 0.033% on the synthetic sheet).
"""
from __future__ import annotations

import numpy as np

from numpynerf.calibration import targets
from numpynerf.calibration.calibrate import calibrate
from numpynerf.calibration.projection import rodrigues
from numpynerf.data.checks import DataError

SPREAD = 0.05         # of the tag's side: the most a tag's estimates stray from their median
TURN = 2.0            # degrees: the most a tag's turn on the sheet strays from its median
MIN_PHOTOS = 2        # photos that show a tag with the reference, at least


def poses_by_photo(names: list, poses: np.ndarray) -> dict:
    """{photo: {tag id: (R (3, 3), t (3,))}} from a calibration's views ("photo#id") and
    their poses (V, 6) = rvec, t."""
    out = {}
    for name, pose in zip(names, np.asarray(poses, np.float64)):
        photo, _, tag = name.rpartition("#")
        out.setdefault(photo, {})[int(tag)] = (rodrigues(pose[:3]), pose[3:])
    return out


def relative_places(by_photo: dict, ref: int) -> dict:
    """{tag j: (K, 4) rows of (x, y, z, theta) of tag j in the reference tag's frame, one row
    per photo that shows both}."""
    places = {}
    for tags_in_photo in by_photo.values():
        if ref not in tags_in_photo:
            continue
        R_i, t_i = tags_in_photo[ref]
        for j, (R_j, t_j) in tags_in_photo.items():
            if j == ref:
                continue
            p = R_i.T @ (t_j - t_i)                            # (3,) tag j's centre
            R_ij = R_i.T @ R_j
            theta = np.degrees(np.arctan2(R_ij[1, 0], R_ij[0, 0]))
            places.setdefault(j, []).append([*p, theta])
    return {j: np.array(rows) for j, rows in places.items()}


def estimate_layout(names: list, poses: np.ndarray, tag_size: float) -> tuple:
    """(layout {id: (x, y, theta_deg)} or None, one line saying what was found or why not).

    names, poses: a calibration's used views and their poses (calibrate.Calibration)."""
    by_photo = poses_by_photo(names, poses)
    seen = {}
    for tags_in_photo in by_photo.values():
        for j in tags_in_photo:
            seen[j] = seen.get(j, 0) + 1
    if not seen:
        return None, "no tag views to find a sheet from"
    ref = min(seen, key=lambda j: (-seen[j], j))
    layout, loose = {ref: (0.0, 0.0, 0.0)}, []
    for j, rows in sorted(relative_places(by_photo, ref).items()):
        if len(rows) < MIN_PHOTOS:
            continue
        med = np.median(rows, axis=0)                          # (4,) x, y, z, theta
        turn = (rows[:, 3] - med[3] + 180.0) % 360.0 - 180.0
        stray = np.linalg.norm(rows[:, :2] - med[:2], axis=1).max()
        if stray > SPREAD * tag_size or abs(med[2]) > SPREAD * tag_size \
                or np.abs(turn).max() > TURN:
            loose.append(j)
            continue
        layout[j] = (float(med[0]), float(med[1]), float(med[3]))
    if loose or len(layout) < 2:
        many = len(loose) > 1
        why = (f"tag{'s' * many} {', '.join(map(str, loose))} {'are' if many else 'is'} not "
               f"where the others put {'them' if many else 'it'}" if loose
               else "no two tags are seen together often enough")
        return None, f"no common sheet: {why}; every tag stays its own target"
    return layout, (f"sheet found: {len(layout)} tags held together (tag {ref} at the "
                    f"origin), in {len(by_photo)} photos")


def calibrate_on_sheet(cal, found: list, tag_size: float, W: int, H: int, fix=()) -> tuple:
    """(calibration, layout or None, lines for the user): `cal` (every tag its own target)
    calibrated again on the sheet its poses find (estimate_layout), when there is one and the
    reprojection RMS stays within what single tags gave (at most twice, or 0.5 px, worse);
    else `cal` itself.  found: tags.find_tags' photos with tags."""
    layout, line = estimate_layout(cal.used, cal.poses, tag_size)
    if layout is None:
        return cal, None, [line]
    views, names = targets.tag_views(found, tag_size, layout)
    try:
        again = calibrate(views, W, H, names=names, fix=fix)
    except DataError as e:
        return cal, None, [line, f"kept every tag its own target: on the sheet, {e}"]
    if again.rms_px > max(2 * cal.rms_px, cal.rms_px + 0.5):
        return cal, None, [line, (f"kept every tag its own target: on the sheet the RMS is "
                                  f"{again.rms_px:.3f} px against {cal.rms_px:.3f} px")]
    return again, layout, [line, (f"calibrated again on the sheet: fx {cal.K[0, 0]:.1f} -> "
                                  f"{again.K[0, 0]:.1f} px")]
