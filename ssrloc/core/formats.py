"""Readers and writers of the on-disk text formats: KITTI poses and calib.txt, TUM trajectories, Replica
`traj.txt` and `cam_params.json`, and our per-frame odometry / gravity files.

Every reader validates what it reads and raises `DatasetError` naming the file and line. Axis conversion
happens here, once: KITTI camera-0 poses become z-up world poses of camera 2.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .camera import (KITTI_FULL, KITTI_P1_TX, KITTI_P2_TX, KITTI_P3_TX, KITTI_TR_VELO_TO_CAM0, REPLICA_DEPTH_SCALE,
                     WORLD_FROM_KITTI)
from .errors import DatasetError
from .geometry import invert, is_rigid, make_pose, rigidity_error

MAX_TEXT_BYTES = 256 << 20  # a pose file larger than this is not a pose file


def read_text(path: Path) -> str:
    """A UTF-8 text file, or a DatasetError naming it (missing, a folder, binary, too large)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        if path.stat().st_size > MAX_TEXT_BYTES:
            raise DatasetError(f"{path}: {path.stat().st_size} bytes is too large for a text file")
        data = path.read_bytes()
    except OSError as e:
        raise DatasetError(f"{path}: unreadable ({e.strerror or e})") from None
    if b"\x00" in data:
        raise DatasetError(f"{path}: binary data where text was expected")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not UTF-8 text (byte {e.start})") from None


def read_rows(path: Path, ncols: tuple[int, ...], allow_empty: bool = False) -> list[tuple[int, np.ndarray]]:
    """Numeric rows of a text file as (1-based line number, values); comments (#) and blanks skipped."""
    path = Path(path)
    out = []
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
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
    if not out and not allow_empty:
        raise DatasetError(f"{path}: no rows")
    return out


def _fmt(values) -> str:
    return " ".join(f"{v:.9e}" for v in values)


def _rigid_rows(path: Path, ncols: int, atol: float) -> np.ndarray:
    """Rows of 12 (3x4) or 16 (4x4) numbers -> (N, 4, 4) rigid transforms, each checked."""
    poses = []
    for lineno, v in read_rows(path, (ncols,)):
        pose = v.reshape(4, 4) if ncols == 16 else np.vstack([v.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
        if not is_rigid(pose, atol):
            raise DatasetError(f"{path}:{lineno}: not a rigid transform (rotation error {rigidity_error(pose):.2e})")
        poses.append(pose)
    return np.stack(poses)


def _write_rows(path: Path, poses: np.ndarray, rows: int) -> None:
    Path(path).write_text("".join(_fmt(p[:rows].reshape(-1)) + "\n" for p in poses))


# ---------------------------------------------------------------- KITTI poses (3x4 row-major)
def read_kitti_poses(path: Path) -> np.ndarray:
    """KITTI poses file -> (N, 4, 4) camera-0 poses in the first camera frame (KITTI axes)."""
    return _rigid_rows(Path(path), 12, 1e-3)  # KITTI ground truth carries ~1e-6..1e-4 of rounding


def write_kitti_poses(path: Path, poses: np.ndarray) -> None:
    _write_rows(path, poses, 3)


# ---------------------------------------------------------------- TUM (t tx ty tz qx qy qz qw)
def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory -> (timestamps (N,), poses (N, 4, 4))."""
    path = Path(path)
    times, poses = [], []
    for lineno, v in read_rows(path, (8,)):
        q = v[4:8]
        n = np.linalg.norm(q)
        if abs(n - 1.0) > 1e-3:
            raise DatasetError(f"{path}:{lineno}: quaternion norm {n:.4f} is not 1")
        times.append(v[0])
        poses.append(make_pose(Rotation.from_quat(q / n).as_matrix(), v[1:4]))
    times = np.asarray(times)
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        bad = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise DatasetError(f"{path}: timestamps do not increase (row {bad + 1})")
    return times, np.stack(poses)


def write_tum(path: Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x y z w
    lines = [f"{t:.6f} " + _fmt(np.concatenate([p[:3, 3], qi])) + "\n" for t, p, qi in zip(timestamps, poses, q)]
    Path(path).write_text("".join(lines))


# ---------------------------------------------------------------- Replica traj.txt (4x4 row-major)
def read_replica_traj(path: Path) -> np.ndarray:
    return _rigid_rows(Path(path), 16, 1e-4)


def write_replica_traj(path: Path, poses: np.ndarray) -> None:
    _write_rows(path, poses, 4)


def read_extrinsic(path: Path) -> np.ndarray:
    """A rig's body-to-camera extrinsic `body_from_cam` (4, 4): a text file of 16 numbers (the row-major 4x4; 12: its
    top 3x4) or a EuRoC `sensor.yaml` (its `T_BS`, the sensor-to-body transform). Refused unless its rotation is a
    rotation (orthonormal to 1e-3, determinant +1) and its last row 0 0 0 1."""
    path = Path(path)
    text = read_text(path)
    if "T_BS" in text:  # EuRoC: T_BS: {cols: 4, rows: 4, data: [16 numbers]} (OpenCV-flavoured YAML)
        m = re.search(r"T_BS\s*:.*?data\s*:\s*\[([^\]]*)\]", text, flags=re.S)
        if m is None:
            raise DatasetError(f"{path}: T_BS has no `data: [...]` list")
        try:
            vals = np.array([float(x) for x in m.group(1).replace(",", " ").split()])
        except ValueError:
            raise DatasetError(f"{path}: T_BS data is not numbers") from None
    else:
        vals = np.concatenate([v for _, v in read_rows(path, tuple(range(1, 17)))])
    if len(vals) == 12:
        vals = np.concatenate([vals, [0.0, 0.0, 0.0, 1.0]])
    if len(vals) != 16 or not np.all(np.isfinite(vals)):
        raise DatasetError(f"{path}: expected a 4x4 body-to-camera matrix (16 finite numbers), got {len(vals)} numbers")
    t = vals.reshape(4, 4)
    r = t[:3, :3]
    if not np.allclose(t[3], [0, 0, 0, 1], atol=1e-9):
        raise DatasetError(f"{path}: the last row of the extrinsic is {t[3].tolist()}, not 0 0 0 1")
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > 1e-3 or np.linalg.det(r) <= 0:
        raise DatasetError(f"{path}: the extrinsic's rotation is not a rotation (|R R^T - I| = {err:.2e}, "
                           f"det {np.linalg.det(r):.3f})")
    u, _, vt = np.linalg.svd(r)  # the nearest rotation: the file's 1e-3 of rounding does not tilt the rig
    t[:3, :3] = u @ vt
    return t


def read_trajectory_any(path: Path, body_from_cam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A KITTI poses file (12 numbers a row, converted to the z-up world), a Replica traj.txt (16 a row) or a
    TUM trajectory (8 a row) -> (world_from_cam (N, 4, 4), times (N,) seconds from the first pose). Without
    `body_from_cam` the poses are the camera's (OpenCV axes: x right, y down, z forward); with it they are a rig
    body's (a MAV's IMU, a robot base), and the camera's are world_from_body @ body_from_cam."""
    if body_from_cam is not None:
        poses, times = read_trajectory_any(path)
        return poses @ body_from_cam, times
    path = Path(path)
    first = read_rows(path, (8, 12, 16))[0][1]
    if len(first) == 12:
        poses = WORLD_FROM_KITTI @ read_kitti_poses(path)
        return poses, np.arange(len(poses)) * 0.1
    if len(first) == 16:
        poses = read_replica_traj(path)
        return poses, np.arange(len(poses)) * 0.1
    times, poses = read_tum(path)
    return poses, times - times[0]


# ---------------------------------------------------------------- per-frame sensor files (ours)
def write_odometry(path: Path, prev_from_cur: np.ndarray) -> None:
    """One row of 12 numbers (3x4 row-major prev_from_cur) per frame; row 0 is the identity."""
    write_kitti_poses(path, prev_from_cur)


def read_odometry(path: Path, n: int) -> np.ndarray:
    poses = _rigid_rows(Path(path), 12, 1e-4)
    if len(poses) != n:
        raise DatasetError(f"{path}: {len(poses)} odometry rows for {n} frames")
    return poses


def write_gravity(path: Path, gravity_cam: np.ndarray) -> None:
    """One row of 3 numbers per frame: the measured unit "down" direction in the camera frame."""
    Path(path).write_text("".join(_fmt(g) + "\n" for g in gravity_cam))


def read_gravity(path: Path, n: int) -> np.ndarray:
    rows = read_rows(Path(path), (3,))
    g = np.array([v for _, v in rows])
    norms = np.linalg.norm(g, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
    if len(bad):
        raise DatasetError(f"{path}:{rows[bad[0]][0]}: gravity direction has norm {norms[bad[0]]:.4f}, not 1")
    if len(g) != n:
        raise DatasetError(f"{path}: {len(g)} gravity rows for {n} frames")
    return g


def read_times(path: Path, n: int, default_dt: float) -> np.ndarray:
    """times.txt (one number a row) or, when absent, n frames `default_dt` apart."""
    path = Path(path)
    if not path.is_file():
        return np.arange(n) * default_dt
    rows = read_rows(path, (1,))
    times = np.array([v[0] for _, v in rows])
    if len(times) != n:
        raise DatasetError(f"{path}: {len(times)} timestamps for {n} poses")
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        bad = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise DatasetError(f"{path}:{rows[bad][0]}: timestamp {times[bad]:g} does not follow {times[bad - 1]:g} "
                           "(timestamps must increase)")
    return times


def write_times(path: Path, times: np.ndarray) -> None:
    Path(path).write_text("".join(f"{t:.6e}\n" for t in times))


# ---------------------------------------------------------------- camera parameters
def write_cam_params(path: Path, width: int, height: int, K: np.ndarray, scale: float) -> None:
    """ConceptGraphs / NICE-SLAM style `cam_params.json`."""
    cam = {"w": width, "h": height, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
           "cx": float(K[0, 2]), "cy": float(K[1, 2]), "scale": scale}
    Path(path).write_text(json.dumps({"camera": cam}, indent=1, sort_keys=True) + "\n")


def check_intrinsics(path: Path, width: int, height: int, K: np.ndarray) -> None:
    """Finite, positive focal lengths; a principal point inside the image; a sane image size."""
    if not (0 < width <= 20000 and 0 < height <= 20000):
        raise DatasetError(f"{path}: image size {width}x{height} is impossible")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(f"{path}: focal lengths must be finite and positive (fx={K[0, 0]}, fy={K[1, 1]})")
    if not (-1 <= K[0, 2] <= width and -1 <= K[1, 2] <= height):
        raise DatasetError(f"{path}: principal point ({K[0, 2]}, {K[1, 2]}) outside the {width}x{height} image")


def read_cam_params(path: Path) -> tuple[int, int, np.ndarray, float]:
    """cam_params.json -> (width, height, K (3, 3), depth scale in PNG units per metre)."""
    path = Path(path)
    try:
        cam = json.loads(read_text(path))["camera"]
        K = np.array([[float(cam["fx"]), 0.0, float(cam["cx"])], [0.0, float(cam["fy"]), float(cam["cy"])],
                      [0.0, 0.0, 1.0]], dtype=np.float64)
        width, height, scale = int(cam["w"]), int(cam["h"]), float(cam.get("scale", REPLICA_DEPTH_SCALE))
    except (ValueError, KeyError, TypeError, RecursionError) as e:
        raise DatasetError(f"{path}: malformed camera parameters ({type(e).__name__}: {e})") from None
    check_intrinsics(path, width, height, K)
    if not (np.isfinite(scale) and scale > 0):
        raise DatasetError(f"{path}: depth scale must be finite and positive, got {scale}")
    return width, height, K, scale


def write_kitti_calib(path: Path, K: np.ndarray) -> None:
    """calib.txt with P0..P3 (P1..P3 carrying the stereo baselines) and KITTI 00's velodyne calibration Tr."""
    scale = K[0, 0] / KITTI_FULL[2]
    p0 = np.hstack([K, np.zeros((3, 1))])
    mats = [("P0", p0)]
    for name, tx in (("P1", KITTI_P1_TX), ("P2", KITTI_P2_TX), ("P3", KITTI_P3_TX)):
        p = p0.copy()
        p[0, 3] = tx * scale
        mats.append((name, p))
    mats.append(("Tr", KITTI_TR_VELO_TO_CAM0))
    Path(path).write_text("".join(f"{n}: " + " ".join(f"{v:.12e}" for v in m.reshape(-1)) + "\n" for n, m in mats))


def read_kitti_calib(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """calib.txt -> (K of camera 2 (3, 3), cam0_from_cam2 (4, 4))."""
    path = Path(path)
    mats = {}
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        if key.strip() in mats:
            raise DatasetError(f"{path}:{lineno}: {key.strip()} is given twice")
        try:
            mats[key.strip()] = np.array([float(x) for x in vals.split()])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: not numbers") from None
    if "P2" not in mats or len(mats["P2"]) != 12:
        raise DatasetError(f"{path}: no 3x4 P2 matrix")
    p2 = mats["P2"].reshape(3, 4)
    if not np.all(np.isfinite(p2)):
        raise DatasetError(f"{path}: P2 has a non-finite value")
    K = p2[:, :3].copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-6 or abs(np.linalg.det(K)) < 1e-9:
        raise DatasetError(f"{path}: P2's left 3x3 block is not a camera matrix (fx={K[0, 0]}, fy={K[1, 1]})")
    t = np.linalg.solve(K, p2[:, 3])  # cam2 = cam0 + t
    return K, invert(make_pose(np.eye(3), t))


def kitti_world_from_cam2(poses_cam0: np.ndarray, cam0_from_cam2: np.ndarray,
                          world_from_kitti0: np.ndarray = WORLD_FROM_KITTI) -> np.ndarray:
    """KITTI camera-0 poses (N, 4, 4) relative to the sequence's first camera (KITTI axes) -> z-up world
    poses of camera 2. `world_from_kitti0` places that first camera in the world (default: level, 1.65 m
    above the origin; a generated dataset stores its own in scene.json)."""
    return world_from_kitti0 @ poses_cam0 @ cam0_from_cam2


def kitti_relative_poses(world_from_cam2: np.ndarray, cam0_from_cam2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of kitti_world_from_cam2 for the writer: (world_from_kitti0 (4, 4), poses (N, 4, 4)) with row 0
    the identity, as in real KITTI poses files."""
    world_from_cam0 = world_from_cam2 @ invert(cam0_from_cam2)
    rel = invert(world_from_cam0[0]) @ world_from_cam0
    rel[0] = np.eye(4)  # exactly, as KITTI writes it (the product carries the poses' 1e-7 rounding)
    return world_from_cam0[0].copy(), rel
