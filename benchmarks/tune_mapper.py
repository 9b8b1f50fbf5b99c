"""Mapper association settings on a validation scene (never a reported one): recovered / spurious / centroid
error for a few (overlap radius, association threshold) pairs.

    python benchmarks/tune_mapper.py DATASET        # e.g. a `ssrloc scene --kind kitti --seed 100` folder
"""
import sys

import numpy as np
from dataclasses import replace
from pathlib import Path
from ssrloc.scenes import load_dataset
from ssrloc.mapping import make_segmenter, make_feature_backend, make_caption_backend, build_map, map_quality, observable_objects
from ssrloc.experiments.profile import load_profile
root = Path(sys.argv[1]); ds = load_dataset(root); seq = ds.traversals["map"]; prof = load_profile(ds.kind)
obsv = observable_objects(seq, stride=2)
GRID = [(dict(), dict()), (dict(overlap_m=0.4), dict()), (dict(overlap_m=1.0), dict()),
        (dict(overlap_m=1.0, sim_threshold=1.0), dict()), (dict(overlap_m=1.0, sim_threshold=0.9), dict()),
        (dict(overlap_m=0.7, sim_threshold=1.0), dict())]
for mk, pk in GRID:
    cfg = replace(prof.mapper, **mk); pc = replace(prof.perception, **pk)
    omap = build_map(seq, make_segmenter("auto", ds.truth, "map"), make_feature_backend("sim", ds.truth), make_caption_backend("sim", ds.truth), np.random.default_rng(0), cfg, pc)
    q = map_quality(omap, ds.truth, prof.eval.match_radius_m, obsv)
    print(mk, pk, f"objects {len(omap)} recovered {q.recovered:.3f} spurious {q.spurious_frac:.3f} err {q.median_centroid_error_m:.3f}", flush=True)
