"""Trajectory metrics with evo's definitions: APE = translation RMSE, no alignment (the map fixes the frame)."""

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
    convergence_frame: int  # first frame from which the error stays under the threshold for `hold` frames (-1: never)
    success_rate: float  # share of frames from convergence on within the threshold
    frames: int


def translation_errors(gt: np.ndarray, est: np.ndarray) -> np.ndarray:
    """(N, 4, 4) x 2 -> (N,) |t_est - t_gt| metres (evo APE, translation part, no alignment)."""
    return np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)


def ape_rmse(gt: np.ndarray, est: np.ndarray) -> float:
    e = translation_errors(gt, est)
    return float(np.sqrt(np.mean(e**2)))


def trajectory_metrics(gt: np.ndarray, est: np.ndarray, threshold_m: float = 0.5, hold: int = 5) -> TrajectoryMetrics:
    e = translation_errors(gt, est)
    rot = np.degrees(rotation_angle(invert(est)[:, :3, :3] @ gt[:, :3, :3]))
    ok = e < threshold_m
    conv = -1
    for i in range(len(e)):
        if ok[i:i + hold].all() and len(ok[i:i + hold]) == min(hold, len(e) - i):
            conv = i
            break
    success = float(ok[conv:].mean()) if conv >= 0 else 0.0
    return TrajectoryMetrics(float(np.sqrt(np.mean(e**2))), float(e.mean()), float(e.max()),
                             float(np.sqrt(np.mean(rot**2))), conv, success, len(e))
