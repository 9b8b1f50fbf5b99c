"""Segmenters: frame -> class-agnostic detections (masks).

- `gt`: the simulator's (or a dataset's) instance masks.
- `geometric`: for real RGB-D without masks: remove dominant planes with RANSAC, cluster the rest with
  DBSCAN, project the clusters back to masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import BackendError, UsageError
from ssrloc.core.geometry import backproject
from ssrloc.core.types import Frame


@dataclass
class Detection:
    """mask : (H, W) bool; bbox : (row0, col0, row1, col1) exclusive; gt_id : simulator instance or None."""

    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    gt_id: int | None = None

    @property
    def area(self) -> int:
        return int(self.mask.sum())


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def segment_gt(frame: Frame, min_pixels: int = 60) -> list[Detection]:
    if frame.instance_id is None:
        raise UsageError(f"--segmenter gt: frame {frame.index} has no instance masks; use --segmenter geometric")
    ids, counts = np.unique(frame.instance_id, return_counts=True)
    out = []
    for i, c in zip(ids, counts):
        if i == 0 or c < min_pixels:
            continue
        m = frame.instance_id == i
        out.append(Detection(m, _bbox(m), int(i)))
    return out


def segment_geometric(frame: Frame, min_pixels: int = 200, planes: int = 3, plane_dist_m: float = 0.03,
                      eps_m: float = 0.08, rng: np.random.Generator | None = None) -> list[Detection]:
    """RANSAC plane removal + DBSCAN on the remaining points; clusters projected back to pixel masks."""
    import open3d as o3d

    h, w = frame.depth_m.shape
    valid = frame.depth_m > 0
    pix = np.flatnonzero(valid)
    pts = backproject(frame.depth_m, frame.K)
    if len(pts) < min_pixels:
        return []
    # subsample for speed, keep a mapping to pixels
    step = max(1, len(pts) // 20000)
    pts, pix = pts[::step], pix[::step]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    keep = np.ones(len(pts), bool)
    seed = int((rng or np.random.default_rng(0)).integers(1 << 31))
    o3d.utility.random.seed(seed)
    for _ in range(planes):
        idx = np.flatnonzero(keep)
        if len(idx) < 500:
            break
        sub = pc.select_by_index(idx.tolist())
        _, inliers = sub.segment_plane(plane_dist_m, 3, 200)
        if len(inliers) < 0.15 * len(idx):
            break
        keep[idx[np.asarray(inliers)]] = False
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return []
    labels = np.asarray(pc.select_by_index(idx.tolist()).cluster_dbscan(eps_m, 10))
    out = []
    for lab in range(labels.max(initial=-1) + 1):
        members = pix[idx[labels == lab]]
        if len(members) * step < min_pixels:
            continue
        mask = np.zeros(h * w, bool)
        mask[members] = True
        mask = mask.reshape(h, w)
        if step > 1:  # grow the sparse mask back to full pixels inside the cluster's depth range
            from scipy.ndimage import binary_dilation

            mask = binary_dilation(mask, iterations=int(np.ceil(np.sqrt(step)))) & valid
        out.append(Detection(mask, _bbox(mask), None))
    return out


SEGMENTERS = ("gt", "geometric")


def make_segmenter(name: str):
    """Name -> function(frame) -> list[Detection]."""
    if name == "gt":
        return segment_gt
    if name == "geometric":
        return segment_geometric
    raise BackendError(f"--segmenter: unknown segmenter {name!r}; choose one of {', '.join(SEGMENTERS)}")
