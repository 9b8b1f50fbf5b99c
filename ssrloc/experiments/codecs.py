"""Shared codecs: a training corpus of generated scenes and maps, and one vector codec fitted on many maps
(`.ssrc`), which containers then reference by identity instead of carrying weights."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.compression import codec_to_bytes, fit, get_method, load_text_embedder
from ssrloc.core.errors import UsageError
from ssrloc.core.io import atomic_output, check_output, write_bytes_atomic
from ssrloc.core.types import Progress, progress_for
from ssrloc.mapping import ObjectMap

from .make_map import map_dataset
from .make_scene import make_dataset
from .settings import DEFAULTS


@dataclass
class CorpusSummary:
    out: str
    kind: str
    seeds: list[int]
    maps: list[str]
    objects: int
    seconds: float


def make_corpus(*, kind: str, seeds: list[int], out: Path, overwrite: bool = False,
                progress: Progress = None) -> CorpusSummary:
    """Scenes and maps of `kind` for scene `seeds` into OUT/<kind>-<seed>/{dataset,map}, with corpus.json."""
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise UsageError(f"--seeds: need distinct seeds >= 0, got {seeds}")
    t0 = time.perf_counter()
    out = Path(out)
    check_output(out, what="--out", overwrite=overwrite)
    with atomic_output(out, what="--out", overwrite=overwrite, folder=True) as tmp:
        maps, objects = [], 0
        for i, seed in enumerate(seeds):
            root = tmp / f"{kind}-{seed}"
            make_dataset(kind=kind, seed=seed, out=root / "dataset")
            omap, _ = map_dataset(dataset=root / "dataset", out=root / "map")
            maps.append(f"{kind}-{seed}/map")
            objects += len(omap)
            if progress:
                progress("corpus", i + 1, len(seeds))
        (tmp / "corpus.json").write_text(json.dumps({"kind": kind, "seeds": seeds, "maps": maps}, indent=1) + "\n")
    return CorpusSummary(str(out), kind, list(seeds), [str(out / m) for m in maps], objects,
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


def train_codec(*, maps: list[Path], method: str = DEFAULTS.method, dims: list[int] = list(DEFAULTS.dims),
                bits: int = DEFAULTS.bits, out: Path, seed: int = DEFAULTS.seed, text_model: str = DEFAULTS.text_model,
                overwrite: bool = False, progress: Progress = None) -> TrainCodecSummary:
    """Fit `method` once on the objects of every map in `maps` (map folders, or corpus folders holding
    corpus.json) and write the `.ssrc` codec with its provenance."""
    m = get_method(method)
    if m.image:
        raise UsageError(f"--method {method}: image codecs have nothing to train; shared codecs are vector methods")
    if m.name == "full":
        raise UsageError("--method full: the uncompressed map has no codec to share")
    if not m.nested and len(dims) > 1:
        raise UsageError(f"--dims: {method} trains one model per size; give one size per codec")
    paths = _expand(maps)
    check_output(Path(out), what="--out", overwrite=overwrite, inputs=paths)
    omaps = [ObjectMap.load(p) for p in paths]
    backends = {(o.feature_backend, o.features.shape[1]) for o in omaps}
    if len(backends) > 1:
        raise UsageError(f"--maps: the maps mix feature backends {sorted(backends)}; a codec is for one")
    features = np.concatenate([o.features for o in omaps])
    embedder = load_text_embedder(text_model) if m.needs_text else None
    text_emb = embedder.embed([c for o in omaps for c in o.captions]) if embedder else None
    codec = fit(method, features, text_emb, dims, bits, seed=seed, progress=progress_for(progress, f"fit {method}"))
    seeds: dict[str, list[int]] = {}
    for o in omaps:
        if o.scene is not None:
            seeds.setdefault(o.scene["kind"], []).append(int(o.scene["seed"]))
    provenance = {"maps": [str(p) for p in paths], "objects": int(len(features)), "scene_seeds": seeds,
                  "seed": int(seed), "train_s": round(codec.train_s, 3)}
    data = codec_to_bytes(codec, feature_backend=omaps[0].feature_backend,
                          text_model=embedder.fingerprint if embedder else None, provenance=provenance)
    write_bytes_atomic(Path(out), data, overwrite=overwrite, inputs=paths)
    return TrainCodecSummary(str(out), m.name, list(codec.dims), codec.bits, len(omaps), int(len(features)),
                             codec.weights_hash, seeds, len(data), round(codec.train_s, 3))


def _expand(maps: list[Path]) -> list[Path]:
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
        raise UsageError("--maps: give at least one map or corpus folder")
    return out
