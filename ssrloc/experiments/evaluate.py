"""`ssrloc eval` and `ssrloc demo`: map once, fit each method once, localize every (method, dims, seed)."""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.compression import METHODS, from_bytes, get_method, load_text_embedder, retrieval_metrics, similarity_replication
from ssrloc.core.errors import UsageError
from ssrloc.core.io import atomic_output, check_output
from ssrloc.core.types import Progress

from .compress import compress_map
from .localize import CaptionCache, check_particles, decode_map, open_query, perceive_query, run_localization
from .make_map import MapSummary, map_dataset
from .report import plot_ape_vs_bytes, results_markdown
from .settings import DEFAULTS

CSV_COLUMNS = ["method", "dims", "bits", "bytes_per_object", "ape_rmse_m", "ape_std_m", "success_rate", "recall_at_1",
               "map_at_k", "seeds", "vector_bytes", "caption_bytes", "similarity_corr", "file_bytes_per_object"]


@dataclass
class EvalSummary:
    report_dir: str
    rows: list[dict]
    map: MapSummary
    seconds: float
    caption_decodes: int
    rrd: str | None = None


def _sizes(method: str, dims: list[int], feature_dim: int, qualities: dict[str, list[int]]) -> list[list[int]]:
    """Groups of sizes that share one fitted codec: a nested method fits all dims at once."""
    m = get_method(method, "--methods")
    if method == "full":
        return [[feature_dim]]
    sizes = qualities[method] if m.image else dims
    return [list(sizes)] if m.nested else [[c] for c in sizes]


def evaluate(*, dataset: Path, out: Path, methods: list[str] = list(DEFAULTS.methods), dims: list[int] = list(DEFAULTS.dims),
             features: str = DEFAULTS.features, captions: str = DEFAULTS.captions, segmenter: str = DEFAULTS.segmenter,
             bits: int = DEFAULTS.bits, seeds: int = DEFAULTS.seeds, particles: int = DEFAULTS.particles,
             global_init: bool = False, rrd_for: tuple[str, int] | None = None, qualities: dict[str, list[int]] | None = None,
             lm: str = DEFAULTS.lm, text_model: str = DEFAULTS.text_model, overwrite: bool = False,
             progress: Progress = None) -> EvalSummary:
    """`qualities`: per image method (jpeg: JPEG quality, jp2: PSNR dB), used instead of `dims`."""
    qualities = {"jpeg": list(DEFAULTS.jpeg_qualities), "jp2": list(DEFAULTS.jp2_qualities), **(qualities or {})}
    for m in methods:
        get_method(m, "--methods")
    if seeds < 1:
        raise UsageError(f"--seeds: must be >= 1, got {seeds}")
    check_particles(particles)
    dataset, out = Path(dataset), Path(out)
    check_output(out, what="--out", overwrite=overwrite, inputs=[dataset])
    ds, seq, prof = open_query(dataset, None)
    t0 = time.perf_counter()
    omap, map_summary = map_dataset(dataset=dataset, out=None, features=features, captions=captions, segmenter=segmenter,
                                    progress=progress)
    map_gt = np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects])
    needs_text = any(METHODS[m].needs_text for m in methods)
    embedder = load_text_embedder(text_model) if needs_text else None
    perceived = perceive_query(ds, seq, prof, features=features, captions=captions, segmenter=segmenter, embedder=embedder,
                               progress=progress)
    seen = [o for o in perceived.observations if len(o)]
    qf = np.concatenate([o.features for o in seen], 0)
    qe = np.concatenate([o.caption_emb for o in seen], 0) if needs_text else None
    qg = np.concatenate([o.gt_ids for o in seen], 0)
    cache = CaptionCache()
    rows = []
    with atomic_output(out, what="--out", overwrite=overwrite, inputs=[dataset], folder=True) as tmp:
        rrd_path = None
        for method in methods:
            for group in _sizes(method, dims, omap.features.shape[1], qualities):
                data, _ = compress_map(object_map=omap, method=method, dims=group, bits=bits, lm=lm, text_model=text_model,
                                       progress=progress)
                cont = from_bytes(data)
                for c in group:
                    decoded = decode_map(cont, None if method == "full" else c, lm=lm, text_model=text_model, cache=cache)
                    qm = decoded.query(qf, qe)
                    ret = retrieval_metrics(qm, qg, decoded.match, map_gt, k=5)
                    corr = similarity_replication(omap.features, decoded.match)
                    apes, succ = [], []
                    for s in range(seeds):
                        rrd = None
                        if rrd_for is not None and rrd_for == (method, c) and s == 0:
                            rrd_path = f"{method}-{c}.rrd"
                            rrd = str(tmp / rrd_path)
                        res = run_localization(perceived, decoded, particles=particles, seed=s, global_init=global_init,
                                               rrd=rrd)
                        apes.append(res.metrics.ape_rmse_m)
                        succ.append(res.metrics.success_rate)
                        if progress:
                            progress(f"localize {method}@{c}", s + 1, seeds)
                    b = decoded.bytes
                    rows.append({
                        "method": method, "dims": decoded.dims, "bits": decoded.codec.bits,
                        "bytes_per_object": round(b.payload_bytes, 3), "ape_rmse_m": round(float(np.mean(apes)), 4),
                        "ape_std_m": round(float(np.std(apes)), 4), "success_rate": round(float(np.mean(succ)), 4),
                        "recall_at_1": round(ret["recall_at_1"], 4), "map_at_k": round(ret["map_at_5"], 4), "seeds": seeds,
                        "vector_bytes": round(b.vector_bytes, 3), "caption_bytes": round(b.caption_bytes, 3),
                        "similarity_corr": round(corr, 4), "file_bytes_per_object": round(b.file_bytes_per_object, 3)})
        with open(tmp / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, CSV_COLUMNS)
            w.writeheader()
            w.writerows(rows)
        (tmp / "results.md").write_text(results_markdown(rows, map_summary, global_init))
        plot_ape_vs_bytes(rows, tmp / "ape_vs_kb.png", title=f"{dataset.name}: APE vs memory per object")
    return EvalSummary(str(out), rows, map_summary, round(time.perf_counter() - t0, 2), cache.decodes,
                       None if rrd_path is None else str(out / rrd_path))

