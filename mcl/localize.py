"""Run the filter over a query traversal against a decoded map."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ssrloc.core.formats import write_kitti_poses, write_tum
from ssrloc.core.geometry import compose_yaw_tilt, split_yaw_tilt
from ssrloc.core.io import atomic_output
from ssrloc.core.types import FrameObservations

from .filter import MCLConfig, ParticleFilter
from .metrics import TrajectoryMetrics, trajectory_metrics

from .viz import NullLogger


@dataclass
class LocalizationResult:
    timestamps_s: np.ndarray
    estimate: np.ndarray  # (N, 4, 4) world_from_cam
    ground_truth: np.ndarray  # (N, 4, 4)
    metrics: TrajectoryMetrics
    ms_per_update: float
    injected: np.ndarray  # (N,) particles injected per frame


def localize(sequence, observations: list[FrameObservations], decoded_map, codec_query: Callable, cfg: MCLConfig,
             rng: np.random.Generator, global_init: bool = False, logger=None,
             success_threshold_m: float = 0.5, progress: Callable[[int, int], None] | None = None) -> LocalizationResult:
    """codec_query(features (J, D), caption_emb (J, T) | None) -> (J, M) match vectors."""
    logger = logger or NullLogger()
    gt = sequence.world_from_cam.copy()
    odom = sequence.odom_prev_from_cur.copy()
    _, _, tilts = split_yaw_tilt(gt)
    pf = ParticleFilter(cfg, rng, decoded_map.centroids, decoded_map.extents, decoded_map.match)
    if global_init:
        pf.init_global(float(gt[0, 2, 3]))
    else:
        pf.init_tracking(gt[0])
    logger.log_map(decoded_map.centroids, decoded_map.extents, decoded_map.captions)
    est = np.zeros_like(gt)
    injected = np.zeros(len(gt), int)
    t_update = 0.0
    for i in range(len(gt)):
        t0 = time.perf_counter()
        if i > 0:
            pf.predict(odom[i], tilts[i - 1], tilts[i])
        ob = observations[i]
        q = codec_query(ob.features, ob.caption_emb) if len(ob) else np.zeros((0, decoded_map.match.shape[1]))
        info = pf.update(ob.centroids_cam, q, tilts[i])
        pos, yaw = pf.estimate()
        t_update += time.perf_counter() - t0
        injected[i] = info["injected"]
        est[i] = compose_yaw_tilt(pos, np.array(yaw), tilts[i])
        if not isinstance(logger, NullLogger):
            logger.log_frame(i, pf.xyz, pf.logw, gt[: i + 1, :3, 3], est[: i + 1, :3, 3], gt[i], sequence.K,
                             sequence.width, sequence.height, sequence[i].rgb,
                             float(np.linalg.norm(est[i, :3, 3] - gt[i, :3, 3])))
        if progress:
            progress(i + 1, len(gt))
    logger.close()
    return LocalizationResult(sequence.timestamps_s.copy(), est, gt, trajectory_metrics(gt, est, success_threshold_m),
                              1000 * t_update / len(gt), injected)


def write_trajectories(prefix: str | Path, result: LocalizationResult, overwrite: bool = False) -> list[Path]:
    """PREFIX.est.tum, PREFIX.gt.tum, PREFIX.est.kitti, PREFIX.gt.kitti (world frame, same frames), each
    written atomically (complete or absent)."""
    paths = []
    for tag, poses in (("est", result.estimate), ("gt", result.ground_truth)):
        for ext, write in (("tum", lambda p, x: write_tum(p, result.timestamps_s, x)), ("kitti", write_kitti_poses)):
            path = Path(f"{prefix}.{tag}.{ext}")
            with atomic_output(path, what="--traj-out", overwrite=overwrite) as tmp:
                write(tmp, poses)
            paths.append(path)
    return paths
