"""Trajectory metrics with evo's definitions: APE = translation RMSE, no alignment (the map fixes the frame),
plus what localization needs beyond it: success rate, convergence, frames to (re)converge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrloc.core.geometry import invert, rotation_angle


@dataclass(frozen=True)
class TrajectoryMetrics:
    ape_rmse_m: float
    ape_mean_m: float
    ape_max_m: float
    rot_err_deg: float  # RMSE of the rotation angle of est^-1 · gt
    convergence_frame: int  # first frame (>= from_frame) from which the run stays localized (-1: never)
    success_rate: float  # share of frames (>= from_frame) with the position error under the threshold
    frames: int
    from_frame: int = 0  # 0, or the kidnapping frame
    p95_m: float = float("nan")  # 95th percentile of the position error
    jumps: int = 0  # frames where the estimate moved more than `jump_m` further than the robot did
    coverage: float = float("nan")  # share of frames whose true position lies in the particle cloud's 95 % region

    @property
    def converged(self) -> bool:
        return self.convergence_frame >= 0

    @property
    def frames_to_converge(self) -> int:
        """Frames from `from_frame` to convergence (-1: never)."""
        return self.convergence_frame - self.from_frame if self.converged else -1


def translation_errors(gt: np.ndarray, est: np.ndarray) -> np.ndarray:
    """(N, 4, 4) x 2 -> (N,) |t_est - t_gt| metres (evo APE, translation part, no alignment)."""
    return np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)


def ape_rmse(gt: np.ndarray, est: np.ndarray) -> float:
    e = translation_errors(gt, est)
    return float(np.sqrt(np.mean(e**2)))


def convergence_frame(ok: np.ndarray, start: int = 0, hold: int = 5, keep: float = 0.95) -> int:
    """First frame i >= start with `hold` localized frames from i on and at least `keep` of all frames from i
    to the end localized (-1: never). ok : (N,) bool."""
    n = len(ok)
    tail_ok = np.cumsum(ok[::-1])[::-1]  # localized frames from i to the end
    for i in range(start, n):
        if ok[i:i + hold].all() and tail_ok[i] >= keep * (n - i):
            return i
    return -1


def estimate_jumps(gt: np.ndarray, est: np.ndarray, jump_m: float = 2.0, skip: int = 0) -> int:
    """Frames where the estimate moved more than `jump_m` further than the robot did: |Δt_est − Δt_gt| > jump_m
    (a teleport to another mode). `skip`: the frame of a kidnapping (the robot itself jumped unseen)."""
    d = np.linalg.norm(np.diff(est[:, :3, 3], axis=0) - np.diff(gt[:, :3, 3], axis=0), axis=1)
    if skip:
        d[skip - 1] = 0.0
    return int((d > jump_m).sum())


def trajectory_metrics(gt: np.ndarray, est: np.ndarray, threshold_m: float = 0.5, from_frame: int = 0,
                       covered: np.ndarray | None = None, jump_m: float = 2.0) -> TrajectoryMetrics:
    """covered : (N,) bool, the true position inside the particle cloud's 95 % region per frame (None: unknown)."""
    e = translation_errors(gt, est)
    rot = np.degrees(rotation_angle(invert(est)[:, :3, :3] @ gt[:, :3, :3]))
    ok = e < threshold_m
    conv = convergence_frame(ok, from_frame)
    cov = float(np.mean(covered[from_frame:])) if covered is not None and len(covered) else float("nan")
    return TrajectoryMetrics(float(np.sqrt(np.mean(e**2))), float(e.mean()), float(e.max()),
                             float(np.sqrt(np.mean(rot**2))), conv, float(ok[from_frame:].mean()), len(e), from_frame,
                             float(np.percentile(e, 95)), estimate_jumps(gt, est, jump_m, from_frame), cov)
