"""Pair one method's rows of two `ssrloc eval` runs over the same scenes and filter seeds (an ablation run beside the
main one: another profile, the same maps), per size: per-scene A − B and a 95 % CI by bootstrap over the scenes.

    python benchmarks/pair_runs.py A/results.csv B/results.csv --method ssr2

Equal R@1 in both (it does not depend on the filter) says the two runs fitted the same codecs.
"""
from __future__ import annotations

import argparse
import csv

import numpy as np


def load(path: str) -> dict:
    with open(path) as f:
        return {(r["scene_seed"], r["mode"], r["method"], r["dims"]): r for r in csv.DictReader(f) if r["scene_seed"] != "all"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="results.csv of run A")
    ap.add_argument("b", help="results.csv of run B")
    ap.add_argument("--method", default="ssr2")
    ap.add_argument("--metrics", default="success_rate,ape_rmse_m,recall_at_1")
    ap.add_argument("--resamples", type=int, default=10_000)
    args = ap.parse_args()
    a, b = load(args.a), load(args.b)
    keys = sorted({k[1:] for k in a if k[2] == args.method and k in b})
    if not keys:
        raise SystemExit(f"error: no {args.method} rows in both {args.a} and {args.b}")
    for mode, method, dims in keys:
        scenes = sorted({k[0] for k in a if k[1:] == (mode, method, dims) and k in b}, key=int)
        for metric in args.metrics.split(","):
            va = np.array([float(a[(s, mode, method, dims)][metric]) for s in scenes])
            vb = np.array([float(b[(s, mode, method, dims)][metric]) for s in scenes])
            d = va - vb
            rng = np.random.default_rng(0)
            boot = d[rng.integers(0, len(d), (args.resamples, len(d)))].mean(1)
            print(f"{mode} {method}@{dims} {metric}: A {va.mean():.3f}  B {vb.mean():.3f}  A - B {d.mean():+.4f} "
                  f"[{np.percentile(boot, 2.5):+.4f}, {np.percentile(boot, 97.5):+.4f}]  ({len(scenes)} scenes)")


if __name__ == "__main__":
    main()
