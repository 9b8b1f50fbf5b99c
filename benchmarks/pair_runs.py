"""Pair one method's rows of two `ssrloc eval` runs over the same scenes and filter seeds (an ablation run beside the
main one: another profile, the same maps), per size: A − B over the scenes and its 95 % CI by bootstrap over them (eval's own `paired.compare`).

    python benchmarks/pair_runs.py A/results.csv B/results.csv --method ssr2

Equal R@1 in both (it does not depend on the filter) says the two runs fitted the same codecs.
"""
from __future__ import annotations

import argparse
import csv

import numpy as np

from ssrloc.experiments.paired import compare


def load(path: str) -> dict:
    with open(path) as f:
        return {(r["scene_seed"], r["mode"], r["method"], r["dims"]): r for r in csv.DictReader(f) if r["scene_seed"] != "all"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="results.csv of run A")
    ap.add_argument("b", help="results.csv of run B")
    ap.add_argument("--method", default="ssr2")
    ap.add_argument("--metrics", default="success_rate,ape_rmse_m,recall_at_1")
    args = ap.parse_args()
    a, b = load(args.a), load(args.b)
    keys = sorted({k[1:] for k in a if k[2] == args.method and k in b})
    if not keys:
        raise SystemExit(f"error: no {args.method} rows in both {args.a} and {args.b}")
    for mode, method, dims in keys:
        scenes = sorted({k[0] for k in a if k[1:] == (mode, method, dims) and k in b}, key=int)
        for metric in args.metrics.split(","):
            va = {s: [float(a[(s, mode, method, dims)][metric])] for s in scenes}  # a row: its scene's seed mean
            vb = {s: [float(b[(s, mode, method, dims)][metric])] for s in scenes}
            p = compare(va, vb, a_name="A", b_name="B", mode=mode, metric=metric)
            print(f"{mode} {method}@{dims} {metric}: A {np.mean(list(va.values())):.3f}  B {np.mean(list(vb.values())):.3f}  "
                  f"A - B {p.delta:+.4f} [{p.ci95_low:+.4f}, {p.ci95_high:+.4f}]  ({p.scenes} scenes, over {p.ci_over})")


if __name__ == "__main__":
    main()
