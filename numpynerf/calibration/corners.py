"""Tag corners to a fraction of a pixel: where a tag's edges cross, not where its corner looks.

OpenCV's CORNER_REFINE_SUBPIX (cv2.cornerSubPix) puts a corner where the image gradient is
orthogonal to the lines from it, which at the convex corner of a dark square pulls it inwards:
measured on rendered tags 0.17-0.21 px (sharp), 0.29 px (blur sigma 1), 0.52 px on a
3024 x 4032 photo.  A corner is better found from the tag's four edges, which are long and
straight (or, through a lens, gently curved): measure each edge across at many points along
it, fit a parabola to the offsets, and cross neighbouring edges.  On the same renders:
0.03 px mean, 0.1 px at worst; 0.04 px with noise (tags.py's tests).
"""
from __future__ import annotations

import numpy as np

EDGE_POINTS = np.linspace(0.15, 0.85, 15)   # refine_corners: where along a side (0 at its
                                            # first corner, 1 at its second) the edge is read
PROFILE_STEP = 0.25                       # px between the samples of an edge's profile
PROFILE_MAX = 6.0                         # px, the most an edge's profile reaches either side
MIN_CONTRAST = 20.0                       # grey levels between paper and ink, at least


def _bilinear(gray: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """gray (H, W) sampled at numpynerf pixels xy (..., 2) (centres at +0.5), clamped."""
    H, W = gray.shape
    x = np.clip(xy[..., 0] - 0.5, 0.0, W - 1.000001)       # index coordinates
    y = np.clip(xy[..., 1] - 0.5, 0.0, H - 1.000001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    top = (1 - fx) * gray[y0, x0] + fx * gray[y0, x0 + 1]
    bottom = (1 - fx) * gray[y0 + 1, x0] + fx * gray[y0 + 1, x0 + 1]
    return (1 - fy) * top + fy * bottom


def _edge_offsets(gray, corners, cells):
    """Steps 1-2 of `refine_corners`: the edge's offset e (M, 4, J) along the outward normal
    n (M, 4, 2) at the points a = start + f length d of each side (f = EDGE_POINTS), and
    whether each had contrast, good (M, 4, J)."""
    start, end = corners, np.roll(corners, -1, axis=1)            # side k: corner k -> k+1
    length = np.linalg.norm(end - start, axis=2)                   # (M, 4)
    d = (end - start) / length[..., None]
    area = np.sum(start[..., 0] * end[..., 1] - end[..., 0] * start[..., 1], axis=1)
    n = np.sign(area)[:, None, None] * np.stack([d[..., 1], -d[..., 0]], axis=2)  # outward
    bit = np.minimum(np.roll(length, 1, axis=1), np.roll(length, -1, axis=1)) / cells
    h = np.clip(0.5 * bit, 1.5, PROFILE_MAX)                       # (M, 4)
    S = int(np.ceil(2 * h.max() / PROFILE_STEP)) + 1
    x = np.linspace(-1.0, 1.0, S) * h[..., None]                   # (M, 4, S)
    a = start[:, :, None] + EDGE_POINTS[:, None] * (end - start)[:, :, None]  # (M, 4, J, 2)
    pts = a[:, :, :, None] + x[:, :, None, :, None] * n[:, :, None, None]    # (M,4,J,S,2)
    p = _bilinear(gray, pts)                                       # (M, 4, J, S)
    ends = max(2, S // 7)
    ink, paper = p[..., :ends].mean(axis=-1), p[..., -ends:].mean(axis=-1)   # B, W (M,4,J)
    dx = 2 * h[..., None] / (S - 1)
    integral = dx * (p.sum(axis=-1) - 0.5 * (p[..., 0] + p[..., -1]))       # trapezoid
    contrast = paper - ink
    e = (h[..., None] * (paper + ink) - integral) / np.where(contrast > 0, contrast, 1.0)
    good = (contrast > MIN_CONTRAST) & (np.abs(e) < 0.8 * h[..., None])   # edge well inside
    return e, good, n


def _fit_edges(e, good):
    """Step 3: the parabola r(f) = c0 + c1 f + c2 f^2 through each side's offsets e (M, 4, J)
    by least squares over its good points: c (M, 4, 3), and whether 5 or more were good."""
    A = np.stack([np.ones_like(EDGE_POINTS), EDGE_POINTS, EDGE_POINTS ** 2], axis=1)  # (J, 3)
    w = good.astype(np.float64)
    AtA = np.einsum("mkj,ja,jb->mkab", w, A, A) + 1e-9 * np.eye(3)   # (M, 4, 3, 3)
    Atb = np.einsum("mkj,ja,mkj->mka", w, A, e)                      # (M, 4, 3)
    return np.linalg.solve(AtA, Atb[..., None])[..., 0], good.sum(axis=-1) >= 5


def _on_edge(corners, n, c, f, shift):
    """Point P (M, 4, 2) and tangent dP/df (M, 4, 2) of side k - shift's fitted edge at f:
    P = start + f (end - start) + r(f) n,  dP/df = (end - start) + r'(f) n."""
    start = np.roll(corners, shift, axis=1)
    side = np.roll(np.roll(corners, -1, axis=1) - corners, shift, axis=1)    # end - start
    n, c = np.roll(n, shift, axis=1), np.roll(c, shift, axis=1)
    r = c[..., 0] + f * (c[..., 1] + f * c[..., 2])
    slope = c[..., 1] + 2.0 * f * c[..., 2]
    return start + f[..., None] * side + r[..., None] * n, side + slope[..., None] * n


def refine_corners(gray: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """Corners (M, 4, 2) in numpynerf pixels moved to where the tags' edges cross.

    cornerSubPix sees a tag's corner as a convex corner: blur rounds its tip, and the
    gradients there pull the answer inwards (on our renders by 0.17-0.21 px when sharp,
    0.29 px at a blur of sigma = 1 px, 0.5 px on a 3024 x 4032 photo).  Along a side, away from its
    ends, an edge has no such bias.  So for each side k (corner k to k+1) of a tag of
    `cells` bits across (black border included):
      1. at the points a_j = start + f_j (end - start), f_j of EDGE_POINTS, the profile p(x)
         of the image along the outward normal n, x in [-h, h]: h half a bit (the black
         border in, the paper out: a tag needs half a bit of paper around it), at most
         PROFILE_MAX px (longer profiles only add noise);
      2. the edge's offset e_j by the area rule, for p = B (x < e) and W (x > e):
             integral p dx = B (e + h) + W (h - e)  ->  e = (h (W + B) - integral p) / (W - B)
         which holds for any blur of a straight edge, symmetric or not; B and W are read at
         the profile's ends, and a profile with W - B < MIN_CONTRAST grey levels is not used;
      3. a parabola r(f) through the offsets, not a line: a lens bends the edges (on a
         3024 x 4032 render, 0.03 px mean error against 0.09 px with lines).
    Corner k is where the edges of sides k-1 (near f = 1) and k (near f = 0) cross: Newton
    on P_{k-1}(f') = P_k(f), each step crossing the two tangents (Cramer's rule).  The
    points stay 0.15 of a side (about a bit) off the corners, where the other edge's blur
    begins.  A tag with a side of fewer than 5 good points keeps its corners.
    """
    gray = np.asarray(gray, dtype=np.float64)
    for _ in range(3):                 # again from better corners: profiles across the edge
        e, good, n = _edge_offsets(gray, corners, cells)
        c, ok = _fit_edges(e, good)
        f_prev, f_here = np.ones(corners.shape[:2]), np.zeros(corners.shape[:2])   # (M, 4)
        for _ in range(3):
            P1, T1 = _on_edge(corners, n, c, f_prev, 1)          # side k-1, near its end
            P2, T2 = _on_edge(corners, n, c, f_here, 0)          # side k, near its start
            det = T1[..., 1] * T2[..., 0] - T1[..., 0] * T2[..., 1]   # det [T1, -T2]
            diff = P2 - P1                                     # P1 + s T1 = P2 + r T2
            det = np.where(np.abs(det) > 1e-9, det, np.inf)
            f_prev = f_prev + (diff[..., 1] * T2[..., 0] - diff[..., 0] * T2[..., 1]) / det
            f_here = f_here + (diff[..., 1] * T1[..., 0] - diff[..., 0] * T1[..., 1]) / det
        crossed = _on_edge(corners, n, c, f_prev, 1)[0]
        usable = ok.all(axis=1) & (np.abs(crossed - corners) < 3.0).all(axis=(1, 2))
        corners = np.where(usable[:, None, None], crossed, corners)
    return corners
