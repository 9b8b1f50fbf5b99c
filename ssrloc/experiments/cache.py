"""A study's artifacts keyed by what made them, so that a killed `eval` resumes and an extended one re-uses (issue 53).

What is cached (DESIGN §10):

- **a localization run** (one cell: scene x map x mode x filter seed) under the digest of everything the run reads —
  the query traversal (poses, odometry, its stated accuracy, gravity), the observations' centroids, the decoded
  map's arrays and the query's match vectors, the kind profile, the mode, the filter seed, the particles — and of
  the code that runs it (the source of `ssrloc.mcl`, `ssrloc.core`, `experiments/cells.py` and `profile.py`). The
  worker that ran it writes it (atomically: a run is in the cache complete or not at all), so a kill loses only
  the runs in flight;
- **a generated scene** (`eval --kind K`) under the digest of its kind, seed and size settings and the code that
  renders it (`ssrloc.scenes`, `ssrloc.core`); written to a temporary sibling and renamed into place;
- **a scene's preparation** (`ArtifactCache`): its object map and its perceived query traversal under the digest of
  the scene (a generated scene's folder name, else the dataset folder's content), the kind profile, the feature
  backend (a network with its float kernels), captioner, segmenter and the code of mapping, scenes and core; each
  fitted codec's container under that digest, the method, its sizes, bits, LM, text model, the SSR configs, the
  vector code, a budget, the compression code and torch's float kernels. So adding a method fits only it;
- **a caption set's LLMZip streams and a container's decoded captions** (`localize.CaptionCache`), by the codec's
  identity, its float kernels and the captions; and CNN features per frame (`mapping.features.CachedFeatures`).

The cache folder: `eval --cache DIR`, else the environment
variable SSRLOC_CACHE (one cache shared by studies, or by a cluster's nodes on a shared file system), else
`<out>.cache` beside the report. Deleting it loses nothing but time.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from ssrloc.core.errors import OutputError
from ssrloc.core.io import replace_atomic
from ssrloc.mapping.features import efficientnet_engine

CACHE_ENV = "SSRLOC_CACHE"
_ROOT = Path(__file__).resolve().parent.parent.parent  # the source tree holding ssrloc/, mcl/, scenes/, ...


def cache_dir(out: Path, given: Path | str | None = None) -> Path:
    """Where `eval --out OUT` keeps its cache: `given`, else $SSRLOC_CACHE, else OUT.cache beside OUT."""
    if given is not None:
        return Path(given)
    shared = shared_cache()
    return shared if shared is not None else Path(out).parent / f"{Path(out).name}.cache"


def shared_cache() -> Path | None:
    """The cache $SSRLOC_CACHE names (one shared by studies, or by a cluster's nodes), or None."""
    env = os.environ.get(CACHE_ENV, "").strip()
    return Path(env) if env else None


def feature_cache_dir(given: Path | str | None = None) -> Path | None:
    """Where CNN features are kept (mapping.features.CachedFeatures): `given`, else $SSRLOC_CACHE/features, else
    None (not kept). `eval` gives its cache's `features/` folder."""
    if given is not None:
        return Path(given)
    shared = shared_cache()
    return None if shared is None else shared / "features"


@lru_cache(maxsize=None)
def code_identity(*parts: str) -> str:
    """The digest of the source files of `parts` (package folders or files, relative to the source tree)."""
    h = hashlib.sha256()
    for part in parts:
        p = _ROOT / part
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(str(f.relative_to(_ROOT)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def content_digest(root: Path) -> str:
    """The digest of a dataset folder's content: every file's relative path and bytes (a cached map is the map of
    these pixels, not of files of the same names and sizes)."""
    root = Path(root)
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()) if root.is_dir() else [root]:
        h.update(f"{p.relative_to(root).as_posix() if root.is_dir() else p.name}\0{p.stat().st_size}\0".encode())
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def float_kernels() -> str:
    """What float results of torch depend on beside the inputs: its version, CPU kernels and intra-op threads."""
    import torch

    return f"torch-{torch.__version__}:{torch.backends.cpu.get_cpu_capability()}:{torch.get_num_threads()}"


def feature_identity(features: str, device: str) -> str:
    """The feature backend as a cache key: `sim` is its profile's settings (digested beside it); a network is its
    name, device, float kernels and engine (its weights are the package's, by version)."""
    if features == "sim":
        return features
    engine = efficientnet_engine(device) if features.startswith("efficientnet-") else "torch"
    return f"{features}:{device}:{float_kernels()}:{engine}"


def _feed(h, obj) -> None:
    """Feed a value into the digest: arrays by dtype, shape and bytes; dataclasses by their fields."""
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"nd{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"dc{type(obj).__name__}".encode())
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _feed(h, getattr(obj, f.name))
    elif isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            _feed(h, str(k))
            _feed(h, obj[k])
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(f"[{len(obj)}".encode())
        for x in obj:
            _feed(h, x)
    elif isinstance(obj, enum.Enum):
        _feed(h, obj.value)
    elif obj is None or isinstance(obj, (bool, int, float, str, np.generic)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif callable(obj):  # a frame loader: the arrays it is built from are digested beside it
        h.update(b"fn")
    else:
        raise TypeError(f"cannot digest a {type(obj).__name__}")


def digest(*values) -> str:
    h = hashlib.sha256()
    for v in values:
        _feed(h, v)
    return h.hexdigest()


def write_json_atomic(path: Path, data: dict) -> None:
    """`data` at `path`, complete or absent (core.io.replace_atomic)."""
    replace_atomic(path, json.dumps(data).encode())


def read_cached(path: Path | None):
    """A cached JSON value, or None (absent or unreadable — torn, stray: then it is made again and rewritten)."""
    try:
        return None if path is None else json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def keep_cached(path: Path | None, data) -> None:
    """Cache `data` at `path` (write_json_atomic); a full or read-only disk costs the cache, never the result."""
    if path is not None:
        try:
            write_json_atomic(Path(path), data)
        except OSError:
            pass


class RunCache:
    """Localization runs by digest: `root/runs/<2 hex>/<digest>.json`."""

    def __init__(self, root: Path | str, create: bool = True):
        self.root = Path(root)
        try:
            if create:
                (self.root / "runs").mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"{self.root}: cannot create the cache folder ({e.strerror or e})", param="cache") from None
        self.code = code_identity("mcl", "ssrloc/core", "ssrloc/experiments/cells.py", "ssrloc/experiments/profile.py")
        self.reused = self.executed = 0

    def path(self, key: str) -> Path:
        return self.root / "runs" / key[:2] / f"{key}.json"

    def entry_keys(self, bundle, indices) -> dict[int, str]:
        """The digest of each entry's runs' inputs, but for mode, seed and particles."""
        seq = bundle.sequence
        base = digest(self.code, bundle.kind, bundle.scene_seed, seq.timestamps_s, seq.world_from_cam, seq.odom_prev_from_cur,
                      seq.gravity_cam, seq.odometry_noise, seq.kind, bundle.centroids_cam, bundle.profile)
        return {i: digest(base, bundle.entries[i]) for i in indices}

    def key(self, entry_key: str, mode: str, seed: int, particles) -> str:
        return digest(entry_key, mode, seed, particles)

    def plan_path(self, prep_key: str) -> Path:
        return self.root / "plans" / f"{prep_key}.json"

    def write_plan(self, prep_key: str, bundle) -> None:
        """What a prepared scene's runs are made of — each row's (method, dims, entry digest) — merged with the rows
        earlier evals of the same scene and settings prepared, for `eval --plan`."""
        keys = self.entry_keys(bundle, range(len(bundle.entries)))
        rec = self.read_plan(prep_key) or {"rows": {}}
        for i, e in enumerate(bundle.entries):
            rec["rows"][f"{e.method} {e.dims} {e.quality} {e.bits} {e.codec}"] = [e.method, e.dims, keys[i]]
        keep_cached(self.plan_path(prep_key), rec)

    def read_plan(self, prep_key: str) -> dict | None:
        return read_cached(self.plan_path(prep_key))

    def has(self, key: str) -> bool:
        return self.get(key) is not None

    def get(self, key: str) -> dict | None:
        """A cached run, or None (absent, or unreadable: then it runs again and is rewritten)."""
        return read_cached(self.path(key))


_MISSING = object()


class ArtifactCache:
    """Scene preparation's artifacts by digest: `root/artifacts/<kind>/<2 hex>/<digest>.pkl` — a scene's object map
    (`map`), its query traversal perceived (`perception`) and each fitted codec's container bytes (`container`).

    Each file is a SHA-256 of its payload then the pickled payload, written to a temporary sibling and renamed: a
    torn or foreign file fails the check and is made again (and rewritten); a full or read-only disk costs the
    cache, never the result. The payload is a pickle, so the folder must be trusted as the code is (a cluster's
    shared cache is written by its own nodes). `made` / `reused` count per kind."""

    def __init__(self, root: Path | str):
        self.root = Path(root) / "artifacts"
        self.made: dict[str, int] = {}
        self.reused: dict[str, int] = {}

    def path(self, kind: str, key: str) -> Path:
        return self.root / kind / key[:2] / f"{key}.pkl"

    def get(self, kind: str, key: str):
        """The artifact, or `_MISSING` (absent, torn or not this cache's)."""
        import pickle

        try:
            raw = self.path(kind, key).read_bytes()
        except OSError:
            return _MISSING
        if len(raw) < 32 or hashlib.sha256(raw[32:]).digest() != raw[:32]:
            return _MISSING
        try:
            return pickle.loads(raw[32:])
        except Exception:  # a payload of another code version that no longer unpickles: made again
            return _MISSING

    def has(self, kind: str, key: str) -> bool:
        return self.path(kind, key).is_file()

    def put(self, kind: str, key: str, value) -> None:
        import pickle

        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            replace_atomic(self.path(kind, key), hashlib.sha256(payload).digest() + payload)
        except OSError:  # a full or read-only disk costs the cache, never the result
            pass

    def made_or_kept(self, kind: str, key: str, make):
        """The artifact under `key`, made by `make()` (and kept) when it is not cached."""
        got = self.get(kind, key)
        if got is not _MISSING:
            self.reused[kind] = self.reused.get(kind, 0) + 1
            return got
        value = make()
        self.put(kind, key, value)
        self.made[kind] = self.made.get(kind, 0) + 1
        return value


def made_or_kept(artifacts: ArtifactCache | None, kind: str, key, make):
    """`make()` through `artifacts` (None: no cache; `key` None: not cacheable, made)."""
    return make() if artifacts is None or key is None else artifacts.made_or_kept(kind, key, make)
