"""Choose the filter's association temperature τ on validation scenes (seeds 100, 101: never reported).

For each τ, the full (uncompressed) map and geometry-only, tracking and global, 2 filter seeds per scene;
prints APE, success rate and ms/update. The chosen value is MCLConfig.tau.

    python benchmarks/tune_filter.py [--kind replica] [--taus 0.005,0.01,0.02,0.05]
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from ssrloc.compression import from_bytes
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.controls import geometry_only
from ssrloc.experiments.localize import decode_map, open_query, perceive_query
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.settings import mcl_config
from ssrloc.mcl import localize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kind", default="replica")
    ap.add_argument("--seeds", default="100,101")
    ap.add_argument("--taus", default="0.005,0.01,0.02,0.05")
    ap.add_argument("--particles", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scenes = []
        for seed in (int(s) for s in args.seeds.split(",")):
            root = Path(tmp) / f"{args.kind}{seed}"
            make_dataset(kind=args.kind, seed=seed, out=root)
            omap, _ = map_dataset(dataset=root, out=None)
            ds, seq, prof = open_query(root, None)
            per = perceive_query(ds, seq, prof)
            data, _ = compress_map(object_map=omap, method="full", dims=[1], bits=32)
            full = decode_map(from_bytes(data))
            scenes.append((per, full))
        for tau in (float(t) for t in args.taus.split(",")):
            for name in ("full", "geometry-only"):
                for mode in ("tracking", "global"):
                    ape, succ, ms = [], [], []
                    for per, full in scenes:
                        m = full if name == "full" else geometry_only(full)
                        cfg = replace(mcl_config(per.profile, args.particles), tau=tau)
                        for s in (0, 1):
                            r = localize(per.sequence, per.observations, m, m.query, cfg, np.random.default_rng(s),
                                         mode=mode, success_threshold_m=per.profile.eval.success_threshold_m)
                            ape.append(r.metrics.ape_rmse_m); succ.append(r.metrics.success_rate); ms.append(r.ms_per_update)
                    print(f"tau {tau:<6} {name:14s} {mode:9s} APE {np.mean(ape):7.3f} m  success {np.mean(succ):.2f}  "
                          f"{np.mean(ms):6.2f} ms/update", flush=True)


if __name__ == "__main__":
    main()
