"""`ssrloc vpr`: visual place recognition / image retrieval with the map codecs, one element per image
(SSR paper, Fig. 3 and the appendix): per-image features and captions, every compression method fitted on
the database, Recall@k and mAP@k against bytes per element, JPEG / JPEG 2000 of the whole image with the
features re-extracted from the decoded pixels."""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ssrloc.compression import (DEFAULT_VECTOR_CODE, METHODS, SSRConfig, build_container, decode_container, fit, from_bytes, get_method,
                                is_reference, load_text_codec, load_text_embedder, ranking_metrics)
from ssrloc.core.errors import DatasetError, ResultError, UsageError
from ssrloc.core.io import atomic_output, check_output
from ssrloc.core.types import Progress
from ssrloc.mapping import make_caption_backend, make_feature_backend
from ssrloc.mapping.features import check_device
from ssrloc.scenes import load_dataset
from ssrloc.scenes.vpr import VPRDataset, read_vpr_dataset

from .localize import CaptionCache
from .profile import Settings, as_settings, load_profile
from .provenance import dataset_fingerprint, run_record, write_settings_json
from .settings import DEFAULTS

KS = (1, 5, 10)
KB_TABLE_METHODS = ("ssr", "pca-image+llmzip", "pca-image", "jpeg", "jp2", "hyperprior")  # the KB-to-reach table
IMAGE_RATIOS = ("jpeg", "jp2", "hyperprior")  # image codecs whose KB is also given over SSR's


def _heading(world_from_cam: np.ndarray) -> np.ndarray:
    """Yaw of each camera's optical axis (OpenCV z) in the world's xy plane."""
    z = world_from_cam[:, :3, 2]
    return np.arctan2(z[:, 1], z[:, 0])


def scene_vpr_dataset(root: Path, stride: int = 2) -> VPRDataset:
    """An ssrloc / Replica / KITTI dataset as a place-recognition set: database = the map traversal's frames,
    queries = the query traversal's (every `stride`-th); positives within the kind's vpr_positive_m and
    vpr_positive_deg of ground-truth camera position and heading."""
    ds = load_dataset(root)
    prof = load_profile(ds.kind, None)
    m, q = ds.traversal(None, "map"), ds.traversal(None, "query")
    if m is q:
        raise DatasetError(f"{root}: place recognition needs a map and a separate query traversal")
    mi, qi = np.arange(0, len(m), stride), np.arange(0, len(q), stride)
    pm, pq = m.world_from_cam[mi], q.world_from_cam[qi]
    dist = np.linalg.norm(pq[:, None, :3, 3] - pm[None, :, :3, 3], axis=2)
    dh = np.abs(np.angle(np.exp(1j * (_heading(pq)[:, None] - _heading(pm)[None, :]))))
    pos = (dist <= prof.eval.vpr_positive_m) & (dh <= np.deg2rad(prof.eval.vpr_positive_deg))

    def frames(seq, idx):
        return [lambda s=seq, i=int(i): s[i].rgb for i in idx]

    def captions(seq, idx):
        def run(backend, rng):
            return [backend.caption_image(seq[int(i)], rng) for i in idx]
        return run

    v = VPRDataset(f"{ds.kind.value}:{Path(root).name}", "ssrloc dataset", frames(m, mi), frames(q, qi), pos,
                   notes={"positive_m": prof.eval.vpr_positive_m, "positive_deg": prof.eval.vpr_positive_deg,
                          "stride": stride, "kind": ds.kind.value})
    v.db_captions, v.query_captions = captions(m, mi), captions(q, qi)
    v.notes["truth"] = ds.truth
    return v


def open_vpr(path: Path, stride: int = 2, split: str = "test") -> VPRDataset:
    p = Path(path)
    if (p / "scene.json").is_file() or (p / "sequences").is_dir() or (p / "traj.txt").is_file():
        return scene_vpr_dataset(p, stride)
    return read_vpr_dataset(p, split=split)


def _captions(v: VPRDataset, backend: str, device: str, rng: np.random.Generator, progress: Progress):
    """(db captions, query captions) from the backend: sim (simulated scenes), hf:<model>, or none."""
    if backend == "none":
        return [""] * len(v.db), [""] * len(v.queries)
    if backend == "sim":
        cb = make_caption_backend("sim", v.notes["truth"])
        return v.db_captions(cb, rng), v.query_captions(cb, rng)
    cb = make_caption_backend(backend, None, device=device)
    out = []
    for part, loaders in (("db", v.db), ("query", v.queries)):
        caps = []
        for i, load in enumerate(loaders):
            caps.append(cb.caption_crops([load()])[0])
            if progress:
                progress(f"caption {part}", i + 1, len(loaders))
        out.append(caps)
    return out[0], out[1]


def _features(fb, images: list[np.ndarray], label: str, progress: Progress, batch: int = 16) -> np.ndarray:
    out = []
    for s in range(0, len(images), batch):
        out.append(fb.embed_crops(images[s:s + batch]))
        if progress:
            progress(label, min(s + batch, len(images)), len(images))
    return np.concatenate(out)


@dataclass
class VPRRow:
    dataset: str
    features: str
    method: str
    dims: int | str
    bits: int | str
    quality: int | str
    bytes_per_element: float  # payload: the stored vector + caption, or the image file
    file_bytes_per_element: float  # + the codec's parameters (float32) over the database size
    recall_at_1: float
    recall_at_5: float
    recall_at_10: float
    map_at_k: float  # mAP@k with k = KS[-1]
    k: int
    map_at_1: float
    map_at_5: float


@dataclass
class VPRSummary:
    out: str
    dataset: str
    database: int
    queries: int
    queries_without_positive: int
    rows: list[dict]
    seconds: float


@dataclass
class _Element:
    id: int
    centroid: np.ndarray
    extent: np.ndarray
    crop: np.ndarray | None = None


@dataclass
class _ElementSet:
    """The database as a map of elements (one per image) for `build_container`: its byte accounting is the
    container's, header and per-record overhead included."""

    objects: list[_Element]
    features: np.ndarray
    captions: list[str]
    feature_backend: str
    caption_backend: str


def run_vpr(*, dataset: Path, out: Path, features: str = "efficientnet-lite0", captions: str = DEFAULTS.captions,
            methods: list[str] = list(DEFAULTS.vpr_methods), dims: list[int] = list(DEFAULTS.dims),
            bits: int = DEFAULTS.bits, qualities: dict[str, list[int]] | None = None, stride: int = 2,
            split: str = "test", lm: str = DEFAULTS.lm, text_codec: str = DEFAULTS.text_codec,
            text_model: str = DEFAULTS.text_model, seed: int = DEFAULTS.seed, ssr_cfg: SSRConfig | None = None,
            vector_code: str = DEFAULT_VECTOR_CODE, device: str = DEFAULTS.device, overwrite: bool = False,
            profile: "Settings | Path | None" = None, progress: Progress = None) -> VPRSummary:
    """Every method fitted on the database images, stored in a real container (vector methods) or image files
    (image methods), decoded and matched against the queries. How SSR and ssr2 train: the dataset's kind's profile
    (a simulated scene; the stages' defaults for a VPR benchmark) with `profile` (the run's Settings, or a TOML
    path) over it; ssr_cfg: a library caller's SSR config over that."""
    t0 = time.perf_counter()
    check_output(Path(out), what="out", overwrite=overwrite, inputs=[Path(dataset)])
    for m in methods:
        get_method(m, "methods")
        if METHODS[m].image and (qualities or {}).get(m):  # levels checked before any image is read
            METHODS[m].fit_sizes(qualities[m], 1)
    check_device(device)
    if features == "sim":
        raise UsageError("sim: the sim sensor describes objects, not images; use efficientnet-lite0/1/2 "
                         "or hf:<model>", param="features")
    v = open_vpr(dataset, stride, split)
    prof = as_settings(profile).resolve(v.notes.get("kind"))
    ssr_cfg = ssr_cfg or prof.ssr
    if len(v.db) < 2 or not len(v.queries):
        raise DatasetError(f"{dataset}: {len(v.db)} database and {len(v.queries)} query images; need >= 2 and >= 1")
    if not v.positives.any():
        raise ResultError(f"{dataset}: no query has a positive in the database "
                          f"({ {k: x for k, x in v.notes.items() if k != 'truth'} }); recall and mAP would "
                          "be undefined")
    needs_text = any(METHODS[m].needs_text or METHODS[m].uses_caption for m in methods)
    if needs_text and captions == "sim" and v.db_captions is None:
        raise UsageError(f"sim: {v.name} is a real dataset with no ground truth to caption from; "
                         "use hf:<model> or none", param="captions")
    rng = np.random.default_rng(seed)
    fb = make_feature_backend(features, None, device)
    db_img = [load() for load in v.db]
    q_img = db_img if v.queries is v.db else [load() for load in v.queries]
    db_f = _features(fb, db_img, "features db", progress)
    q_f = db_f if v.queries is v.db else _features(fb, q_img, "features query", progress)
    db_cap, q_cap = _captions(v, captions, device, rng, progress) if needs_text else ([], [])
    emb = load_text_embedder(text_model) if needs_text else None
    db_t = emb.embed(db_cap) if emb else None
    q_t = emb.embed(q_cap) if emb else None
    tc = None
    if any(METHODS[m].uses_caption for m in methods):
        tc = load_text_codec(text_codec, lm=lm) if text_codec.startswith("llmzip") else load_text_codec(text_codec)
    cache = CaptionCache()
    elements = _ElementSet([_Element(i + 1, np.zeros(3), np.zeros(3)) for i in range(len(db_f))], db_f,
                           db_cap or [""] * len(db_f), fb.name, captions)
    rows: list[VPRRow] = []

    def add(method, c, quality, payload, file_b, sim, nbits):
        if v.notes.get("leave_one_out"):  # every image queries the others: never retrieve itself
            sim = sim.copy()
            np.fill_diagonal(sim, -np.inf)
        r = ranking_metrics(sim, v.positives, KS)
        rows.append(VPRRow(v.name, fb.name, method, c, nbits, quality, round(payload, 2), round(file_b, 2),
                           *(round(r[f"recall@{k}"], 4) for k in KS), round(r[f"map@{KS[-1]}"], 4), KS[-1],
                           *(round(r[f"map@{k}"], 4) for k in KS[:-1])))
        return r

    text_dim = emb.dim if emb is not None else None
    for method in methods:
        m = METHODS[method]
        for group in m.sweep(dims, db_f.shape[1], text_dim, qualities):
            codec = fit(method, db_f, db_t, group, bits, ssr_cfg=ssr_cfg, seed=seed, vector_code=vector_code,
                        ssr2_cfg=prof.ssr2)
            if m.image:  # a whole image per element, stored as its own file: its bytes are the payload and the file
                for qual in group:
                    blobs = codec.encode_images(db_img, qual)
                    dec = _features(fb, codec.decode_images(blobs), f"{method} q{qual}", progress)
                    size = float(np.mean([len(b) for b in blobs]))
                    add(method, "-", qual, size, size, q_f @ dec.T, "-")
                continue
            streams = cache.encode(tc, elements.captions, progress) if m.uses_caption else None
            cont = from_bytes(build_container(elements, codec, max(group), tc, emb, db_t, caption_streams=streams))
            caps = cache.get(cont, tc, str(dataset), progress) if m.uses_caption else None
            for c in group:
                dec = decode_container(cont, c, text_codec=tc, text_embedder=emb, captions=caps)
                qm = codec.query(q_f, q_t if (m.needs_text or m.uses_caption) else None, c)
                add(method, c, "-", dec.bytes.payload_bytes, dec.bytes.file_bytes_per_object, qm @ dec.match.T, codec.bits)
    no_positive = int((~v.positives.any(1)).sum())
    table = [asdict(r) for r in rows]
    out = Path(out)
    with atomic_output(out, what="out", overwrite=overwrite, folder=True) as tmp:
        cap_bytes = float(np.mean([len(b) for b in next(iter(cache.streams.values()))])) if cache.streams else 0.0
        _write(tmp, table, v, fb.name, captions, cap_bytes, no_positive, text_codec)
        write_settings_json(tmp, run_record(as_settings(profile), [v.notes.get("kind")],
                                            {str(dataset): dataset_fingerprint(Path(dataset))}))
    return VPRSummary(str(out), v.name, len(db_f), len(q_f), no_positive, table,
                      round(time.perf_counter() - t0, 2))


def _kb_to_reach(rows: list[dict], method: str, target: float, metric: str) -> float | None:
    ok = [r["bytes_per_element"] for r in rows if r["method"] == method and r[metric] >= target]
    return min(ok) / 1000 if ok else None


def _write(tmp: Path, rows: list[dict], v: VPRDataset, features: str, captions: str, cap_bytes: float, no_positive: int,
           text_codec: str) -> None:
    with open(tmp / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    full = next((r for r in rows if is_reference(r["method"])), None)
    lines = [f"# Place recognition: {v.name} ({features}, captions {captions})", "",
             f"{len(v.db)} database images, {len(v.queries)} queries ({no_positive} without a positive, "
             f"skipped); positives: {json.dumps({k: x for k, x in v.notes.items() if k != 'truth'})}. Caption "
             f"{cap_bytes:.1f} B/element ({text_codec}) in the payload of caption methods; vector methods are stored "
             "in a .ssrz container (file bytes: the whole container over its elements), image methods as one file "
             "per image.", "",
             "| method | dims | quality | payload KB/el | file KB/el | R@1 | R@5 | R@10 | mAP@5 | mAP@10 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['dims']} | {r['quality']} | {r['bytes_per_element'] / 1000:.4f} | "
                     f"{r['file_bytes_per_element'] / 1000:.4f} | {r['recall_at_1']:.3f} | {r['recall_at_5']:.3f} | "
                     f"{r['recall_at_10']:.3f} | {r['map_at_5']:.3f} | {r['map_at_k']:.3f} |")
    if full is not None:
        lines += ["", "## KB per element to reach a share of the full feature's mAP@10 (payload)", "",
                  "| target mAP@10 | " + " | ".join(KB_TABLE_METHODS) + " | " +
                  " | ".join(f"{m} / ssr" for m in IMAGE_RATIOS) + " |",
                  "|---|" + "---:|" * (len(KB_TABLE_METHODS) + len(IMAGE_RATIOS))]
        for share in (0.8, 0.9, 0.95):
            t = share * full["map_at_k"]
            kb = {m: _kb_to_reach(rows, m, t, "map_at_k") for m in KB_TABLE_METHODS}

            def f(x):
                return "not reached" if x is None else f"{x:.3f}"

            def ratio(a, b):
                return "—" if a is None or b is None else f"{a / b:.1f}×"
            lines.append(f"| {share:.0%} of full ({t:.3f}) | " + " | ".join(f(kb[m]) for m in kb) + " | " +
                         " | ".join(ratio(kb[m], kb["ssr"]) for m in IMAGE_RATIOS) + " |")
    (tmp / "results.md").write_text("\n".join(lines) + "\n")
    _plot(rows, tmp, v.name, features)


def _plot(rows: list[dict], tmp: Path, name: str, features: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for metric, label, fname in (("map_at_k", f"mAP@{KS[-1]}", "map_vs_kb"), ("recall_at_1", "Recall@1", "r1_vs_kb")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for method in dict.fromkeys(r["method"] for r in rows):
            rr = sorted((r for r in rows if r["method"] == method), key=lambda r: r["bytes_per_element"])
            ax.plot([r["bytes_per_element"] / 1000 for r in rr], [r[metric] for r in rr],
                    marker="o" if len(rr) > 1 else "*", ms=4 if len(rr) > 1 else 9, label=method)
        ax.set_xscale("log")
        ax.set_xlabel("KB per element (payload)")
        ax.set_ylabel(label)
        ax.set_title(f"{name} — {features}", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(tmp / f"{fname}.png", dpi=120)
        plt.close(fig)
