"""Mapping quality against the simulator's ground truth (scene.json)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrloc.core.truth import SceneTruth

from .objectmap import ObjectMap


@dataclass(frozen=True)
class MapQuality:
    gt_objects: int
    observable: int
    found: int
    missed: int
    spurious: int
    recovered: float  # found / observable
    spurious_frac: float  # spurious / observable
    median_centroid_error_m: float


def map_quality(object_map: ObjectMap, truth: SceneTruth, match_radius_m: float,
                observable_ids: set[int] | None = None) -> MapQuality:
    """Match map objects to ground truth: by the majority instance id of their detections when known,
    else the nearest ground-truth centroid within `match_radius_m`. Extra matches of one ground-truth
    object and unmatched map objects count as spurious. `observable_ids`: the ground-truth objects the
    traversal actually saw (default: all)."""
    gt = {o.id: o.centroid for o in truth.objects}
    ids = set(gt) if observable_ids is None else set(observable_ids) & set(gt)
    radius = match_radius_m
    gt_ids = np.array(sorted(gt))
    gt_c = np.array([gt[i] for i in gt_ids]).reshape(-1, 3)
    matched: dict[int, float] = {}
    spurious = 0
    for o in object_map.objects:
        g = o.gt_id
        if g is None:
            d = np.linalg.norm(gt_c - o.centroid, axis=1)
            g = int(gt_ids[d.argmin()]) if len(d) and d.min() < radius else None
        if g is None or g not in gt or g in matched:
            spurious += 1
            continue
        matched[g] = float(np.linalg.norm(o.centroid - gt[g]))
    found = len(set(matched) & ids)
    n = max(len(ids), 1)
    errs = [e for g, e in matched.items() if g in ids]
    return MapQuality(len(gt), len(ids), found, len(ids) - found, spurious, found / n, spurious / n,
                      float(np.median(errs)) if errs else float("nan"))


def observable_objects(sequence, min_pixels: int = 400, min_frames: int = 3, stride: int = 1) -> set[int]:
    """Ground-truth ids visible with >= min_pixels in >= min_frames frames of a traversal with instance masks."""
    counts: dict[int, int] = {}
    for i in range(0, len(sequence), stride):
        inst = sequence[i].instance_id
        if inst is None:
            return set()
        ids, c = np.unique(inst, return_counts=True)
        for k, n in zip(ids, c):
            if k and n >= min_pixels:
                counts[int(k)] = counts.get(int(k), 0) + 1
    return {k for k, n in counts.items() if n >= max(1, min_frames // stride)}
