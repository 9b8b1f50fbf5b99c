"""`ssrloc map`: build an object map from a dataset's map traversal, and score it against ground truth."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.core.errors import ResultError
from ssrloc.core.io import atomic_output, check_output
from ssrloc.core.types import Progress, progress_for
from ssrloc.mapping import (ObjectMap, build_map, make_caption_backend, make_feature_backend, make_segmenter,
                            map_quality, observable_objects)
from ssrloc.mapping.features import check_device
from ssrloc.scenes import load_dataset

from .cache import feature_cache_dir
from .profile import load_profile
from .settings import DEFAULTS


@dataclass
class MapSummary:
    out: str | None
    objects: int
    frames: int
    frames_per_s: float
    traversal: str
    features: str
    captions: str
    recovered: float | None = None  # fractions of the observable ground-truth objects
    spurious: float | None = None
    median_centroid_error_m: float | None = None
    gt_objects: int | None = None
    observable: int | None = None
    found: int | None = None


def map_dataset(*, dataset: Path, out: Path | None, features: str = DEFAULTS.features, captions: str = DEFAULTS.captions,
                segmenter: str = DEFAULTS.segmenter, traversal: str | None = None, seed: int = DEFAULTS.seed,
                with_points: bool = False, overwrite: bool = False, profile: Path | None = None,
                device: str = DEFAULTS.device, progress: Progress = None,
                feature_cache: Path | None = None) -> tuple[ObjectMap, MapSummary]:
    """Map the dataset's map traversal (or `traversal`); write the map folder `out` atomically. feature_cache: where
    CNN features are kept (cache.feature_cache_dir: this, else $SSRLOC_CACHE/features, else nowhere)."""
    dataset = Path(dataset)
    check_device(device)
    if out is not None:
        check_output(Path(out), what="out", overwrite=overwrite, inputs=[dataset])
    ds = load_dataset(dataset)
    seq = ds.traversal(traversal, "map")
    prof = load_profile(ds.kind, profile)
    seg = make_segmenter(segmenter, ds.truth, seq.name)
    fb = make_feature_backend(features, ds.truth, device, cache=feature_cache_dir(feature_cache), sim=prof.sensor)
    cb = make_caption_backend(captions, ds.truth, device=device)
    t0 = time.perf_counter()
    omap = build_map(seq, seg, fb, cb, np.random.default_rng(seed), prof.mapper, prof.perception,
                     progress_for(progress, "map"))
    dt = time.perf_counter() - t0
    if ds.truth is not None:
        t = ds.truth
        omap.scene = {"kind": t.kind.value, "seed": t.seed, "motion": t.motion, "sensor_strength": t.sensor_strength,
                      "caption_detail": t.caption_detail}
    if len(omap) == 0:
        raise ResultError(f"{dataset}: mapping '{seq.name}' found no objects (no detections survived: check depth, "
                          "intrinsics and the segmenter)")
    if out is not None:
        with atomic_output(Path(out), what="out", overwrite=overwrite, inputs=[dataset], folder=True) as tmp:
            omap.save(tmp, with_points=with_points)
    summary = MapSummary(None if out is None else str(out), len(omap), len(seq), round(len(seq) / dt, 2), seq.name,
                         features, captions)
    if ds.truth is not None and seq[0].instance_id is not None:
        q = map_quality(omap, ds.truth, prof.eval.match_radius_m, observable_objects(seq, stride=2))
        summary.recovered, summary.spurious = round(q.recovered, 4), round(q.spurious_frac, 4)
        summary.median_centroid_error_m = round(q.median_centroid_error_m, 4)
        summary.gt_objects, summary.observable, summary.found = q.gt_objects, q.observable, q.found
    return omap, summary
