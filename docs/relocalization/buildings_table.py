"""The buildings study's table: per map row (global starts, or MODE's, mean over the scenes) frames to a fix, fixed within
1 / 5 / 20 frames, success, R@1, bytes per object; then every compressed row paired (eval's paired.compare, bootstrap
over scenes) against the full map and against pca-image+llmzip at the same dims, and pca-image@8 against the oracle,
in frames to a fix and success. Prints markdown.

    python docs/relocalization/buildings_table.py /tmp/r58/buildings/results.csv [MODE]
"""
import csv
import sys

from ssrloc.experiments.paired import compare

MODE = sys.argv[2] if len(sys.argv) > 2 else "global"
rows = [r for r in csv.DictReader(open(sys.argv[1])) if r["mode"] == MODE]
agg = [r for r in rows if r["scene_seed"] == "all"]
per = [r for r in rows if r["scene_seed"] != "all"]


def name(r):
    return r["method"] + (f"@{r['dims']}" if r["dims"] not in ("-", "512") else "")


print("| map | B/object | frames to a fix | fixed ≤ 1 / 5 / 20 | success | R@1 |")
print("|---|---:|---:|---|---:|---:|")
for r in agg:
    print(f"| {name(r)} | {float(r['bytes_per_object']):.0f} | {float(r['frames_to_fix']):.1f} | {r['fixed_within_1']} / "
          f"{r['fixed_within_5']} / {r['fixed_within_20']} | {float(r['success_rate']):.3f} | {r['recall_at_1']} |")
units = {}
for r in per:
    for m in ("frames_to_fix", "success_rate"):
        units.setdefault((name(r), m), {})[r["scene_seed"]] = [float(r[m])]
w20 = {name(r): float(r["fixed_within_20"]) for r in agg}
if "geometry-only" in w20 and w20.get("full"):
    print(f"\ngeometry-only's share fixed within 20 frames: {w20['geometry-only']:.2f} = "
          f"{w20['geometry-only'] / w20['full']:.2f} x the full map's {w20['full']:.2f}")
print("\n| A | B | frames to a fix A − B [95 % CI] | success A − B [95 % CI] |")
print("|---|---|---|---|")
compressed = [name(r) for r in agg if r["method"] not in ("full", "odometry-only", "geometry-only", "oracle")]
pairs = [(a, "full") for a in compressed]
pairs += [(a, "pca-image+llmzip@" + a.split("@")[1]) for a in compressed if "@" in a and not a.startswith("pca-image+llmzip")]
pairs += [("pca-image@8", "oracle"), ("pca-image+llmzip@8", "oracle"), ("full", "oracle"), ("geometry-only", "full")]
for a, b in pairs:
    cells = []
    for m in ("frames_to_fix", "success_rate"):
        p = compare(units.get((a, m), {}), units.get((b, m), {}), a_name=a, b_name=b, mode=MODE, metric=m) \
            if (a, m) in units and (b, m) in units else None
        cells.append("—" if p is None else f"{p.delta:+.3f} [{p.ci95_low:+.3f}, {p.ci95_high:+.3f}]")
    print(f"| {a} | {b} | {cells[0]} | {cells[1]} |")
