"""Calibrate the `sim` feature sensor against efficientnet-lite0 on the same rendered scenes, and write
docs/sensor_calibration.md.

Both backends see exactly the same detections (the `sim` detector over the same frames). Per object, the
map feature is the mean of its map-traversal views (association by ground truth, so the mapper's own
errors stay out of it); queries are single views of the query traversal. Reported side by side:
- the PCA spectrum of the map features (explained variance of the top components),
- cosine of a query view to: its own object, a look-alike (same group), the same class, another class,
- R@1 of query views against the map: full features and PCA to 4, 8, 16 dims.
The weights of SimFeatureConfig were chosen on the calibration scenes (seeds 100, 101: not used for any
reported result) with --search; the table is then measured on --report-seeds.

    python benchmarks/calibrate_sensor.py                      # measure and write docs/sensor_calibration.md
    python benchmarks/calibrate_sensor.py --search             # grid-search the sim weights on seeds 100, 101
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ssrloc.experiments.make_scene import make_dataset
from ssrloc.mapping import make_segmenter
from ssrloc.mapping.features import EfficientNetFeatures, SimFeatureConfig, SimFeatures
from ssrloc.mapping.perception import PerceptionConfig, detection_points
from ssrloc.scenes import load_dataset

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Views:
    """Detections of one traversal (every `stride`-th frame) with what each backend needs."""

    frames: list  # Frame per detection (shared objects)
    dets: list
    gt: np.ndarray
    group: np.ndarray
    cls: list


def collect(root: Path, traversal: str, stride: int) -> Views:
    ds = load_dataset(root)
    seq = ds.traversals[traversal]
    seg = make_segmenter("sim", ds.truth, traversal)
    cfg = PerceptionConfig()
    frames, dets = [], []
    for i in range(0, len(seq), stride):
        f = seq[i]
        for d in seg(f):
            if d.spurious or d.gt_id is None or detection_points(f, d, cfg) is None:
                continue
            frames.append(f)
            dets.append(d)
    gt = np.array([d.gt_id for d in dets])
    return Views(frames, dets, gt, np.array([ds.truth.object(g).group or -g for g in gt]),
                 [ds.truth.object(g).cls for g in gt])


def extract(backend, v: Views, rng) -> np.ndarray:
    out = []
    for k in range(0, len(v.dets), 64):  # batch crops per chunk (frames differ: extract one by one for sim)
        chunk = range(k, min(k + 64, len(v.dets)))
        if isinstance(backend, EfficientNetFeatures):
            from ssrloc.mapping.features import crop

            out.append(backend.embed_crops([crop(v.frames[i].rgb, v.dets[i].bbox) for i in chunk]))
        else:
            out.append(np.concatenate([backend.extract(v.frames[i], [v.dets[i]], rng) for i in chunk]))
    return np.concatenate(out)


def pca_project(mapf: np.ndarray, x: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    mean = mapf.mean(0)
    _, _, vt = np.linalg.svd(mapf - mean, full_matrices=False)
    return (mapf - mean) @ vt[:c].T, (x - mean) @ vt[:c].T


def recall_at_1(mapf, ids, q, qid) -> float:
    m = mapf / np.linalg.norm(mapf, axis=1, keepdims=True)
    qq = q / np.linalg.norm(q, axis=1, keepdims=True)
    return float((ids[np.argmax(qq @ m.T, axis=1)] == qid).mean())


def stats(map_v: Views, map_f: np.ndarray, q_v: Views, q_f: np.ndarray) -> dict:
    ids = np.unique(map_v.gt)
    mapf = np.stack([map_f[map_v.gt == i].mean(0) for i in ids])
    mapf /= np.linalg.norm(mapf, axis=1, keepdims=True)
    keep = np.isin(q_v.gt, ids)
    q, qid = q_f[keep], q_v.gt[keep]
    qgroup, qcls = q_v.group[keep], np.array(q_v.cls)[keep]
    grp = {i: g for i, g in zip(map_v.gt, map_v.group)}
    cls = {i: c for i, c in zip(map_v.gt, map_v.cls)}
    mgroup, mcls = np.array([grp[i] for i in ids]), np.array([cls[i] for i in ids])
    cos = (q / np.linalg.norm(q, axis=1, keepdims=True)) @ mapf.T
    same = ids[None, :] == qid[:, None]
    look = (mgroup[None, :] == qgroup[:, None]) & ~same
    same_cls = (mcls[None, :] == qcls[:, None]) & ~same & ~look
    other = mcls[None, :] != qcls[:, None]
    _, sv, _ = np.linalg.svd(mapf - mapf.mean(0), full_matrices=False)
    ev = sv**2 / (sv**2).sum()
    out = {"objects": len(ids), "queries": int(len(q)),
           "cos_same": float(cos[same].mean()), "cos_lookalike": float(cos[look].mean()) if look.any() else float("nan"),
           "cos_same_class": float(cos[same_cls].mean()) if same_cls.any() else float("nan"),
           "cos_other": float(cos[other].mean()),
           "ev_top4": float(ev[:4].sum()), "ev_top8": float(ev[:8].sum()), "ev_top16": float(ev[:16].sum()),
           "ev_curve": ev[:32].tolist(), "r1_full": recall_at_1(mapf, ids, q, qid)}
    for c in (4, 8, 16):
        mp, qp = pca_project(mapf, q, c)
        out[f"r1_pca{c}"] = recall_at_1(mp, ids, qp, qid)
    return out


def measure(root: Path, stride: int, backends: dict) -> dict:
    mv, qv = collect(root, "map", stride), collect(root, "query", stride)
    return {name: stats(mv, extract(b, mv, np.random.default_rng(0)), qv, extract(b, qv, np.random.default_rng(1)))
            for name, b in backends.items()}


KEYS = ("cos_same", "cos_lookalike", "cos_same_class", "cos_other", "ev_top4", "ev_top8", "ev_top16",
        "r1_full", "r1_pca4", "r1_pca8", "r1_pca16")


def loss(sim: dict, ref: dict) -> float:
    return float(sum(abs(sim[k] - ref[k]) for k in KEYS))


def write_doc(results: dict[int, dict], cfg: SimFeatureConfig, path: Path, cmd: str) -> None:
    lines = ["# Calibrating the `sim` feature sensor against efficientnet-lite0", "",
             "Regenerate: `" + cmd + "`", "",
             "Both backends see the same detections (the `sim` detector on the same rendered frames of the default "
             "replica scene). Map feature per object: the mean of its map-traversal views (association by ground "
             "truth). Queries: single views of the query traversal. *look-alike*: another object of the same "
             "look-alike group (same class, colour, material, shape); *same class*: same class, not a look-alike; "
             "*other*: another class. ev_topK: share of the map features' variance in the top K principal "
             "components. R@1: the query's nearest map object is its own.", "",
             f"Sim weights (`SimFeatureConfig`, chosen on calibration seeds 100 and 101): `{asdict(cfg)}`", ""]
    for seed, r in results.items():
        s, e = r["sim"], r["efficientnet-lite0"]
        lines += [f"## scene seed {seed} ({s['objects']} objects, {s['queries']} query views)", "",
                  "| statistic | sim | efficientnet-lite0 | Δ |", "|---|---:|---:|---:|"]
        for k in KEYS:
            lines.append(f"| {k} | {s[k]:.3f} | {e[k]:.3f} | {s[k] - e[k]:+.3f} |")
        lines += ["", "PCA spectrum (explained variance of components 1..12):", "",
                  "| | " + " | ".join(str(i + 1) for i in range(12)) + " |", "|---|" + "---:|" * 12,
                  "| sim | " + " | ".join(f"{v:.3f}" for v in s["ev_curve"][:12]) + " |",
                  "| efficientnet-lite0 | " + " | ".join(f"{v:.3f}" for v in e["ev_curve"][:12]) + " |", ""]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--search", action="store_true", help="grid-search the sim weights on the calibration seeds")
    ap.add_argument("--calib-seeds", default="100,101")
    ap.add_argument("--report-seeds", default="0,1")
    ap.add_argument("--stride", type=int, default=3, help="every n-th frame")
    ap.add_argument("--out", default=str(ROOT / "docs" / "sensor_calibration.md"))
    args = ap.parse_args()
    effnet = EfficientNetFeatures()
    with tempfile.TemporaryDirectory() as tmp:
        seeds = [int(s) for s in (args.calib_seeds if args.search else args.report_seeds).split(",")]
        cache = {}
        for seed in seeds:
            root = Path(tmp) / f"replica{seed}"
            make_dataset(kind="replica", seed=seed, out=root)
            t = time.perf_counter()
            mv, qv = collect(root, "map", args.stride), collect(root, "query", args.stride)
            ref = stats(mv, extract(effnet, mv, None), qv, extract(effnet, qv, None))
            print(f"seed {seed}: efficientnet-lite0 measured in {time.perf_counter() - t:.0f} s: "
                  + ", ".join(f"{k} {ref[k]:.3f}" for k in KEYS), flush=True)
            cache[seed] = (root, mv, qv, ref)
        if args.search:
            best = None
            base = SimFeatureConfig()
            grid = {"w_common": (1.5, 2.0), "w_instance": (0.2, 0.35, 0.5), "w_view": (1.0, 1.5),
                    "w_context": (0.5, 1.0), "noise": (0.5, 1.0)}
            for values in itertools.product(*grid.values()):
                cfg = replace(base, **dict(zip(grid, values)))
                total = 0.0
                for seed, (root, mv, qv, ref) in cache.items():
                    sj = load_dataset(root).truth
                    sim = SimFeatures(sj, cfg)
                    total += loss(stats(mv, extract(sim, mv, np.random.default_rng(0)), qv,
                                        extract(sim, qv, np.random.default_rng(1))), ref)
                print(f"{dict(zip(grid, values))}: loss {total:.3f}", flush=True)
                if best is None or total < best[0]:
                    best = (total, cfg)
            print(f"best: loss {best[0]:.3f} with {asdict(best[1])}")
            return
        results = {}
        for seed, (root, mv, qv, ref) in cache.items():
            sim = SimFeatures(load_dataset(root).truth)
            results[seed] = {"sim": stats(mv, extract(sim, mv, np.random.default_rng(0)), qv,
                                          extract(sim, qv, np.random.default_rng(1))), "efficientnet-lite0": ref}
            print(f"seed {seed}: sim " + ", ".join(f"{k} {results[seed]['sim'][k]:.3f}" for k in KEYS))
        write_doc(results, SimFeatureConfig(), Path(args.out), "python benchmarks/calibrate_sensor.py")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
