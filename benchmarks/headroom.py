"""How much of the room a better descriptor has does a codec take? Against the `oracle` control (`eval --oracle`:
association by ground-truth instance id, the most any descriptor could give the filter), per mode and size:

- headroom = oracle − BASELINE (what a perfect descriptor would add to the baseline codec),
- gain = METHOD − BASELINE (what the method adds), and
- share = mean gain / mean headroom (the part of the headroom the method takes), with a 95 % CI by bootstrap over
  scenes (each scene's seed mean one unit, as `benchmarks/pair_runs.py --against` pairs them),

then the scenes by headroom: where a codec could win at all, and whether it does there.

    python benchmarks/headroom.py RUN1/results.csv RUN2/results.csv --method ssr2 --baseline pca-image+llmzip \\
        --oracle-runs ORACLE_RUN/results.csv [--metric success_rate]

The runs are pooled (disjoint scenes); the oracle's rows may come from another eval of the same scenes with the same
filter seeds and particles (its controls' rows then match the main run's, which this checks where both hold one).
"""
from __future__ import annotations

import argparse

import numpy as np

from pair_runs import pool
from ssrloc.experiments.controls import CONTROLS, ORACLE
from ssrloc.experiments.paired import BOOTSTRAP, compare


def share_ci(gain: np.ndarray, head: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """mean(gain) / mean(headroom) and its 95 % bootstrap CI over scenes (NaN where a resample has no headroom)."""
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(gain), (BOOTSTRAP, len(gain)))
    g, h = gain[pick].mean(1), head[pick].mean(1)
    boot = np.where(np.abs(h) > 1e-12, g / np.where(np.abs(h) > 1e-12, h, 1.0), np.nan)
    lo, hi = np.nanpercentile(boot, [2.5, 97.5])
    return float(gain.mean() / head.mean()) if abs(head.mean()) > 1e-12 else float("nan"), float(lo), float(hi)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="results.csv of the runs holding METHOD and BASELINE (pooled)")
    ap.add_argument("--method", default="ssr2")
    ap.add_argument("--baseline", default="pca-image+llmzip")
    ap.add_argument("--oracle-runs", nargs="+", default=None, help="results.csv holding the oracle rows (default: RUNS)")
    ap.add_argument("--metric", default="success_rate", choices=("success_rate", "ape_rmse_m"))
    args = ap.parse_args()
    rows = pool(args.runs, args.method, args.baseline, *CONTROLS)
    orc = pool(args.oracle_runs or args.runs, ORACLE, *CONTROLS)
    for k, r in orc.items():  # the same scenes and filter settings: every control row in both must be the same row
        if k[2] in CONTROLS and k in rows and rows[k][args.metric] != r[args.metric]:
            raise SystemExit(f"error: scene {k[0]}: {k[2]} ({k[1]}) reads {rows[k][args.metric]} in RUNS and "
                             f"{r[args.metric]} beside the oracle: not the same scenes, seeds or particles")
    sizes = sorted({(k[1], k[3]) for k in rows if k[2] == args.method}, key=lambda k: (k[0], int(k[1])))
    if not sizes:
        raise SystemExit(f"error: no {args.method} rows in {', '.join(args.runs)}")
    m = args.metric
    for mode, dims in sizes:
        scenes = sorted((k[0] for k in rows if k[1:] == (mode, args.method, dims) and (k[0], mode, args.baseline, dims) in rows
                         and (k[0], mode, ORACLE, "-") in orc), key=int)
        if not scenes:
            raise SystemExit(f"error: no scene holds {args.method}@{dims}, {args.baseline}@{dims} and the oracle ({mode})")
        x = {s: float(rows[(s, mode, args.method, dims)][m]) for s in scenes}
        b = {s: float(rows[(s, mode, args.baseline, dims)][m]) for s in scenes}
        o = {s: float(orc[(s, mode, ORACLE, "-")][m]) for s in scenes}
        one = lambda d: {s: [v] for s, v in d.items()}  # noqa: E731 — a scene's seed mean: one unit
        head = compare(one(o), one(b), a_name=ORACLE, b_name=args.baseline, mode=mode, metric=m)
        gain = compare(one(x), one(b), a_name=args.method, b_name=args.baseline, mode=mode, metric=m)
        left = compare(one(o), one(x), a_name=ORACLE, b_name=args.method, mode=mode, metric=m)
        sh = share_ci(np.array([x[s] - b[s] for s in scenes]), np.array([o[s] - b[s] for s in scenes]))
        print(f"{mode} @{dims} {m}, {len(scenes)} scenes: oracle {np.mean(list(o.values())):.4f}, {args.baseline} "
              f"{np.mean(list(b.values())):.4f}, {args.method} {np.mean(list(x.values())):.4f}")
        for name, p in (("headroom (oracle - baseline)", head), ("gain (method - baseline)", gain),
                        ("left (oracle - method)", left)):
            print(f"  {name:30s} {p.delta:+.4f} [{p.ci95_low:+.4f}, {p.ci95_high:+.4f}]")
        print(f"  {'share of the headroom taken':30s} {sh[0]:+.2f} [{sh[1]:+.2f}, {sh[2]:+.2f}]")
        order = sorted(scenes, key=lambda s: -(o[s] - b[s]) if m == "success_rate" else (o[s] - b[s]))
        print("  scene  headroom  gain    (oracle / baseline / method)")
        for s in order:
            print(f"  {s:>5}  {o[s] - b[s]:+.4f}  {x[s] - b[s]:+.4f}  ({o[s]:.3f} / {b[s]:.3f} / {x[s]:.3f})")


if __name__ == "__main__":
    main()
