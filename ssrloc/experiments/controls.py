"""The controls every result stands beside: what the filter achieves without the descriptors or the map.

- `odometry-only`: no observation updates at all (dead reckoning through the particle filter);
- `geometry-only`: every map and query descriptor equal, so association is by position alone;
- `shuffled`: the map's descriptors permuted among its objects (a wrong map with the right statistics);
- `oracle` (opt-in, `eval --oracle`): the ideal descriptor — every detection matches the map object(s) of its
  ground-truth instance and nothing else, so association is known and only the geometry, the odometry and the
  particles limit the filter: the most any descriptor could give it (the headroom a codec has to win).
A compressed map is only worth its bytes where it beats the first three. `control_map` builds any of them from the
reference map: the one place a control is made.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONTROLS = ("odometry-only", "geometry-only")
ORACLE = "oracle"
ALL_CONTROLS = CONTROLS + (ORACLE,)  # every row that is a control, not a codec (the oracle only where asked for)


@dataclass
class ControlMap:
    """A decoded-map stand-in with replaced descriptors (same interface the filter uses)."""

    centroids: np.ndarray
    extents: np.ndarray
    captions: list[str]
    match: np.ndarray
    name: str
    _query: object = None
    by_truth: bool = False  # the oracle: queried by ground-truth instance ids (`truth_query`), not by descriptors

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None) -> np.ndarray:
        if self.by_truth:
            raise TypeError(f"the {self.name} control associates by ground-truth instance id: use truth_query")
        return self._query(features, caption_emb)

    def truth_query(self, gt_ids: np.ndarray) -> np.ndarray:
        """(J,) ground-truth instance ids of observations (-1: unknown) -> (J, M) match vectors (the oracle)."""
        if not self.by_truth:
            raise TypeError(f"the {self.name} control is queried by descriptors")
        return self._query(gt_ids)


def geometry_only(decoded) -> ControlMap:
    """All descriptors equal: a one-dimensional match vector of 1 for every object and every observation."""
    n = len(decoded.centroids)
    return ControlMap(decoded.centroids, decoded.extents, decoded.captions, np.ones((n, 1), np.float32), "geometry-only",
                      lambda f, e: np.ones((len(f), 1), np.float32))


def shuffled(decoded, rng: np.random.Generator) -> ControlMap:
    """The map's match vectors permuted among its objects (the query side unchanged)."""
    perm = rng.permutation(len(decoded.centroids))
    return ControlMap(decoded.centroids, decoded.extents, decoded.captions, decoded.match[perm], "shuffled",
                      decoded.query)


def oracle(decoded, map_gt: np.ndarray) -> ControlMap:
    """The ideal descriptor: map object i's match vector is the one-hot of its ground-truth instance among the map's
    instances (a spurious object, gt -1: zeros); an observation's is the one-hot of its own instance (one the map
    lacks, or unknown: zeros). Similarity 1 to its own object(s), 0 to every other: under the filter's relative
    prior an observation of an unmapped instance then weighs as an outlier, and a mapped one has its own object as
    the only candidate. map_gt : (N,) the decoded map's objects' instance ids, in its order."""
    map_gt = np.asarray(map_gt, np.int64).reshape(-1)
    if len(map_gt) != len(decoded.centroids):
        raise ValueError(f"oracle: {len(map_gt)} ground-truth ids for a map of {len(decoded.centroids)} objects")
    ids = np.unique(map_gt[map_gt >= 0])
    if not len(ids):
        raise ValueError("oracle: the map's objects have no ground-truth instance ids (a real dataset's map): "
                         "the oracle control needs them")

    def one_hot(gt: np.ndarray) -> np.ndarray:
        return (np.asarray(gt, np.int64).reshape(-1, 1) == ids[None, :]).astype(np.float32)

    return ControlMap(decoded.centroids, decoded.extents, decoded.captions, one_hot(map_gt), ORACLE, one_hot, by_truth=True)


def control_map(name: str, reference, rng: np.random.Generator | None = None) -> tuple[object, bool]:
    """The control `name` built from the reference map -> (map, observe): odometry-only keeps the map but makes
    no observation update; geometry-only and shuffled replace the descriptors."""
    if name == "odometry-only":
        return geometry_only(reference), False
    if name == "geometry-only":
        return geometry_only(reference), True
    if name == "shuffled":
        return shuffled(reference, rng if rng is not None else np.random.default_rng(0)), True
    raise ValueError(f"unknown control {name!r}")
