"""Segmenters: frame -> class-agnostic detections (masks).

- `sim`: a simulated detector over the dataset's instance masks, with the error rates scene.json states
  (misses, false positives, eroded / dilated masks, split and merged instances): what the robot sees.
- `gt`: the instance masks as they are (perfect segmentation, for ablation).
- `geometric`: for real RGB-D without masks: remove dominant planes with RANSAC, cluster the rest with
  DBSCAN, project the clusters back to masks.
- `auto` (default): `sim` for a generated dataset, `gt` when the frames carry instance masks, else
  `geometric`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ssrloc.core.errors import BackendError, UsageError
from ssrloc.core.geometry import backproject
from ssrloc.core.sensing import DetectorNoise
from ssrloc.core.truth import SceneTruth
from ssrloc.core.types import Frame

DETECTOR_SALT = 7949


@dataclass
class Detection:
    """mask : (H, W) bool; bbox : (row0, col0, row1, col1) exclusive, the mask's box (perception reads only it);
    gt_id : simulator instance or None;
    spurious : a simulated false positive (no object there)."""

    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    gt_id: int | None = None
    spurious: bool = False

    @property
    def area(self) -> int:
        return int(self.mask.sum())


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def _morph(mask: np.ndarray, bbox: tuple[int, int, int, int], k: int) -> np.ndarray:
    """`ndimage.binary_dilation` (k > 0) or `binary_erosion` (k < 0) of a full-frame mask by |k| iterations,
    computed on the mask's box padded by |k| + 1 pixels: the same pixels (nothing farther from the mask can
    change, and the pad is background like the frame around it), at the cost of the box, not of the frame."""
    h, w = mask.shape
    p = abs(k) + 1
    r0, c0, r1, c1 = max(bbox[0] - p, 0), max(bbox[1] - p, 0), min(bbox[2] + p, h), min(bbox[3] + p, w)
    sub = mask[r0:r1, c0:c1]
    sub = ndimage.binary_dilation(sub, iterations=k) if k > 0 else ndimage.binary_erosion(sub, iterations=-k)
    out = np.zeros_like(mask)
    out[r0:r1, c0:c1] = sub
    return out


def segment_gt(frame: Frame, min_pixels: int = 60) -> list[Detection]:
    if frame.instance_id is None:
        raise UsageError(f"gt: frame {frame.index} has no instance masks; use `segmenter` geometric", param="segmenter")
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


def _touches_border(d: Detection, shape: tuple[int, int]) -> bool:
    r0, c0, r1, c1 = d.bbox
    return r0 == 0 or c0 == 0 or r1 == shape[0] or c1 == shape[1]


class SimDetector:
    """Ground-truth masks through a detector's errors, seeded per (dataset seed, traversal, frame): the same
    detections whichever order or process the frames are read in."""

    name = "sim"

    def __init__(self, noise: DetectorNoise, seed: int, stream: str):
        self.noise, self.seed, self.stream = noise, int(seed), zlib.crc32(stream.encode())

    def __call__(self, frame: Frame) -> list[Detection]:
        dets = segment_gt(frame)
        c = self.noise
        if not c.enabled:
            return dets
        rng = np.random.default_rng([self.seed, self.stream, frame.index, DETECTOR_SALT])
        shape = frame.instance_id.shape
        kept = [d for d in dets if rng.random() >= c.miss_rate + (c.small_miss_rate if d.area < c.small_px else 0.0)
                + (0.1 if _touches_border(d, shape) else 0.0)]
        kept = self._merge(kept, rng)
        out = []
        for d in kept:
            parts = self._split(d, rng) if d.area >= 2 * c.small_px and rng.random() < c.split_rate else [d.mask]
            for m in parts:
                k = int(rng.integers(-c.mask_jitter_px, c.mask_jitter_px + 1)) if c.mask_jitter_px else 0
                if k != 0 and m.any():
                    m = _morph(m, _bbox(m), k)
                if m.sum() >= 30:
                    out.append(Detection(m, _bbox(m), d.gt_id))
        for _ in range(int(rng.poisson(c.false_positives_per_frame))):
            m = self._blob(frame, rng)
            if m is not None:
                out.append(Detection(m, _bbox(m), None, spurious=True))
        return out

    def _merge(self, dets: list[Detection], rng) -> list[Detection]:
        """Under-segmentation: a detection swallows a neighbour whose mask touches it."""
        out, used = [], set()
        for i, a in enumerate(dets):
            if i in used:
                continue
            if rng.random() < self.noise.merge_rate:
                grown = _morph(a.mask, a.bbox, 2)
                for j in range(i + 1, len(dets)):
                    if j not in used and (grown & dets[j].mask).any():
                        m = a.mask | dets[j].mask
                        a = Detection(m, _bbox(m), a.gt_id if a.area >= dets[j].area else dets[j].gt_id)
                        used.add(j)
                        break
            out.append(a)
        return out

    @staticmethod
    def _split(d: Detection, rng) -> list[np.ndarray]:
        """Over-segmentation: cut the mask in two along a line through its centroid."""
        v, u = np.nonzero(d.mask)
        a = rng.uniform(0, np.pi)
        side = (u - u.mean()) * np.cos(a) + (v - v.mean()) * np.sin(a) > 0
        out = []
        for sel in (side, ~side):
            m = np.zeros_like(d.mask)
            m[v[sel], u[sel]] = True
            out.append(m)
        return out

    @staticmethod
    def _blob(frame: Frame, rng) -> np.ndarray | None:
        """A false positive: an elliptic blob on background pixels that have depth."""
        bg = (frame.instance_id == 0) & (frame.depth_m > 0)
        if bg.sum() < 500:
            return None
        v, u = np.nonzero(bg)
        i = int(rng.integers(len(v)))
        h, w = bg.shape
        ry, rx = rng.uniform(0.03, 0.12) * h, rng.uniform(0.03, 0.12) * w
        yy, xx = np.ogrid[:h, :w]
        m = (((yy - v[i]) / ry) ** 2 + ((xx - u[i]) / rx) ** 2 <= 1.0) & bg
        return m if m.sum() >= 100 else None


SEGMENTERS = ("auto", "sim", "gt", "geometric")


def make_segmenter(name: str, truth: SceneTruth | None = None, stream: str = ""):
    """Name -> function(frame) -> list[Detection]. `stream` names the traversal (it seeds `sim`)."""
    if name == "auto":
        name = "sim" if truth is not None else "gt_or_geometric"
    if name == "sim":
        if truth is None:
            raise UsageError("sim simulates a detector over a generated dataset's instance masks "
                             "(a scene.json is needed); use gt or geometric", param="segmenter")
        return SimDetector(truth.sensing.detector, truth.seed, stream)
    if name == "gt":
        return segment_gt
    if name == "geometric":
        return segment_geometric
    if name == "gt_or_geometric":
        return lambda frame: segment_gt(frame) if frame.instance_id is not None else segment_geometric(frame)
    raise BackendError(f"unknown segmenter {name!r}; choose one of {', '.join(SEGMENTERS)}", param="segmenter")
