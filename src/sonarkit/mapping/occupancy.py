"""The spatial map of document D (section III-B, eq. 1, Algorithm 1): a sparse 3-D occupancy grid.

* :func:`transect_points` -- the document's transform of a range ``r`` at beam angle ``theta``
  from the platform at ``(x_p, z_p)``: ``x = x_p, y = r cos(theta), z = r sin(theta) + z_p``
  (z down, theta the depression: pi/2 is straight down); :func:`pose_points` -- the general case,
  a beam direction in the sensor frame rotated and translated by a pose per point.
* :class:`SparseOccupancy` -- the document's hash table keyed by cell, holding occupied space
  only. Our structure (the document names a hash table without saying which): the cell index
  ``(i, j, k) = floor(p / cell)`` packed into one int64 key (21 bits each, +-2^20 cells), the keys
  kept **sorted** in a numpy array beside their log-odds (float32): a lookup is a binary search,
  an insert of a batch is one sort of the batch and one merge -- vectorised, so a million points
  a second on one core -- and the memory is 12 bytes per occupied cell (+ a pending buffer of
  hits not yet merged, flushed on every read). Updates are log-odds (``l_hit`` per point, ``l_miss``
  per ray crossing, clamped), the document's "probability increases for each point in the cell";
  a cell whose probability falls below ``remove_p`` is deleted (the document: "the key ... is
  removed from the hash table to ensure that hash table contains only information about the
  occupancy ... and not about the vacancy"). Free space is never stored: a miss only lowers a
  cell that exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

__all__ = ["OccupancyParams", "SparseOccupancy", "transect_points", "pose_points", "pack_keys", "unpack_keys",
           "MAX_CELL_INDEX"]

#: the most cells a dense depth grid (:meth:`SparseOccupancy.depth_grid`) may hold (two float64
#: grids of it: 16 MB; a PNG shows far fewer)
MAX_GRID_CELLS = 1_000_000

_BITS = 21
_OFF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
#: a cell index (each axis) lies in ``[-MAX_CELL_INDEX, MAX_CELL_INDEX)`` (2^20: a 0.1 m cell
#: reaches 104 km from the map's origin)
MAX_CELL_INDEX = _OFF


@dataclass(frozen=True)
class OccupancyParams:
    """The grid (document D gives no numbers; ours):

    cell_m: cell edge, 0.1 m (a tenth of the lake's ~1 m depth relief, the document's +-10 cm).
    l_hit: log-odds added per point in a cell, 0.85 (p = 0.7 per hit).
    l_miss: log-odds added when a ray crosses a cell, -0.4 (p = 0.4).
    l_min, l_max: clamp, -2 and 3.5.
    remove_p: cells at or below this probability are removed, 0.5 (log-odds 0: a new cell starts above
        it with one hit).
    occupied_p: :meth:`SparseOccupancy.occupied` reports cells at or above this, 0.5.
    flush_points: pending hits merged once this many are buffered, 2,000,000.
    """

    cell_m: float = 0.1
    l_hit: float = 0.85
    l_miss: float = -0.4
    l_min: float = -2.0
    l_max: float = 3.5
    remove_p: float = 0.5
    occupied_p: float = 0.5
    flush_points: int = 2_000_000


def _logit(p):
    p = min(max(p, 1e-9), 1 - 1e-9)
    return math.log(p / (1 - p))


def pack_keys(ijk: np.ndarray) -> np.ndarray:
    """(N, 3) integer cells -> (N,) int64 keys (each index in [-2^20, 2^20))."""
    ijk = np.asarray(ijk, np.int64)
    if ijk.size and (ijk.min() < -_OFF or ijk.max() >= _OFF):
        raise ValueError("cell index out of the packable range (+-2^20 cells)")
    u = ijk + _OFF
    return (u[:, 0] << (2 * _BITS)) | (u[:, 1] << _BITS) | u[:, 2]


def unpack_keys(keys: np.ndarray) -> np.ndarray:
    k = np.asarray(keys, np.int64)
    return np.stack([(k >> (2 * _BITS)) & _MASK, (k >> _BITS) & _MASK, k & _MASK], axis=1) - _OFF


def transect_points(ranges, angles_rad, x_p, z_p) -> np.ndarray:
    """Document D, eq. 1: ``x = x_p, y = r cos(theta), z = r sin(theta) + z_p`` -> (N, 3).
    Non-finite ranges give no point."""
    r = np.asarray(ranges, float).reshape(-1)
    th = np.broadcast_to(np.asarray(angles_rad, float), r.shape)
    xp = np.broadcast_to(np.asarray(x_p, float), r.shape)
    zp = np.broadcast_to(np.asarray(z_p, float), r.shape)
    ok = np.isfinite(r)
    return np.stack([xp[ok], r[ok] * np.cos(th[ok]), r[ok] * np.sin(th[ok]) + zp[ok]], axis=1)


def pose_points(ranges, beam_dirs, poses) -> np.ndarray:
    """The general case: ``p = t + R (r d)`` per point, ``beam_dirs`` (N, 3) unit directions in the
    sensor frame, ``poses`` either (N, 4, 4) / (4, 4) homogeneous transforms or a tuple
    ``(R (N, 3, 3) or (3, 3), t (N, 3) or (3,))``. Non-finite ranges give no point."""
    r = np.asarray(ranges, float).reshape(-1)
    d = np.broadcast_to(np.asarray(beam_dirs, float), (len(r), 3))
    if isinstance(poses, tuple):
        R, t = poses
        R = np.broadcast_to(np.asarray(R, float), (len(r), 3, 3))
        t = np.broadcast_to(np.asarray(t, float), (len(r), 3))
    else:
        T = np.broadcast_to(np.asarray(poses, float), (len(r), 4, 4))
        R, t = T[:, :3, :3], T[:, :3, 3]
    ok = np.isfinite(r)
    v = d[ok] * r[ok, None]
    return np.einsum("nij,nj->ni", R[ok], v) + t[ok]


class SparseOccupancy:
    """Occupied cells only, keyed by packed cell index (see the module docstring)."""

    def __init__(self, params: OccupancyParams = OccupancyParams()):
        self.params = params
        self._keys = np.zeros(0, np.int64)
        self._lo = np.zeros(0, np.float32)
        self._pending: list = []
        self._n_pending = 0
        self._l_remove = _logit(params.remove_p)

    # -- updates ----------------------------------------------------------------------------------
    def keys_of(self, points_xyz) -> np.ndarray:
        p = np.asarray(points_xyz, float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        return pack_keys(np.floor(p / self.params.cell_m).astype(np.int64))

    def insert(self, points_xyz, origins=None) -> None:
        """Hits at ``points_xyz`` (N, 3); with ``origins`` ((N, 3) or (3,)), each ray from its origin
        to the point also lowers the existing cells it crosses (free-space update)."""
        k = self.keys_of(points_xyz)
        if origins is not None:
            self.flush()
            self.miss_along_rays(origins, points_xyz)
        self._pending.append(k)
        self._n_pending += len(k)
        if self._n_pending >= self.params.flush_points:
            self.flush()

    def flush(self) -> None:
        """Merge the pending hits (sum of hits per cell, then clamp: the same as one at a time,
        hits being all positive)."""
        if not self._pending:
            return
        k = np.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending, self._n_pending = [], 0
        if len(k) == 0:
            return
        uk, cnt = np.unique(k, return_counts=True)
        p = self.params
        add = (cnt * p.l_hit).astype(np.float32)
        if len(self._keys):
            pos = np.searchsorted(self._keys, uk)
            pos_c = np.minimum(pos, len(self._keys) - 1)
            found = self._keys[pos_c] == uk
            self._lo[pos_c[found]] = np.minimum(self._lo[pos_c[found]] + add[found], p.l_max)
            newk, newl = uk[~found], np.minimum(add[~found], p.l_max)
        else:
            newk, newl = uk, np.minimum(add, p.l_max)
        if len(newk):
            at = np.searchsorted(self._keys, newk)
            self._keys = np.insert(self._keys, at, newk)
            self._lo = np.insert(self._lo, at, newl.astype(np.float32))

    def miss_along_rays(self, origins, points_xyz, step_frac: float = 0.5) -> None:
        """``l_miss`` once per existing cell each ray crosses before its end cell."""
        self.flush()
        if not len(self._keys):
            return
        p1 = np.asarray(points_xyz, float).reshape(-1, 3)
        p0 = np.broadcast_to(np.asarray(origins, float), p1.shape)
        c = self.params.cell_m
        L = np.linalg.norm(p1 - p0, axis=1)
        ns = np.maximum(1, np.ceil(L / (c * step_frac)).astype(int))
        ray = np.repeat(np.arange(len(p1)), ns)
        start = np.repeat(np.cumsum(ns) - ns, ns)
        f = (np.arange(ray.size) - start + 0.5) / ns[ray]
        pts = p0[ray] + (p1 - p0)[ray] * f[:, None]
        k = pack_keys(np.floor(pts / c).astype(np.int64))
        end = self.keys_of(p1)
        keep = k != end[ray]
        pair = np.unique(np.stack([ray[keep], k[keep]], 1), axis=0)
        uk, cnt = np.unique(pair[:, 1], return_counts=True)
        pos = np.searchsorted(self._keys, uk)
        pos_c = np.minimum(pos, len(self._keys) - 1)
        found = self._keys[pos_c] == uk
        self._lo[pos_c[found]] = np.maximum(self._lo[pos_c[found]] + cnt[found] * self.params.l_miss,
                                            self.params.l_min).astype(np.float32)
        self.remove_below()

    def decay(self, amount: float) -> None:
        """Global decay: every cell's log-odds lowered by ``amount`` (>= 0), then removal."""
        self.flush()
        self._lo = np.maximum(self._lo - np.float32(amount), self.params.l_min).astype(np.float32)
        self.remove_below()

    def remove_below(self) -> int:
        """Delete the cells at or below ``remove_p``; returns how many were removed."""
        keep = self._lo > np.float32(self._l_remove)
        n = int((~keep).sum())
        if n:
            self._keys, self._lo = self._keys[keep], self._lo[keep]
        return n

    # -- reads ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        self.flush()
        return int(len(self._keys))

    @property
    def nbytes(self) -> int:
        """Memory of the map's arrays (bytes): proportional to the occupied cells."""
        return int(self._keys.nbytes + self._lo.nbytes + sum(a.nbytes for a in self._pending))

    def log_odds(self, points_xyz) -> np.ndarray:
        """Log-odds of the cells holding ``points_xyz``; NaN where no cell is stored."""
        self.flush()
        k = self.keys_of(points_xyz)
        out = np.full(len(k), np.nan)
        if len(self._keys):
            pos = np.minimum(np.searchsorted(self._keys, k), len(self._keys) - 1)
            f = self._keys[pos] == k
            out[f] = self._lo[pos[f]]
        return out

    def occupied(self, min_p: Optional[float] = None) -> Tuple[np.ndarray, np.ndarray]:
        """(centres (M, 3), probabilities (M,)) of the cells at or above ``min_p`` (default
        ``occupied_p``)."""
        self.flush()
        pmin = self.params.occupied_p if min_p is None else min_p
        prob = 1.0 / (1.0 + np.exp(-self._lo.astype(float)))
        sel = prob >= pmin
        centres = (unpack_keys(self._keys[sel]) + 0.5) * self.params.cell_m
        return centres, prob[sel]

    def to_ply(self, path) -> None:
        """ASCII PLY of the occupied cells' centres with their probability."""
        c, p = self.occupied()
        with open(path, "w") as f:
            f.write("ply\nformat ascii 1.0\ncomment sonarkit sparse occupancy (document D)\n")
            f.write(f"element vertex {len(c)}\nproperty float x\nproperty float y\nproperty float z\n")
            f.write("property float probability\nend_header\n")
            for (x, y, z), q in zip(c, p):
                f.write(f"{x:.4f} {y:.4f} {z:.4f} {q:.4f}\n")

    def depth_grid(self, resolution: Optional[float] = None):
        """2.5-D grid: per (x, y) column of ``resolution`` (default the cell size) the
        probability-weighted mean z (depth, down) of its occupied cells; NaN where none.
        Returns (grid (ny, nx), x_edges, y_edges)."""
        c, p = self.occupied()
        res = self.params.cell_m if resolution is None else float(resolution)
        if len(c) == 0:
            return np.full((0, 0), np.nan), np.zeros(1), np.zeros(1)
        ix = np.floor(c[:, 0] / res).astype(np.int64)
        iy = np.floor(c[:, 1] / res).astype(np.int64)
        x0, y0 = ix.min(), iy.min()
        nx, ny = int(ix.max() - x0 + 1), int(iy.max() - y0 + 1)
        if nx * ny > MAX_GRID_CELLS:            # checked before the dense grid is allocated
            raise ValueError(f"a depth grid of {nx} x {ny} cells at {res:g} m is over {MAX_GRID_CELLS:,} cells: "
                             f"give a coarser resolution (at least {self.grid_resolution_for(MAX_GRID_CELLS):.3g} m)")
        w = np.zeros((ny, nx))
        s = np.zeros((ny, nx))
        np.add.at(w, (iy - y0, ix - x0), p)
        np.add.at(s, (iy - y0, ix - x0), p * c[:, 2])
        with np.errstate(invalid="ignore", divide="ignore"):
            g = np.where(w > 0, s / w, np.nan)
        return g, (x0 + np.arange(nx + 1)) * res, (y0 + np.arange(ny + 1)) * res

    def grid_resolution_for(self, max_cells: int = None) -> float:
        """The finest resolution (at least the cell size) whose :meth:`depth_grid` holds at most
        ``max_cells`` (default :data:`MAX_GRID_CELLS`) cells over the occupied cells' extent."""
        max_cells = MAX_GRID_CELLS if max_cells is None else max(int(max_cells), 16)   # (a few: it ends)
        c, _ = self.occupied()
        res = float(self.params.cell_m)
        if len(c) == 0:
            return res
        ex, ey = float(np.ptp(c[:, 0])), float(np.ptp(c[:, 1]))
        while (math.floor(ex / res) + 2) * (math.floor(ey / res) + 2) > max_cells:
            res *= 1.25
        return res

    def plot_depth_grid(self, path, resolution: Optional[float] = None, title: str = "depth grid") -> None:
        """PNG of :meth:`depth_grid` with a colour bar (matplotlib, Agg); ``resolution`` None: the
        cell size, or :meth:`grid_resolution_for` where that grid would be too large."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        g, xe, ye = self.depth_grid(self.grid_resolution_for() if resolution is None else resolution)
        fig, ax = plt.subplots(figsize=(8, 4))
        if g.size:
            # (a regular grid: an image, far faster than a mesh of a million cells)
            im = ax.imshow(g, cmap="viridis_r", origin="lower", aspect="auto", interpolation="nearest",
                           extent=(float(xe[0]), float(xe[-1]), float(ye[0]), float(ye[-1])))
            fig.colorbar(im, ax=ax, label="depth z (m, down)")
        ax.set_xlabel("x along transect (m)")
        ax.set_ylabel("y across (m)")
        ax.set_title(title)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
