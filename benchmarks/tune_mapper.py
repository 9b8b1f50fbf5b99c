"""Choose a mapper setting on validation scenes (seeds 100.. : never reported): objects, recovered, spurious and
median centroid error of the map for each value of one `MapperConfig` field.

Each validation scene is rendered once (kept under --work) and perceived once; every value then runs only the
association and fusion over the same detections, so the values are compared on identical input.

    python benchmarks/tune_mapper.py --kind replica --motion handheld --seeds 100,101 --frames 900 \
        --param min_support --values 0,0.2,0.3,0.4 --work W
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.profile import load_profile
from ssrloc.mapping import MapperConfig, ObjectMapper, make_feature_backend, make_segmenter, map_quality, observable_objects
from ssrloc.mapping.captions import make_caption_backend
from ssrloc.mapping.mapper import CameraView, Observation
from ssrloc.mapping.perception import perceive
from ssrloc.scenes import load_dataset


def percepts_of(root: Path, seed: int = 0):
    """Every frame's observations (world frame) and camera view of the map traversal, perceived once."""
    ds = load_dataset(root)
    seq = ds.traversal(None, "map")
    prof = load_profile(ds.kind)
    seg, fb = make_segmenter("auto", ds.truth, seq.name), make_feature_backend("sim", ds.truth)
    rng = np.random.default_rng(seed)
    frames = []
    for frame in seq:
        ps = perceive(frame, seg, fb, prof.perception, rng)
        frames.append(([Observation.from_percept(p, frame.world_from_cam) for p in ps],
                       CameraView.of(frame, prof.perception.max_depth_m)))
    return ds, seq, prof, frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kind", default="replica")
    ap.add_argument("--motion", default="walk")
    ap.add_argument("--seeds", default="100,101")
    ap.add_argument("--frames", type=int, default=None, help="map-traversal frames of each scene")
    ap.add_argument("--param", default="min_support", choices=[f.name for f in fields(MapperConfig)])
    ap.add_argument("--values", default="0,0.2,0.3,0.4")
    ap.add_argument("--work", default=None, help="keep the validation scenes here (reused when present)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scenes = []
        for seed in (int(s) for s in args.seeds.split(",")):
            root = Path(args.work or tmp) / f"{args.kind}-{args.motion}-{seed}" / "dataset"
            if not (root / "scene.json").is_file():
                make_dataset(kind=args.kind, seed=seed, motion=args.motion, frames=args.frames, out=root, overwrite=True)
            t = time.perf_counter()
            scenes.append((seed, percepts_of(root)))
            print(f"scene {args.kind} {args.motion} {seed}: {len(scenes[-1][1][1])} frames perceived in "
                  f"{time.perf_counter() - t:.0f} s", flush=True)
        for value in args.values.split(","):
            res = []
            for seed, (ds, seq, prof, frames) in scenes:
                base = prof.mapper
                cfg = replace(base, **{args.param: type(getattr(base, args.param))(float(value))})
                m = ObjectMapper(cfg, prof.perception.voxel_m)
                for obs, view in frames:
                    m.add(obs, view)
                omap = m.finish(make_caption_backend("sim", ds.truth), np.random.default_rng(0), "sim")
                q = map_quality(omap, ds.truth, prof.eval.match_radius_m, observable_objects(seq, stride=2))
                res.append((len(omap), q.recovered, q.spurious_frac, q.median_centroid_error_m))
                print(f"  {args.param}={value} seed {seed}: objects {len(omap)} recovered {q.recovered:.3f} "
                      f"spurious {q.spurious_frac:.3f} centroid error {q.median_centroid_error_m:.3f} m", flush=True)
            a = np.array(res)
            print(f"{args.param}={value}: recovered {a[:, 1].mean():.3f} spurious {a[:, 2].mean():.3f} (max "
                  f"{a[:, 2].max():.3f}) centroid error {a[:, 3].mean():.3f} m", flush=True)


if __name__ == "__main__":
    main()
