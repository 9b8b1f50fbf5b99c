"""Perception, once for the mapper and the robot alike: frame -> detections -> points -> centroid -> feature.

    percepts = perceive(frame, segmenter, features, cfg, rng)          # one frame
    observations = perceive_sequence(seq, segmenter, features, captioner, cfg, rng)   # the robot's view

Each detection's mask is back-projected with depth (within range), voxel-downsampled in the camera frame
and denoised by keeping its largest connected component (DBSCAN with eps = one voxel diagonal); its
centroid is the centre of the axis-aligned box of those points — the same rule the mapper applies to the
fused object. Features are extracted only for the detections that survive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np

import ssrloc.core.parallel  # noqa: F401  (numba's threading layer, before any kernel compiles)
from ssrloc.core.config import Rule, check_fields
from ssrloc.core.geometry import backproject
from ssrloc.core.types import Frame, FrameObservations, Sequence

from .features import crop
from .segment import Detection


@dataclass(frozen=True)
class PerceptionConfig:
    """Detections -> object observations, the same for the mapper and the robot."""

    voxel_m: float = 0.025
    cluster_m: float = 0.05  # connectivity grid of the denoising (DBSCAN-like, eps ~ 2 cells): tolerates depth noise
    min_points: int = 20
    max_depth_m: float = 8.0

    def __post_init__(self):
        check_fields(self, {"voxel_m": Rule(float, 1e-4, 10.0), "cluster_m": Rule(float, 1e-4, 100.0),
                            "min_points": Rule(int, 1, 10**7), "max_depth_m": Rule(float, 0.01, 10_000.0)})


@dataclass
class Percept:
    """One processed detection. points_cam : (M, 3) metres, camera frame (voxelised, denoised);
    centroid_cam : (3,) box centre of those points; feature : (D,) unit; crop : (h, w, 3) uint8 or None."""

    frame_index: int
    detection: Detection
    points_cam: np.ndarray
    centroid_cam: np.ndarray
    feature: np.ndarray
    crop_rgb: np.ndarray | None = None

    @property
    def area(self) -> int:
        return self.detection.area


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    return np.floor(points / voxel).astype(np.int64)


_KEY_BITS = 21  # per axis: one int64 per voxel whose order is the lexicographic order of (i, j, k)


def packed_keys(keys: np.ndarray) -> np.ndarray | None:
    """(N, 3) int64 voxel indices -> (N,) int64 keys in the same lexicographic order, or None when an index lies
    outside ±2^20 (then callers sort the rows themselves)."""
    half = 1 << (_KEY_BITS - 1)
    if len(keys) and (keys.min() < -half or keys.max() >= half):
        return None
    k = keys + half
    return (k[:, 0] << (2 * _KEY_BITS)) | (k[:, 1] << _KEY_BITS) | k[:, 2]


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Mean point per occupied voxel: (N, 3) -> (M, 3), M <= N, ordered by voxel key (deterministic)."""
    if len(points) == 0:
        return points
    keys = voxel_keys(points, voxel)
    packed = packed_keys(keys)
    if packed is not None:
        _, inv, counts = np.unique(packed, return_inverse=True, return_counts=True)
    else:
        _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.stack([np.bincount(inv, weights=points[:, a], minlength=len(counts)) for a in range(3)], 1)
    return out / counts[:, None]


def largest_cluster(points: np.ndarray, voxel: float) -> np.ndarray:
    """Keep the largest 26-connected component of the cloud on a grid of `voxel` (DBSCAN-like, eps ~ the cell
    diagonal). Components are ranked by their number of points; a tie goes to the component whose first cell
    comes first in raster order — the component `scipy.ndimage.label` numbers first, so the choice is the one
    labelling the dense grid made, without the grid."""
    if len(points) < 2:
        return points
    keys = voxel_keys(points, voxel)
    idx = keys - keys.min(0)
    shape = idx.max(0) + 1
    if np.prod(shape) > 30_000_000:  # absurdly spread detection: fall back to no denoising
        return points
    keep = _largest_component(idx, shape)
    return points if keep is None else points[keep]


@numba.njit(cache=True, nogil=True)
def _find(parent, i):  # pragma: no cover - compiled
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def _largest_component_kernel(idx, shape):  # pragma: no cover - compiled
    """(point mask of the chosen component, number of components) for (N, 3) nonnegative cell indices: a dense
    grid of cell -> its slot among the occupied cells (at most 30e6 cells), union-find over the 26
    neighbours, each component's root its first cell in raster order."""
    n = len(idx)
    sy, sz = shape[1], shape[2]
    grid = np.full(shape[0] * sy * sz, -1, np.int32)
    flat = np.empty(n, np.int64)
    for i in range(n):
        flat[i] = (idx[i, 0] * sy + idx[i, 1]) * sz + idx[i, 2]
        grid[flat[i]] = 0
    cells = np.empty(n, np.int64)  # occupied cells in raster order
    nc = 0
    for f in range(len(grid)):
        if grid[f] == 0:
            grid[f] = nc
            cells[nc] = f
            nc += 1
    parent = np.arange(nc)
    for c in range(nc):
        f = cells[c]
        x, y, z = f // (sy * sz), (f // sz) % sy, f % sz
        for dx in range(-1, 1):
            xx = x + dx
            if xx < 0:
                continue
            for dy in range(-1, 2):
                yy = y + dy
                if yy < 0 or yy >= sy:
                    continue
                for dz in range(-1, 2):
                    zz = z + dz
                    if zz < 0 or zz >= sz:
                        continue
                    g = (xx * sy + yy) * sz + zz
                    if g >= f:  # each pair once: the later cell joins the earlier's component
                        continue
                    o = grid[g]
                    if o >= 0:
                        ra, rb = _find(parent, c), _find(parent, o)
                        if ra != rb:
                            parent[max(ra, rb)] = min(ra, rb)  # a root is its component's first cell
    comp_of_point = np.empty(n, np.int64)
    size = np.zeros(nc, np.int64)
    for i in range(n):
        r = _find(parent, grid[flat[i]])
        comp_of_point[i] = r
        size[r] += 1
    best, roots = -1, 0
    for c in range(nc):  # roots in raster order: the first of equal sizes wins
        if parent[c] == c:
            roots += 1
            if best < 0 or size[c] > size[best]:
                best = c
    return comp_of_point == best, roots


def _largest_component(idx: np.ndarray, shape: np.ndarray) -> np.ndarray | None:
    keep, components = _largest_component_kernel(np.ascontiguousarray(idx, np.int64), np.asarray(shape, np.int64))
    return None if components <= 1 else keep


def detection_points(frame: Frame, detection: Detection, cfg: PerceptionConfig) -> np.ndarray | None:
    """Denoised camera-frame points of one detection, or None when too few survive. Only the detection's box is
    read (its mask lies inside it: `Detection.bbox`), with the whole image's pixel coordinates."""
    r0, c0, r1, c1 = detection.bbox
    crop = frame.depth_m[r0:r1, c0:c1]
    depth = np.where(crop < cfg.max_depth_m, crop, 0)
    pts = backproject(depth, frame.K, detection.mask[r0:r1, c0:c1], origin=(r0, c0))
    if len(pts) < cfg.min_points:
        return None
    pts = largest_cluster(voxel_downsample(pts, cfg.voxel_m), max(cfg.cluster_m, cfg.voxel_m))
    if len(pts) < max(3, cfg.min_points // 4):
        return None
    return pts


BOX_QUANTILE = 0.02  # robust boxes: the 2nd..98th percentile of the points (depth noise, mask bleeding)


_BOX_Q = np.array([BOX_QUANTILE, 1 - BOX_QUANTILE])


def robust_box(points: np.ndarray) -> np.ndarray:
    """(2, 3) lower / upper corner of the points' box, ignoring the outermost 2 % along each axis.

    Equal to `np.quantile(points, [q, 1 - q], axis=0)` (linear method) bit for bit, computed the way numpy does
    (the two order statistics around (n - 1) q, numpy's two-sided lerp) without its generic machinery: the mapper
    calls it ~40 times a frame, where np.quantile's overhead was 8 % of a street's mapping time."""
    n = len(points)
    if n < 20:
        return np.stack([points.min(0), points.max(0)])
    virtual = (n - 1) * _BOX_Q
    prev = np.floor(virtual)
    gamma = (virtual - prev)[:, None]
    lo = prev.astype(np.intp)  # (n - 1) q < n - 1 for q < 1: the next index exists
    # four distinct increasing ranks for n >= 20
    part = np.partition(points, [int(lo[0]), int(lo[0]) + 1, int(lo[1]), int(lo[1]) + 1], axis=0)
    a, b = part[lo], part[lo + 1]
    diff = b - a
    return np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)


def box_centre(points: np.ndarray) -> np.ndarray:
    lo, hi = robust_box(points)
    return (lo + hi) / 2


def perceive(frame: Frame, segmenter, feature_backend, cfg: PerceptionConfig, rng: np.random.Generator,
             keep_crops: bool = False) -> list[Percept]:
    """Segment one frame and turn every usable detection into a Percept (camera frame)."""
    kept, points = [], []
    for det in segmenter(frame):
        pts = detection_points(frame, det, cfg)
        if pts is not None:
            kept.append(det)
            points.append(pts)
    feats = feature_backend.extract(frame, kept, rng) if kept else np.zeros((0, feature_backend.dim), np.float32)
    return [Percept(frame.index, d, p, box_centre(p), f, crop(frame.rgb, d.bbox) if keep_crops else None)
            for d, p, f in zip(kept, points, feats)]


def perceive_sequence(sequence: Sequence, segmenter, feature_backend, captioner, cfg: PerceptionConfig,
                      rng: np.random.Generator, embedder=None,
                      progress: Callable[[int, int], None] | None = None) -> list[FrameObservations]:
    """What the robot perceives in every frame of a traversal: centroids, features, captions (+ embeddings)."""
    out = []
    for i, frame in enumerate(sequence):
        percepts = perceive(frame, segmenter, feature_backend, cfg, rng)
        dets = [p.detection for p in percepts]
        caps = captioner.caption(frame, dets, rng) if dets else []
        feats = np.array([p.feature for p in percepts], np.float32).reshape(len(percepts), feature_backend.dim)
        out.append(FrameObservations(np.array([p.centroid_cam for p in percepts], np.float64).reshape(-1, 3), feats,
                                     caps, None, np.array([d.gt_id if d.gt_id is not None else -1 for d in dets], np.int64)))
        if progress:
            progress(i + 1, len(sequence))
    if embedder is not None:
        embed_captions(out, embedder)
    return out


def embed_captions(obs: list[FrameObservations], embedder) -> None:
    """Every frame's caption embeddings (`caption_emb`), all captions of the traversal in one call."""
    emb = embedder.embed([c for o in obs for c in o.captions])
    s = 0
    for o in obs:
        o.caption_emb = emb[s:s + len(o)]
        s += len(o)


def corrupt_observations(obs: list[FrameObservations], outlier_frac: float, rng: np.random.Generator,
                         drop_frames: float = 0.0) -> list[FrameObservations]:
    """Replace a share of detections by outliers (random feature, caption of another detection, random
    position) and blank a share of frames (no detections). Returns new records."""
    all_caps = [c for o in obs for c in o.captions] or [""]
    flat_emb = [x.caption_emb for x in obs if len(x) and x.caption_emb is not None]
    flat_emb = np.concatenate(flat_emb, 0) if flat_emb else None
    out = []
    for o in obs:
        if rng.random() < drop_frames:
            out.append(FrameObservations(np.zeros((0, 3)), o.features[:0], [],
                                         None if o.caption_emb is None else o.caption_emb[:0], o.gt_ids[:0]))
            continue
        n_out = int(round(len(o) * outlier_frac / max(1e-9, 1 - outlier_frac))) if len(o) else 0
        f = rng.standard_normal((n_out, o.features.shape[1])).astype(np.float32)
        f /= np.linalg.norm(f, axis=1, keepdims=True)
        pick = rng.integers(len(all_caps), size=n_out)
        cents = np.column_stack([rng.uniform(-3, 3, n_out), rng.uniform(-1, 1, n_out), rng.uniform(0.5, 6, n_out)])
        emb = o.caption_emb
        if o.caption_emb is not None and flat_emb is not None:
            emb = np.concatenate([o.caption_emb, flat_emb[rng.integers(len(flat_emb), size=n_out)]], 0)
        out.append(FrameObservations(np.concatenate([o.centroids_cam, cents]), np.concatenate([o.features, f]),
                                     o.captions + [all_caps[i] for i in pick], emb,
                                     np.concatenate([o.gt_ids, -np.ones(n_out, np.int64)])))
    return out
