"""Run the filter over a query traversal against a decoded map."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ssrloc.geometry import compose_yaw_tilt, split_yaw_tilt

from .filter import MCLConfig, ParticleFilter
from .metrics import TrajectoryMetrics, trajectory_metrics
from .observations import FrameObservations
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
             rng: np.random.Generator, global_init: bool = False, logger=None, kidnap: tuple[int, np.ndarray] | None = None,
             success_threshold_m: float = 0.5, progress: Callable[[int, int], None] | None = None) -> LocalizationResult:
    """codec_query(features (J, D), caption_emb (J, T) | None) -> (J, M) match vectors.
    kidnap=(frame, world_from_cam offset): from that frame on, the true poses are teleported (for tests:
    the odometry at that frame does not see the jump)."""
    logger = logger or NullLogger()
    gt = sequence.world_from_cam.copy()
    odom = sequence.odom_prev_from_cur.copy()
    if kidnap is not None:
        k, offset = kidnap
        gt[k:] = offset @ gt[k:]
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
            frame = sequence[i] if kidnap is None else None
            logger.log_frame(i, pf.xyz, pf.logw, gt[: i + 1, :3, 3], est[: i + 1, :3, 3], gt[i], sequence.K,
                             sequence.width, sequence.height, None if frame is None else frame.rgb,
                             float(np.linalg.norm(est[i, :3, 3] - gt[i, :3, 3])))
        if progress:
            progress(i + 1, len(gt))
    logger.close()
    return LocalizationResult(sequence.timestamps_s.copy(), est, gt, trajectory_metrics(gt, est, success_threshold_m),
                              1000 * t_update / len(gt), injected)


def write_trajectories(prefix: str | Path, result: LocalizationResult) -> list[Path]:
    """PREFIX.est.tum, PREFIX.gt.tum, PREFIX.est.kitti, PREFIX.gt.kitti (world frame, same frames)."""
    from ssrloc.scenes.formats import write_kitti_poses, write_tum

    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for tag, poses in (("est", result.estimate), ("gt", result.ground_truth)):
        p = Path(f"{prefix}.{tag}.tum"); write_tum(p, result.timestamps_s, poses); paths.append(p)
        p = Path(f"{prefix}.{tag}.kitti"); write_kitti_poses(p, poses); paths.append(p)
    return paths
