"""Scene generation and mapping frames/s with map quality, on the default 90-object room and the default 500 m
street window (scene seed 0), sim features; efficientnet-lite0 on the room.

    python benchmarks/bench_mapping.py [--kinds replica,kitti] [--no-cnn]
"""
import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from ssrloc.experiments.make_map import map_dataset  # noqa: E402
from ssrloc.experiments.make_scene import make_dataset  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--kinds", default="replica,kitti")
ap.add_argument("--no-cnn", action="store_true", help="skip the efficientnet-lite0 run")
a = ap.parse_args()
with tempfile.TemporaryDirectory() as d:
    for kind in a.kinds.split(","):
        root = Path(d) / kind
        t = time.perf_counter()
        s = make_dataset(kind=kind, seed=0, out=root)
        dt = time.perf_counter() - t
        frames = sum(s.frames.values())
        print(f"{kind:8s} scene: {s.objects} objects, {frames} frames ({s.length_m} m) rendered+written at "
              f"{frames / dt:.1f} frames/s", flush=True)
        for feats in ("sim",) + (() if a.no_cnn or kind != "replica" else ("efficientnet-lite0",)):
            _, m = map_dataset(dataset=root, out=None, features=feats)
            print(f"{kind:8s} map {feats:18s}: {m.frames_per_s:6.1f} frames/s  {m.objects} objects  recovered "
                  f"{m.recovered:.3f} spurious {m.spurious:.3f} median centroid error {m.median_centroid_error_m:.3f} m "
                  f"({m.found}/{m.observable} observable of {m.gt_objects})", flush=True)
