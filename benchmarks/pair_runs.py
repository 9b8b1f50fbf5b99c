"""Pair one method's rows of two `ssrloc eval` runs over the same scenes and filter seeds (an ablation run beside the
main one: another profile, the same maps), per size: A − B over the scenes and its 95 % CI by bootstrap over them (eval's own `paired.compare`).

    python benchmarks/pair_runs.py A/results.csv B/results.csv --method ssr2

Equal R@1 in both (it does not depend on the filter) says the two runs fitted the same codecs.

With `--against B`, two methods instead: every results.csv given is pooled (runs over disjoint scenes: a benchmark
grown by more scenes later), and METHOD − B is paired over all their scenes at each size, each scene's seed mean one
unit of the bootstrap over scenes:

    python benchmarks/pair_runs.py RUN1/results.csv RUN2/results.csv --method ssr2 --against pca-image+llmzip

`--against-runs` takes B's rows from other runs of the same scenes (an ablation of METHOD run alone); B may be a
control or the oracle (`eval --oracle`), one row per scene paired against every size of METHOD:

    python benchmarks/pair_runs.py NEW/results.csv --method ssr2 --against pca-image+llmzip --against-runs RUN1/results.csv RUN2/results.csv
    python benchmarks/pair_runs.py RUN/results.csv --method ssr2 --against oracle --against-runs ORACLE_RUN/results.csv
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
    ap.add_argument("runs", nargs="+", help="results.csv of run A and of run B (with --against: any number, pooled)")
    ap.add_argument("--method", default="ssr2")
    ap.add_argument("--against", default=None, help="pair --method against this method over the pooled runs")
    ap.add_argument("--against-runs", nargs="+", default=None,
                    help="take --against's rows from these runs instead (its rows of another eval of the same scenes)")
    ap.add_argument("--metrics", default="success_rate,ape_rmse_m,recall_at_1")
    args = ap.parse_args()
    if args.against is not None:
        return against(args)
    if len(args.runs) != 2:
        raise SystemExit(f"error: runs: need A and B (two results.csv), got {len(args.runs)}")
    args.a, args.b = args.runs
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


def pool(paths: list[str], *methods: str) -> dict:
    """`methods`' rows of runs over disjoint scenes, keyed as `load` keys them."""
    rows: dict = {}
    for path in paths:
        for k, r in load(path).items():
            if k[2] not in methods:  # the other methods: not pooled here
                continue
            if k in rows:
                raise SystemExit(f"error: {path}: scene {k[0]} {k[2]}@{k[3]} ({k[1]}) is in an earlier run too")
            rows[k] = r
    return rows


def against(args) -> None:
    rows = {**pool(args.runs, args.method), **pool(args.against_runs or args.runs, args.against)}
    sizes = sorted({k[1:2] + k[3:] for k in rows if k[2] == args.method}, key=lambda k: (k[0], int(k[1]) if k[1].isdigit() else 0))
    if not sizes:
        raise SystemExit(f"error: no {args.method} rows in {', '.join(args.runs)}")

    def b_row(s: str, mode: str, dims: str):  # B at the same size; a control or the oracle has one size, "-"
        return rows.get((s, mode, args.against, dims)) or rows.get((s, mode, args.against, "-"))

    for mode, dims in sizes:
        scenes = sorted({k[0] for k in rows if k[1] == mode and k[3] == dims and k[2] == args.method
                         and b_row(k[0], mode, dims) is not None}, key=int)
        if not scenes:
            raise SystemExit(f"error: no {args.against}@{dims} rows beside {args.method}@{dims} ({mode})")
        for metric in args.metrics.split(","):
            if any(b_row(s, mode, dims)[metric] == "nan" for s in scenes):  # a control retrieves nothing
                continue
            va = {s: [float(rows[(s, mode, args.method, dims)][metric])] for s in scenes}
            vb = {s: [float(b_row(s, mode, dims)[metric])] for s in scenes}
            p = compare(va, vb, a_name=args.method, b_name=args.against, mode=mode, metric=metric)
            b_name = args.against if b_row(scenes[0], mode, dims)["dims"] == "-" else f"{args.against}@{dims}"
            print(f"{mode} {args.method}@{dims} - {b_name} {metric}: {np.mean(list(va.values())):.4f} - "
                  f"{np.mean(list(vb.values())):.4f} = {p.delta:+.4f} [{p.ci95_low:+.4f}, {p.ci95_high:+.4f}]  "
                  f"({p.scenes} scenes, over {p.ci_over})")


if __name__ == "__main__":
    main()
