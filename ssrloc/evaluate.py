"""`ssrloc eval` and `ssrloc demo`: map once, fit each method once, localize every (method, dims, seed)."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from .errors import UsageError
from .pipeline import Progress, _p, compress_map, decode_for, map_dataset, observe, run_localization

CSV_COLUMNS = ["method", "dims", "bits", "bytes_per_object", "ape_rmse_m", "ape_std_m", "success_rate", "recall_at_1",
               "map_at_k", "seeds", "vector_bytes", "caption_bytes", "similarity_corr"]


def evaluate(dataset: Path, out: Path, methods: list[str], dims: list[int], features: str = "sim", captions: str = "sim",
             segmenter: str = "gt", bits: int = 8, seeds: int = 3, particles: int = 2000, global_init: bool = False,
             rrd_for: tuple[str, int] | None = None, progress: Progress = None,
             qualities: dict[str, list[int]] | None = None) -> dict:
    """`qualities`: per image-codec method (jpeg: JPEG quality, jp2: PSNR dB), used instead of `dims`."""
    qualities = {"jpeg": [5, 20, 50, 90], "jp2": [20, 28, 36], **(qualities or {})}
    from ssrloc.compression import retrieval_metrics, similarity_replication
    from ssrloc.compression import load_text_embedder
    from ssrloc.compression.methods import METHODS, NESTED, USES_CAPTION
    from ssrloc.mapping import ObjectMap

    for m in methods:
        if m not in METHODS:
            raise UsageError(f"--methods: unknown method {m!r}; choose from {', '.join(METHODS)}")
    if seeds < 1:
        raise UsageError(f"--seeds: must be >= 1, got {seeds}")
    out = Path(out)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    map_dir = cache / f"map-{features.replace('/', '_').replace(':', '_')}-{captions.replace('/', '_').replace(':', '_')}"
    if (map_dir / "objects.json").is_file():
        omap = ObjectMap.load(map_dir)
        map_summary = json.loads((cache / f"{map_dir.name}.json").read_text())
    else:
        omap, map_summary = map_dataset(dataset, map_dir, features, captions, segmenter, progress=progress)
        (cache / f"{map_dir.name}.json").write_text(json.dumps(map_summary))
    map_gt = np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects])
    rows = []
    needs_text = any(m in USES_CAPTION or m == "pca-text" for m in methods)
    ds, seq, obs, kitti = observe(dataset, None, features, captions, segmenter, 0,
                                  load_text_embedder() if needs_text else None, progress)
    seen = [o for o in obs if len(o)]
    qf = np.concatenate([o.features for o in seen], 0)
    qe = np.concatenate([o.caption_emb for o in seen], 0) if needs_text else None
    qg = np.concatenate([o.gt_ids for o in seen], 0)
    for method in methods:
        dlist = [omap.features.shape[1]] if method == "full" else (qualities[method] if method in qualities else dims)
        groups = [dlist] if method in NESTED else [[c] for c in dlist]
        for group in groups:
            key = f"{method}-{'_'.join(map(str, group))}-b{bits}"
            cpath = cache / f"{map_dir.name}-{key}.ssrz"
            if cpath.is_file():
                data = cpath.read_bytes()
            else:
                data, _ = compress_map(map_dir, method, group, bits, cpath, object_map=omap, progress=progress)
            for c in group:
                decoded, _ = decode_for(data, c if method != "full" else None, str(cpath))
                qm = decoded.codec.query(qf, qe, decoded.dims)
                ret = retrieval_metrics(qm, qg, decoded.match, map_gt, k=5)
                corr = similarity_replication(omap.features, decoded.match)
                apes, succ = [], []
                for s in range(seeds):
                    rrd = None
                    if rrd_for is not None and rrd_for == (method, c) and s == 0:
                        rrd = str(out / f"{method}-{c}.rrd")
                    res = run_localization(seq, obs, decoded, kitti, particles, s, global_init, rrd, False, None)
                    apes.append(res.metrics.ape_rmse_m); succ.append(res.metrics.success_rate)
                    if progress:
                        progress(f"localize {method}@{c}", s + 1, seeds)
                vec_b = round(decoded.bytes_per_object - decoded.caption_bytes, 3)
                rows.append({
                    "method": method, "dims": decoded.dims, "bits": decoded.codec.bits,
                    "bytes_per_object": round(decoded.bytes_per_object, 3), "ape_rmse_m": round(float(np.mean(apes)), 4),
                    "ape_std_m": round(float(np.std(apes)), 4), "success_rate": round(float(np.mean(succ)), 4),
                    "recall_at_1": round(ret["recall_at_1"], 4), "map_at_k": round(ret["map_at_5"], 4), "seeds": seeds,
                    "vector_bytes": vec_b, "caption_bytes": round(decoded.bytes_per_object - vec_b, 3),
                    "similarity_corr": round(corr, 4)})
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, CSV_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    (out / "results.md").write_text(results_markdown(rows, map_summary, global_init))
    plot_ape_vs_kb(rows, out / "ape_vs_kb.png", title=f"{Path(dataset).name}: APE vs memory per object")
    return {"report_dir": str(out), "rows": rows, "map": map_summary, "seconds": round(time.perf_counter() - t0, 2),
            "rrd": str(out / f"{rrd_for[0]}-{rrd_for[1]}.rrd") if rrd_for else None}


def results_markdown(rows: list[dict], map_summary: dict, global_init: bool) -> str:
    head = ("| method | dims | bits | bytes/object | APE RMSE [m] | success | R@1 | mAP@5 | sim. corr |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    body = "".join(
        f"| {r['method']} | {r['dims']} | {r['bits']} | {r['bytes_per_object']:.1f} | {r['ape_rmse_m']:.3f} ± {r['ape_std_m']:.3f} "
        f"| {r['success_rate']:.2f} | {r['recall_at_1']:.3f} | {r['map_at_k']:.3f} | {r['similarity_corr']:.3f} |\n" for r in rows)
    note = (f"\nMap: {map_summary.get('objects')} objects from {map_summary.get('frames')} frames "
            f"({map_summary.get('features')} features, {map_summary.get('captions')} captions). "
            f"Mode: {'global' if global_init else 'tracking'}. bytes/object = vector + LLMZip caption bytes.\n")
    return head + body + note


def plot_ape_vs_kb(rows: list[dict], path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = sorted((r for r in rows if r["method"] == method), key=lambda r: r["bytes_per_object"])
        kb = np.array([r["bytes_per_object"] for r in rs]) / 1024
        ape = np.array([r["ape_rmse_m"] for r in rs])
        std = np.array([r["ape_std_m"] for r in rs])
        line = ax.errorbar(kb, ape, yerr=std, marker="o", capsize=3, label=method)
        if method == "full":  # the uncompressed reference, as a level to reach
            ax.axhline(ape[0], ls="--", lw=1, color=line[0].get_color(), alpha=0.7)
    ax.set_xscale("log")
    ax.set_xlabel("memory per object [KB] (vector + caption)")
    ax.set_ylabel("APE RMSE [m]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
