"""Empty-space skipping: an occupancy grid decides which samples reach the MLP.

The scene box [lo, hi]^3 is cut into R^3 cells.  Each cell keeps a running estimate of the
density inside it,
    sigma_cell <- max(decay * sigma_cell, sigma(x_jitter))         (as in Instant-NGP)
refreshed every few steps by querying the density branch at one jittered point in each of a
random subset of cells.  A cell is *occupied* when a sample of length delta there would be
visibly opaque:
    alpha = 1 - exp(-sigma_cell * delta) > threshold,
or, with `adaptive` (the default, as Instant-NGP), when sigma_cell exceeds
    min(sigma_threshold, mean_cells sigma_cell),   sigma_threshold = -log(1 - threshold) / delta:
early in training, when every density is still small, the cells above the mean stay occupied
instead of the whole grid going empty (which would stop all gradients: nothing reaches the MLP).
Samples in empty cells, or outside the box, are dropped before the MLP and given sigma = 0.
Volume rendering of the remaining samples is then exact: a dropped sample contributes
w_i = T_i (1 - exp(0)) = 0 and leaves T unchanged.

The box may be any axis-aligned box, lo, hi (3,) with (Rx, Ry, Rz) cells (a box fitted to the
scene, numpynerf.train.boxfit); `occupied_box` gives the box of the occupied cells.
"""
from __future__ import annotations

import numpy as np

from numpynerf.render.cell_distance import GROUP, cell_distance, grouped_lookup, lookup_cells


def _bound(b):
    """A box corner: a float where every axis agrees (a cube), else a (3,) float64 array."""
    b = np.broadcast_to(np.asarray(b, np.float64), (3,))
    return float(b[0]) if np.all(b == b[0]) else np.array(b)


def occupied_box(occupied: np.ndarray, lo, hi):
    """The smallest box of whole cells holding every occupied cell, or None when none is.

    Cell j along axis a spans [lo_a + j c_a, lo_a + (j + 1) c_a], c_a = (hi_a - lo_a) / n_a.
    Args:
        occupied: (n_x, n_y, n_z) bool.   lo, hi: scalars or (3,), the cells' box.
    Returns:
        (box_lo, box_hi): (3,) float64 each, or None.
    """
    if not occupied.any():
        return None
    lo, hi = (np.broadcast_to(np.asarray(b, np.float64), (3,)) for b in (lo, hi))
    cell = (hi - lo) / np.array(occupied.shape)                     # (3,)
    first, last = np.empty(3, np.int64), np.empty(3, np.int64)
    for a in range(3):
        along = np.flatnonzero(occupied.any(axis=tuple(b for b in range(3) if b != a)))
        first[a], last[a] = along[0], along[-1]
    return lo + first * cell, lo + (last + 1) * cell


QUERY_ROWS = 1024      # rays per block of OccupancyGrid.query_rays
GROUPED_AFTER = 16_000_000   # samples asked of the same cells before the grouped test: the
                             # distances cost about what it saves on ~12M (lego, AMD EPYC)


def _padded_lookup(padded, rays_o, rays_d, t, lo, cell) -> np.ndarray:
    """padded[i + 1] at the cells i = floor((o + t d - lo) / cell) (clipped to [-1, R] per
    axis) of the depths t (n, S): query_rays for one block of rays (cell_distance.lookup_cells,
    o_a and d_a (n, 1)).  Returns (n, S) bool."""
    return lookup_cells(padded, rays_o.T[:, :, None], rays_d.T[:, :, None], t, lo, cell)


class OccupancyGrid:
    """A boolean grid of R^3 cells over [lo, hi]^3 with a running density estimate per cell.

    Args:
        resolution: R cells per side, or (Rx, Ry, Rz).
        lo, hi: the box: scalars (a cube) or (3,) per axis.
        delta: sample length used for the opacity test (e.g. the training sample spacing).
        threshold: a cell is occupied when 1 - exp(-sigma_cell * delta) > threshold.
        decay: per-update decay of the running estimate.
        adaptive: lower the threshold to the mean cell density when that is smaller.
    `shape` is always (Rx, Ry, Rz); `R` is the int R for a cube of cells, else that shape.
    """

    def __init__(self, resolution=64, lo=-1.5, hi=1.5, delta=0.05, threshold=0.01, decay=0.95,
                 adaptive=True):
        self.shape = tuple(int(r) for r in np.broadcast_to(np.asarray(resolution), (3,)))
        self.R = self.shape[0] if len(set(self.shape)) == 1 else self.shape
        self.lo, self.hi = _bound(lo), _bound(hi)
        self.delta, self.threshold, self.decay = float(delta), float(threshold), float(decay)
        self.adaptive = bool(adaptive)
        self.density = np.zeros(self.shape, np.float32)                 # (Rx, Ry, Rz)
        self.occupied = np.ones(self.shape, bool)                       # all occupied until updated
        self.updates = 0

    @property
    def occupied(self) -> np.ndarray:
        """(Rx, Ry, Rz) bool, the occupied cells.  Read-only: a new array is assigned to
        change them (a copy of it is kept), so that query_rays may keep its padded copy
        until then."""
        return self._occupied

    @occupied.setter
    def occupied(self, cells) -> None:
        cells = np.array(cells, bool)                        # its own copy, shape checked
        if cells.shape != self.shape:
            raise ValueError(f"occupied: shape {cells.shape}, the grid's is {self.shape}")
        cells.flags.writeable = False
        self._occupied, self._padded, self._distance, self._queried = cells, None, None, 0

    @property
    def cell_size(self):
        """(hi - lo) / R: a float for a cube, else (3,)."""
        return (self.hi - self.lo) / (self.R if isinstance(self.R, int) else np.array(self.R))

    @property
    def box(self):
        """The box for rays.clip_to_box: b for [-b, b]^3, else the pair (lo (3,), hi (3,))."""
        if isinstance(self.lo, float) and isinstance(self.hi, float) and self.lo == -self.hi:
            return self.hi
        return tuple(np.broadcast_to(b, (3,)).astype(np.float32) for b in (self.lo, self.hi))

    def cell_index(self, pts):
        """Flat cell index of each point, and whether it is inside the box.  pts (P, 3)."""
        lo, cell = self.lo, self.cell_size
        if not isinstance(cell, float):                      # per-axis, in pts' dtype as query_rays
            lo, cell = (np.broadcast_to(b, (3,)).astype(pts.dtype) for b in (lo, cell))
        ijk = np.floor((pts - lo) / cell).astype(np.int64)                 # (P, 3)
        n = np.array(self.shape)
        inside = np.all((ijk >= 0) & (ijk < n), axis=1)
        np.clip(ijk, 0, n - 1, out=ijk)
        return (ijk[:, 0] * n[1] + ijk[:, 1]) * n[2] + ijk[:, 2], inside

    def query(self, pts) -> np.ndarray:
        """True for points inside the box and in an occupied cell.  pts (P, 3) -> (P,) bool."""
        idx, inside = self.cell_index(pts)
        return inside & self.occupied.ravel()[idx]

    def query_rays(self, rays_o, rays_d, t, ascending: bool = False) -> np.ndarray:
        """query(o + t d) for the depths t (n, S) of n rays, one axis at a time: the (n, S, 3)
        points are never formed (the same arithmetic per coordinate, so the same answer).

        Outside the box without an inside test: the cells are looked up in the grid padded
        with one layer of empty cells, (Rx + 2, Ry + 2, Rz + 2), and each cell index i is
        clipped to [-1, R] -- a point outside the box lands in the padding, which is empty.
        The rays go QUERY_ROWS at a time, so that the (rows, S) temporaries stay small.  On
        the 4096 x 192 chunks of a 400 px lego view (AMD EPYC, CPU time per chunk): 5.7 ms
        with an inside test per axis, 4.9 ms padded, 4.6 ms padded in blocks of 1024 rays.
        When S is a multiple of GROUP (and at least 4 GROUP), and once the same cells have
        answered GROUPED_AFTER samples (a render: a 400 px view asks 30M; training refreshes
        its cells after a few million), the samples are first tested GROUP at a time against
        each cell's distance to the nearest occupied one (render/cell_distance.py): only the
        groups that may reach one are looked up sample by sample, the same answer to the bit;
        GROUP x QUERY_ROWS rays at a time, whose temporaries are (rows, S / GROUP).
        rays_o, rays_d: (n, 3).  ascending: t is sorted along each ray (a group's depths are
        then read off its ends).  Returns (n, S) bool.
        """
        if self._padded is None:                                        # empty cells around,
            self._padded = np.pad(self.occupied, 1)                     # once per `occupied`
        padded = self._padded
        lo, cell = ([float(v) for v in np.broadcast_to(b, (3,))]        # Python floats: the
                    for b in (self.lo, self.cell_size))                 # arithmetic stays float32
        self._queried += t.size                       # (threads may lose a count: harmless)
        grouped = (t.shape[1] % GROUP == 0 and t.shape[1] >= 4 * GROUP
                   and (self._distance is not None or self._queried > GROUPED_AFTER))
        distance = self._distance
        if grouped and distance is None:                                # once per `occupied`
            distance = self._distance = cell_distance(padded)   # (threads: maybe twice, alike)
        out = np.empty(t.shape, bool)
        block = QUERY_ROWS * (GROUP if grouped else 1)                  # grouped: S / GROUP wide
        for r in range(0, len(t), block):
            rows = slice(r, r + block)
            args = (rays_o[rows], rays_d[rows], t[rows])
            out[rows] = (grouped_lookup(padded, distance, *args, lo, cell, ascending)
                         if grouped else _padded_lookup(padded, *args, lo, cell))
        return out

    def cell_centres_jittered(self, cells, rng):
        """One uniform random point inside each given flat cell index.  Returns (C, 3)."""
        ijk = np.stack(np.unravel_index(cells, self.shape), axis=1)      # (C, 3)
        u = rng.random((len(cells), 3))
        return (self.lo + (ijk + u) * self.cell_size).astype(np.float32)

    def update(self, density_fn, rng, fraction: float = 0.25, chunk: int = 65536):
        """Refresh the estimate in a random `fraction` of the cells (all cells on the first call).

        density_fn: pts (P, 3) float32 -> sigma (P,), e.g. NeRFMLP.density.
        """
        n_cells = self.density.size
        if self.updates == 0 or fraction >= 1:
            cells = np.arange(n_cells)
        else:
            cells = rng.choice(n_cells, size=max(1, int(fraction * n_cells)), replace=False)
        pts = self.cell_centres_jittered(cells, rng)
        sigma = np.concatenate([density_fn(pts[i:i + chunk]) for i in range(0, len(pts), chunk)])
        flat = self.density.ravel()                                     # view
        flat *= self.decay                                              # every cell decays
        flat[cells] = np.maximum(flat[cells], sigma)
        self._mark_occupied()

    def fill(self, density: np.ndarray) -> None:
        """Refresh every cell at once from a density per cell (Rx, Ry, Rz), e.g. a grid field's
        upper bound of sigma in each cell (free pruning: no point queried, no RNG drawn).
        The cells are then marked as update does; one call is one refresh (updates + 1)."""
        self.density[...] = density
        self._mark_occupied()

    def _mark_occupied(self) -> None:
        """occupied = density > the threshold density (adaptive: at most the mean); updates + 1."""
        sigma_threshold = -np.log1p(-self.threshold) / self.delta       # alpha > threshold
        if self.adaptive:
            sigma_threshold = min(sigma_threshold, float(self.density.mean(dtype=np.float64)))
        self.occupied = self.density > sigma_threshold
        self.updates += 1

    @property
    def occupied_fraction(self) -> float:
        return float(self.occupied.mean())

    def within(self, k: int) -> np.ndarray:
        """The cells within k cells (Chebyshev distance) of an occupied one: (Rx, Ry, Rz)
        bool (cell_distance; the baked colour's cells, fields/baked.py)."""
        return cell_distance(self.occupied, k + 1) <= k

    def occupied_box(self):
        """occupied_box of this grid's occupied cells: (lo (3,), hi (3,)), or None."""
        return occupied_box(self.occupied, self.lo, self.hi)

    def state(self, compact: bool = False) -> dict:
        """Arrays for a checkpoint ('occupancy/box' only for a box that is not a cube).
        compact: the occupied cells alone, one bit each (np.packbits; a field saved for
        rendering: 128^3 cells take 262 kB instead of 10.5 MB with the float32 densities,
        which only training's running max needs -- a grid read back from it starts them at 0)."""
        lo0, hi0 = (float(np.ravel(b)[0]) for b in (self.lo, self.hi))
        cells = ({"occupancy/occupied_bits": np.packbits(self.occupied.ravel())} if compact
                 else {"occupancy/density": self.density, "occupancy/occupied": self.occupied})
        state = {**cells, "occupancy/updates": np.array(self.updates),
                 "occupancy/settings": np.array([self.shape[0], lo0, hi0, self.delta,
                                                 self.threshold, self.decay, self.adaptive])}
        if not isinstance(self.R, int) or not isinstance(self.lo, float) \
                or not isinstance(self.hi, float):
            state["occupancy/box"] = np.concatenate([self.shape, np.broadcast_to(self.lo, (3,)),
                                                     np.broadcast_to(self.hi, (3,))])
        return state

    @classmethod
    def from_state(cls, state: dict) -> "OccupancyGrid":
        settings = state["occupancy/settings"]
        R, lo, hi, delta, threshold, decay, adaptive = settings
        if "occupancy/box" in state:
            box = state["occupancy/box"]                                 # (9,) shape, lo, hi
            R, lo, hi = box[:3].astype(np.int64), box[3:6], box[6:9]
        else:
            R = int(R)
        grid = cls(R, lo, hi, delta, threshold, decay, bool(adaptive))
        if "occupancy/occupied_bits" in state:                          # compact: no densities
            n, bits = grid.occupied.size, np.asarray(state["occupancy/occupied_bits"])
            if bits.dtype != np.uint8 or bits.size != (n + 7) // 8:
                raise ValueError(f"occupancy/occupied_bits: {bits.size} bytes of {bits.dtype} "
                                 f"for {n} cells (needs {(n + 7) // 8} of uint8)")
            grid.occupied = np.unpackbits(bits, count=n).reshape(grid.shape).astype(bool)
        else:
            grid.density[...] = state["occupancy/density"]
            grid.occupied = state["occupancy/occupied"]
        grid.updates = int(state["occupancy/updates"])
        return grid
