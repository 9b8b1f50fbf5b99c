"""The object map (DESIGN §4): one record per object plus an (N, D) float32 feature matrix.

On disk: `objects.json` + `features.safetensors` (+ `crops/<id>.png`, optional `points/<id>.ply`, and
`views.safetensors` where the mapper kept single views: `MapViews`).
`objects.json` records the SHA-256 of the features file, so a folder whose files come from two different
mapping runs is refused. Write a map with `save` into a fresh folder (the experiments layer passes the
temporary folder of an atomic output).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssrloc.core.errors import MapError
from ssrloc.core.images import read_image

FORMAT = "ssrloc-objectmap/2"
VIEWS_FILE = "views.safetensors"


@dataclass
class MapObject:
    """centroid, extent : (3,) metres, world frame (axis-aligned box of the fused points)."""

    id: int
    caption: str
    centroid: np.ndarray
    extent: np.ndarray
    n_detections: int
    gt_id: int | None = None  # majority ground-truth instance (simulated data), for evaluation only
    points: np.ndarray | None = field(default=None, repr=False)
    crop: np.ndarray | None = field(default=None, repr=False)  # best view (H, W, 3) uint8, for image-codec baselines


@dataclass
class MapViews:
    """Single detections the mapper fused into the map's objects, each with its own feature and caption: the
    query-like inputs of the mapping traversal. features (V, D) float32 L2-normalised, owner (V,) index into
    the map's objects (the mapper's own association), captions (V,) strings."""

    features: np.ndarray
    owner: np.ndarray
    captions: list[str]

    def __post_init__(self):
        if self.features.ndim != 2 or self.owner.shape != (len(self.features),) or len(self.captions) != len(self.features):
            raise MapError(f"views: features {self.features.shape}, owner {self.owner.shape} and "
                           f"{len(self.captions)} captions do not agree")

    def __len__(self) -> int:
        return len(self.features)


@dataclass
class ObjectMap:
    objects: list[MapObject]
    features: np.ndarray  # (N, D) float32, L2-normalised
    feature_backend: str
    caption_backend: str
    source: str = ""
    scene: dict | None = None  # {"kind", "seed"} of a generated dataset: a shared codec's training provenance
    views: MapViews | None = field(default=None, repr=False)  # single views the mapper kept (None: none kept)

    def __post_init__(self):
        if self.features.ndim != 2 or self.features.shape[0] != len(self.objects):
            raise MapError(f"features have shape {self.features.shape}, expected ({len(self.objects)}, D)")
        v = self.views
        if v is not None and len(v) and (v.features.shape[1] != self.features.shape[1]
                                         or v.owner.min() < 0 or v.owner.max() >= len(self.objects)):
            raise MapError(f"views do not fit the map: dimension {v.features.shape[1]} (map {self.features.shape[1]}), "
                           f"owners {v.owner.min()}..{v.owner.max()} of {len(self.objects)} objects")

    def __len__(self) -> int:
        return len(self.objects)

    @property
    def captions(self) -> list[str]:
        return [o.caption for o in self.objects]

    @property
    def centroids(self) -> np.ndarray:
        return np.array([o.centroid for o in self.objects], dtype=np.float64).reshape(-1, 3)

    @property
    def extents(self) -> np.ndarray:
        return np.array([o.extent for o in self.objects], dtype=np.float64).reshape(-1, 3)

    def save(self, folder: Path, with_points: bool = False) -> None:
        from safetensors.numpy import save_file

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        records = [{
            "id": o.id, "caption": o.caption, "centroid": [float(c) for c in o.centroid],
            "extent": [float(e) for e in o.extent], "n_detections": o.n_detections, "gt_id": o.gt_id,
            "crop": o.crop is not None,  # crops/<id>.png was written: a reader names it when it is missing
        } for o in self.objects]
        save_file({"features": np.ascontiguousarray(self.features, dtype=np.float32)}, str(folder / "features.safetensors"),
                  metadata={"format": FORMAT, "n": str(len(self.objects))})
        meta = {"format": FORMAT, "feature_backend": self.feature_backend, "caption_backend": self.caption_backend,
                "feature_dim": int(self.features.shape[1]), "source": self.source, "scene": self.scene,
                "features_sha256": _sha256(folder / "features.safetensors"), "objects": records}
        if self.views is not None:
            v = self.views
            save_file({"features": np.ascontiguousarray(v.features, dtype=np.float16),
                       "owner": np.ascontiguousarray(v.owner, dtype=np.int32)}, str(folder / VIEWS_FILE),
                      metadata={"format": FORMAT, "captions": json.dumps(v.captions)})
            meta["views_sha256"] = _sha256(folder / VIEWS_FILE)
        (folder / "objects.json").write_text(json.dumps(meta, indent=1) + "\n")
        crops = [o for o in self.objects if o.crop is not None]
        if crops:
            from PIL import Image

            (folder / "crops").mkdir(exist_ok=True)
            for o in crops:
                Image.fromarray(o.crop).save(folder / "crops" / f"{o.id}.png")
        if with_points:
            import open3d as o3d

            (folder / "points").mkdir(exist_ok=True)
            for o in self.objects:
                if o.points is not None:
                    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(o.points))
                    o3d.io.write_point_cloud(str(folder / "points" / f"{o.id}.ply"), pc)

    @staticmethod
    def load(folder: Path) -> "ObjectMap":
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        folder = Path(folder)
        jpath, fpath = folder / "objects.json", folder / "features.safetensors"
        for p in (jpath, fpath):
            if not p.is_file():
                raise MapError(f"{p}: missing (an object map folder holds objects.json and features.safetensors)")
        try:
            meta = json.loads(jpath.read_text(encoding="utf-8"))
        except (ValueError, RecursionError, OSError) as e:
            raise MapError(f"{jpath}: not readable JSON ({type(e).__name__}: {str(e)[:80]})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise MapError(f"{jpath}: format {got!r}, expected {FORMAT!r}")
        for key, typ in (("feature_backend", str), ("caption_backend", str), ("feature_dim", int), ("objects", list),
                         ("features_sha256", str)):
            if not isinstance(meta.get(key), typ):
                raise MapError(f"{jpath}: {key!r} missing or not a {typ.__name__}")
        if _sha256(fpath) != meta["features_sha256"]:
            raise MapError(f"{fpath}: does not belong to {jpath.name} (checksum differs: a mixed or half-written map)")
        try:
            feats = load_file(str(fpath))["features"]
        except (SafetensorError, KeyError, OSError) as e:
            raise MapError(f"{fpath}: unreadable features ({e})") from None
        recs = meta["objects"]
        if feats.ndim != 2:
            raise MapError(f"{fpath}: features are not a matrix (shape {feats.shape})")
        if not np.all(np.isfinite(feats)):
            raise MapError(f"{fpath}: features contain non-finite values")
        if feats.shape[0] != len(recs):
            raise MapError(f"{fpath}: {feats.shape[0]} feature rows for {len(recs)} objects in {jpath.name}")
        if feats.shape[1] != meta["feature_dim"]:
            raise MapError(f"{fpath}: feature dimension {feats.shape[1]}, {jpath.name} says {meta['feature_dim']}")
        objs = []
        for i, r in enumerate(recs):
            try:
                o = MapObject(int(r["id"]), str(r["caption"]), np.asarray(r["centroid"], float),
                              np.asarray(r["extent"], float), int(r["n_detections"]), r.get("gt_id"))
            except (KeyError, TypeError, ValueError) as e:
                raise MapError(f"{jpath}: object record {i} malformed ({type(e).__name__}: {e})") from None
            if o.centroid.shape != (3,) or o.extent.shape != (3,) or not np.all(np.isfinite(o.centroid)) \
                    or not np.all(np.isfinite(o.extent)) or np.any(o.extent < 0):
                raise MapError(f"{jpath}: object record {i} (id {o.id}) has a bad centroid or extent")
            objs.append(o)
        if len({o.id for o in objs}) != len(objs):
            raise MapError(f"{jpath}: object ids are not unique")
        for rec, o in zip(meta["objects"], objs):
            cp = folder / "crops" / f"{o.id}.png"
            if cp.is_file():
                o.crop = read_image(cp, "crop", rgb=True, error=MapError)
            elif isinstance(rec, dict) and rec.get("crop") is True:  # written, now gone
                raise MapError(f"{cp}: missing (objects.json lists a crop for object {o.id}; a map folder keeps one "
                               "per object for the image codecs)")
        scene = meta.get("scene")
        if scene is not None and not (isinstance(scene, dict) and isinstance(scene.get("kind"), str)
                                      and isinstance(scene.get("seed"), int)):
            raise MapError(f"{jpath}: 'scene' must be {{\"kind\": str, \"seed\": int}} or null")
        return ObjectMap(objs, feats.astype(np.float32), meta["feature_backend"], meta["caption_backend"],
                         meta.get("source", ""), scene, views=_load_views(folder, meta.get("views_sha256"), len(objs),
                                                                        feats.shape[1]))


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _load_views(folder: Path, sha: str | None, n_objects: int, dim: int) -> MapViews | None:
    """The map's single views, checked against objects.json (None where the map kept none)."""
    from safetensors import SafetensorError, safe_open

    path = folder / VIEWS_FILE
    if sha is None:
        return None
    if not isinstance(sha, str) or not path.is_file():
        raise MapError(f"{path}: objects.json lists views but the file is missing")
    if _sha256(path) != sha:
        raise MapError(f"{path}: does not belong to objects.json (checksum differs: a mixed or half-written map)")
    try:
        with safe_open(str(path), "numpy") as f:
            feats, owner = f.get_tensor("features").astype(np.float32), f.get_tensor("owner").astype(np.int64)
            captions = json.loads((f.metadata() or {}).get("captions", "null"))
    except (SafetensorError, KeyError, OSError, ValueError) as e:
        raise MapError(f"{path}: unreadable views ({type(e).__name__}: {e})") from None
    if not (isinstance(captions, list) and all(isinstance(c, str) for c in captions)):
        raise MapError(f"{path}: view captions missing or not strings")
    if feats.ndim != 2 or feats.shape[1] != dim or not np.all(np.isfinite(feats)):
        raise MapError(f"{path}: view features of shape {feats.shape} (dimension {dim} expected) or non-finite")
    if owner.shape != (len(feats),) or len(captions) != len(feats) or (len(owner) and (owner.min() < 0 or owner.max() >= n_objects)):
        raise MapError(f"{path}: {len(feats)} views, {len(owner)} owners (0..{n_objects - 1}), {len(captions)} captions")
    return MapViews(feats, owner.astype(np.int32), captions)
