"""SE(3) helpers. Poses are 4x4 float64 arrays named `a_from_b` (maps points in b to a)."""

from __future__ import annotations

import numpy as np

from .errors import UsageError

RIGID_ATOL = 1e-4
"""Tolerance on |R^T R - I| and |det R - 1| for a matrix to count as a rotation."""

# OpenCV camera (x right, y down, z forward) -> body (x forward, y left, z up).
BODY_FROM_CV = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
CV_FROM_BODY = BODY_FROM_CV.T.copy()


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """rotation (3, 3), translation (3,) -> pose (4, 4)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (..., 4, 4) without a general matrix inverse."""
    rot = pose[..., :3, :3]
    out = np.zeros_like(pose)
    rot_t = np.swapaxes(rot, -1, -2)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, pose[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rigidity_error(pose: np.ndarray) -> float:
    """max(|R^T R - I|, |det R - 1|, |last row - [0 0 0 1]|) of one (4, 4) pose."""
    rot = pose[:3, :3]
    orth = np.abs(rot.T @ rot - np.eye(3)).max()
    det = abs(np.linalg.det(rot) - 1.0)
    row = np.abs(pose[3] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    return float(max(orth, det, row))


def is_rigid(pose: np.ndarray, atol: float = RIGID_ATOL) -> bool:
    return pose.shape == (4, 4) and bool(np.all(np.isfinite(pose))) and rigidity_error(pose) <= atol


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a) -> np.ndarray:
    """Rotation about z; `a` scalar -> (3, 3), `a` (N,) -> (N, 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def body_pose(x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """world_from_body (4, 4) from position and Z-Y-X Euler angles (body x forward, z up)."""
    return make_pose(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), np.array([x, y, z], dtype=np.float64))


def camera_pose(x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """world_from_cam (4, 4) of an OpenCV camera whose body frame has these yaw/pitch/roll."""
    return body_pose(x, y, z, yaw, pitch, roll) @ BODY_FROM_CV


def split_yaw_tilt(world_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split camera poses (..., 4, 4) into position (..., 3), yaw (...,) and tilt (..., 3, 3).

    world_from_body = Rz(yaw) @ tilt, with tilt = Ry(pitch) Rx(roll): the part gravity observes.
    """
    world_from_body = world_from_cam @ CV_FROM_BODY
    rot = world_from_body[..., :3, :3]
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    tilt = np.swapaxes(rot_z(yaw), -1, -2) @ rot
    return world_from_cam[..., :3, 3].copy(), yaw, tilt


def compose_yaw_tilt(position: np.ndarray, yaw: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Inverse of split_yaw_tilt: (..., 3), (...,), (..., 3, 3) -> world_from_cam (..., 4, 4)."""
    rot = rot_z(yaw) @ tilt
    shape = np.broadcast_shapes(rot.shape[:-2], np.shape(position)[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = position
    out[..., 3, 3] = 1.0
    return out @ BODY_FROM_CV


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """points_b (N, 3) -> points_a (N, 3)."""
    points_b = np.asarray(points_b, dtype=np.float64)
    if points_b.ndim != 2 or points_b.shape[1] != 3:
        raise UsageError(f"points must have shape (N, 3), got {points_b.shape}")
    return points_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def backproject(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None,
                origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Pixels with depth > 0 (inside `mask`) -> camera-frame points (N, 3), metres, OpenCV axes, in row-major pixel
    order. origin: the image's (row, col) of depth_m[0, 0] when depth_m and mask are a crop of the image (the same
    points, in the same order, as the whole image gives when every masked pixel lies in the crop)."""
    valid = depth_m > 0
    if mask is not None:
        valid &= mask
    v, u = np.nonzero(valid)
    z = depth_m[v, u].astype(np.float64)
    if origin != (0, 0):
        v, u = v + origin[0], u + origin[1]
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def rotation_angle(rot: np.ndarray) -> np.ndarray:
    """Angle (radians) of rotations (..., 3, 3)."""
    tr = np.trace(rot, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def unit_rows(x: np.ndarray) -> np.ndarray:
    """Rows (..., D) scaled to unit L2 norm (zero rows stay zero), as float32."""
    x = np.asarray(x)
    return (x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)).astype(np.float32)


def tilt_from_gravity(gravity_cam: np.ndarray) -> np.ndarray:
    """Roll and pitch from a measured gravity direction (camera frame): the tilt (..., 3, 3) of
    `geometry.split_yaw_tilt`, i.e. Ry(pitch) Rx(roll) with world_from_body = Rz(yaw) · tilt."""
    g = np.asarray(gravity_cam, np.float64) @ BODY_FROM_CV[:3, :3].T  # gravity in body axes
    g = g / np.linalg.norm(g, axis=-1, keepdims=True)
    roll = np.arctan2(-g[..., 1], -g[..., 2])
    pitch = np.arctan2(g[..., 0], np.hypot(g[..., 1], g[..., 2]))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    z, o = np.zeros_like(roll), np.ones_like(roll)
    rx = np.stack([np.stack([o, z, z], -1), np.stack([z, cr, -sr], -1), np.stack([z, sr, cr], -1)], -2)
    ry = np.stack([np.stack([cp, z, sp], -1), np.stack([z, o, z], -1), np.stack([-sp, z, cp], -1)], -2)
    return ry @ rx
