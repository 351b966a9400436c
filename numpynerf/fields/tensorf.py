"""A TensoRF field (Chen et al. 2022): the voxel grid factorised into lines and planes.

A dense grid stores R^3 values per channel; TensoRF stores a few vectors (lines) and matrices
(planes) whose products add up to the grid.  Over the box [-b, b]^3, with vertex-aligned
lattices of R vertices per side (as interp.py), line a of rank r is v^a_r (R,) along axis a,
plane a is M^a_r (R, R) over the two other axes (plane 0 = YZ, 1 = XZ, 2 = XY, indexed
[i_b, i_c] with b < c).  v(x) interpolates a line linearly, M(y, z) a plane bilinearly.

    VM (vector-matrix, TensoRF Eq. 3):   A^a_r(x) = v^a_r(x_a) M^a_r(x_b, x_c),  a = 0, 1, 2
    CP (CANDECOMP/PARAFAC, Eq. 2):       A_r(x)   = v^0_r(x) v^1_r(y) v^2_r(z)   (no planes)

Density and appearance are two such tensors, with ranks R_sigma and R_app:

    sigma(x)  = softplus(sum_{a, r} A^sigma_{a r}(x) + shift)            post-activation
    F(x)      = A^app(x) B            A^app (P, 3 R_app) in VM, (P, R_app) in CP;  B (K, C)
    c(x, d)   = head(F(x), d)         numpynerf.fields.color_heads (SH of degree 1: C = 12)

The shift gives a transparent start (lattice.density_shift): with A ~ 0 (small random lines and
planes, 0.1 N(0, 1) as TensoRF; all zero would be a saddle, every gradient a product with 0),
alpha_init = 1 - exp(-softplus(shift) delta).  The colour head and B start as a PyTorch Linear.

Backward.  With dz = dL/dsigma s(z) (softplus' = sigmoid) and dA = dL/dA:
    density   dA^sigma_{p a r} = dz_p                 (every component adds into z)
    appear.   dB = A^T dF  (K, C),      dA^app = dF B^T  (P, K),      dF from the head
    VM        dL/dv^a(x_p) = dA_{p a} * M^a(x_p),     dL/dM^a(x_p) = dA_{p a} * v^a(x_p)
    CP        dL/dv^a(x_p) = dA_p * prod_{b != a} v^b(x_p)   (the product of the others,
                                                              not A / v^a: v may be 0)
and each point's lookup gradient goes back to the 2 line vertices (weights 1 - f, f) and the
4 plane vertices (bilinear weights) it read: a scatter-add, one np.bincount per channel over
all R (line) or R^2 (plane) rows (interp.sum_rows, as grid2d.py: a batch touches most of
them, so the whole arrays are dense and updated by plain Adam).

L1 (TensoRF Sec. 4.3): R_L1 = l1 (mean |v^sigma| + mean |M^sigma|) over the density lines and
planes, gradient l1 sign(theta) / size, added by `regularize`.

Coarse to fine.  upsample(R') resamples lines linearly and planes bilinearly
(lattice.resample along their own axes); when lattice.nested(R, R'), every product of a
linear and a bilinear interpolant is the same function on the finer lattice, so the field
is unchanged (tests/fields/test_tensorf.py).

Free pruning.  On one voxel of the lattice every product v^a M^a (and v^0 v^1 v^2) is
trilinear, and so is their sum: its max over the voxel is at one of its 8 corners.  The
density at the (n + 1)^3 corners of an n^3 occupancy grid is a few matrix products (the
lines and planes read at the corners' coordinates, then sum_r v_r[i] M_r[j, k]); the max over
each cell's corners is the exact max of sigma over the cell when the cells nest in the
lattice ((R - 1) divides n, e.g. 33, 65, 129 vertices and 128 cells), an estimate otherwise.
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.base import Field
from numpynerf.fields.color_heads import make_head
from numpynerf.fields.interp import bilinear_corners, gather, linear_corners, sum_rows
from numpynerf.fields.lattice import check_box, density_shift, resample
from numpynerf.nn.layers import sigmoid

PLANE_AXES = ((1, 2), (0, 2), (0, 1))        # plane a spans the two axes other than a


def lattice_corners(pts: np.ndarray, R: int, box: float):
    """Each point's 2 line vertices per axis and 4 plane vertices per plane, with weights.

    Points are clamped onto the box, as interp.trilinear_corners does.
    Args:
        pts: (P, 3) points in [-box, box]^3.   R: vertices per side (>= 2).
    Returns:
        lines: 3 pairs (idx (2, P) int64 in [0, R), w (2, P)): vertices i0, i0 + 1 along
            axis a, weights 1 - f, f.
        planes: 3 pairs (idx (4, P) rows i_b R + i_c of plane a's (R^2, rank) view, w (4, P)).
    """
    dtype = pts.dtype if pts.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    t = (pts.astype(dtype, copy=False) + dtype.type(box)) * dtype.type(0.5 / box)  # (P, 3)
    np.clip(t, 0, 1, out=t)                                          # in [0, 1]
    lines = [linear_corners(t[:, a], R) for a in range(3)]
    planes = [bilinear_corners(t[:, [c, b]], R) for b, c in PLANE_AXES]   # row i_b R + i_c
    return lines, planes


def read_lines(lines: np.ndarray, corners) -> list:
    """v^a(x_p) for a = 0, 1, 2: lines (3, R, rank) -> 3 arrays (P, rank)."""
    return [gather(lines[a], idx, w) for a, (idx, w) in enumerate(corners)]


def read_planes(planes: np.ndarray, corners) -> list:
    """M^a(x_p): planes (3, R, R, rank) -> 3 arrays (P, rank)."""
    R = planes.shape[1]
    return [gather(planes[a].reshape(R * R, -1), idx, w) for a, (idx, w) in enumerate(corners)]


def scatter_into(grad: np.ndarray, dvals: list, corners) -> None:
    """grad[a] += the scatter-add of dvals[a] (P, rank) through corners[a]; grad (3, n.., rank)."""
    for a, (idx, w) in enumerate(corners):
        rows = grad[a].reshape(-1, grad.shape[-1])                   # (R or R^2, rank) view
        rows += sum_rows(dvals[a], idx.ravel(), w, len(rows))


def vm_components(lines, planes, corners):
    """VM: A (P, 3 rank) = [v^0 M^0 | v^1 M^1 | v^2 M^2], cache (v, M) for vm_backward."""
    v, M = read_lines(lines, corners[0]), read_planes(planes, corners[1])
    return np.concatenate([v[a] * M[a] for a in range(3)], axis=1), (v, M)


def vm_backward(dA, cache, corners, dlines, dplanes) -> None:
    """dA (P, 3 rank) or (P, 1) (the same for every component) -> dlines, dplanes (added)."""
    v, M = cache
    parts = [dA] * 3 if dA.shape[1] == 1 else np.split(dA, 3, axis=1)
    scatter_into(dlines, [parts[a] * M[a] for a in range(3)], corners[0])
    scatter_into(dplanes, [parts[a] * v[a] for a in range(3)], corners[1])


def cp_components(lines, corners):
    """CP: A (P, rank) = v^0 v^1 v^2, cache v for cp_backward."""
    v = read_lines(lines, corners[0])
    return v[0] * v[1] * v[2], (v,)


def cp_backward(dA, cache, corners, dlines) -> None:
    """dA (P, rank) or (P, 1) -> dlines (added): dv^a = dA prod_{b != a} v^b."""
    (v,) = cache
    scatter_into(dlines, [dA * v[1] * v[2], dA * v[0] * v[2], dA * v[0] * v[1]], corners[0])


def basis_forward(A, B):
    """F = A B: the appearance components A (P, K) through the basis matrix B (K, C)."""
    return A @ B, (A, B)                                             # F (P, C)


def basis_backward(dF, cache):
    """dA = dF B^T (P, K),  dB = A^T dF (K, C)."""
    A, B = cache
    return dF @ B.T, A.T @ dF


class TensoRFField(Field):
    """TensoRF over [-box, box]^3: density and appearance as VM (or CP) tensors, a basis, a head.

    Args:
        resolution: R vertices per side of every line and plane (spacing h = 2 box / (R - 1)).
        box: half-size of the scene box.
        mode: 'vm' (lines and planes) or 'cp' (lines only).
        density_rank, appearance_rank: R_sigma, R_app components per axis.
        color: 'sh' (options: degree, default 1) or 'mlp' (features C; hidden, L_d).
        features: C, the basis' output width, for the 'mlp' head (SH fixes C = 3 (deg + 1)^2).
        alpha_init: opacity of a delta-long sample at the start (sets the shift).
        delta: sample length of alpha_init (default: h of the initial lattice).
        l1: weight of the L1 norm of the density lines and planes (regularize).
        init_scale: lines and planes start as init_scale N(0, 1) (TensoRF: 0.1).
    Parameters: 'density.lines' (3, R, R_sigma), 'density.planes' (3, R, R, R_sigma),
    'appearance.lines' (3, R, R_app), 'appearance.planes' (3, R, R, R_app) (no planes in CP),
    'basis' (K, C) with K = 3 R_app (VM) or R_app (CP), and the head's as 'head.<name>'.
    """

    concurrent = True   # forward writes only its fresh outputs: chunks render in parallel

    def __init__(self, resolution=33, box=1.5, mode="vm", density_rank=16, appearance_rank=48,
                 color="sh", features=27, alpha_init=1e-4, delta=None, l1=0.0, init_scale=0.1,
                 seed=0, dtype=np.float32, **head_options):
        if mode not in ("vm", "cp"):
            raise ValueError(f"tensorf mode must be 'vm' or 'cp', got {mode!r}")
        if color == "mlp":
            head_options.update(features=features, seed=seed, dtype=dtype)
        elif color == "sh":
            head_options.setdefault("degree", 1)
        self.head = make_head(color, **head_options)
        self.mode, self.box, self.dtype, self.l1 = mode, float(box), dtype, float(l1)
        self.R = int(resolution)
        h = 2 * self.box / (self.R - 1)
        self.shift = density_shift(alpha_init, h if delta is None else delta)
        rng = np.random.default_rng(seed)
        self.params = {}
        for name, rank in (("density", density_rank), ("appearance", appearance_rank)):
            for key in self._keys(name):
                shape = (3,) + (self.R,) * (1 if key.endswith("lines") else 2) + (rank,)
                self.params[key] = (init_scale * rng.standard_normal(shape)).astype(dtype)
        K = appearance_rank * (3 if mode == "vm" else 1)
        bound = 1 / np.sqrt(K)                                       # PyTorch Linear init
        self.params["basis"] = rng.uniform(-bound, bound, (K, self.head.channels)).astype(dtype)
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}
        self.params.update({f"head.{k}": v for k, v in self.head.params.items()})
        self.grads.update({f"head.{k}": v for k, v in self.head.grads.items()})

    def _keys(self, name: str) -> tuple:
        """The line (and plane) parameters of 'density' or 'appearance'."""
        return (f"{name}.lines", f"{name}.planes") if self.mode == "vm" else (f"{name}.lines",)

    @property
    def grid_keys(self) -> tuple:
        """Every line and plane parameter (resampled by upsample)."""
        return self._keys("density") + self._keys("appearance")

    # ------------------------------------------------------------ the field interface
    def _components(self, name: str, corners):
        """A (P, K) of 'density' or 'appearance' and its cache (vm_ / cp_components)."""
        lines = self.params[f"{name}.lines"]
        if self.mode == "vm":
            return vm_components(lines, self.params[f"{name}.planes"], corners)
        return cp_components(lines, corners)

    def _components_backward(self, name: str, dA, cache, corners) -> None:
        """dA (P, K) or (P, 1) -> the lines' (and planes') gradients of 'name' (added)."""
        dlines = self.grads[f"{name}.lines"]
        if self.mode == "vm":
            vm_backward(dA, cache, corners, dlines, self.grads[f"{name}.planes"])
        else:
            cp_backward(dA, cache, corners, dlines)

    def _raw_density(self, corners):
        """z = sum_k A^sigma_k + shift (P,), and A's cache."""
        A, cache = self._components("density", corners)
        return A.sum(axis=1) + np.asarray(self.shift, A.dtype), cache

    def forward(self, pts, dirs):
        """pts, dirs (P, 3) -> sigma (P,), rgb (P, 3), cache."""
        corners = lattice_corners(pts, self.R, self.box)
        z, sigma_cache = self._raw_density(corners)
        sigma = np.logaddexp(0, z)                                   # softplus, (P,)
        A, app_cache = self._components("appearance", corners)       # (P, K)
        F, basis_cache = basis_forward(A, self.params["basis"])      # (P, C)
        rgb, head_cache = self.head.forward(F, dirs)
        return sigma, rgb, (corners, z, sigma_cache, basis_cache, app_cache, head_cache)

    def density(self, pts):
        """sigma only: (P, 3) -> (P,)."""
        return np.logaddexp(0, self._raw_density(lattice_corners(pts, self.R, self.box))[0])

    def backward(self, dsigma, drgb, cache):
        """Add dL/d(lines, planes, basis, head) into grads (module docstring)."""
        corners, z, sigma_cache, basis_cache, app_cache, head_cache = cache
        dF = self.head.backward(drgb, head_cache)                    # (P, C)
        dA, dB = basis_backward(dF, basis_cache)                     # (P, K), (K, C)
        self.grads["basis"] += dB
        self._components_backward("appearance", dA, app_cache, corners)
        dz = (dsigma * sigmoid(z)).astype(z.dtype)[:, None]          # (P, 1), softplus' = s
        self._components_backward("density", dz, sigma_cache, corners)

    # ------------------------------------------------------------ hooks
    def regularize(self, weight: float = 1.0) -> float:
        """Add the gradient of weight * l1 (mean |v^sigma| + mean |M^sigma|) into grads; return
        it.  d mean|theta| / d theta = sign(theta) / size."""
        if not self.l1:
            return 0.0
        total = 0.0
        for key in self._keys("density"):
            p = self.params[key]
            coef = weight * self.l1 / p.size
            self.grads[key] += (coef * np.sign(p)).astype(p.dtype)
            total += coef * float(np.abs(p).sum(dtype=np.float64))
        return total

    def upsample(self, new_R: int) -> None:
        """Lines resampled linearly, planes bilinearly, to new_R vertices (coarse to fine); the
        same field when interp.nested(R, new_R).  Gradients start at zero; the optimiser's
        state of these arrays no longer fits (Adam.reset)."""
        for key in self.grid_keys:
            axes = (1,) if key.endswith("lines") else (1, 2)
            self.params[key] = resample(self.params[key], int(new_R), axes).astype(self.dtype)
            self.grads[key] = np.zeros_like(self.params[key])
        self.R = int(new_R)

    def match_saved(self, params: dict, extra: dict | None = None) -> bool:
        """Upsample to the saved lines' R (a checkpoint of a run that went coarse to fine)."""
        saved = params.get("density.lines")
        if saved is None or saved.shape[1] == self.R:
            return False
        self.upsample(saved.shape[1])
        return True

    # ------------------------------------------------------------ free pruning
    def lattice_density(self, n: int, rows: slice = slice(None), lattice=None) -> np.ndarray:
        """z - shift = sum_k A^sigma_k at the n^3 vertices of an n-per-side lattice on the box
        (those of the x-rows `rows`: a slab).

        VM: sum_a sum_r v^a_r[i_a] M^a_r[i_b, i_c], each term one (n, rank) x (rank, n^2)
        matrix product; CP: sum_r v^0_r[i] v^1_r[j] v^2_r[k].  lattice: the lines and planes
        resampled to n (resampled_density; computed here when None).  Returns (m, n, n)
        [i, j, k], m the rows of the slab.
        """
        v, M = self.resampled_density(n) if lattice is None else lattice
        i0, i1, _ = rows.indices(n)
        if self.mode == "cp":
            return ((v[0][i0:i1][:, None] * v[1][None]).reshape(-1, v.shape[-1]) @ v[2].T
                    ).reshape(-1, n, n)
        M = M.reshape(3, n * n, -1)
        ik = slice(i0 * n, i1 * n)                                   # the slab's (i, .) rows
        z = (v[0][i0:i1] @ M[0].T).reshape(-1, n, n)                 # [i, (j, k)]
        z += (M[1][ik] @ v[1].T).reshape(-1, n, n).transpose(0, 2, 1)   # [(i, k), j] -> [i, j, k]
        z += (M[2][ik] @ v[2].T).reshape(-1, n, n)                   # [(i, j), k]
        return z

    def resampled_density(self, n: int):
        """The density lines (3, n, rank) and planes (3, n, n, rank; None in CP) at n vertices
        per side."""
        v = resample(self.params["density.lines"], n, (1,))
        if self.mode == "cp":
            return v, None
        return v, resample(self.params["density.planes"], n, (1, 2))

    def cell_density(self, n_cells: int, map=map, slabs: int = 1) -> np.ndarray:
        """sigma's max over each cell's 8 corners, (n_cells,)*3: the max of sigma over the cell
        when the cells nest in the lattice (module docstring; softplus is increasing).
        Computed in `slabs` slabs of x-rows, through `map` (a thread pool's: each slab reads
        its rows of the lattice and one more)."""
        lattice = self.resampled_density(n_cells + 1)
        out = np.empty((n_cells,) * 3, lattice[0].dtype)
        cuts = [n_cells * s // slabs for s in range(slabs + 1)]

        def slab(s):
            a, b = cuts[s], cuts[s + 1]
            z = self.lattice_density(n_cells + 1, slice(a, b + 1), lattice)
            for axis in range(3):
                lo = [slice(None)] * 3
                hi = [slice(None)] * 3
                lo[axis], hi[axis] = slice(0, -1), slice(1, None)
                z = np.maximum(z[tuple(lo)], z[tuple(hi)])
            out[a:b] = np.logaddexp(0, z + np.asarray(self.shift, z.dtype))
        list(map(slab, range(slabs)))
        return out

    def update_occupancy(self, grid, rng=None, fraction: float = 1.0, map=map,
                         slabs: int = 1) -> None:
        """fields.Field's hook: free pruning, every cell from cell_density at once (no point
        queried, no RNG drawn), in `slabs` slabs through `map`.  The grid must cover this
        field's box."""
        check_box(grid, self.box)
        grid.fill(self.cell_density(grid.R, map, slabs))
