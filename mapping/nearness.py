"""Exact "is any point of the object within r?" counts for the mapper's spatial overlap, on a hashed voxel grid.

The mapper asks, for every detection and every nearby object, which share of the detection's points has an object
point closer than `overlap_m` (thousands of points against thousands, ~4 objects per detection). A k-d tree answers
the question through the nearest neighbour; only existence is needed, and on a grid of cells one radius wide the
point's own cell usually holds a witness after one or two distance checks.

Exact: the same decision as `cKDTree.query(q, k=1, distance_upper_bound=r)` returning a finite distance —
scipy's test is the squared distance summed axis by axis, (dx² + dy²) + dz², strictly below r² — and cells a hair
wider than r (1 + 1e-9), so any point closer than r lies in one of the 27 cells around the query's whatever the
rounding of the cell indices.
"""

from __future__ import annotations

import numba
import numpy as np

import ssrloc.core.parallel  # noqa: F401  (numba's threading layer, before any kernel compiles)

from .perception import _KEY_BITS as _BITS  # the voxel-key layout of perception.packed_keys
from .perception import voxel_keys

_HALF = 1 << (_BITS - 1)
# the own cell first (most queries find their witness there), then the 26 around it
_OFFSETS = np.array(sorted(((a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)),
                           key=lambda o: (abs(o[0]) + abs(o[1]) + abs(o[2]), o)), np.int64)


class PointGrid:
    """Points (M, 3) hashed into cells of width r (1 + 1e-9); `count_within(q)` counts the rows of q with a point
    strictly closer than r. `None` from `build` when a cell index would not fit the packed key (then use a tree)."""

    def __init__(self, points: np.ndarray, r: float, cell: float, idx: np.ndarray, keys: np.ndarray,
                 order: np.ndarray):
        self.r, self.cell = float(r), cell
        self.lo, self.hi = idx.min(0) - 1, idx.max(0) + 1  # cells outside hold no point and neighbour none
        self.points = np.ascontiguousarray(points[order], np.float64)
        sorted_keys = keys[order]
        self.ukeys, first = np.unique(sorted_keys, return_index=True)
        self.starts = np.append(first, len(sorted_keys)).astype(np.int64)

    @staticmethod
    def build(points: np.ndarray, r: float) -> "PointGrid | None":
        if r <= 0 or len(points) == 0:
            return None
        cell = float(r) * (1 + 1e-9)
        idx = voxel_keys(np.asarray(points, np.float64), cell)
        if np.abs(idx).max() >= _HALF - 2:  # the neighbours' indices must fit as well
            return None
        k = idx + _HALF
        keys = (k[:, 0] << (2 * _BITS)) | (k[:, 1] << _BITS) | k[:, 2]
        return PointGrid(points, r, cell, k, keys, np.argsort(keys, kind="stable"))

    def count_within(self, q: np.ndarray) -> int:
        q = np.ascontiguousarray(q, np.float64)
        if len(q) == 0:
            return 0
        idx = voxel_keys(q, self.cell)
        if np.abs(idx).max() >= _HALF - 2:  # far outside any map: nothing of this object is near
            return 0
        return int(_count_within(q, idx + _HALF, self.points, self.ukeys, self.starts,
                                 self.r * self.r, _OFFSETS, _BITS, self.lo, self.hi))


@numba.njit(cache=True, nogil=True)
def _count_within(q, qidx, pts, ukeys, starts, r2, offsets, bits, lo, hi):  # pragma: no cover - compiled
    n = 0
    nk = len(ukeys)
    for i in range(len(q)):
        if qidx[i, 0] < lo[0] or qidx[i, 0] > hi[0] or qidx[i, 1] < lo[1] or qidx[i, 1] > hi[1] \
                or qidx[i, 2] < lo[2] or qidx[i, 2] > hi[2]:
            continue
        found = False
        for t in range(len(offsets)):
            key = ((qidx[i, 0] + offsets[t, 0]) << (2 * bits)) | ((qidx[i, 1] + offsets[t, 1]) << bits) \
                | (qidx[i, 2] + offsets[t, 2])
            pos = np.searchsorted(ukeys, key)
            if pos >= nk or ukeys[pos] != key:
                continue
            for m in range(starts[pos], starts[pos + 1]):
                d0 = q[i, 0] - pts[m, 0]
                d1 = q[i, 1] - pts[m, 1]
                d2 = q[i, 2] - pts[m, 2]
                s = 0.0
                s += d0 * d0
                s += d1 * d1
                s += d2 * d2
                if s < r2:
                    found = True
                    break
            if found:
                break
        if found:
            n += 1
    return n
