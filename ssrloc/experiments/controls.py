"""The controls every result stands beside: what the filter achieves without the descriptors or the map.

- `odometry-only`: no observation updates at all (dead reckoning through the particle filter);
- `geometry-only`: every map and query descriptor equal, so association is by position alone;
- `shuffled`: the map's descriptors permuted among its objects (a wrong map with the right statistics).
A compressed map is only worth its bytes where it beats these. `control_map` builds any of them from the
reference map: the one place a control is made.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONTROLS = ("odometry-only", "geometry-only")


@dataclass
class ControlMap:
    """A decoded-map stand-in with replaced descriptors (same interface the filter uses)."""

    centroids: np.ndarray
    extents: np.ndarray
    captions: list[str]
    match: np.ndarray
    name: str
    _query: object = None

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None) -> np.ndarray:
        return self._query(features, caption_emb)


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
