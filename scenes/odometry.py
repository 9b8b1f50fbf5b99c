"""The robot's proprioceptive sensors, simulated from ground truth: odometry with drift, a gravity estimate,
and depth noise. Settings come from `ssrloc.core.sensing` and are written into scene.json."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ssrloc.core.geometry import BODY_FROM_CV, invert, rotation_angle
from ssrloc.core.sensing import DepthNoise, GravityNoise, OdometryNoise


def relative_motions(world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses -> (N, 4, 4) prev_from_cur, row 0 the identity."""
    rel = np.empty_like(world_from_cam)
    rel[0] = np.eye(4)
    rel[1:] = invert(world_from_cam[:-1]) @ world_from_cam[1:]
    return rel


def noisy_odometry(world_from_cam: np.ndarray, rng: np.random.Generator, noise: OdometryNoise = OdometryNoise()) -> np.ndarray:
    """Ground-truth poses (N, 4, 4) -> noisy prev_from_cur increments (N, 4, 4); row 0 the identity.

    Per step: translation t·(1 + scale bias) + N(0, σ_t²), rotation θ then a yaw (about gravity) error of
    b·|t| + k·Δψ (b the traversal's yaw drift per metre, a constant plus a random walk; k its yaw scale error,
    Δψ the step's turn about gravity) and N(0, σ_r²) about every axis.
    σ_t = trans_per_m |t| + trans_floor; σ_r = rot_per_rad |θ| + rot_per_m |t| + rot_floor."""
    rel = relative_motions(world_from_cam)
    if not noise.enabled:
        return rel
    n = len(rel)
    t = np.linalg.norm(rel[:, :3, 3], axis=1)
    theta = rotation_angle(rel[:, :3, :3])
    sig_t = noise.trans_per_m * t + noise.trans_floor_m
    sig_r = noise.rot_per_rad * theta + noise.rot_per_m * t + noise.rot_floor_rad
    scale = 1.0 + noise.scale_bias_sigma * rng.standard_normal()
    yaw_rate = noise.yaw_bias_sigma_rad_per_m * rng.standard_normal() \
        + noise.yaw_bias_walk * np.cumsum(rng.standard_normal(n) * np.sqrt(np.maximum(t, 1e-9)))
    dt = rng.standard_normal((n, 3)) * sig_t[:, None]
    dr = rng.standard_normal((n, 3)) * sig_r[:, None]
    yaw_scale = noise.yaw_scale_sigma * rng.standard_normal() if noise.yaw_scale_sigma > 0 else 0.0
    out = np.empty_like(rel)
    cam_up = BODY_FROM_CV[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the body's up axis in camera coordinates
    turn = _yaw_steps(world_from_cam) if yaw_scale else np.zeros(n)
    for i in range(n):
        # yaw drift about the (body) up axis, expressed in the camera frame
        r_bias = Rotation.from_rotvec(cam_up * (yaw_rate[i] * t[i] + yaw_scale * turn[i])).as_matrix()
        step = rel[i].copy()
        step[:3, 3] = step[:3, 3] * scale + dt[i]
        step[:3, :3] = step[:3, :3] @ r_bias @ Rotation.from_rotvec(dr[i]).as_matrix()
        out[i] = step
    out[0] = np.eye(4)
    return out


def _yaw_steps(world_from_cam: np.ndarray) -> np.ndarray:
    """(N,) the camera's turn about gravity at each step (row 0: 0), radians."""
    fwd = world_from_cam[:, :2, 2]
    yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    return np.r_[0.0, np.diff(yaw)]


def measured_gravity(world_from_cam: np.ndarray, rng: np.random.Generator, noise: GravityNoise = GravityNoise()) -> np.ndarray:
    """The direction of gravity ("down", world -z) in each camera frame as an IMU would give it: the true
    direction tilted by a slow bias and white noise. (N, 3) unit vectors."""
    down_world = np.array([0.0, 0.0, -1.0])
    g = np.einsum("nji,j->ni", world_from_cam[:, :3, :3], down_world)  # R^T (0, 0, -1)
    if not noise.enabled:
        return g
    n = len(g)
    k = max(1, noise.bias_steps)
    walk = rng.standard_normal((n + 2 * k, 3))
    win = np.hanning(2 * k + 1)
    win /= np.sqrt((win**2).sum())
    bias = np.stack([np.convolve(walk[:, a], win, mode="same")[k:k + n] for a in range(3)], 1) * noise.bias_sigma_rad
    err = bias + noise.sigma_rad * rng.standard_normal((n, 3))
    out = np.einsum("nij,nj->ni", Rotation.from_rotvec(err).as_matrix(), g)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def noisy_depth(depth_m: np.ndarray, rng: np.random.Generator, noise: DepthNoise, focal_px: float) -> np.ndarray:
    """Depth (H, W) metres with the sensor's noise: σ(z) = a + b (z - 0.4)² (kinect) or z² σ_d / (f B)
    (stereo), a share of pixels dropped (0 = no return); 0 stays 0."""
    if not noise.enabled:
        return depth_m
    z = depth_m.astype(np.float64)
    valid = z > 0
    if noise.model == "stereo":
        sigma = z**2 * noise.disparity_sigma_px / (focal_px * noise.baseline_m)
    else:
        sigma = noise.a_m + noise.b_per_m * (z - 0.4) ** 2
    out = z + sigma * rng.standard_normal(z.shape)
    out[~valid | (rng.random(z.shape) < noise.dropout) | (out <= 0)] = 0.0
    return out.astype(np.float32)
