"""The unit of an evaluation: one localization run on a prepared scene (picklable, so cells run in worker
processes or Ray tasks and give the numbers of the serial run)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssrloc.core.types import Sequence
from ssrloc.mcl import localize

from .make_map import MapSummary
from .settings import mcl_config


@dataclass
class MapEntry:
    """A decoded map as the filter and the report need it (picklable: arrays only)."""

    method: str
    dims: int | str
    quality: int | str
    bits: int | str
    centroids: np.ndarray
    extents: np.ndarray
    match: np.ndarray
    queries: list[np.ndarray]  # per query frame: (J, M) match vectors of the observations
    bytes_per_object: float
    file_bytes_per_object: float
    vector_bytes: float
    caption_bytes: float
    recall_at_1: float
    map_at_k: float
    similarity_corr: float
    captions: list[str] = field(default_factory=list)
    observe: bool = True
    codec: str = "map"


@dataclass
class SceneBundle:
    """Everything the cells of one scene need: the query traversal (poses, odometry, gravity), its
    observations' centroids, and one MapEntry per (method, dims) and per control."""

    kind: str
    scene_seed: int | str
    sequence: Sequence
    centroids_cam: list[np.ndarray]
    entries: list[MapEntry]
    profile: object
    objects: int
    map_summary: MapSummary


def no_frames(i: int):
    raise RuntimeError("the evaluation replays no images")


class _Obs:
    """The observations as `mcl.localize` reads them, with precomputed query match vectors."""

    def __init__(self, centroids_cam: np.ndarray, queries: np.ndarray):
        self.centroids_cam, self.features, self.caption_emb = centroids_cam, queries, None

    def __len__(self) -> int:
        return len(self.centroids_cam)


def _identity_query(features, caption_emb):
    return features


def run_cell(bundle: SceneBundle, entry_index: int, mode: str, seed: int, particles: int) -> dict:
    """One localization run: (scene, method, dims, mode, filter seed) -> its metrics."""
    e = bundle.entries[entry_index]
    obs = [_Obs(c, q) for c, q in zip(bundle.centroids_cam, e.queries)]
    res = localize(bundle.sequence, obs, e, _identity_query, mcl_config(bundle.profile, particles),
                   np.random.default_rng(seed), mode=mode, success_threshold_m=bundle.profile.eval.success_threshold_m,
                   observe=e.observe)
    m = res.metrics
    return {"ape": m.ape_rmse_m, "success": m.success_rate, "converged": float(m.converged),
            "frames_to_converge": m.frames_to_converge, "ms_per_update": res.ms_per_update}
