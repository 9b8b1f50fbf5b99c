"""Library functions behind the CLI commands (one function per command, keyword arguments, no printing)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import UsageError

Progress = Callable[[str, int, int], None] | None


def _p(progress: Progress, label: str):
    return (lambda i, n: progress(label, i, n)) if progress else None


def parse_dims(text: str) -> list[int]:
    try:
        dims = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--dims: expected comma-separated integers, got {text!r}") from None
    if not dims or min(dims) < 1:
        raise UsageError(f"--dims: expected positive integers, got {text!r}")
    return dims


# ---------------------------------------------------------------- scene
def make_dataset(kind: str, seed: int, out: Path, path: Path | None = None, full_resolution: bool = False,
                 overwrite: bool = False, progress: Progress = None) -> dict:
    from ssrloc.scenes import SceneConfig, make_scene, write_scene

    t0 = time.perf_counter()
    scene = make_scene(kind, seed, SceneConfig(full_resolution=full_resolution), path)
    write_scene(scene, Path(out), overwrite=overwrite, progress=_p(progress, "render"))
    return {"out": str(out), "kind": kind, "seed": seed, "objects": len(scene.objects),
            "traversals": {t.name: len(t.world_from_cam) for t in scene.traversals},
            "width": scene.width, "height": scene.height, "seconds": round(time.perf_counter() - t0, 3),
            "topdown": str(Path(out) / "topdown.png")}


# ---------------------------------------------------------------- map
def map_dataset(dataset: Path, out: Path | None, features: str = "sim", captions: str = "sim", segmenter: str = "gt",
                traversal: str | None = None, seed: int = 0, progress: Progress = None, with_points: bool = False):
    from ssrloc.mapping import (MapperConfig, build_map, make_caption_backend, make_feature_backend, make_segmenter,
                                map_quality, observable_objects)
    from ssrloc.scenes import load_dataset

    ds = load_dataset(Path(dataset))
    seq = ds.traversal(traversal, "map")
    kind = ds.scene_json.get("kind") if ds.scene_json else ("kitti" if "kitti:" in seq.source else "replica")
    seg = make_segmenter(segmenter)
    fb = make_feature_backend(features, ds.scene_json)
    cb = make_caption_backend(captions, ds.scene_json)
    t0 = time.perf_counter()
    omap = build_map(seq, seg, fb, cb, np.random.default_rng(seed), MapperConfig.for_kind(kind), _p(progress, "map"))
    dt = time.perf_counter() - t0
    if out is not None:
        omap.save(Path(out), with_points=with_points)
    summary = {"objects": len(omap), "frames": len(seq), "frames_per_s": round(len(seq) / dt, 2), "traversal": seq.name,
               "features": features, "captions": captions}
    if ds.scene_json is not None:
        q = map_quality(omap, ds.scene_json, observable_objects(seq, stride=2))
        summary.update({"recovered": round(q.recovered, 4), "spurious": round(q.spurious_frac, 4),
                        "median_centroid_error_m": round(q.median_centroid_error_m, 4), "gt_objects": q.gt_objects,
                        "observable": q.observable, "found": q.found, "missed": q.missed, "spurious_objects": q.spurious})
    return omap, summary


# ---------------------------------------------------------------- compress
def compress_map(map_dir: Path, method: str, dims: list[int], bits: int, out: Path | None, seed: int = 0,
                 lm: str = "smollm2", progress: Progress = None, object_map=None) -> tuple[bytes, dict]:
    from ssrloc.compression import build_container, fit, load_text_codec, load_text_embedder
    from ssrloc.compression.methods import METHODS, NESTED, USES_CAPTION
    from ssrloc.mapping import ObjectMap

    if method not in METHODS:
        raise UsageError(f"--method: unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method not in NESTED and len(dims) > 1:
        raise UsageError(f"--dims: {method} trains one model per size; give one size per container")
    omap = object_map if object_map is not None else ObjectMap.load(Path(map_dir))
    if method in ("jpeg", "jp2") and omap.feature_backend == "sim":
        raise UsageError(f"--method {method}: re-extracting features from decoded crops needs a pixel feature backend "
                         "(map with --features efficientnet-lite0 or hf:<model>)")
    needs_text = method in USES_CAPTION or method == "pca-text"
    emb_model = load_text_embedder() if needs_text else None
    text_emb = emb_model.embed(omap.captions) if needs_text else None
    codec = fit(method, omap.features, text_emb, dims, bits, seed=seed, progress=_p(progress, f"fit {method}"))
    stored = max(codec.dims)
    text_codec = load_text_codec("llmzip", lm=lm) if method in USES_CAPTION else None
    data = build_container(omap, codec, stored, text_codec, emb_model, text_emb)
    if out is not None:
        from ssrloc.compression import write_container

        write_container(Path(out), data)
    from ssrloc.compression import from_bytes

    cont = from_bytes(data)
    cap = np.array([len(r.caption) for r in cont.records])
    vec = np.array([len(r.vector) for r in cont.records], float)
    image = method in ("jpeg", "jp2")
    bpo = {int(c): float((vec.mean() if image else codec.vector_bytes(c)) + cap.mean()) if len(cap) else 0.0 for c in codec.dims}
    return data, {"method": method, "dims": list(codec.dims), "bits": codec.bits, "bytes_per_object": bpo,
                  "vector_bytes": {int(c): float(vec.mean()) if image else codec.vector_bytes(c) for c in codec.dims},
                  "caption_bytes_mean": float(cap.mean()) if len(cap) else 0.0, "file_bytes": len(data),
                  "objects": len(omap), "train_s": round(codec.train_s, 3)}


def inspect_container(path: Path) -> dict:
    from ssrloc.compression import read_container

    c = read_container(Path(path))
    h = c.header
    return {"ok": True, "objects": len(c.records), "method": h["method"], "dims": h["stored_dims"], "fitted_dims": h["dims"],
            "bits": h["bits"], "file_bytes": Path(path).stat().st_size,
            "bytes_per_object": float(np.mean([r.payload_bytes for r in c.records])) if c.records else 0.0,
            "vector_bytes": float(np.mean([len(r.vector) for r in c.records])) if c.records else 0.0,
            "caption_bytes": float(np.mean([len(r.caption) for r in c.records])) if c.records else 0.0,
            "weights_hash": h["weights_hash"][:16], "text_codec": h["text_codec"], "feature_backend": h["feature_backend"]}


# ---------------------------------------------------------------- localize
def decode_for(container_bytes: bytes, dims: int | None, name: str = "map"):
    """Decode a container (optionally at a smaller nested prefix `dims`)."""
    from ssrloc.compression import decode_container, from_bytes, load_text_codec, load_text_embedder

    cont = from_bytes(container_bytes, name)
    h = cont.header
    if dims is not None and dims != cont.dims:
        # nested methods: the first ceil(c * bits / 8) bytes of a packed vector hold its c-prefix
        if h["method"] == "full" or h["method"] == "ae-image" or dims > cont.dims:
            raise UsageError(f"--dims: the container holds {cont.dims} dims of {h['method']}; cannot decode {dims}")
        nb = cont.codec().vector_bytes(dims)
        for r in cont.records:
            r.vector = r.vector[:nb]
        cont.header = dict(h, stored_dims=dims)
    uses_caption = h["method"] in ("ssr", "pca-image+llmzip")
    text_codec = load_text_codec("llmzip") if uses_caption else None
    emb = load_text_embedder() if uses_caption or h["method"] == "pca-text" else None
    extractor = None
    if h["method"] in ("jpeg", "jp2"):
        from ssrloc.mapping import make_feature_backend

        if h["feature_backend"] == "sim":
            raise UsageError(f"{name}: {h['method']} re-extracts features from pixels; map with --features "
                             "efficientnet-lite0 or hf:<model> (the sim sensor model has no pixels to read)")
        extractor = make_feature_backend(h["feature_backend"])
    return decode_container(cont, text_codec, emb, name, extractor), emb


def observe(dataset: Path, traversal: str | None, features: str, captions: str, segmenter: str, seed: int,
            embedder=None, progress: Progress = None):
    from ssrloc.mapping import make_caption_backend, make_feature_backend, make_segmenter
    from ssrloc.mcl import observe_sequence
    from ssrloc.scenes import load_dataset

    ds = load_dataset(Path(dataset))
    seq = ds.traversal(traversal, "query")
    kitti = bool(ds.scene_json and ds.scene_json.get("kind") == "kitti")
    obs = observe_sequence(seq, make_segmenter(segmenter), make_feature_backend(features, ds.scene_json),
                           make_caption_backend(captions, ds.scene_json), np.random.default_rng(seed + 1000),
                           voxel_m=0.2 if kitti else 0.05, max_depth_m=40.0 if kitti else 8.0, embedder=embedder,
                           progress=_p(progress, "observe"))
    return ds, seq, obs, kitti


def mcl_config(kitti: bool, particles: int, planar: bool | None = None):
    from ssrloc.mcl import MCLConfig

    if kitti:
        return MCLConfig(particles=particles, planar=True if planar is None else planar, obs_sigma_m=0.8,
                         obs_sigma_range=0.03, init_sigma_xy_m=1.0, init_sigma_yaw_rad=0.05, global_margin_m=5.0)
    return MCLConfig(particles=particles, planar=bool(planar))


def run_localization(seq, obs, decoded, kitti: bool, particles: int, seed: int, global_init: bool = False,
                     rrd: str | None = None, spawn: bool = False, progress: Progress = None):
    from ssrloc.mcl import localize
    from ssrloc.mcl.viz import RerunLogger

    codec, c = decoded.codec, decoded.dims
    logger = RerunLogger(rrd, spawn) if (rrd or spawn) else None
    return localize(seq, obs, decoded, lambda f, e: codec.query(f, e, c), mcl_config(kitti, particles),
                    np.random.default_rng(seed), global_init=global_init, logger=logger,
                    success_threshold_m=2.0 if kitti else 0.5, progress=_p(progress, "localize"))


def localize_dataset(dataset: Path, map_path: Path, dims: int | None = None, particles: int = 2000, features: str = "sim",
                     captions: str = "sim", segmenter: str = "gt", traversal: str | None = None, seed: int = 0,
                     global_init: bool = False, rrd: str | None = None, spawn: bool = False, traj_out: str | None = None,
                     progress: Progress = None) -> dict:
    from ssrloc.mcl import write_trajectories

    if particles < 1:
        raise UsageError(f"--particles: must be positive, got {particles}")
    data = Path(map_path).read_bytes() if Path(map_path).is_file() else None
    if data is None:
        from .errors import ContainerError

        raise ContainerError(f"{map_path}: file not found")
    decoded, emb = decode_for(data, dims, str(map_path))
    ds, seq, obs, kitti = observe(dataset, traversal, features, captions, segmenter, seed, emb, progress)
    res = run_localization(seq, obs, decoded, kitti, particles, seed, global_init, rrd, spawn, progress)
    if traj_out:
        write_trajectories(traj_out, res)
    m = res.metrics
    out = {"ape_rmse_m": round(m.ape_rmse_m, 4), "rot_err_deg": round(m.rot_err_deg, 3), "success_rate": round(m.success_rate, 4),
           "convergence_frame": m.convergence_frame, "frames": m.frames, "ms_per_update": round(res.ms_per_update, 3),
           "method": decoded.codec.method, "dims": decoded.dims, "bytes_per_object": round(decoded.bytes_per_object, 3),
           "traversal": seq.name}
    if len(ds.traversals) == 1:
        out["note"] = "the dataset has one traversal: the query is the same frames as the map"
    return out
