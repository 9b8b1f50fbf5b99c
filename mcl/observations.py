"""What the robot perceives in each query frame: detections -> camera-frame centroids, features, captions.

Computed once per traversal and backend set, then reused by every (method, dims) run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ssrloc.geometry import backproject
from ssrloc.mapping.mapper import largest_cluster, voxel_downsample


@dataclass
class FrameObservations:
    """centroids_cam : (J, 3) metres, OpenCV camera frame; features : (J, D); captions : J strings;
    caption_emb : (J, T) or None; gt_ids : (J,) (-1 where unknown)."""

    centroids_cam: np.ndarray
    features: np.ndarray
    captions: list[str]
    caption_emb: np.ndarray | None
    gt_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.centroids_cam)


def observe_sequence(sequence, segmenter, feature_backend, captioner, rng: np.random.Generator, voxel_m: float = 0.05,
                     min_points: int = 20, max_depth_m: float = 8.0, embedder=None,
                     progress: Callable[[int, int], None] | None = None) -> list[FrameObservations]:
    out = []
    for i, frame in enumerate(sequence):
        dets = segmenter(frame)
        depth = np.where(frame.depth_m < max_depth_m, frame.depth_m, 0)
        keep, cents = [], []
        for d in dets:
            pts = backproject(depth, frame.K, d.mask)
            if len(pts) < min_points:
                continue
            pts = largest_cluster(voxel_downsample(pts, voxel_m), voxel_m)
            keep.append(d)
            lo, hi = pts.min(0), pts.max(0)
            cents.append(pts.mean(0) * 0.5 + (lo + hi) / 4)  # between the surface mean and the box centre
        feats = feature_backend.extract(frame, keep, rng) if keep else np.zeros((0, feature_backend.dim), np.float32)
        caps = captioner.caption(frame, keep, rng) if keep else []
        out.append(FrameObservations(np.asarray(cents, np.float64).reshape(-1, 3), feats, caps, None,
                                     np.array([d.gt_id if d.gt_id is not None else -1 for d in keep], np.int64)))
        if progress:
            progress(i + 1, len(sequence))
    if embedder is not None:
        all_caps = [c for o in out for c in o.captions]
        emb = embedder.embed(all_caps)
        s = 0
        for o in out:
            o.caption_emb = emb[s:s + len(o)]
            s += len(o)
    return out


def corrupt_observations(obs: list[FrameObservations], outlier_frac: float, rng: np.random.Generator,
                         drop_frames: float = 0.0) -> list[FrameObservations]:
    """Replace a share of detections by outliers (random feature, caption of another detection, random
    position) and blank a share of frames (no detections). Returns new records."""
    all_caps = [c for o in obs for c in o.captions] or [""]
    out = []
    for o in obs:
        if rng.random() < drop_frames:
            out.append(FrameObservations(np.zeros((0, 3)), o.features[:0], [], None if o.caption_emb is None else o.caption_emb[:0], o.gt_ids[:0]))
            continue
        n_out = int(round(len(o) * outlier_frac / max(1e-9, 1 - outlier_frac))) if len(o) else 0
        d = o.features.shape[1]
        f = rng.standard_normal((n_out, d)).astype(np.float32)
        f /= np.linalg.norm(f, axis=1, keepdims=True)
        pick = rng.integers(len(all_caps), size=n_out)
        cents = np.column_stack([rng.uniform(-3, 3, n_out), rng.uniform(-1, 1, n_out), rng.uniform(0.5, 6, n_out)])
        emb = None
        if o.caption_emb is not None:
            flat = np.concatenate([x.caption_emb for x in obs if len(x)], 0) if any(len(x) for x in obs) else o.caption_emb
            emb = np.concatenate([o.caption_emb, flat[rng.integers(len(flat), size=n_out)]], 0) if len(flat) else o.caption_emb
        out.append(FrameObservations(np.concatenate([o.centroids_cam, cents]), np.concatenate([o.features, f]),
                                     o.captions + [all_caps[i] for i in pick], emb,
                                     np.concatenate([o.gt_ids, -np.ones(n_out, np.int64)])))
    return out
