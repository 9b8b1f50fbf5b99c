"""The compression verdicts of `ssrloc eval` runs under several feature sensors, side by side (issue 50): each
sensor's runs (results.csv of evals over disjoint scenes) are pooled, and each verdict is paired over the pooled
scenes (eval's own `paired.compare`: A − B and its 95 % CI by bootstrap over scenes):

    python benchmarks/sensor_verdicts.py --mode global \\
        --sensor "rooms' sim=docs/real-sensor/streets3-rooms-sim/results.csv,docs/real-sensor/streets4-rooms-sim/results.csv" \\
        --sensor "street sim=..." --sensor "efficientnet-lite0=..."

Prints one markdown table: a row per verdict, a column per sensor; its last row counts, per sensor, the paired
verdicts classified (A, B or not separated) as the reference sensor's (`--reference`, default the last one).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pair_runs import pool  # noqa: E402

from ssrloc.experiments.paired import compare  # noqa: E402

METHODS = ("full", "pca-image", "pca-image+llmzip", "ssr", "ssr2", "oracle", "geometry-only")
COMPRESSED = ("pca-image", "pca-image+llmzip", "ssr", "ssr2")


def mean_of(rows: dict, mode: str, method: str, dims: str, metric: str) -> float:
    v = [float(r[metric]) for k, r in rows.items() if k[1:] == (mode, method, dims)]
    return float(np.mean(v)) if v else float("nan")


def paired(rows: dict, mode: str, a: tuple[str, str], b: tuple[str, str], metric: str) -> str:
    scenes = sorted({k[0] for k in rows if k[1:] == (mode, *a) and (k[0], mode, *b) in rows}, key=int)
    if not scenes:
        return "—"
    va = {s: [float(rows[(s, mode, *a)][metric])] for s in scenes}
    vb = {s: [float(rows[(s, mode, *b)][metric])] for s in scenes}
    p = compare(va, vb, a_name=a[0], b_name=b[0], mode=mode, metric=metric)
    better = metric not in ("ape_rmse_m", "frames_to_fix")  # lower is better for these
    sep = p.ci95_low > 0 or p.ci95_high < 0
    word = "" if not sep else (" **A**" if (p.delta > 0) == better else " **B**")
    return f"{p.delta:+.3f} [{p.ci95_low:+.3f}, {p.ci95_high:+.3f}]{word}"


def fewest_bytes(rows: dict, mode: str, metric: str = "success_rate") -> str:
    """The fewest mean payload bytes per object of a compressed row whose mean `metric` is ≥ 90 % of full's."""
    full = mean_of(rows, mode, "full", next(k[3] for k in rows if k[2] == "full"), metric)
    best = None
    for method in COMPRESSED:
        for dims in sorted({k[3] for k in rows if k[2] == method}, key=int):
            if mean_of(rows, mode, method, dims, metric) >= 0.9 * full:
                b = mean_of(rows, mode, method, dims, "bytes_per_object")
                if best is None or b < best[0]:
                    best = (b, f"{method}@{dims}")
    return "never" if best is None else f"{best[0]:.1f} B ({best[1]})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sensor", action="append", required=True, help="LABEL=RESULTS.csv[,RESULTS.csv...]")
    ap.add_argument("--mode", default="global")
    ap.add_argument("--dims", default="8,32")
    ap.add_argument("--reference", default=None, help="the sensor whose verdicts the others are counted against "
                    "(default: the last --sensor)")
    a = ap.parse_args()
    sensors = {}
    for spec in a.sensor:
        label, _, paths = spec.partition("=")
        sensors[label] = pool(paths.split(","), *METHODS)
    dims = a.dims.split(",")
    full_dims = {lab: next(k[3] for k in r if k[2] == "full") for lab, r in sensors.items()}
    rows = [("scenes", {lab: str(len({k[0] for k in r})) for lab, r in sensors.items()}),
            ("full R@1", {lab: f"{mean_of(r, a.mode, 'full', full_dims[lab], 'recall_at_1'):.3f}" for lab, r in sensors.items()})]
    for d in dims:
        rows.append((f"pca-image@{d} R@1", {lab: f"{mean_of(r, a.mode, 'pca-image', d, 'recall_at_1'):.3f}"
                                             for lab, r in sensors.items()}))
    for control in ("oracle", "geometry-only"):
        if any((k[2] == control) for r in sensors.values() for k in r):
            rows.append((f"{control} success", {lab: f"{mean_of(r, a.mode, control, '-', 'success_rate'):.3f}"
                                                for lab, r in sensors.items()}))
    rows.append(("full success", {lab: f"{mean_of(r, a.mode, 'full', full_dims[lab], 'success_rate'):.3f}"
                                  for lab, r in sensors.items()}))
    metrics = [("success_rate", "success"), ("recall_at_1", "R@1"), ("ape_rmse_m", "APE [m]")]
    if a.mode != "tracking":
        metrics.append(("frames_to_fix", "frames to a fix"))
    for method in ("ssr2", "ssr"):
        if not any(k[2] == method for r in sensors.values() for k in r):
            continue
        for metric, name in metrics:
            for d in dims:
                rows.append((f"{method} − pca-image+llmzip @{d}, {name}",
                             {lab: paired(r, a.mode, (method, d), ("pca-image+llmzip", d), metric)
                              for lab, r in sensors.items()}))
    for metric, name in (("success_rate", "success"), ("recall_at_1", "R@1"), ("ape_rmse_m", "APE [m]")):
        for d in dims:
            rows.append((f"text in the baseline: pca-image+llmzip − pca-image @{d}, {name}",
                         {lab: paired(r, a.mode, ("pca-image+llmzip", d), ("pca-image", d), metric) for lab, r in sensors.items()}))
    for metric, name in (("success_rate", "success"), ("recall_at_1", "R@1")):
        rows.append((f"fewest payload bytes at ≥ 90 % of full's {name}",
                     {lab: fewest_bytes(r, a.mode, metric) for lab, r in sensors.items()}))
    labels = list(sensors)
    ref = a.reference or labels[-1]
    if ref not in sensors:
        ap.error(f"--reference {ref}: not a --sensor label ({', '.join(labels)})")

    def verdict(cell: str) -> str:
        return "A" if cell.endswith("**A**") else "B" if cell.endswith("**B**") else "-"

    pairs = [vals for _, vals in rows if "[" in vals[ref]]
    rows.append((f"paired verdicts classified as {ref}'s (A, B or not separated)",
                 {lab: f"{sum(verdict(v[lab]) == verdict(v[ref]) for v in pairs if '[' in v[lab])} of "
                       f"{sum('[' in v[lab] for v in pairs)}" for lab in labels}))
    print(f"| verdict ({a.mode}; A − B, 95 % CI over scenes; **A**/**B**: the CI excludes 0) | " + " | ".join(labels) + " |")
    print("|---|" + "---|" * len(labels))
    for name, vals in rows:
        print(f"| {name} | " + " | ".join(vals[lab] for lab in labels) + " |")


if __name__ == "__main__":
    main()
