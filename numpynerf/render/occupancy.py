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
"""
from __future__ import annotations

import numpy as np


class OccupancyGrid:
    """A boolean R^3 grid over [lo, hi]^3 with a running density estimate per cell.

    Args:
        resolution: R cells per side.
        lo, hi: the box (scalars: a cube).
        delta: sample length used for the opacity test (e.g. the training sample spacing).
        threshold: a cell is occupied when 1 - exp(-sigma_cell * delta) > threshold.
        decay: per-update decay of the running estimate.
        adaptive: lower the threshold to the mean cell density when that is smaller.
    """

    def __init__(self, resolution=64, lo=-1.5, hi=1.5, delta=0.05, threshold=0.01, decay=0.95,
                 adaptive=True):
        self.R, self.lo, self.hi = int(resolution), float(lo), float(hi)
        self.delta, self.threshold, self.decay = float(delta), float(threshold), float(decay)
        self.adaptive = bool(adaptive)
        self.density = np.zeros((self.R,) * 3, np.float32)             # (R, R, R)
        self.occupied = np.ones((self.R,) * 3, bool)                   # all occupied until updated
        self.updates = 0

    @property
    def cell_size(self) -> float:
        return (self.hi - self.lo) / self.R

    def cell_index(self, pts):
        """Flat cell index of each point, and whether it is inside the box.  pts (P, 3)."""
        ijk = np.floor((pts - self.lo) / self.cell_size).astype(np.int64)   # (P, 3)
        inside = np.all((ijk >= 0) & (ijk < self.R), axis=1)
        np.clip(ijk, 0, self.R - 1, out=ijk)
        return (ijk[:, 0] * self.R + ijk[:, 1]) * self.R + ijk[:, 2], inside

    def query(self, pts) -> np.ndarray:
        """True for points inside the box and in an occupied cell.  pts (P, 3) -> (P,) bool."""
        idx, inside = self.cell_index(pts)
        return inside & self.occupied.ravel()[idx]

    def query_rays(self, rays_o, rays_d, t) -> np.ndarray:
        """query(o + t d) for the depths t (n, S) of n rays, one axis at a time: the (n, S, 3)
        points are never formed (the same arithmetic per coordinate, so the same answer).
        rays_o, rays_d: (n, 3).  Returns (n, S) bool."""
        flat, inside = None, None
        for axis in range(3):
            x = t * rays_d[:, axis, None]                               # (n, S) x_a = o_a + t d_a
            x += rays_o[:, axis, None]
            x -= self.lo
            x /= self.cell_size
            i = np.floor(x, out=x).astype(np.int32)                     # cell index along axis
            ok = (i >= 0) & (i < self.R)
            np.clip(i, 0, self.R - 1, out=i)
            flat = i if flat is None else flat * self.R + i
            inside = ok if inside is None else inside & ok
        return inside & self.occupied.ravel()[flat]

    def cell_centres_jittered(self, cells, rng):
        """One uniform random point inside each given flat cell index.  Returns (C, 3)."""
        ijk = np.stack(np.unravel_index(cells, (self.R,) * 3), axis=1)    # (C, 3)
        u = rng.random((len(cells), 3))
        return (self.lo + (ijk + u) * self.cell_size).astype(np.float32)

    def update(self, density_fn, rng, fraction: float = 0.25, chunk: int = 65536):
        """Refresh the estimate in a random `fraction` of the cells (all cells on the first call).

        density_fn: pts (P, 3) float32 -> sigma (P,), e.g. NeRFMLP.density.
        """
        n_cells = self.R ** 3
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
        """Refresh every cell at once from a density per cell (R, R, R), e.g. a grid field's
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

    def state(self) -> dict:
        """Arrays for a checkpoint."""
        return {"occupancy/density": self.density, "occupancy/occupied": self.occupied,
                "occupancy/updates": np.array(self.updates),
                "occupancy/settings": np.array([self.R, self.lo, self.hi, self.delta,
                                                self.threshold, self.decay, self.adaptive])}

    @classmethod
    def from_state(cls, state: dict) -> "OccupancyGrid":
        settings = state["occupancy/settings"]
        R, lo, hi, delta, threshold, decay, adaptive = settings
        grid = cls(int(R), lo, hi, delta, threshold, decay, bool(adaptive))
        grid.density[...] = state["occupancy/density"]
        grid.occupied[...] = state["occupancy/occupied"]
        grid.updates = int(state["occupancy/updates"])
        return grid
