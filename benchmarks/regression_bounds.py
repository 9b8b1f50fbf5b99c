"""Measure what tests/test_regression.py bounds: per row, the tracking APE of the default scene (seed 0, 2000
particles) for several filter seeds, beside its controls (odometry only; the full map with its descriptors
shuffled among its objects). The bounds in the test are set from these figures (at most 25 % over the mean of
filter seeds 0 and 1), so rerun this after any change to the filter, the mapper or a profile.

    python benchmarks/regression_bounds.py [--work /tmp/regression] [--seeds 0,1,2,3] [--kinds replica,kitti]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import perceived_of, regression_decoded  # noqa: E402

from ssrloc.experiments.controls import shuffled  # noqa: E402
from ssrloc.experiments.localize import run_localization  # noqa: E402
from ssrloc.experiments.make_map import map_dataset  # noqa: E402
from ssrloc.experiments.make_scene import make_dataset  # noqa: E402

ROWS = [("full", None), ("pca-image", 16), ("ssr", 16)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/regression"))
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--kinds", default="replica,kitti")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    for kind in a.kinds.split(","):
        root = a.work / f"{kind}0"
        if not (root / "scene.json").exists():
            make_dataset(kind=kind, seed=0, out=root)
        omap, _ = map_dataset(dataset=root, out=a.work / f"{kind}0_map", overwrite=True)
        perceived = perceived_of(root, needs_text=True)

        def ape(dec, observe=True, ss=seeds):
            return [run_localization(perceived, dec, particles=2000, seed=s, mode="tracking",
                                     observe=observe).metrics.ape_rmse_m for s in ss]

        full = regression_decoded(omap, "full", None)
        odo = ape(full, observe=False, ss=seeds[:2])
        shuf = ape(shuffled(full, np.random.default_rng(0)), ss=seeds[:1])
        print(f"{kind}: {len(omap)} objects; odometry only {np.mean(odo):.4f} m; shuffled descriptors "
              f"{shuf[0]:.4f} m", flush=True)
        for method, dims in ROWS:
            v = ape(regression_decoded(omap, method, dims))
            m01 = float(np.mean(v[:2]))
            print(f"  {kind:8s} {method:10s} {dims or '-':>4}  APE per seed "
                  f"{' / '.join(f'{x:.4f}' for x in v)}  mean(0,1) {m01:.4f}  1.25x {1.25 * m01:.3f}  "
                  f"max {max(v):.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
