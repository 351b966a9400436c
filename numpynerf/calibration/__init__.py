"""Part 0 of the course: your own object, from phone photos of ArUco tags to a NeRF data set.

    tags.py        find the tags in a photo (OpenCV's ArUco detector, the optional extra
                   `[capture]`), honour its EXIF orientation, read its EXIF focal length
    homography.py  the plane-to-image homography of a tag by normalised DLT
    zhang.py       Zhang's closed-form intrinsics and each view's pose from homographies
    projection.py  the camera model (K, distortion k1 k2 p1 p2 k3, pose) and its Jacobians
    lm.py          Levenberg-Marquardt on the reprojection error (Schur complement)
    corners.py     tag corners where the tags' edges cross, to a fraction of a pixel
    targets.py     the views a calibration is given: a view per tag, or per photo of a sheet
    calibrate.py   the whole calibration: corners -> camera (K, distortion, RMS, views)
    sheet.py       the sheet's layout read off the tags' poses, and the camera again with it
    pnp.py         a photo's pose from one tag of known size (homography, then LM)
    undistort.py   photos resampled to the ideal pinhole, cropped and resized, K with them
    scan.py        a scan of an object beside a tag -> the course's npz
    synthetic.py   photos of tags and an object rendered with a known camera (the tests')

Conventions shared by every module:
    pixels   continuous coordinates with pixel (u, v)'s centre at (u + 0.5, v + 0.5), as in
             render/cameras.py.  OpenCV puts the centre at (u, v): its corners are +0.5 here,
             its principal point too.
    tags     a tag of side s lies in its own plane z = 0 with x to its right, y to its top
             and z out of the sheet; its corners, in the order the detector gives them
             (top-left, top-right, bottom-right, bottom-left), are
             (-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0).
    cameras  OpenCV: +x right, +y down, +z forward; a pose is world-to-camera (R, t),
             x_c = R X + t, with R from a rotation vector (Rodrigues); the camera-to-world
             c2w = [[R^T, -R^T t], [0, 1]] is what numpynerf trains on.
    lens     K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], distortion (k1, k2, p1, p2, k3),
             OpenCV's order and model (render/cameras.distort).
"""
