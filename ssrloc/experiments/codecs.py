"""Shared codecs: a training corpus of generated scenes and maps, and one vector codec fitted on many maps
(`.ssrc`), which containers then reference by identity instead of carrying weights."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.compression import (DEFAULT_VECTOR_CODE, SSRConfig, codec_from_bytes, codec_to_bytes, fit, fit_kinds, get_method, load_text_embedder, read_codec,
                                retrieval_metrics)
from ssrloc.compression.ssr2 import ViewSet
from ssrloc.core.errors import UsageError
from ssrloc.core.io import atomic_output, check_output, write_bytes_atomic
from ssrloc.core.types import Progress, SceneKind, progress_for
from ssrloc.mapping import ObjectMap

from .compress import map_views
from .localize import open_query, perceive_query
from .make_map import map_dataset
from .make_scene import make_dataset
from .profile import KindProfile, Settings, as_settings
from .settings import DEFAULTS


@dataclass
class CorpusSummary:
    out: str
    kind: str
    seeds: list[int]
    maps: list[str]
    objects: int
    seconds: float


def make_corpus(*, kind: str, seeds: list[int], out: Path, objects: int | None = None, frames: int | None = None,
                overwrite: bool = False, progress: Progress = None) -> CorpusSummary:
    """Scenes and maps of `kind` for scene `seeds` into OUT/<kind>-<seed>/{dataset,map}, with corpus.json.
    objects, frames: the scene size (make_dataset's; None: the kind's default)."""
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise UsageError(f"need distinct seeds >= 0, got {seeds}", param="seeds")
    t0 = time.perf_counter()
    out = Path(out)
    check_output(out, what="out", overwrite=overwrite)
    with atomic_output(out, what="out", overwrite=overwrite, folder=True) as tmp:
        maps, mapped = [], 0
        for i, seed in enumerate(seeds):
            root = tmp / f"{kind}-{seed}"
            make_dataset(kind=kind, seed=seed, out=root / "dataset", objects=objects, frames=frames)
            omap, _ = map_dataset(dataset=root / "dataset", out=root / "map")
            maps.append(f"{kind}-{seed}/map")
            mapped += len(omap)
            if progress:
                progress("corpus", i + 1, len(seeds))
        (tmp / "corpus.json").write_text(json.dumps({"kind": kind, "seeds": seeds, "maps": maps}, indent=1) + "\n")
    return CorpusSummary(str(out), kind, list(seeds), [str(out / m) for m in maps], mapped,
                         round(time.perf_counter() - t0, 2))


@dataclass
class TrainCodecSummary:
    out: str
    method: str
    dims: list[int]
    bits: int
    maps: int
    objects: int
    identity: str
    scene_seeds: dict[str, list[int]]
    file_bytes: int
    train_s: float
    recall_at_1_val: float | None = None  # R@1 at the largest size on the --val scenes (None: none given)
    recall_at_1_val_by_dims: dict[int, float] | None = None
    val_seeds: list[int] | None = None


def check_validation(val: list[Path] | None, train_seeds: dict[str, list[int]]) -> tuple[list[Path], list[int]]:
    """The validation maps of `val` (corpus folders: each map beside its dataset) and their scene seeds; none
    may be a training scene. Cheap (no model): run it before training."""
    if not val:
        return [], []
    paths = expand_maps(val)
    vs = scene_seeds([ObjectMap.load(p) for p in paths])
    clash = {k: sorted(set(v) & set(train_seeds.get(k, []))) for k, v in vs.items()}
    if any(clash.values()):
        raise UsageError(f"scene seeds {clash} are training scenes of this codec", param="val")
    for p in paths:
        if not (p.parent / "dataset").is_dir():
            raise UsageError(f"{p} has no dataset beside it ({p.parent / 'dataset'}); give corpus folders", param="val")
    return paths, [s for v in vs.values() for s in v]


def training_seeds(maps: list[Path]) -> dict[str, list[int]]:
    return scene_seeds([ObjectMap.load(p) for p in expand_maps(maps)])


def validate_codec(summary: TrainCodecSummary, val: list[Path] | None, text_model: str = DEFAULTS.text_model,
                   progress: Progress = None) -> TrainCodecSummary:
    """R@1 of the written codec on the validation scenes' query traversals (see check_validation). Fills the
    summary's recall_at_1_val fields."""
    paths, seeds = check_validation(val, summary.scene_seeds)
    if not paths:
        return summary
    codec = read_codec(Path(summary.out)).codec
    embedder = load_text_embedder(text_model)
    sets = [retrieval_set(p.parent / "dataset", p, embedder, progress) for p in paths]
    dims = [c for c in (4, 8, 16, 32, 64, 128) if c <= max(codec.dims)] if codec.method.nested else list(codec.dims)
    by = {c: round(float(np.mean([codec_retrieval(codec, rs, c)["recall_at_1"] for rs in sets])), 4) for c in dims}
    summary.recall_at_1_val, summary.recall_at_1_val_by_dims = by[max(by)], by
    summary.val_seeds = seeds
    return summary


def check_codec_method(method: str, dims: list[int]):
    m = get_method(method)
    if not m.shareable:
        raise UsageError(f"{method} has no trained parameters to share (shared codecs are vector codecs)",
                         param="method")
    if len(m.size_groups(tuple(sorted(set(dims))))) > 1:
        raise UsageError(f"{method} trains one model per size; give one size per codec", param="dims")
    return m


def load_training_maps(paths: list[Path]) -> list[ObjectMap]:
    omaps = [ObjectMap.load(p) for p in paths]
    backends = {(o.feature_backend, o.features.shape[1]) for o in omaps}
    if len(backends) > 1:
        raise UsageError(f"the maps mix feature backends {sorted(backends)}; a codec is for one", param="maps")
    return omaps


def scene_seeds(omaps: list[ObjectMap]) -> dict[str, list[int]]:
    """kind -> the scene seeds of the maps made by `ssrloc scene` (others carry none)."""
    seeds: dict[str, list[int]] = {}
    for o in omaps:
        if o.scene is not None:
            seeds.setdefault(o.scene["kind"], []).append(int(o.scene["seed"]))
    return seeds


def maps_kind(paths: list[Path]) -> str | None:
    """The one scene kind the training maps record (their objects.json `scene`), or None where they record none
    or mix kinds."""
    kinds = set()
    for p in paths:
        try:
            scene = json.loads((Path(p) / "objects.json").read_text(encoding="utf-8")).get("scene")
        except (OSError, ValueError, AttributeError):
            scene = None  # ObjectMap.load names the broken file
        kinds.add(scene.get("kind") if isinstance(scene, dict) else None)
    return kinds.pop() if len(kinds) == 1 and None not in kinds and next(iter(kinds)) in {k.value for k in SceneKind} \
        else None


def training_profile(paths: list[Path], profile: "Settings | Path | None") -> KindProfile:
    """The settings a fit on these maps trains with: their kind's profile (maps of one kind), or the stages'
    defaults (mixed or unknown kinds), with the TOML's and the command line's values over it."""
    return as_settings(profile).resolve(maps_kind(paths))


def train_codec(*, maps: list[Path], method: str = DEFAULTS.method, dims: list[int] = list(DEFAULTS.dims),
                bits: int = DEFAULTS.bits, out: Path, seed: int = DEFAULTS.seed, text_model: str = DEFAULTS.text_model,
                ssr_cfg: SSRConfig | None = None, vector_code: str = DEFAULT_VECTOR_CODE, overwrite: bool = False,
                progress: Progress = None, ssr2_cfg=None, profile: "Settings | Path | None" = None) -> TrainCodecSummary:
    """Fit `method` once on the objects of every map in `maps` (map folders, or corpus folders holding
    corpus.json) and write the `.ssrc` codec with its provenance and training settings. How it trains: the maps'
    kind's profile with `profile` (the run's Settings, or a TOML path) over it (`training_profile`), exactly as
    `compress` and `eval` fit one map of that kind; ssr_cfg, ssr2_cfg: a library caller's configs over those."""
    m = check_codec_method(method, dims)
    paths = expand_maps(maps)
    check_output(Path(out), what="out", overwrite=overwrite, inputs=paths)
    prof = training_profile(paths, profile)
    ssr_cfg, ssr2_cfg = ssr_cfg or prof.ssr, ssr2_cfg or prof.ssr2
    omaps = load_training_maps(paths)
    features = np.concatenate([o.features for o in omaps])
    embedder = load_text_embedder(text_model) if m.needs_text else None
    text_emb = embedder.embed([c for o in omaps for c in o.captions]) if embedder else None
    views = corpus_views(omaps, embedder) if m.uses_views else None
    codec = fit(method, features, text_emb, dims, bits, ssr_cfg=ssr_cfg, seed=seed,
                progress=progress_for(progress, f"fit {method}"), vector_code=vector_code, views=views, ssr2_cfg=ssr2_cfg)
    seeds = scene_seeds(omaps)
    provenance = _provenance(paths, len(features), seeds, seed, codec, views,
                             m.hyperparameters(ssr2_cfg if m.uses_views else ssr_cfg))
    data = codec_to_bytes(codec, feature_backend=omaps[0].feature_backend,
                          text_model=embedder.fingerprint if embedder else None, provenance=provenance)
    write_bytes_atomic(Path(out), data, overwrite=overwrite, inputs=paths)
    return TrainCodecSummary(str(out), m.name, list(codec.dims), codec.bits, len(omaps), int(len(features)),
                             codec_from_bytes(data, str(out)).identity, seeds, len(data), round(codec.train_s, 3))


def _provenance(paths: list[Path], objects: int, seeds: dict, seed: int, codec, views, hyperparameters: dict) -> dict:
    """A centralized fit's provenance: its maps, objects, scene seeds, seed, time and settings; with views, their
    count and (a method trained on them) how the fit went: the epoch kept and the held-out R@1 at the start and kept."""
    provenance = {"maps": [str(p) for p in paths], "objects": int(objects), "scene_seeds": seeds, "seed": int(seed),
                  "train_s": round(codec.train_s, 3), "training": "centralized", "hyperparameters": hyperparameters}
    if views is not None:
        provenance["views"] = int(len(views))
        if codec.method.uses_views:
            e, r0, r1, _ = (float(x) for x in codec.params["s2.fit"])
            provenance.update(epoch=int(e), held_r1_start=round(r0, 4), held_r1=round(r1, 4))
    return provenance


def kind_codec_path(out: Path, kind: str) -> Path:
    """Where a kind-conditioned fit writes kind's codec: OUT's stem + `.KIND` + its suffix (cross.ssrc ->
    cross.replica.ssrc)."""
    out = Path(out)
    return out.with_name(f"{out.stem}.{kind}{out.suffix or '.ssrc'}")


def train_codec_kinds(*, maps: list[Path], method: str = "ssr2", dims: list[int] = list(DEFAULTS.dims),
                      bits: int = DEFAULTS.bits, out: Path, seed: int = DEFAULTS.seed,
                      text_model: str = DEFAULTS.text_model, vector_code: str = DEFAULT_VECTOR_CODE,
                      overwrite: bool = False, progress: Progress = None, ssr2_cfg=None,
                      profile: "Settings | Path | None" = None) -> list[TrainCodecSummary]:
    """A cross-kind codec with a kind-conditioned start (`compression.fit_kinds`): one projection trained on the
    maps of every scene kind together, one offset per kind, written as one `.ssrc` per kind
    (`kind_codec_path`). The maps must come from `ssrloc scene` / `corpus` (their kind is recorded) and span at
    least two kinds. Each file's provenance names every training map and seed (evaluation refuses them all)."""
    m = check_codec_method(method, dims)
    if not m.kind_offsets:
        raise UsageError(f"{method} has no per-kind offsets; a per-kind fit is for ssr2", param="method")
    paths = expand_maps(maps)
    omaps = load_training_maps(paths)
    unknown = [str(p) for p, o in zip(paths, omaps) if o.scene is None]
    if unknown:
        raise UsageError(f"a per-kind fit needs each map's scene kind; these maps record none: {', '.join(unknown[:3])}",
                         param="maps")
    names = sorted({o.scene["kind"] for o in omaps})
    if len(names) < 2:
        raise UsageError(f"a per-kind fit needs maps of at least two scene kinds, got only {names}", param="maps")
    ssr2_cfg = ssr2_cfg or training_profile(paths, profile).ssr2  # mixed kinds: the stages' defaults + the flags
    outs = {k: kind_codec_path(out, k) for k in names}
    for p in outs.values():  # before training: an existing output (or an input) is refused, nothing lost
        check_output(p, what="out", overwrite=overwrite, inputs=paths)
    features = np.concatenate([o.features for o in omaps])
    kinds = np.concatenate([np.full(len(o), names.index(o.scene["kind"])) for o in omaps])
    embedder = load_text_embedder(text_model)
    text_emb = embedder.embed([c for o in omaps for c in o.captions])
    views = corpus_views(omaps, embedder)
    codecs = fit_kinds(method, features, text_emb, dims, kinds, bits, seed=seed,
                       progress=progress_for(progress, f"fit {method} across {'+'.join(names)}"),
                       vector_code=vector_code, views=views, ssr2_cfg=ssr2_cfg)
    seeds = scene_seeds(omaps)
    summaries = []
    for k, codec in zip(names, codecs):
        provenance = {**_provenance(paths, len(features), seeds, seed, codec, views, m.hyperparameters(ssr2_cfg)),
                      "kind_offset": k, "kinds": names, "kind_objects": int((kinds == names.index(k)).sum())}
        data = codec_to_bytes(codec, feature_backend=omaps[0].feature_backend, text_model=embedder.fingerprint,
                              provenance=provenance)
        write_bytes_atomic(outs[k], data, overwrite=overwrite, inputs=paths)
        summaries.append(TrainCodecSummary(str(outs[k]), m.name, list(codec.dims), codec.bits, len(omaps),
                                           int(len(features)), codec_from_bytes(data, str(outs[k])).identity, seeds,
                                           len(data), round(codec.train_s, 3)))
    return summaries


def corpus_views(omaps: list[ObjectMap], embedder):
    """The single views of every map, owners offset into the concatenated objects, each view grouped with its own
    map (ssr2 compares a view with its own map's objects only); None where no map kept views."""
    parts, at = [], 0
    for g, o in enumerate(omaps):
        v = map_views(o, embedder)
        if v is not None:
            parts.append((v, at, g))
        at += len(o)
    if not parts:
        return None
    object_group = np.concatenate([np.full(len(o), g) for g, o in enumerate(omaps)])
    return ViewSet(np.concatenate([v.features for v, _, _ in parts]), np.concatenate([v.text for v, _, _ in parts]),
                   np.concatenate([v.owner + at for v, at, _ in parts]),
                   np.concatenate([np.full(len(v), g) for v, _, g in parts]), object_group)


def expand_maps(maps: list[Path]) -> list[Path]:
    """Map folders; a corpus folder stands for all of its maps."""
    out = []
    for p in map(Path, maps):
        if (p / "corpus.json").is_file():
            try:
                names = json.loads((p / "corpus.json").read_text())["maps"]
                out += [p / str(m) for m in names]
            except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
                raise UsageError(f"{p / 'corpus.json'}: not a corpus manifest ({type(e).__name__})") from None
        else:
            out.append(p)
    if not out:
        raise UsageError("give at least one map or corpus folder", param="maps")
    return out


@dataclass
class RetrievalSet:
    """One scene's map objects and its query traversal's observations, for codec retrieval studies: a query
    is relevant to the map object with its ground-truth instance."""

    name: str
    map_features: np.ndarray  # (N, D)
    map_text: np.ndarray  # (N, T) caption embeddings
    map_gt: np.ndarray  # (N,)
    captions: list[str]
    query_features: np.ndarray  # (K, D)
    query_text: np.ndarray  # (K, T)
    query_gt: np.ndarray  # (K,)

    def save(self, path: Path) -> None:
        np.savez_compressed(path, name=self.name, map_features=self.map_features, map_text=self.map_text,
                            map_gt=self.map_gt, captions=np.array(self.captions), query_features=self.query_features,
                            query_text=self.query_text, query_gt=self.query_gt)

    @classmethod
    def load(cls, path: Path) -> "RetrievalSet":
        with np.load(path) as z:
            return cls(str(z["name"]), z["map_features"], z["map_text"], z["map_gt"], [str(c) for c in z["captions"]],
                       z["query_features"], z["query_text"], z["query_gt"])


def retrieval_set(dataset: Path, map_dir: Path, embedder, progress: Progress = None) -> RetrievalSet:
    """Perceive the dataset's query traversal (the map's feature and caption backends) and pair it with the map."""
    omap = ObjectMap.load(map_dir)
    ds, seq, prof = open_query(dataset, None)
    per = perceive_query(ds, seq, prof, features=omap.feature_backend, captions=omap.caption_backend, embedder=embedder,
                         progress=progress)
    seen = [o for o in per.observations if len(o)]
    return RetrievalSet(f"{ds.kind.value}-{omap.scene['seed'] if omap.scene else dataset.name}", omap.features,
                        embedder.embed(omap.captions),
                        np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects]), list(omap.captions),
                        np.concatenate([o.features for o in seen]), np.concatenate([o.caption_emb for o in seen]),
                        np.concatenate([o.gt_ids for o in seen]))


def codec_matches(codec, rs: RetrievalSet, c: int) -> tuple[np.ndarray, np.ndarray]:
    """(query match vectors, map match vectors) of rs against its map stored with `codec` at c dims (the stored
    vectors quantized and decoded, as a container holds them)."""
    text = rs.map_text if codec.method.needs_text else None
    vec = codec.decode_vectors(codec.encode_vectors(rs.map_features, text, c), c)
    mapm = codec.match_vectors(vec, rs.map_text if codec.method.uses_caption else None)
    q = codec.query(rs.query_features, rs.query_text if codec.method.needs_text or codec.method.uses_caption else None, c)
    return q, mapm


def association_softmax(q: np.ndarray, q_gt: np.ndarray, match: np.ndarray, map_gt: np.ndarray,
                        tau: float) -> tuple[np.ndarray, np.ndarray]:
    """How the filter's association softmax at temperature `tau` treats the queries whose true object is in the map:
    (p, true), p (Q', N) each kept query's probabilities over the map's objects, true (Q', N) where the object is its
    own. `true_logp(p, true)`: the mean log-probability of the truth, what the filter weighs hypotheses by and R@1
    (the top match alone) does not show."""
    keep = np.isin(q_gt, map_gt) & (q_gt >= 0)
    z = q[keep] @ match.T / tau
    z -= z.max(1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(1, keepdims=True)
    return p, map_gt[None, :] == q_gt[keep][:, None]


def true_logp(p: np.ndarray, true: np.ndarray, floor: float = 1e-4) -> float:
    """Mean over queries of log(probability of the true object), floored at log `floor`."""
    return float(np.log(np.maximum((p * true).sum(1), floor)).mean())


def codec_retrieval(codec, rs: RetrievalSet, c: int, k: int = 5) -> dict[str, float]:
    """Recall@1, recall@k and mAP@k of rs's queries against its map stored with `codec` at c dims."""
    q, mapm = codec_matches(codec, rs, c)
    return retrieval_metrics(q, rs.query_gt, mapm, rs.map_gt, k=k)
