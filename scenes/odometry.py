"""Noisy odometry: relative motions with noise proportional to translation and rotation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ssrloc.core.geometry import invert, make_pose, rotation_angle


@dataclass(frozen=True)
class OdometryNoise:
    """sigma_t = trans_per_m * |t| + trans_floor_m ; sigma_r = rot_per_rad * |theta| + rot_per_m * |t| + rot_floor_rad."""

    trans_per_m: float = 0.03
    trans_floor_m: float = 0.002
    rot_per_rad: float = 0.03
    rot_per_m: float = 0.005
    rot_floor_rad: float = 0.001


def relative_motions(world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses -> (N, 4, 4) prev_from_cur, row 0 the identity."""
    rel = np.empty_like(world_from_cam)
    rel[0] = np.eye(4)
    rel[1:] = invert(world_from_cam[:-1]) @ world_from_cam[1:]
    return rel


def noisy_odometry(world_from_cam: np.ndarray, rng: np.random.Generator, noise: OdometryNoise = OdometryNoise()) -> np.ndarray:
    """Ground-truth poses (N, 4, 4) -> noisy prev_from_cur increments (N, 4, 4); row 0 the identity."""
    rel = relative_motions(world_from_cam)
    t = np.linalg.norm(rel[:, :3, 3], axis=1)
    theta = rotation_angle(rel[:, :3, :3])
    sig_t = noise.trans_per_m * t + noise.trans_floor_m
    sig_r = noise.rot_per_rad * theta + noise.rot_per_m * t + noise.rot_floor_rad
    dt = rng.standard_normal((len(rel), 3)) * sig_t[:, None]
    dr = rng.standard_normal((len(rel), 3)) * sig_r[:, None]
    out = np.empty_like(rel)
    for i in range(len(rel)):
        out[i] = rel[i] @ make_pose(Rotation.from_rotvec(dr[i]).as_matrix(), dt[i])
    out[0] = np.eye(4)
    return out
