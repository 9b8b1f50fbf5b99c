"""The ground truth of a generated scene (`scene.json`), parsed and checked once per dataset into typed records.

Every stage that needs the truth (the simulated detector, feature sensor and captioner, the map-quality
score, the evaluation's scene seeds) reads a `SceneTruth`, never the JSON: a malformed file is one
`DatasetError` naming the file and the field, at load time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import DatasetError, UsageError
from .sensing import Sensing
from .types import SceneKind

FORMAT = "ssrloc-scene/1"
MOTIONS = ("walk", "handheld")  # generated indoor camera motions (a path file is "path", a street "drive")
CAPTION_DETAILS = ("class", "colour", "attributes", "relations")  # what the sim captioner says, least to most


@dataclass(frozen=True)
class TruthObject:
    """One ground-truth object. centroid, extent, position : (3,) metres, world frame; latent : the hidden
    per-instance appearance vector; group : look-alike group (0: none)."""

    id: int
    cls: str
    colour: str
    material: str
    pattern: str
    latent: np.ndarray
    centroid: np.ndarray
    extent: np.ndarray
    position: np.ndarray
    yaw: float
    group: int = 0


@dataclass(frozen=True)
class SceneTruth:
    kind: SceneKind
    seed: int
    traversals: tuple[str, ...]
    objects: tuple[TruthObject, ...]
    sensing: Sensing = field(default_factory=Sensing)
    sensor_strength: float = 1.0  # the sim feature sensor's instance-signal strength (1: efficientnet-lite0)
    caption_detail: str = "attributes"  # the sim captioner's detail level
    motion: str = "walk"  # how the camera moved: walk | handheld (generated), path (a trajectory file), drive
    _by_id: dict = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_by_id", {o.id: o for o in self.objects})

    def object(self, obj_id: int) -> TruthObject:
        try:
            return self._by_id[int(obj_id)]
        except KeyError:
            raise UsageError(f"no ground-truth object {obj_id}", param="gt_id") from None

    @property
    def ids(self) -> list[int]:
        return [o.id for o in self.objects]

    @property
    def place(self) -> str:
        return "street" if self.kind.outdoor else "room"

    @staticmethod
    def parse(meta, where: str) -> "SceneTruth":
        """scene.json's content -> SceneTruth, checked: required keys with the right types, finite numbers, unique
        object ids. DatasetError names `where` (the file) and the field."""
        def bad(msg):
            raise DatasetError(f"{where}: {msg}")

        if not isinstance(meta, dict):
            bad("expected a JSON object at the top")
        for key, typ in (("kind", str), ("traversals", list), ("objects", list)):
            if key not in meta:
                bad(f"missing key {key!r}")
            if not isinstance(meta[key], typ):
                bad(f"{key!r} must be a {typ.__name__}")
        try:
            kind = SceneKind(meta["kind"])
        except ValueError:
            bad(f"kind {str(meta['kind'])[:40]!r} is not one of {', '.join(k.value for k in SceneKind)}")
        seed = meta.get("seed", 0)
        if not _is_int(seed) or seed < 0:
            bad(f"seed {str(seed)[:40]!r} is not a non-negative integer")
        trav = meta["traversals"]
        if not trav or not all(isinstance(t, str) and t and "/" not in t and "\\" not in t and not t.startswith(".")
                               for t in trav) or len(set(trav)) != len(trav):
            bad("'traversals' must be a non-empty list of distinct folder names")
        objects, seen = [], set()
        for i, o in enumerate(meta["objects"]):
            objects.append(_object(o, i, bad))
            if objects[-1].id in seen:
                bad(f"object {i} id {objects[-1].id} is not unique")
            seen.add(objects[-1].id)
        sensing = Sensing.from_json(meta.get("sensing", {}), where)
        strength = meta.get("sensor_strength", 1.0)
        if isinstance(strength, bool) or not isinstance(strength, (int, float)) or not (math.isfinite(strength)
                                                                                        and 0 <= strength <= 100):
            bad(f"sensor_strength {strength!r} is not a number in [0, 100]")
        detail = meta.get("caption_detail", "attributes")
        if detail not in CAPTION_DETAILS:
            bad(f"caption_detail {str(detail)[:40]!r} is not one of {', '.join(CAPTION_DETAILS)}")
        motion = meta.get("motion", "walk")
        if motion not in (*MOTIONS, "path", "drive"):
            bad(f"motion {str(motion)[:40]!r} is not walk, handheld, path or drive")
        return SceneTruth(kind, int(seed), tuple(trav), tuple(objects), sensing, float(strength), detail, motion)


_OBJECT_KEYS = {"id": int, "class": str, "colour": str, "material": str, "pattern": str, "latent": list,
                "centroid": list, "extent": list, "position": list, "yaw": (int, float)}


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite_list(v, n: int | None) -> bool:
    return (n is None or len(v) == n) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                              and math.isfinite(x) for x in v)


def _object(o, i: int, bad) -> TruthObject:
    if not isinstance(o, dict):
        bad(f"object {i} is not a JSON object")
    for key, typ in _OBJECT_KEYS.items():
        if key not in o:
            bad(f"object {i} has no {key!r}")
        if not isinstance(o[key], typ) or isinstance(o[key], bool):
            bad(f"object {i} {key!r} has the wrong type")
    for key in ("centroid", "extent", "position"):
        if not _finite_list(o[key], 3):
            bad(f"object {i} {key!r} must be 3 finite numbers")
    if not _finite_list(o["latent"], None) or not math.isfinite(o["yaw"]):
        bad(f"object {i} 'latent' and 'yaw' must be finite numbers")
    if min(o["extent"]) < 0:
        bad(f"object {i} 'extent' is negative")
    if o["id"] < 1:
        bad(f"object {i} id {o['id']} is not a positive integer")
    group = o.get("group", 0)
    if not _is_int(group) or group < 0:
        bad(f"object {i} 'group' is not a non-negative integer")
    return TruthObject(o["id"], o["class"], o["colour"], o["material"], o["pattern"], np.asarray(o["latent"], float),
                       np.asarray(o["centroid"], float), np.asarray(o["extent"], float), np.asarray(o["position"], float),
                       float(o["yaw"]), group)
