"""`ssrloc eval` and `ssrloc demo`: APE against bytes per object, with the controls beside every result.

Per scene (a DATASET, or N generated scene seeds): map once, perceive the query traversal once, fit each
method once for all its sizes, decode every (method, dims) once (captions decoded once per container) and
turn every query observation into its match vector once. Then every cell (scene, method, dims, mode,
filter seed) is one localization run; cells are independent and deterministic, so `--workers N` or Ray give
the same numbers as the serial run. Rows: one per scene and an aggregate (`scene_seed` = all) with the
mean and 95 % CI across scenes; the controls `odometry-only` and `geometry-only` are always there, and a
method whose APE lies within the geometry-only CI is marked `discriminated = no`.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ssrloc.compression import (DEFAULT_VECTOR_CODE, METHODS, REFERENCE, SharedCodec, SSRConfig, from_bytes, get_method, is_reference,
                                load_text_embedder, read_codec, retrieval_metrics, similarity_replication)
from ssrloc.compression.budget import check_budget
from ssrloc.core.errors import UsageError
from ssrloc.core.io import atomic_output, check_output, final_path, strict_json
from ssrloc.core.types import Progress, SceneKind, Sequence
from ssrloc.mapping import embed_captions
from ssrloc.mapping.features import check_device, torch_device
from ssrloc.scenes import SceneConfig, load_dataset, make_scene, write_scene

from .cache import (ArtifactCache, RunCache, cache_dir, code_identity, content_digest, digest, feature_identity, float_kernels,
                    made_or_kept)
from .cells import MapEntry, SceneBundle, no_frames
from .compress import compress_map, parse_budget_proxy
from .controls import ALL_CONTROLS, CONTROLS, ORACLE, control_map, oracle
from .localize import (CaptionCache, Perceived, check_particles, decode_map, filter_map, map_use_notes, open_query, parse_mode,
                       perceive_query, perceived_observations, query_frames, run_localization, shared_query)
from .make_map import MapSummary, map_dataset
from .paired import METRICS, Paired, compare
from .profile import Settings, as_settings, load_profile
from .provenance import code_commit, dataset_fingerprint, run_record, settings_header, write_settings_json
from .report import write_report
from .settings import DEFAULTS
from .sweep import CachedRunner, Pending, Runner, SerialRunner, Streams

CSV_COLUMNS = ["kind", "scene_seed", "mode", "method", "dims", "quality", "bits", "codec", "bytes_per_object",
               "file_bytes_per_object", "vector_bytes", "caption_bytes", "ape_rmse_m", "ape_std_m", "ape_ci95_m",
               "success_rate", "converged_rate", "frames_to_converge", "frames_to_fix", "metres_to_converge",
               "fixed_within_1", "fixed_within_5", "fixed_within_20", "coverage", "p95_error_m", "jumps", "lost_switches", "reseeds",
               "false_reseeds", "recall_at_1",
               "map_at_k", "similarity_corr", "discriminated", "seeds", "scenes", "objects", "updated", "unmapped",
               "unexplained", "note"]


def commit_form() -> str:
    """How a container's record names the commit (provenance.container_record): its length is the container's."""
    commit = code_commit()
    return "not a checkout" if commit == "not a checkout" else "dirty" if commit.endswith("+dirty") else "clean"


def preparation_key(dataset: Path, prof, features: str, device: str, captions: str, segmenter: str,
                    scene_key: str | None = None) -> str:
    """The digest a scene's map ("map" + it) and perceived query ("perception" + it) are kept under, and its fitted
    codecs' containers derive from: the scene (`scene_key`, else the dataset folder's content), the parts of the kind
    profile that perceive and map (perception, mapper, sensor; eval's match radius scores the map), the feature
    backend, captioner, segmenter and the code that maps and perceives (a filter setting changes no map)."""
    return digest(scene_key or content_digest(Path(dataset)), prof.kind, prof.perception, prof.mapper, prof.sensor,
                  prof.eval, features, feature_identity(features, device), captions, segmenter,
                  code_identity("mapping", "scenes", "ssrloc/core", "ssrloc/experiments/make_map.py",
                                "ssrloc/experiments/localize.py"))


def prepare_scene(dataset: Path, scene_seed: int | str, *, methods: list[str], dims: list[int],
                  qualities: dict[str, list[int]] | None, features: str, captions: str, segmenter: str, bits: int,
                  lm: str, text_model: str, cache: CaptionCache, ssr_cfg: SSRConfig | None = None,
                  profile: Settings | Path | None = None, vector_code: str = DEFAULT_VECTOR_CODE, device: str = DEFAULTS.device,
                  progress: Progress = None, keep: tuple[str, int] | None = None,
                  shared: SharedCodec | None = None, budgets: list[float] = (), runner: Runner | None = None,
                  budget_proxy: tuple[str, str] = ("auto", "logp"), emit: Callable[[SceneBundle, list[int]], None] | None = None,
                  with_oracle: bool = False, feature_cache: Path | None = None, artifacts: ArtifactCache | None = None,
                  scene_key: str | None = None):
    """Map, perceive, fit, decode: the shared work of one scene. -> (bundle, the perceived query, the decoded
    map of (method, dims) `keep` or None) — the last two for a rerun recording.

    `emit(partial, indices)` is called as soon as each method's maps are decoded (and once for the controls):
    `partial` is the scene's bundle holding those entries at their final indices (None elsewhere), so their
    localization runs can start while the next method is fitted.

    With a `runner` and backends that compute the same numbers in any process (the `sim` sensor and captioner),
    the query traversal is perceived in a worker while this process maps the map traversal; its captions are
    embedded here, as without (the text model's rounding follows this process's threads).

    with_oracle: the `oracle` control too (association by ground-truth instance id: controls.oracle).
    feature_cache: where CNN features are kept (cache.feature_cache_dir).
    artifacts: where the map, the perceived query and each fitted codec's container are kept by digest (cache.py), so a
    re-run or an extended eval prepares only what it has not made; scene_key: the scene's identity in those digests
    (None: the digest of the dataset folder's content)."""
    ds, seq, prof = open_query(dataset, None, profile)
    base = None if artifacts is None else preparation_key(dataset, prof, features, device, captions, segmenter, scene_key)
    seen_key = None if base is None else digest("perception", base)
    beside = None
    if runner is not None and features == "sim" and captions in ("sim", "none") and \
            not (artifacts is not None and artifacts.has("perception", seen_key)):
        beside = runner.call(perceived_observations, Path(dataset), profile, features, captions, segmenter)
    try:
        omap, map_summary = made_or_kept(artifacts, "map", base and digest("map", base), lambda: map_dataset(
            dataset=dataset, out=None, features=features, captions=captions, segmenter=segmenter, device=device,
            profile=profile, progress=progress, feature_cache=feature_cache))
    except BaseException:
        if beside is not None:
            beside.cancel()
        raise
    map_gt = np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects])
    needs_text = any(METHODS[m].needs_text for m in methods) or (shared is not None and shared.codec.method.needs_text)
    embedder = load_text_embedder(text_model) if needs_text else None
    # perceived without caption embeddings (kept so), then embedded here as perceive_query would: one call for all
    obs = made_or_kept(artifacts, "perception", seen_key, lambda: beside.result() if beside is not None else perceive_query(
        ds, seq, prof, features=features, captions=captions, segmenter=segmenter, device=device, progress=progress,
        feature_cache=feature_cache).observations)
    if beside is not None:  # (another eval kept the perception meanwhile: the worker's copy is not needed)
        beside.cancel()
    if embedder is not None:
        embed_captions(obs, embedder)
    perceived = Perceived(ds, seq, obs, prof)
    seen = [o for o in obs if len(o)]
    qf = np.concatenate([o.features for o in seen], 0)
    qe = np.concatenate([o.caption_emb for o in seen], 0) if needs_text else None
    qg = np.concatenate([o.gt_ids for o in seen], 0)
    ssr_cfg = ssr_cfg or prof.ssr
    ssr2_cfg = prof.ssr2
    entries: list[MapEntry] = []
    reference = kept = None
    light = Sequence(seq.name, seq.timestamps_s, seq.world_from_cam, seq.K, seq.width, seq.height, seq.odom_prev_from_cur,
                     no_frames, seq.source, seq.kind, seq.gravity_cam, odometry_noise=seq.odometry_noise)
    bundle = SceneBundle(ds.kind.value, scene_seed, light, [o.centroids_cam for o in obs], entries, prof, len(omap),
                         map_summary)
    sent = 0
    projections: dict = {}  # the query's projections, shared by a codec's sizes (localize.shared_query)

    def flush() -> None:
        nonlocal sent
        if emit is not None and len(entries) > sent:
            emit(replace(bundle, entries=[None] * sent + entries[sent:]), list(range(sent, len(entries))))
        sent = len(entries)

    def add(label: str, cont, c: int | None, codec: str, budget: float | None = None):
        decoded = decode_map(cont, c, lm=lm, text_model=text_model, cache=cache, device=device, progress=progress)
        m = decoded.codec.method
        ret = retrieval_metrics(shared_query(decoded, qf, qe, projections, "all"), qg, decoded.match, map_gt, k=5)
        b = decoded.bytes
        entries.append(MapEntry(
            method=label, fmap=filter_map(decoded), queries=[q.match for q in query_frames(decoded, obs, projections)],
            dims="-" if m.image else budget_label(budget) if budget is not None else decoded.dims,
            quality=c if m.image else "-", bits="-" if m.image else decoded.codec.bits,
            codec=codec, bytes_per_object=round(b.payload_bytes, 3), file_bytes_per_object=round(b.file_bytes_per_object, 3),
            vector_bytes=round(b.vector_bytes, 3), caption_bytes=round(b.caption_bytes, 3),
            recall_at_1=round(ret["recall_at_1"], 4), map_at_k=round(ret["map_at_5"], 4), query_hits=ret["hits"],
            similarity_corr=round(similarity_replication(omap.features, decoded.match), 4)))
        return decoded

    text_dim = embedder.dim if embedder is not None else None
    fit_code = None if base is None else (code_identity("compression", "ssrloc/experiments/compress.py"), float_kernels())

    def fitted(method: str, group, budget, make) -> bytes:  # a codec fitted and the map encoded: a container's bytes
        # (the whole profile: a container records the settings that made it, container_record; and the form of the
        # commit it records — clean, +dirty, not a checkout — so a kept container has the bytes of a fresh one: it
        # names the commit that made it, whose compression code is this one's)
        key = None if base is None else digest("container", base, prof, fit_code, commit_form(), method, list(group),
                                               bits, lm, text_model, ssr_cfg, ssr2_cfg, vector_code, budget,
                                               budget_proxy if budget else None)
        return made_or_kept(artifacts, "container", key, make)

    for method in methods:
        m = METHODS[method]
        for group in m.sweep(dims, omap.features.shape[1], text_dim, qualities):
            data = fitted(method, group, None, lambda: compress_map(
                object_map=omap, method=method, dims=list(group), bits=bits, lm=lm, text_model=text_model, ssr_cfg=ssr_cfg,
                ssr2_cfg=ssr2_cfg, caption_cache=cache, vector_code=vector_code, profile=prof, progress=progress)[0])
            cont = from_bytes(data)
            for c in group:
                decoded = add(method, cont, c, "map")
                if m.reference:
                    reference = decoded
                if keep is not None and (method, c) == tuple(keep):
                    kept = decoded
            if budgets and m.budgetable:  # the same fit (same seed), each object at its own size
                for budget in budgets:
                    data = fitted(method, group, budget, lambda: compress_map(
                        object_map=omap, method=method, dims=list(group), bits=bits, lm=lm, text_model=text_model,
                        ssr_cfg=ssr_cfg, ssr2_cfg=ssr2_cfg, caption_cache=cache, vector_code=vector_code, budget=budget,
                        profile=prof, budget_observe=budget_proxy[0], budget_value=budget_proxy[1], progress=progress)[0])
                    add(method, from_bytes(data), None, "budget", budget)
        flush()
    if shared is not None:  # the shared codec beside the per-map fits, on the same scene
        data, _ = compress_map(object_map=omap, codec=shared, lm=lm, text_model=text_model, caption_cache=cache,
                               progress=progress)
        cont = from_bytes(data).with_codec(shared)
        sc = shared.codec
        sizes = [c for g in sc.method.sweep(dims, sc.feature_dim, text_dim) for c in g if c <= max(sc.dims)]
        for c in (sizes or [max(sc.dims)]) if sc.method.nested else list(sc.dims):
            add(f"{sc.name}:shared", cont, c, "shared")
        flush()
    if reference is None:  # the controls need the map's geometry: take it from the reference map
        data, _ = compress_map(object_map=omap, method=REFERENCE)
        reference = decode_map(from_bytes(data))
    for control in CONTROLS:
        cmap, observe = control_map(control, reference)
        entries.append(MapEntry(method=control, fmap=filter_map(cmap), queries=[q.match for q in query_frames(cmap, obs)],
                                observe=observe, codec="-"))
    if with_oracle:
        try:
            cmap = oracle(reference, map_gt)
        except ValueError as e:
            raise UsageError(f"{dataset}: {e}", param="oracle") from None
        entries.append(MapEntry(method=ORACLE, fmap=filter_map(cmap), queries=[q.match for q in query_frames(cmap, obs)],
                                codec="-"))
    flush()
    return bundle, perceived, kept


def render_scene(root: Path, kind: SceneKind, seed: int, cfg: SceneConfig, progress=None) -> None:
    """A generated scene rendered into `root` unless it is there: written to a temporary sibling and renamed, so a
    scene folder is complete or absent (the cache's scenes; two evals rendering the same one write the same bytes)."""
    if (root / "scene.json").is_file():
        return
    part = root.with_name(f".{root.name}.{os.getpid()}")
    shutil.rmtree(part, ignore_errors=True)
    write_scene(make_scene(kind, seed, cfg), part, progress=progress)
    try:
        os.replace(part, root)
    except OSError:  # another eval rendered it meanwhile: the same bytes
        shutil.rmtree(part, ignore_errors=True)


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def prepare_task(root: Path, scene_seed, render: tuple[SceneKind, SceneConfig] | None, kw: dict,
                 caption_folder: Path | None, cache_root: Path | None, scene_key: str | None,
                 threads: int) -> tuple[SceneBundle, dict]:
    """One scene rendered (`render`: its kind and size, None: a dataset) and prepared (prepare_scene, `kw`) in whichever
    process runs it — an eval worker or a Ray task — at the caller's torch thread count, so its floats are the serial
    run's. -> (bundle, counts: caption encodes / decodes, artifacts made / reused per kind, and the scene's kind and
    fingerprint: the caller need not see the folder, which a task on another node rendered on its own disk)."""
    import torch

    torch.set_num_threads(threads)
    if render is not None:
        render_scene(Path(root), render[0], scene_seed, render[1])
    captions = CaptionCache(folder=caption_folder)
    artifacts = None if cache_root is None else ArtifactCache(cache_root)
    bundle, _, _ = prepare_scene(Path(root), scene_seed, **kw, cache=captions, artifacts=artifacts, scene_key=scene_key)
    return bundle, {"encodes": captions.encodes, "decodes": captions.decodes,
                    "made": artifacts.made if artifacts else {}, "reused": artifacts.reused if artifacts else {},
                    "kind": load_dataset(Path(root)).kind, "fingerprint": dataset_fingerprint(Path(root))}


def artifact_counts(artifacts: ArtifactCache | None) -> dict:
    """{kind: {"made": n, "reused": n}} of a preparation's cached artifacts ({} without a cache)."""
    if artifacts is None:
        return {}
    return {kind: {"made": artifacts.made.get(kind, 0), "reused": artifacts.reused.get(kind, 0)}
            for kind in sorted(set(artifacts.made) | set(artifacts.reused))}


def _ci95(values: list[float]) -> float:
    """Half-width of the 95 % confidence interval of the mean (Student t), nan for fewer than 2 values."""
    from scipy.stats import t

    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if len(v) < 2:
        return float("nan")
    return float(t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))


def _r(x: float, nd: int = 4):
    return round(float(x), nd) if np.isfinite(x) else float("nan")


def scene_rows(bundle: SceneBundle, results: dict, modes: list[str], seeds: range) -> list[dict]:
    rows = []
    for mode in modes:
        for k, e in enumerate(bundle.entries):
            cells = [results[(k, mode, s)] for s in seeds]
            apes = [c["ape"] for c in cells]
            fc = [c["frames_to_converge"] for c in cells if c["frames_to_converge"] >= 0]
            rows.append({
                "kind": bundle.kind, "scene_seed": bundle.scene_seed, "mode": mode, "method": e.method, "dims": e.dims,
                "quality": e.quality, "bits": e.bits, "codec": e.codec, "bytes_per_object": e.bytes_per_object,
                "file_bytes_per_object": e.file_bytes_per_object, "vector_bytes": e.vector_bytes,
                "caption_bytes": e.caption_bytes, "ape_rmse_m": _r(np.mean(apes)), "ape_std_m": _r(np.std(apes)),
                "ape_ci95_m": _r(_ci95(apes)), "success_rate": _r(np.mean([c["success"] for c in cells])),
                "converged_rate": _r(np.mean([c["converged"] for c in cells])),
                "frames_to_converge": _r(np.mean(fc), 1) if fc else -1,
                **fix_columns(cells),
                "coverage": _r(np.mean([c["coverage"] for c in cells])), "p95_error_m": _r(np.mean([c["p95"] for c in cells])),
                "jumps": int(sum(c["jumps"] for c in cells)), "lost_switches": int(sum(c["lost_switches"] for c in cells)),
                **{k: int(sum(c[k] for c in cells)) for k in ("reseeds", "false_reseeds")},
                "recall_at_1": e.recall_at_1,
                "map_at_k": e.map_at_k, "similarity_corr": e.similarity_corr, "discriminated": "-", "seeds": len(seeds),
                "scenes": 1, "objects": bundle.objects})
            use = {k: _r(float(np.nanmean([c[k] for c in cells])) if any(np.isfinite(c[k]) for c in cells)
                         else float("nan")) for k in ("updated", "unmapped", "unexplained")}
            notes = [] if not e.observe else map_use_notes(use["updated"], use["unmapped"], use["unexplained"],
                                                          bundle.profile.eval, f"the {e.method} map")
            rows[-1].update(use, note="; ".join(notes) or "-")
    return rows


FIXED_WITHIN = (1, 5, 20)  # the relocalization question: the share of starts localized within k frames


def frames_to_fix(cell: dict) -> int:
    """Frames from the start (global) or the kidnapping (kidnapped) to a correct fix; a run that never converged
    counts its whole remaining length (censored), so never fixing is the worst, not left out."""
    return cell["frames_to_converge"] if cell["frames_to_converge"] >= 0 else cell["frames_left"]


def fix_columns(cells: list[dict]) -> dict:
    """A row's relocalization columns over its runs (DESIGN §10): frames_to_fix (censored mean), metres_to_converge
    (mean over the runs that converged), fixed_within_k (share of runs converged within k frames)."""
    metres = [c["metres_to_converge"] for c in cells if np.isfinite(c["metres_to_converge"])]
    out = {"frames_to_fix": _r(np.mean([frames_to_fix(c) for c in cells]), 2),
           "metres_to_converge": _r(np.mean(metres), 3) if metres else float("nan")}
    for k in FIXED_WITHIN:
        out[f"fixed_within_{k}"] = _r(np.mean([0 <= c["frames_to_converge"] <= k for c in cells]))
    return out


def budget_label(budget: float) -> str:
    """The `dims` of a budgeted row: b<budget bytes per object>."""
    return f"b{budget:g}"


def is_budget_row(r: dict) -> bool:
    return r.get("codec") == "budget"


def row_name(method: str, dims, quality) -> str:
    """How a row is named in the paired table: method@dims, method@qQUALITY, or the method (controls, full)."""
    if dims not in ("-", None) and not (METHODS.get(method) and METHODS[method].reference):
        return f"{method}@{dims}"
    if quality not in ("-", None):
        return f"{method}@q{quality}"
    return method


def collect_units(bundle: SceneBundle, results: dict, modes: list[str], seeds: range, units: dict) -> None:
    """Per (mode, row name, metric): scene -> the row's per-unit values (per filter seed; per query for R@1)."""
    for mode in modes:
        for k, e in enumerate(bundle.entries):
            name = row_name(e.method, e.dims, e.quality)
            cells = [results[(k, mode, s)] for s in seeds]
            units.setdefault((mode, name, "ape_rmse_m"), {})[bundle.scene_seed] = [c["ape"] for c in cells]
            units.setdefault((mode, name, "success_rate"), {})[bundle.scene_seed] = [c["success"] for c in cells]
            if mode != "tracking":  # (a tracking run starts localized)
                units.setdefault((mode, name, "frames_to_fix"), {})[bundle.scene_seed] = [frames_to_fix(c) for c in cells]
            if e.query_hits is not None:
                units.setdefault((mode, name, "recall_at_1"), {})[bundle.scene_seed] = e.query_hits


def paired_table(agg: list[dict], units: dict, modes: list[str]) -> list[Paired]:
    """For every method row: paired against the controls, the full map and every other method at equal payload
    (each other method's rows whose payload is within 15 % of this one's, best APE first)."""
    out = []
    for mode in modes:
        rows = [r for r in agg if r["mode"] == mode]
        named = {row_name(r["method"], r["dims"], r["quality"]): r for r in rows}
        ref = next((n for n, r in named.items() if is_reference(r["method"])), None)
        for name, r in named.items():
            if r["method"] in ALL_CONTROLS or is_reference(r["method"]):
                continue
            against = [c for c in ALL_CONTROLS if c in named] + ([ref] if ref else [])
            peers = [(n, x) for n, x in named.items() if x["method"] not in ALL_CONTROLS and not is_reference(x["method"])
                     and x["method"] != r["method"] and r["bytes_per_object"] > 0
                     and abs(x["bytes_per_object"] - r["bytes_per_object"]) <= 0.15 * r["bytes_per_object"]]
            against += [n for n, _ in sorted(peers, key=lambda p: (p[1]["ape_rmse_m"], p[0]))]
            if is_budget_row(r):  # the best uniform row of the same method that spends no more bytes
                uniform = [(n, x) for n, x in named.items() if x["method"] == r["method"] and not is_budget_row(x)
                           and x["bytes_per_object"] <= r["bytes_per_object"] * 1.02]
                if uniform:
                    against.append(min(uniform, key=lambda p: (-p[1]["success_rate"], p[1]["ape_rmse_m"], p[0]))[0])
            for b in against:
                for metric in METRICS:
                    if (mode, name, metric) in units and (mode, b, metric) in units:
                        p = compare(units[(mode, name, metric)], units[(mode, b, metric)], a_name=name, b_name=b,
                                    mode=mode, metric=metric)
                        if p is not None:
                            out.append(p)
    return out


def aggregate(rows: list[dict]) -> list[dict]:
    """One row per (mode, method, dims, quality) over scenes: means, std and 95 % CI across scenes (across
    filter seeds when there is one scene), and `discriminated` against geometry-only."""
    keys = list(dict.fromkeys((r["mode"], r["method"], r["dims"], r["quality"], r["codec"]) for r in rows))
    out = []
    for key in keys:
        rs = [r for r in rows if (r["mode"], r["method"], r["dims"], r["quality"], r["codec"]) == key]
        if len(rs) == 1:
            a = dict(rs[0], scene_seed="all")
        else:
            apes = [r["ape_rmse_m"] for r in rs]
            a = dict(rs[0], scene_seed="all", scenes=len(rs), ape_rmse_m=_r(np.mean(apes)), ape_std_m=_r(np.std(apes)),
                     ape_ci95_m=_r(_ci95(apes)), objects=int(np.mean([r["objects"] for r in rs])))
            a["jumps"] = int(sum(r["jumps"] for r in rs))
            for col in ("lost_switches", "reseeds", "false_reseeds"):
                a[col] = int(sum(r[col] for r in rs))
            notes = [f"scene {r['scene_seed']}: {r['note']}" for r in rs if r["note"] != "-"]
            a["note"] = "; ".join(notes) or "-"
            for col in ("bytes_per_object", "file_bytes_per_object", "vector_bytes", "caption_bytes", "success_rate",
                        "converged_rate", "coverage", "p95_error_m", "recall_at_1", "map_at_k", "similarity_corr",
                        "updated", "unmapped", "unexplained", "frames_to_fix", "metres_to_converge",
                        *(f"fixed_within_{k}" for k in FIXED_WITHIN)):
                vals = [r[col] for r in rs if isinstance(r[col], (int, float)) and np.isfinite(r[col])]
                a[col] = _r(np.mean(vals), 4) if vals else float("nan")
            fc = [r["frames_to_converge"] for r in rs if r["frames_to_converge"] >= 0]
            a["frames_to_converge"] = _r(np.mean(fc), 1) if fc else -1
        out.append(a)
    return out


def mark_discriminated(agg: list[dict], paired: list[Paired]) -> None:
    """`discriminated`: the row's APE is separated from geometry-only's (association by position alone) by the
    paired CI (yes), or not (no)."""
    by = {(p.mode, p.a, p.b): p for p in paired if p.metric == "ape_rmse_m"}
    for a in agg:
        if a["method"] in ALL_CONTROLS:
            continue
        p = by.get((a["mode"], row_name(a["method"], a["dims"], a["quality"]), CONTROLS[1]))
        if p is not None:
            a["discriminated"] = "yes" if p.separated else "no"


SUCCESS_SHARE = 0.9  # the frontier's success criterion: a share of the full map's success rate
FIX_SHARE = 1.1  # its relocalization criterion: frames to a correct fix within this multiple of the full map's


def frontier(rows: list[dict], mode: str, tolerance: float = 0.10) -> list[dict]:
    """Per method: the fewest payload bytes/object (and, separately, file bytes/object) whose APE is within
    `tolerance` of the full map's, in `mode` (aggregate rows); and the fewest payload bytes/object whose success
    rate stays >= SUCCESS_SHARE of the full map's (budget rows included: the headline of a budgeted sweep); outside
    tracking, the fewest whose frames to a correct fix stay within FIX_SHARE x the full map's."""
    agg = [r for r in rows if r["scene_seed"] == "all" and r["mode"] == mode]
    full = next((r for r in agg if is_reference(r["method"])), None)
    if full is None:
        return []
    limit = full["ape_rmse_m"] * (1 + tolerance)
    out = []
    for method in dict.fromkeys(r["method"] for r in agg):
        if method in ALL_CONTROLS or is_reference(method):
            continue
        ok = [r for r in agg if r["method"] == method and r["ape_rmse_m"] <= limit]
        best_p = min(ok, key=lambda r: r["bytes_per_object"]) if ok else None
        best_f = min(ok, key=lambda r: r["file_bytes_per_object"]) if ok else None
        # the product's question in success terms: the fewest bytes whose success stays >= 90 % of the full map's
        keep = [r for r in agg if r["method"] == method and np.isfinite(r["success_rate"])
                and r["success_rate"] >= SUCCESS_SHARE * full["success_rate"]]
        best_s = min(keep, key=lambda r: r["bytes_per_object"]) if keep else None
        # the relocalization question (not tracking's: a tracking run starts localized): the fewest bytes whose frames
        # to a correct fix stay within FIX_SHARE x the full map's
        fix = [r for r in agg if r["method"] == method and mode != "tracking" and np.isfinite(r["frames_to_fix"])
               and r["frames_to_fix"] <= FIX_SHARE * full["frames_to_fix"] + 1e-9]
        best_x = min(fix, key=lambda r: r["bytes_per_object"]) if fix else None
        out.append({"mode": mode, "method": method, "full_ape_m": full["ape_rmse_m"], "ape_limit_m": _r(limit),
                    "payload_bytes_per_object": best_p["bytes_per_object"] if best_p else float("nan"),
                    "at_dims": (best_p["dims"] if best_p["dims"] != "-" else best_p["quality"]) if best_p else "-",
                    "file_bytes_per_object": best_f["file_bytes_per_object"] if best_f else float("nan"),
                    "file_at_dims": (best_f["dims"] if best_f["dims"] != "-" else best_f["quality"]) if best_f else "-",
                    "reached": "yes" if ok else "no",
                    "success90_payload_bytes_per_object": best_s["bytes_per_object"] if best_s else float("nan"),
                    "success90_at_dims": (best_s["dims"] if best_s["dims"] != "-" else best_s["quality"]) if best_s else "-",
                    "full_frames_to_fix": full["frames_to_fix"] if mode != "tracking" else float("nan"),
                    "fix_payload_bytes_per_object": best_x["bytes_per_object"] if best_x else float("nan"),
                    "fix_at_dims": (best_x["dims"] if best_x["dims"] != "-" else best_x["quality"]) if best_x else "-"})
    return out


@dataclass
class EvalSummary:
    report_dir: str
    rows: list[dict]
    frontier: list[dict]
    maps: list[MapSummary]
    seconds: float
    caption_decodes: int
    cells: int
    rrd: str | None = None
    caption_encodes: int = 0
    paired: list = field(default_factory=list)  # Paired comparisons (paired.py)
    reused: int = 0  # runs taken from the run cache instead of run
    cache: str | None = None  # the cache folder (None: no cache)
    artifacts: dict = field(default_factory=dict)  # per artifact kind (map, perception, container): made / reused


@dataclass
class EvalPlan:
    """What `eval` would do with its cache (`--plan`): per scene, its runs cached and to run (None: not prepared yet,
    so not known by digest)."""

    cache: str
    scenes: list[dict]  # scene, rendered, prepared, runs (of the rows prepared), cached, unprepared (methods),
    # artifacts (of map, perception: those kept)
    cached: int
    to_run: int
    unknown_scenes: int  # scenes with a method not prepared yet: its runs are not known by digest


def generated_targets(where: Path, kind: SceneKind, first: int, n: int, cfg: SceneConfig) -> list[tuple[Path, int]]:
    """The folders generated scenes are rendered into, named by the digest of what makes them (kind, seed, size, and
    the code of scenes/ and core/): a cached scene is found again."""
    ident = code_identity("scenes", "ssrloc/core")
    return [(where / f"{kind.value}-{first + i}-{digest(ident, kind, first + i, cfg)[:16]}", first + i) for i in range(n)]


def _plan(runs: RunCache, datasets: list[Path], kind: SceneKind | None, scene_seed: int, scenes: int, cfg: SceneConfig,
          prep_key, modes: list[str], seeds: range, particles, wanted, asked: set[str], artifact_key) -> EvalPlan:
    targets = ([(d, _scene_seed(d), False) for d in datasets] if datasets else
               [(r, s, True) for r, s in generated_targets(runs.root / "scenes", kind, scene_seed, scenes, cfg)])
    rows, cached, to_run, unknown = [], 0, 0, 0
    artifacts = ArtifactCache(runs.root)
    for root, seed, generated in targets:
        rendered = not generated or (root / "scene.json").is_file()
        rec = runs.read_plan(prep_key(root, kind if generated else load_dataset(root).kind, generated)) if rendered else None
        mine = [(m, d, e) for m, d, e in (rec or {"rows": {}})["rows"].values() if wanted(m, d)]
        keys = [runs.key(e, mode, s, particles) for _, _, e in mine for mode in modes for s in seeds]
        hit = sum(runs.has(x) for x in keys)
        missing = sorted(asked - {m if is_reference(m) or m in ALL_CONTROLS else f"{m}@{d}" for m, d, _ in mine})
        kept = []
        if rendered:
            base = artifact_key(root, generated)
            kept = [a for a in ("map", "perception") if artifacts.has(a, digest(a, base))]
        rows.append({"scene": seed, "rendered": rendered, "prepared": rec is not None, "runs": len(keys), "cached": hit,
                     "unprepared": missing, "artifacts": kept})
        cached, to_run, unknown = cached + hit, to_run + len(keys) - hit, unknown + bool(missing)
    return EvalPlan(str(runs.root), rows, cached, to_run, unknown)


def _scene_seed(root: Path) -> int | str:
    """The scene seed of a generated dataset (from its validated scene.json), '-' for others."""
    truth = load_dataset(root).truth
    return truth.seed if truth is not None else "-"


def evaluate(*, out: Path, dataset: Path | list[Path] | None = None, kind: str | None = None, scenes: int = DEFAULTS.scenes,
             scene_seed: int = 0, objects: int | None = None, frames: int | None = None, length_m: float | None = None,
             methods: list[str] = list(DEFAULTS.methods), dims: list[int] = list(DEFAULTS.dims),
             modes: list[str] = list(DEFAULTS.modes), features: str = DEFAULTS.features, captions: str = DEFAULTS.captions,
             segmenter: str = DEFAULTS.segmenter, bits: int = DEFAULTS.bits, seeds: int = DEFAULTS.seeds, first_seed: int = 0,
             particles: int | None = None, qualities: dict[str, list[int]] | None = None, lm: str = DEFAULTS.lm,
             text_model: str = DEFAULTS.text_model, ssr_cfg: SSRConfig | None = None,
             profile: Settings | Path | None = None, vector_code: str = DEFAULT_VECTOR_CODE, rrd_for: tuple[str, int, str] | None = None, overwrite: bool = False, runner=None,
             device: str = DEFAULTS.device, codec: Path | None = None, budgets: list[float] = (),
             budget_proxy: str = "auto:logp", with_oracle: bool = False,
             cache: Path | str | bool | None = None, plan: bool = False, progress: Progress = None) -> EvalSummary | EvalPlan:
    """Evaluate `methods` x `dims` x `modes` x `seeds` filter seeds (first_seed..first_seed + seeds − 1) on one
    DATASET (or a list of them, each a scene) or on `scenes` generated scenes of `kind` (seeds scene_seed..). `runner`: how cells run (serial by default; see sweep.py).
    budgets: mean payload bytes per object; each nested vector method gets a budgeted row per budget (`dims`
    b<B>, codec `budget`), paired against its best uniform row that spends no more bytes; budget_proxy: their
    allocator's value proxy, OBSERVE:VALUE (compress.parse_budget_proxy).
    profile: the run's Settings (kind profile <- TOML <- command line, resolved per dataset kind; the CLI's) or a TOML
    path; particles and ssr_cfg: a library caller's values over it (None: the profile's).
    A runner with more than one slot (--workers N, --ray) renders and prepares every scene as a task (prepare_task;
    benchmarks/bench_prep_pool.py), with the serial run's results; serially (or for a rerun recording, which needs the
    first scene's decoded maps here) this process prepares each scene, the next one while the last one's cells run.
    with_oracle: the `oracle` control beside the others in every mode: association by ground-truth instance id,
    the most a descriptor could give this filter (its rows pair every method against it: the headroom).
    cache: where generated scenes, each scene's map, perceived query and fitted containers, caption streams and
    finished runs are kept by digest (cache.py), so that the same call after a kill does only what is missing and an
    extended one re-uses what it can; None: $SSRLOC_CACHE, else OUT.cache beside
    `out`; False: none. plan: run nothing, write nothing: say per scene what is cached and what would run (EvalPlan).
    A scene's runs are known by digest once it has been prepared (mapped, its codecs fitted) by an eval with this
    cache; an unprepared scene's runs are all to run."""
    for m in methods:
        get_method(m, "methods")
    modes = [parse_mode(m, "mode").value for m in modes]
    if not modes:
        raise UsageError("give at least one of tracking, global, kidnapped", param="mode")
    if not isinstance(seeds, int) or seeds < 1:
        raise UsageError(f"must be >= 1, got {seeds}", param="seeds")
    if not isinstance(first_seed, int) or first_seed < 0:
        raise UsageError(f"must be >= 0, got {first_seed}", param="first_seed")
    fseeds = range(first_seed, first_seed + seeds)  # the filter seeds every cell runs with
    check_particles(particles)
    check_device(device)
    if device != "cpu" and features != "sim":
        torch_device(device)  # fail now, not after the scenes are rendered
    datasets = [] if dataset is None else [Path(d) for d in ([dataset] if isinstance(dataset, (str, Path)) else dataset)]
    if bool(datasets) == (kind is not None):
        raise UsageError("give a DATASET (or several) or `kind` (with `scenes` N), not both", param="dataset")
    if datasets and (scenes != DEFAULTS.scenes or scene_seed != 0 or any(v is not None for v in (objects, frames, length_m))):
        raise UsageError("`scenes`, `scene_seed`, `objects`, `frames` and `length_m` generate scenes; a DATASET is "
                         "one scene as it is", param="dataset")
    if len(set(d.resolve() for d in datasets)) != len(datasets):
        raise UsageError("a DATASET is given twice (paired statistics count each scene once)", param="dataset")
    nested = [METHODS[m] for m in methods if METHODS[m].budgetable]
    if budgets and not nested:
        raise UsageError("budgets choose sizes among a nested method's prefixes; give one of "
                         f"{', '.join(n for n, m in METHODS.items() if m.budgetable)} in `methods`",
                         param="budgets")
    for b in budgets:  # the rule compress applies, checked before any scene is rendered
        check_budget(nested[0], b, None)
    proxy = parse_budget_proxy(budget_proxy)
    k = SceneKind.parse(kind) if kind is not None else None
    shared = read_codec(Path(codec)) if codec is not None else None
    for d in datasets:
        open_query(d, None, profile)  # validate the datasets and the profile before any model loads
        masks = [*d.glob("instances"), *d.glob("*/instances")] if with_oracle else []  # where instance ids come from
        if with_oracle and load_dataset(d).truth is None and not any(m.is_dir() for m in masks):
            raise UsageError(f"{d} has no ground truth (no scene.json, no instances/ masks): the oracle associates "
                             "by ground-truth instance id", param="oracle")
    if shared is not None:  # never report on the scenes the codec was trained on
        trained = shared.training_seeds
        if datasets:
            tested = {}
            for d in datasets:
                truth = load_dataset(d).truth
                if truth is not None:
                    tested.setdefault(truth.kind.value, []).append(truth.seed)
        else:
            tested = {k.value: list(range(scene_seed, scene_seed + scenes))}
        overlap = sorted(s for kk, v in tested.items() for s in v if s in trained.get(kk, []))
        if overlap:
            raise UsageError(f"{codec} was trained on scene seeds {trained}; {overlap} would be tested on "
                             "its own training data: evaluate on disjoint seeds", param="codec")
    if not datasets and not 1 <= scenes <= 1000:
        raise UsageError(f"must be in 1..1000, got {scenes}", param="scenes")
    out = Path(out)
    if not plan:
        check_output(out, what="out", overwrite=overwrite, inputs=datasets)
    t0 = time.perf_counter()
    rows, maps, rrd_path, n_cells, units = [], [], None, 0, {}
    settings = as_settings(profile)
    fingerprints, kinds = {}, []
    runner = runner or SerialRunner()
    runs = None
    if cache is not False:
        runs = RunCache(cache_dir(out, None if cache in (None, True) else cache), create=not plan)
        runner = CachedRunner(runner, runs)
    elif plan:
        raise UsageError("a plan reads the cache: give --cache DIR (or drop --no-cache)", param="plan")
    captions_cache = CaptionCache(folder=None if runs is None or plan else runs.root / "captions")
    # what a scene's preparation depends on, beside its data and kind profile: its runs' digests are recorded under it
    # (not the methods, sizes or budgets: each row's digest is recorded, and a plan picks the rows it asks for)
    prep_inputs = (code_identity("ssrloc", "mcl", "mapping", "compression", "scenes"), features, captions, segmenter, bits,
                   lm, text_model, ssr_cfg, vector_code, device,
                   None if codec is None else hashlib.sha256(Path(codec).read_bytes()).hexdigest())

    def prep_key(root: Path, kind_of: SceneKind, generated: bool) -> str:
        return digest(root.name if generated else dataset_fingerprint(root), load_profile(kind_of, profile), *prep_inputs)

    if plan:
        wanted = set(methods) | set(CONTROLS) | ({ORACLE} if with_oracle else set())
        asked = {m if is_reference(m) or m in ALL_CONTROLS else f"{m}@{d}" for m in wanted
                 for d in (["-"] if is_reference(m) or m in ALL_CONTROLS else dims)}
        return _plan(runs, datasets, k, scene_seed, scenes, SceneConfig(objects=objects, frames=frames, length_m=length_m),
                     prep_key, modes, fseeds, particles,
                     lambda m, d: m in wanted and (is_reference(m) or not isinstance(d, int) or d in dims), asked,
                     lambda root, generated: preparation_key(root, load_profile(load_dataset(root).kind, profile), features,
                                                             device, captions, segmenter, root.name if generated else None))
    with atomic_output(out, what="out", overwrite=overwrite, inputs=datasets, folder=True) as tmp, \
            tempfile.TemporaryDirectory(prefix="ssrloc-scenes-") as scene_dir:
        if datasets:
            targets = [(d, _scene_seed(d)) for d in datasets]
            labels = [t[1] for t in targets]
            if len(targets) > 1 and len(set(map(str, labels))) != len(labels):  # datasets without distinct seeds
                targets = [(d, d.name if s == "-" else s) for d, s in targets]
            if len(set(str(t[1]) for t in targets)) != len(targets):
                raise UsageError(f"the datasets' scene seeds {[t[1] for t in targets]} repeat: each scene is paired by "
                                 "its seed", param="dataset")
        else:
            cfg = SceneConfig(objects=objects, frames=frames, length_m=length_m)
            targets = generated_targets(Path(scene_dir) if runs is None else runs.root / "scenes", k, scene_seed, scenes, cfg)

        def finish(si: int, bundle: SceneBundle, perceived, decoded_by_key, cells, handle) -> None:
            nonlocal rrd_path
            results = handle.result((lambda a, b: progress(f"localize scene {si + 1}/{len(targets)}", a, b))
                                    if progress else None)
            rows.extend(scene_rows(bundle, results, modes, fseeds))
            collect_units(bundle, results, modes, fseeds, units)
            if rrd_for is not None and si == 0 and decoded_by_key is not None:
                rrd_path = f"{rrd_for[0]}-{rrd_for[1]}-{rrd_for[2]}.rrd"
                run_localization(perceived, decoded_by_key, particles=particles, seed=first_seed, mode=rrd_for[2],
                                 rrd=str(tmp / rrd_path))

        prep_kw = dict(methods=methods, dims=dims, qualities=qualities, features=features, captions=captions,
                       segmenter=segmenter, bits=bits, lm=lm, text_model=text_model, ssr_cfg=ssr_cfg, profile=profile,
                       vector_code=vector_code, device=device, shared=shared, budgets=list(budgets), budget_proxy=proxy,
                       with_oracle=with_oracle, feature_cache=None if runs is None else runs.root / "features")
        artifacts = None if runs is None else ArtifactCache(runs.root)
        render = None if datasets else (k, cfg)

        def scene_key(root: Path) -> str | None:
            return root.name if not datasets else None  # a generated scene's folder is named by what made it

        def opened(root: Path, sseed, kind_of: SceneKind | None = None, fingerprint: str | None = None) -> None:
            kinds.append(kind_of or load_dataset(root).kind)  # read once: its poses are parsed
            fingerprints[f"{kinds[-1].value} {sseed}" if not datasets else str(final_path(root))] = \
                fingerprint or dataset_fingerprint(root)

        def all_cells(bundle: SceneBundle) -> list[tuple[int, str, int]]:
            return [(e, mode, s) for mode in modes for e in range(len(bundle.entries)) for s in fseeds]

        def prepared(bundle: SceneBundle, root: Path, perceived, decoded_by_key, streams: Streams) -> tuple:
            nonlocal n_cells
            maps.append(bundle.map_summary)
            if runs is not None:
                runs.write_plan(prep_key(root, kinds[-1], not datasets), bundle)
            cells = all_cells(bundle)
            n_cells += len(cells)
            return bundle, perceived, decoded_by_key, cells, streams.pending()

        pending = None
        # In the pool (--workers, --ray): every scene is rendered and prepared by a task, `ahead` scenes at a time, and
        # its cells queue behind the next scene's preparation, so every core works from the first minute and this
        # process only collects. Serially (or for a rerun recording): here, the next scene while the last one's cells run.
        in_pool = runner.slots > 1 and rrd_for is None
        try:
            if in_pool:
                threads = torch_threads()
                preps: dict[int, Pending] = {}

                def start(si: int) -> None:
                    if si < len(targets):
                        root, sseed = targets[si]
                        preps[si] = runner.call(prepare_task, root, sseed, render, prep_kw, captions_cache.folder,
                                                None if artifacts is None else artifacts.root.parent, scene_key(root),
                                                threads)

                for si in range(runner.slots):
                    start(si)
                for si, (root, sseed) in enumerate(targets):
                    try:
                        bundle, counts = preps.pop(si).result()
                    except BaseException:
                        for p in preps.values():
                            p.cancel()
                        raise
                    start(si + runner.slots)
                    captions_cache.encodes += counts["encodes"]
                    captions_cache.decodes += counts["decodes"]
                    if artifacts is not None:
                        for kk in ("made", "reused"):
                            for a, n in counts[kk].items():
                                getattr(artifacts, kk)[a] = getattr(artifacts, kk).get(a, 0) + n
                    if progress:
                        progress("prepare scenes", si + 1, len(targets))
                    opened(root, sseed, counts["kind"], counts["fingerprint"])
                    streams = Streams()
                    cells = all_cells(bundle)
                    streams.add(len(cells), runner.submit(bundle, cells, particles))
                    prev, pending = pending, (si, *prepared(bundle, root, None, None, streams))
                    if prev is not None:
                        finish(*prev)
            else:
                for si, (root, sseed) in enumerate(targets):
                    if render is not None:
                        render_scene(root, k, sseed, cfg, (lambda a, b, si=si: progress(
                            f"render scene {si + 1}/{scenes}", a, b)) if progress else None)
                    streams = Streams()
                    opened(root, sseed)

                    def emit(partial: SceneBundle, indices: list[int]) -> None:  # a method's runs start at once
                        cells = [(e, mode, s) for mode in modes for e in indices for s in fseeds]
                        streams.add(len(cells), runner.submit(partial, cells, particles))

                    try:
                        bundle, perceived, decoded_by_key = prepare_scene(
                            root, sseed, **prep_kw, cache=captions_cache, progress=progress, emit=emit,
                            runner=runner if pending is None else None,  # workers idle: perceive there
                            keep=None if rrd_for is None or si else rrd_for[:2], artifacts=artifacts,
                            scene_key=scene_key(root))
                    except BaseException:
                        streams.cancel()
                        raise
                    prev, pending = pending, (si, *prepared(bundle, root, perceived, decoded_by_key, streams))
                    if prev is not None:  # (a failure here still cancels the scene just submitted, below)
                        finish(*prev)
            if pending is not None:
                done, pending = pending, None
                finish(*done)
        finally:
            if pending is not None:
                pending[-1].cancel()
        agg = aggregate(rows)
        paired = paired_table(agg, units, modes)
        mark_discriminated(agg, paired)
        rows += agg
        front = [f for mode in modes for f in frontier(rows, mode)]
        with open(tmp / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, CSV_COLUMNS)
            w.writeheader()
            w.writerows(rows)
        with open(tmp / "frontier.csv", "w", newline="") as f:
            if front:
                w = csv.DictWriter(f, list(front[0]))
                w.writeheader()
                w.writerows(front)
        with open(tmp / "paired.csv", "w", newline="") as f:
            w = csv.DictWriter(f, list(Paired.__dataclass_fields__) + ["verdict"])
            w.writeheader()
            w.writerows(p.to_json() for p in paired)
        record = run_record(settings, kinds, fingerprints)
        record["filter_seeds"] = list(fseeds)
        if runs is not None:
            record["cache"] = str(runs.root)  # the counts, which differ between a first run and a resumed one: summary.json
        write_settings_json(tmp, record)
        write_report(tmp, rows, front, maps, modes, paired, header=settings_header(record))
        (tmp / "summary.json").write_text(json.dumps(strict_json({"frontier": front, "maps": [m.__dict__ for m in maps],
                                                             "paired": [p.to_json() for p in paired],
                                                             "budget_proxy": ":".join(proxy) if budgets else None,
                                                             "cache": None if runs is None else {
                                                                 "folder": str(runs.root), "runs_reused": runs.reused,
                                                                 "runs_executed": runs.executed,
                                                                 "artifacts": artifact_counts(artifacts)}}),
                                                     indent=1, default=str) + "\n")
    return EvalSummary(str(out), rows, front, maps, round(time.perf_counter() - t0, 2), captions_cache.decodes, n_cells,
                       None if rrd_path is None else str(out / rrd_path), captions_cache.encodes, paired,
                       runs.reused if runs else 0, None if runs is None else str(runs.root), artifact_counts(artifacts))
