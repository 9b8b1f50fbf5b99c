"""A study's artifacts keyed by what made them, so that a killed `eval` resumes and an extended one re-uses (issue 53).

Three artifacts are cached (DESIGN §10):

- **a localization run** (one cell: scene x map x mode x filter seed) under the digest of everything the run reads —
  the query traversal (poses, odometry, its stated accuracy, gravity), the observations' centroids, the decoded
  map's arrays and the query's match vectors, the kind profile, the mode, the filter seed, the particles — and of
  the code that runs it (the source of `ssrloc.mcl`, `ssrloc.core`, `experiments/cells.py` and `profile.py`). The
  worker that ran it writes it (atomically: a run is in the cache complete or not at all), so a kill loses only
  the runs in flight;
- **a generated scene** (`eval --kind K`) under the digest of its kind, seed and size settings and the code that
  renders it (`ssrloc.scenes`, `ssrloc.core`); written to a temporary sibling and renamed into place;
- **a caption set's LLMZip streams and a container's decoded captions** (`localize.CaptionCache`): the language
  model's coding, the slowest step of preparing a scene with a caption method (~35 s to code and ~11 s to decode a
  90-object room's captions here), by the codec's identity, its float kernels and the captions.

The rest of scene preparation (perception, mapping, codec fitting) is not cached: it is deterministic and runs
again, and the runs it feeds are found by their digests. The cache folder: `eval --cache DIR`, else the environment
variable SSRLOC_CACHE (one cache shared by studies, or by a cluster's nodes on a shared file system), else
`<out>.cache` beside the report. Deleting it loses nothing but time.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from ssrloc.core.errors import OutputError

CACHE_ENV = "SSRLOC_CACHE"
_ROOT = Path(__file__).resolve().parent.parent.parent  # the source tree holding ssrloc/, mcl/, scenes/, ...


def cache_dir(out: Path, given: Path | str | None = None) -> Path:
    """Where `eval --out OUT` keeps its cache: `given`, else $SSRLOC_CACHE, else OUT.cache beside OUT."""
    if given is not None:
        return Path(given)
    env = os.environ.get(CACHE_ENV, "").strip()
    return Path(env) if env else Path(out).parent / f"{Path(out).name}.cache"


def feature_cache_dir(given: Path | str | None = None) -> Path | None:
    """Where CNN features are kept (mapping.features.CachedFeatures): `given`, else $SSRLOC_CACHE/features, else
    None (not kept). `eval` gives its cache's `features/` folder."""
    if given is not None:
        return Path(given)
    env = os.environ.get(CACHE_ENV, "").strip()
    return Path(env) / "features" if env else None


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
    """`data` at `path`, complete or absent: written to a temporary sibling, flushed, renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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
