"""The unit of an evaluation: one localization run on a prepared scene (picklable, so cells run in worker
processes or Ray tasks and give the numbers of the serial run)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrloc.core.types import Sequence
from ssrloc.mcl import FilterMap, QueryFrame, localize, unexplained_share

from .cache import keep_cached
from .make_map import MapSummary
from .profile import KindProfile, with_particles


@dataclass
class MapEntry:
    """A decoded map as the filter and the report need it (picklable: arrays only). queries: per query frame,
    the (J, M) match vectors of its observations."""

    method: str
    fmap: FilterMap
    queries: list[np.ndarray]
    dims: int | str = "-"
    quality: int | str = "-"
    bits: int | str = "-"
    codec: str = "map"
    bytes_per_object: float = 0.0
    file_bytes_per_object: float = 0.0
    vector_bytes: float = 0.0
    caption_bytes: float = 0.0
    recall_at_1: float = float("nan")
    map_at_k: float = float("nan")
    similarity_corr: float = float("nan")
    observe: bool = True
    query_hits: np.ndarray | None = None  # (Q,) rank-1 hit per query detection (NaN: skipped), for paired R@1


@dataclass
class SceneBundle:
    """Everything the cells of one scene need: the query traversal (poses, odometry, gravity), its
    observations' centroids, and one MapEntry per (method, dims) and per control."""

    kind: str
    scene_seed: int | str
    sequence: Sequence
    centroids_cam: list[np.ndarray]
    entries: list[MapEntry]
    profile: KindProfile
    objects: int
    map_summary: MapSummary


def no_frames(i: int):
    raise RuntimeError("the evaluation replays no images")


def metres_to_converge(gt: np.ndarray, start: int, converged_at: int) -> float:
    """The robot's true path length from frame `start` (the start, or the kidnapping) to the convergence frame (NaN:
    never converged): how far a robot drives before it knows where it is."""
    if converged_at < 0:
        return float("nan")
    return float(np.linalg.norm(np.diff(gt[start:converged_at + 1, :3, 3], axis=0), axis=1).sum())


def run_cell(bundle: SceneBundle, entry_index: int, mode: str, seed: int, particles: int, store: str | None = None) -> dict:
    """One localization run: (scene, method, dims, mode, filter seed) -> its metrics; `store`: a path (the run cache's,
    cache.RunCache) its metrics are written to, atomically, by whichever process ran it."""
    e = bundle.entries[entry_index]
    frames = [QueryFrame(c, q) for c, q in zip(bundle.centroids_cam, e.queries)]
    res = localize(bundle.sequence, frames, e.fmap, with_particles(bundle.profile, particles),
                   np.random.default_rng(seed), mode=mode, success_threshold_m=bundle.profile.eval.success_threshold_m,
                   observe=e.observe)
    m = res.metrics
    seen = sum(len(frames[int(f)]) for f in res.frames)
    out = {"ape": m.ape_rmse_m, "success": m.success_rate, "converged": float(m.converged),
           "frames_to_converge": m.frames_to_converge, "frames_left": m.frames - m.from_frame,
           "metres_to_converge": metres_to_converge(res.ground_truth, m.from_frame, m.convergence_frame),
           "ms_per_update": res.ms_per_update, "coverage": m.coverage,
           "p95": m.p95_m, "jumps": m.jumps, "lost_switches": res.lost_switches,
           "reseeds": res.reseeds, "false_reseeds": res.false_reseeds, "updated": float(res.updated.mean()),
           "unmapped": float(res.gated.sum()) / max(seen, 1),
           "unexplained": unexplained_share(res, frames, e.fmap, bundle.profile.eval.match_radius_m)}
    keep_cached(store, out)
    return out
