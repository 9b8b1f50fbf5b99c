"""Run the filter over a query traversal against a decoded map."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from ssrloc.core.formats import write_kitti_poses, write_tum
from ssrloc.core.geometry import compose_yaw_tilt, rotation_angle, split_yaw_tilt, tilt_from_gravity
from ssrloc.core.io import atomic_output
from ssrloc.core.types import LocalizationMode

from .estimate import ModeTracker, covers
from .filter import MCLConfig, ParticleFilter, apply_odometry, motion_from_odometry
from .metrics import TrajectoryMetrics, trajectory_metrics

from .viz import NullLogger


@dataclass(frozen=True)
class FilterMap:
    """What the filter matches against. centroids, extents : (N, 3) metres, world frame; match : (N, M) unit
    match vectors; captions : N strings (shown in the viewer only); similarity_std : the spread of the observations'
    similarities to the map where the map states it (a budgeted map's are standardized: 1), else None; tau_spread :
    the association spread its codec's similarities want (compression Method.association_spread), else None: a
    filter with `codec_tau_spread` uses it in place of its own `tau_spread`."""

    centroids: np.ndarray
    extents: np.ndarray
    match: np.ndarray
    captions: tuple[str, ...] = ()
    similarity_std: float | None = None
    tau_spread: float | None = None

    def __post_init__(self):
        n = len(self.centroids)
        if self.centroids.shape != (n, 3) or self.extents.shape != (n, 3) or self.match.ndim != 2 \
                or len(self.match) != n:
            raise ValueError(f"FilterMap: centroids {self.centroids.shape}, extents {self.extents.shape} and match "
                             f"{self.match.shape} must be (N, 3), (N, 3), (N, M)")


def map_config(cfg: MCLConfig, fmap: FilterMap) -> MCLConfig:
    """The settings `fmap` is filtered with: `cfg`, with the map codec's own association spread where it states one
    and `cfg.codec_tau_spread` takes it."""
    if cfg.codec_tau_spread and fmap.tau_spread is not None:
        return replace(cfg, tau_spread=fmap.tau_spread)
    return cfg


@dataclass(frozen=True)
class QueryFrame:
    """One frame's observations as the filter reads them. centroids_cam : (J, 3) metres, OpenCV camera frame;
    match : (J, M) unit match vectors comparable with the map's."""

    centroids_cam: np.ndarray
    match: np.ndarray

    def __len__(self) -> int:
        return len(self.centroids_cam)


@dataclass
class LocalizationResult:
    timestamps_s: np.ndarray
    estimate: np.ndarray  # (N, 4, 4) world_from_cam
    ground_truth: np.ndarray  # (N, 4, 4)
    metrics: TrajectoryMetrics
    ms_per_update: float
    injected: np.ndarray  # (N,) particles injected per frame
    frames: np.ndarray  # (N,) indices into the traversal (kidnapped mode skips a stretch)
    tilt_source: str  # "gravity" (measured) or "ground truth" (the dataset has no gravity file)
    ess: np.ndarray  # (N,) effective sample size after each update
    updated: np.ndarray | None = None  # (N,) bool: an observation update ran (AMCL gating, frames without detections)
    gated: np.ndarray | None = None  # (N,) observations left out as unmapped (tracking, MCLConfig.unmapped_gate_m)
    motion_source: str = ""  # where the motion noise came from (filter.motion_from_odometry)
    lost_switches: int = 0  # the estimate followed another mode at once, its tracked mode left (MCLConfig.switch_lost)
    reseeded: np.ndarray | None = None  # (N,) bool: the kidnap detector re-seeded the cloud (MCLConfig.kidnap_hypotheses)
    false_reseeds: int = 0  # ... while the estimate it had carried to that frame was within the success threshold

    @property
    def reseeds(self) -> int:
        return 0 if self.reseeded is None else int(self.reseeded.sum())


def kidnap_plan(n: int, at: float = 1 / 3, skip: float = 0.25) -> tuple[np.ndarray, int]:
    """Frames of a kidnapped run over an n-frame traversal: the robot is carried from frame `at`·n to frame
    (at + skip)·n without its odometry noticing. -> (frame indices, position of the jump in them)."""
    k, s = int(round(at * n)), int(round(skip * n))
    if k < 1 or k + s >= n - 5:
        raise ValueError(f"a traversal of {n} frames is too short to kidnap the robot")
    return np.r_[np.arange(k), np.arange(k + s, n)], k


def localize(sequence, frames_obs: list[QueryFrame], fmap: FilterMap, cfg: MCLConfig, rng: np.random.Generator,
             mode: LocalizationMode | str = LocalizationMode.TRACKING, logger=None, success_threshold_m: float = 0.5,
             observe: bool = True, progress: Callable[[int, int], None] | None = None) -> LocalizationResult:
    """Run the filter over a traversal: one QueryFrame per frame of `sequence`, matched against `fmap`.
    mode: tracking (start at the true first pose ± noise), global (no initial pose), kidnapped (tracking,
    then carried a quarter of the traversal ahead unseen by odometry; metrics count from the jump).
    observe=False: no observation updates (the odometry-only control).

    The filter's matrix products run on one BLAS thread, in every process: a product's last bits depend on the
    BLAS thread count (OpenBLAS splits the work otherwise), and a particle filter carries a last-bit difference into
    another resampling — on default room 100 a global run read APE 0.0798 m at one thread and 0.0802 m at two, so an
    eval's serial runs (the parent's two threads) and its worker processes (one) disagreed. Its products are small
    (tens of rows): a second thread only waited."""
    with threadpool_limits(1, user_api="blas"):
        return _localize(sequence, frames_obs, fmap, cfg, rng, mode, logger, success_threshold_m, observe, progress)


def _localize(sequence, frames_obs, fmap, cfg, rng, mode, logger, success_threshold_m, observe,
              progress) -> LocalizationResult:
    mode = LocalizationMode(mode)
    if mode is LocalizationMode.TRACKING and not cfg.inject_tracking:
        cfg = replace(cfg, max_inject=0.0)
    logger = logger or NullLogger()
    n_all = len(sequence)
    frames, jump = (kidnap_plan(n_all) if mode is LocalizationMode.KIDNAPPED else (np.arange(n_all), 0))
    gt = sequence.world_from_cam[frames].copy()
    odom = sequence.odom_prev_from_cur[frames].copy()
    if jump:
        odom[jump] = np.eye(4)  # the jump is invisible to odometry
    if sequence.gravity_cam is not None:
        tilts, tilt_source = tilt_from_gravity(sequence.gravity_cam[frames]), "gravity"
    else:
        tilts, tilt_source = split_yaw_tilt(gt)[2], "ground truth"
    if len(frames_obs) != n_all:
        raise ValueError(f"{len(frames_obs)} query frames for a traversal of {n_all} frames")
    none = QueryFrame(np.zeros((0, 3)), np.zeros((0, fmap.match.shape[1]), np.float32))
    obs = [frames_obs[f] if observe and len(frames_obs[f]) else none for f in frames]
    cfg = map_config(cfg, fmap)
    cfg, motion_source = motion_from_odometry(cfg, sequence.odometry_noise)
    pf = ParticleFilter(cfg, rng, fmap.centroids, fmap.extents, fmap.match, fmap.similarity_std)

    if mode is LocalizationMode.GLOBAL:
        pf.init_global(float(gt[0, 2, 3]), obs[0].centroids_cam if len(obs[0]) else None, obs[0].match, tilts[0])
    else:
        pf.init_tracking(gt[0])
    logger.log_map(fmap.centroids, fmap.extents, list(fmap.captions) or [""] * len(fmap.centroids))
    n = len(frames)
    times = sequence.timestamps_s[frames]
    est = np.zeros_like(gt)
    injected, ess = np.zeros(n, int), np.full(n, float(cfg.particles))
    updated, covered = np.zeros(n, bool), np.zeros(n, bool)
    gated = np.zeros(n, int)  # observations left out as unmapped (MCLConfig.unmapped_gate_m)
    reseeded, false_reseeds = np.zeros(n, bool), 0
    gate = mode is LocalizationMode.TRACKING and cfg.unmapped_gate_m > 0
    tracker = ModeTracker(cfg.estimate_radius_m, cfg.switch_s, cfg.switch_lost)
    moved_d = moved_a = np.inf  # motion since the last observation update (AMCL's gate): the first frame updates
    prev: tuple[np.ndarray, float] | None = None
    t_update = 0.0
    for i in range(n):
        t0 = time.perf_counter()
        if i > 0:
            pf.predict(odom[i], tilts[i - 1], tilts[i])
            moved_d += float(np.linalg.norm(odom[i][:3, 3]))
            moved_a += float(rotation_angle(odom[i][:3, :3]))
            p_xyz, p_yaw = apply_odometry(prev[0][None], np.array([prev[1]]), odom[i], tilts[i - 1])
            prev = (p_xyz[0], float(p_yaw[0]))
        o = obs[i]
        due = len(o) > 0 and (moved_d >= cfg.update_min_d or moved_a >= cfg.update_min_a)
        if due and gate:
            at = prev if prev is not None else pf.estimate()  # the first frame: the initial cloud's estimate
            keep = pf.mapped(o.centroids_cam, o.match, tilts[i], at[0], at[1], cfg.unmapped_gate_m, cfg.unmapped_gate_sigmas,
                             cfg.unmapped_gate_floor)
            gated[i] = len(o) - int(keep.sum())
            if gated[i]:
                o = QueryFrame(o.centroids_cam[keep], o.match[keep])
        if due and len(o):
            info = pf.update(o.centroids_cam, o.match, tilts[i])
            injected[i], ess[i], updated[i], reseeded[i] = (info["injected"], info.get("ess", cfg.particles), True,
                                                            info["reseeded"])
            if reseeded[i] and prev is not None:
                false_reseeds += int(np.linalg.norm(prev[0][:2] - gt[i, :2, 3]) <= success_threshold_m)
            moved_d = moved_a = 0.0
        xyz, yaw_p, w = pf.posterior
        pos, yaw = tracker.estimate(float(times[i]), xyz, yaw_p, w, prev)
        prev = (pos, yaw)
        t_update += time.perf_counter() - t0
        covered[i] = covers(xyz[:, :2], w, gt[i, :2, 3], cfg.coverage_cell_m)
        est[i] = compose_yaw_tilt(pos, np.array(yaw), tilts[i])
        if not isinstance(logger, NullLogger):
            # the observations this frame's update used, linked to their candidates (no update: no links)
            logger.log_frame(i, pf.xyz, pf.logw, est[i], gt[i], sequence, int(frames[i]), o,
                             pf.last_association if updated[i] else None,
                             float(np.linalg.norm(est[i, :3, 3] - gt[i, :3, 3])), float(ess[i]))
        if progress:
            progress(i + 1, n)
    logger.close()
    return LocalizationResult(times.copy(), est, gt,
                              trajectory_metrics(gt, est, success_threshold_m, from_frame=jump, covered=covered),
                              1000 * t_update / n, injected, frames, tilt_source, ess, updated, gated, motion_source,
                              tracker.lost_switches, reseeded, false_reseeds)


def unexplained_share(result: LocalizationResult, frames_obs: list[QueryFrame], fmap: FilterMap,
                      radius_m: float, top_share: float = 0.1, top_min: int = 5) -> float:
    """Does the map belong to the scene? The share of the run's observations with no plausible partner: no map object
    that both lies near where the observation lands under the run's own estimate of that frame (within `radius_m`
    of its box: centroid distance less half its largest extent) and looks like it (its match similarity ranks among
    the observation's top max(top_min, top_share x map size) objects). A right map explains most observations once
    the estimate is right; a map of another scene, or a run that never found its place, leaves most of them
    unexplained (position alone is not enough: in a furnished room some object lies near any point). The threshold
    per kind: EvalProfile.wrong_map_share. NaN when the run saw nothing."""
    n = len(fmap.centroids)
    if n == 0:
        return float("nan")
    tree = cKDTree(fmap.centroids)
    half = 0.5 * np.max(fmap.extents, axis=1)
    reach = radius_m + float(half.max(initial=0.0))
    top = min(n, max(top_min, int(np.ceil(top_share * n))))
    far = total = 0
    for i, f in enumerate(result.frames):
        o = frames_obs[int(f)]
        if not len(o):
            continue
        world = o.centroids_cam @ result.estimate[i, :3, :3].T + result.estimate[i, :3, 3]
        sims = o.match @ fmap.match.T  # (J, N)
        kth = -np.partition(-sims, top - 1, axis=1)[:, top - 1]  # each observation's top-th similarity
        for j, near in enumerate(tree.query_ball_point(world, reach)):
            near = np.asarray(near, int)
            near = near[np.linalg.norm(fmap.centroids[near] - world[j], axis=1) - half[near] <= radius_m]
            far += not np.any(sims[j, near] >= kth[j])
        total += len(world)
    return far / total if total else float("nan")


def write_trajectories(prefix: str | Path, result: LocalizationResult, overwrite: bool = False) -> list[Path]:
    """PREFIX.est.tum, PREFIX.gt.tum, PREFIX.est.kitti, PREFIX.gt.kitti (world frame, same frames), each
    written atomically (complete or absent)."""
    paths = []
    for tag, poses in (("est", result.estimate), ("gt", result.ground_truth)):
        for ext, write in (("tum", lambda p, x: write_tum(p, result.timestamps_s, x)), ("kitti", write_kitti_poses)):
            path = Path(f"{prefix}.{tag}.{ext}")
            with atomic_output(path, what="traj_out", overwrite=overwrite) as tmp:
                write(tmp, poses)
            paths.append(path)
    return paths
