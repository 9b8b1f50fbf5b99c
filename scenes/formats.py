"""Readers and writers for the on-disk layouts: Replica (NICE-SLAM / ConceptGraphs), KITTI odometry, TUM.

Every reader validates what it reads and raises `DatasetError` naming the file and line.
Axis conversion happens here, once: KITTI camera-0 poses become z-up world poses of camera 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ssrloc.errors import DatasetError
from ssrloc.geometry import invert, is_rigid, make_pose, rigidity_error

from .generate import KITTI_FULL, KITTI_P2_TX, WORLD_FROM_KITTI

REPLICA_DEPTH_SCALE = 6553.5
KITTI_DEPTH_SCALE = 256.0


def _rows(path: Path, ncols: tuple[int, ...]) -> list[tuple[int, np.ndarray]]:
    """Numeric rows of a text file as (1-based line number, values); comments (#) and blanks skipped."""
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            vals = np.array([float(x) for x in line.replace(",", " ").split()])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: not a row of numbers: {line[:60]!r}") from None
        if len(vals) not in ncols:
            raise DatasetError(f"{path}:{lineno}: expected {' or '.join(map(str, ncols))} numbers, got {len(vals)}")
        if not np.all(np.isfinite(vals)):
            raise DatasetError(f"{path}:{lineno}: non-finite value")
        out.append((lineno, vals))
    if not out:
        raise DatasetError(f"{path}: no poses")
    return out


def _check_rigid(path: Path, lineno: int, pose: np.ndarray, atol: float) -> None:
    if not is_rigid(pose, atol):
        raise DatasetError(f"{path}:{lineno}: not a rigid transform (rotation error {rigidity_error(pose):.2e})")


def _fmt(values) -> str:
    return " ".join(f"{v:.9e}" for v in values)


# ---------------------------------------------------------------- KITTI poses (3x4 row-major)
def read_kitti_poses(path: Path) -> np.ndarray:
    """KITTI poses file -> (N, 4, 4) camera-0 poses in the first camera frame (KITTI axes)."""
    path = Path(path)
    poses = []
    for lineno, v in _rows(path, (12,)):
        pose = np.vstack([v.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
        _check_rigid(path, lineno, pose, 1e-3)  # KITTI ground truth carries ~1e-6..1e-4 of rounding
        poses.append(pose)
    return np.stack(poses)


def write_kitti_poses(path: Path, poses: np.ndarray) -> None:
    Path(path).write_text("".join(_fmt(p[:3].reshape(-1)) + "\n" for p in poses))


# ---------------------------------------------------------------- TUM (t tx ty tz qx qy qz qw)
def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory -> (timestamps (N,), poses (N, 4, 4))."""
    path = Path(path)
    times, poses = [], []
    for lineno, v in _rows(path, (8,)):
        q = v[4:8]
        n = np.linalg.norm(q)
        if abs(n - 1.0) > 1e-3:
            raise DatasetError(f"{path}:{lineno}: quaternion norm {n:.4f} is not 1")
        times.append(v[0])
        poses.append(make_pose(Rotation.from_quat(q / n).as_matrix(), v[1:4]))
    return np.asarray(times), np.stack(poses)


def write_tum(path: Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x y z w
    lines = [f"{t:.6f} " + _fmt(np.concatenate([p[:3, 3], qi])) + "\n" for t, p, qi in zip(timestamps, poses, q)]
    Path(path).write_text("".join(lines))


# ---------------------------------------------------------------- Replica traj.txt (4x4 row-major)
def read_replica_traj(path: Path) -> np.ndarray:
    path = Path(path)
    poses = []
    for lineno, v in _rows(path, (16,)):
        pose = v.reshape(4, 4)
        _check_rigid(path, lineno, pose, 1e-4)
        poses.append(pose)
    return np.stack(poses)


def write_replica_traj(path: Path, poses: np.ndarray) -> None:
    Path(path).write_text("".join(_fmt(p.reshape(-1)) + "\n" for p in poses))


def read_trajectory_any(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A KITTI poses file (12 numbers a row, converted to the z-up world) or a TUM trajectory (8 a row,
    taken as world_from_cam in a z-up world with OpenCV camera axes) -> (world_from_cam (N,4,4), times (N,))."""
    path = Path(path)
    first = _rows(path, (8, 12, 16))[0][1]
    if len(first) == 12:
        poses = WORLD_FROM_KITTI @ read_kitti_poses(path)
        return poses, np.arange(len(poses)) * 0.1
    if len(first) == 16:
        poses = read_replica_traj(path)
        return poses, np.arange(len(poses)) * 0.1
    times, poses = read_tum(path)
    return poses, times - times[0]


# ---------------------------------------------------------------- odometry increments (ours)
def write_odometry(path: Path, prev_from_cur: np.ndarray) -> None:
    """One row of 12 numbers (3x4 row-major prev_from_cur) per frame; row 0 is the identity."""
    write_kitti_poses(path, prev_from_cur)


def read_odometry(path: Path, n: int) -> np.ndarray:
    poses = []
    for lineno, v in _rows(Path(path), (12,)):
        pose = np.vstack([v.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
        _check_rigid(Path(path), lineno, pose, 1e-4)
        poses.append(pose)
    if len(poses) != n:
        raise DatasetError(f"{path}: {len(poses)} odometry rows for {n} frames")
    return np.stack(poses)


# ---------------------------------------------------------------- camera parameters
def write_cam_params(path: Path, width: int, height: int, K: np.ndarray, scale: float) -> None:
    """ConceptGraphs / NICE-SLAM style `cam_params.json`."""
    cam = {"w": width, "h": height, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
           "cx": float(K[0, 2]), "cy": float(K[1, 2]), "scale": scale}
    Path(path).write_text(json.dumps({"camera": cam}, indent=1, sort_keys=True) + "\n")


def read_cam_params(path: Path) -> tuple[int, int, np.ndarray, float]:
    try:
        cam = json.loads(Path(path).read_text())["camera"]
        K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]], dtype=np.float64)
        return int(cam["w"]), int(cam["h"]), K, float(cam.get("scale", REPLICA_DEPTH_SCALE))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise DatasetError(f"{path}: malformed camera parameters ({type(e).__name__}: {e})") from None


def write_kitti_calib(path: Path, K: np.ndarray) -> None:
    """calib.txt with P0..P3 (P2 carrying the camera-2 baseline) and Tr (identity; no lidar here)."""
    scale = K[0, 0] / KITTI_FULL[2]
    p0 = np.hstack([K, np.zeros((3, 1))])
    p2 = p0.copy(); p2[0, 3] = KITTI_P2_TX * scale
    p1 = p0.copy(); p1[0, 3] = -386.1448 * scale
    p3 = p0.copy(); p3[0, 3] = -337.2877 * scale
    tr = np.eye(4)[:3]
    text = "".join(f"{n}: " + " ".join(f"{v:.12e}" for v in m.reshape(-1)) + "\n"
                   for n, m in (("P0", p0), ("P1", p1), ("P2", p2), ("P3", p3), ("Tr", tr)))
    Path(path).write_text(text)


def read_kitti_calib(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """calib.txt -> (K of camera 2 (3, 3), cam0_from_cam2 (4, 4))."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    mats = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        try:
            mats[key.strip()] = np.array([float(x) for x in vals.split()])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: not numbers") from None
    if "P2" not in mats or len(mats["P2"]) != 12:
        raise DatasetError(f"{path}: no 3x4 P2 matrix")
    p2 = mats["P2"].reshape(3, 4)
    K = p2[:, :3].copy()
    t = np.linalg.solve(K, p2[:, 3])  # cam2 = cam0 + t
    return K, invert(make_pose(np.eye(3), t))


def kitti_world_from_cam2(poses_cam0: np.ndarray, cam0_from_cam2: np.ndarray) -> np.ndarray:
    """KITTI camera-0 poses (N, 4, 4) in KITTI axes -> z-up world poses of camera 2."""
    return WORLD_FROM_KITTI @ poses_cam0 @ cam0_from_cam2


def kitti_cam0_from_world(world_from_cam2: np.ndarray, cam0_from_cam2: np.ndarray) -> np.ndarray:
    """Inverse of kitti_world_from_cam2, used by the writer."""
    return invert(WORLD_FROM_KITTI) @ world_from_cam2 @ invert(cam0_from_cam2)
