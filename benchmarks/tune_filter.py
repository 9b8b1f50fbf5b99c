"""Choose a filter parameter on validation scenes (seeds 100.. : never reported).

For each value of `--param` (a field of MCLConfig: tau_spread, alpha_fast, max_inject, ...), the full
(uncompressed) map and, with `--controls`, geometry-only, in each mode, 2 filter seeds per scene; prints
APE, success rate, the share of diverged runs (APE > 10 × the success threshold), the converged runs
(mcl.metrics.convergence_frame) and ms/update. The chosen
values live in the kind's profile (ssrloc/experiments/profile.py).

    python benchmarks/tune_filter.py --kind kitti --param alpha_fast --values 0.3,0.1 \
        --seeds 100,101,102,103 --modes tracking,global,kidnapped
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from ssrloc.compression import REFERENCE, from_bytes
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.controls import geometry_only
from ssrloc.experiments.localize import decode_map, filter_map, open_query, perceive_query, query_frames
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.profile import with_particles
from ssrloc.mapping import ObjectMap
from ssrloc.mcl import MCLConfig, localize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kind", default="replica")
    ap.add_argument("--seeds", default="100,101")
    ap.add_argument("--param", default="tau_spread", choices=[f.name for f in fields(MCLConfig)])
    ap.add_argument("--values", default="0.3,0.6,1.0")
    ap.add_argument("--modes", default="tracking,global")
    ap.add_argument("--controls", action="store_true", help="also run geometry-only")
    ap.add_argument("--filter-seeds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--work", default=None, help="keep the validation scenes and maps here (reused when present)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scenes = []
        for seed in (int(s) for s in args.seeds.split(",")):
            root = Path(args.work or tmp) / f"{args.kind}{seed}"
            if not (root / "dataset" / "scene.json").is_file():
                make_dataset(kind=args.kind, seed=seed, out=root / "dataset", overwrite=True)
            if not (root / "map").is_dir():
                map_dataset(dataset=root / "dataset", out=root / "map")
            omap = ObjectMap.load(root / "map")
            root = root / "dataset"
            ds, seq, prof = open_query(root, None)
            per = perceive_query(ds, seq, prof)
            data, _ = compress_map(object_map=omap, method=REFERENCE)
            scenes.append((per, decode_map(from_bytes(data))))
            print(f"scene {args.kind} {seed}: {len(omap)} objects", flush=True)
        for value in (float(v) for v in args.values.split(",")):
            for name in ("full", "geometry-only") if args.controls else ("full",):
                for mode in args.modes.split(","):
                    ape, succ, ms, div, conv = [], [], [], [], []
                    for per, full in scenes:
                        m = full if name == "full" else geometry_only(full)
                        cfg = replace(with_particles(per.profile, args.particles), **{args.param: value})
                        thr = per.profile.eval.success_threshold_m
                        frames, fmap = query_frames(m, per.observations), filter_map(m)
                        for s in range(args.filter_seeds):
                            r = localize(per.sequence, frames, fmap, cfg, np.random.default_rng(s), mode=mode,
                                         success_threshold_m=thr)
                            ape.append(r.metrics.ape_rmse_m); succ.append(r.metrics.success_rate)
                            ms.append(r.ms_per_update); div.append(r.metrics.ape_rmse_m > 10 * thr)
                            conv.append(r.metrics.converged)
                    print(f"{args.param} {value:<6} {name:14s} {mode:9s} APE {np.mean(ape):7.3f} m  "
                          f"(median {np.median(ape):.3f}, max {np.max(ape):.3f})  success {np.mean(succ):.2f}  "
                          f"diverged {np.mean(div):.2f}  converged {sum(conv)}/{len(conv)}  {np.mean(ms):6.2f} ms/update", flush=True)


if __name__ == "__main__":
    main()
