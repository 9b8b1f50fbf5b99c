"""Procedural scenes: `replica` (furnished rooms, handheld camera) and `kitti` (a street along a drive).

Every function takes an explicit `numpy.random.Generator`; same seed, same scene, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from ssrloc.core.camera import KITTI_FULL, REPLICA_FULL, WORLD_FROM_KITTI, intrinsics
from ssrloc.core.errors import UsageError
from ssrloc.core.formats import read_kitti_poses, read_trajectory_any
from ssrloc.core.geometry import camera_pose, compose_yaw_tilt, split_yaw_tilt
from ssrloc.core.types import SceneKind

from .objects import INDOOR_CLASSES, STREET_CLASSES, SceneObject, make_object

DEFAULT_KITTI_POSES = Path(__file__).resolve().parent / "data" / "kitti_00_gt_poses.txt"


@dataclass
class Structure:
    """Non-object geometry (walls, floor, ground): rendered, instance id 0."""

    mesh: trimesh.Trimesh
    rgb: tuple[int, int, int]


@dataclass
class Traversal:
    """A camera path. world_from_cam : (N, 4, 4); timestamps_s : (N,)."""

    name: str
    world_from_cam: np.ndarray
    timestamps_s: np.ndarray


@dataclass
class Scene:
    kind: SceneKind
    seed: int
    layout: str
    objects: list[SceneObject]
    structure: list[Structure]
    traversals: list[Traversal]
    width: int
    height: int
    K: np.ndarray
    max_depth_m: float
    extra: dict = field(default_factory=dict)

    def object(self, obj_id: int) -> SceneObject:
        return self.objects[obj_id - 1]


@dataclass(frozen=True)
class SceneConfig:
    """Scene generation settings (defaults in code)."""

    full_resolution: bool = False
    replica_scale: float = 4.0
    kitti_scale: float = 2.0
    replica_map_frames: int = 120
    replica_query_frames: int = 90
    kitti_start: int = 0
    kitti_frames: int = 240
    kitti_stride: int = 2
    kitti_query_offset_m: float = 2.0


# ------------------------------------------------------------------ replica
ROOM_LAYOUTS = {
    # name: (width x, depth y, classes weighted towards the room type)
    "living_room": (7.0, 6.0, ["sofa", "sofa", "armchair", "armchair", "table", "table", "chair", "chair", "chair",
                               "floor lamp", "floor lamp", "potted plant", "potted plant", "potted plant", "bookshelf",
                               "bookshelf", "tv stand", "cabinet", "vase", "vase", "trash bin", "stool", "stool", "trash bin"]),
    "bedroom": (6.0, 5.5, ["bed", "bed", "cabinet", "cabinet", "cabinet", "chair", "chair", "floor lamp", "floor lamp",
                           "potted plant", "potted plant", "bookshelf", "desk", "monitor", "stool", "stool", "vase",
                           "trash bin", "armchair", "table", "potted plant", "chair", "trash bin", "vase"]),
    "office": (8.0, 6.0, ["desk", "desk", "desk", "chair", "chair", "chair", "chair", "monitor", "monitor", "monitor",
                          "bookshelf", "bookshelf", "cabinet", "cabinet", "potted plant", "potted plant", "trash bin",
                          "trash bin", "floor lamp", "table", "stool", "sofa", "potted plant", "stool"]),
}
ON_TOP = {"monitor": ("desk", "table", "tv stand", "cabinet"), "vase": ("table", "cabinet", "desk", "tv stand")}
AGAINST_WALL = {"bookshelf", "cabinet", "bed", "tv stand", "desk", "sofa"}


def _room_structure(wx: float, wy: float, rng: np.random.Generator) -> list[Structure]:
    h = 2.7
    floor = trimesh.creation.box(extents=(wx, wy, 0.02)); floor.apply_translation((0, 0, -0.01))
    ceil = trimesh.creation.box(extents=(wx, wy, 0.02)); ceil.apply_translation((0, 0, h + 0.01))
    walls = []
    for sx, sy, ex, ey in ((1, 0, 0.02, wy), (-1, 0, 0.02, wy), (0, 1, wx, 0.02), (0, -1, wx, 0.02)):
        w = trimesh.creation.box(extents=(ex, ey, h)); w.apply_translation((sx * wx / 2, sy * wy / 2, h / 2)); walls.append(w)
    floor_rgb = tuple(int(v) for v in rng.integers(90, 160, 3))
    wall_rgb = tuple(int(v) for v in rng.integers(170, 230, 3))
    return [Structure(floor, floor_rgb), Structure(ceil, (235, 235, 235)), Structure(trimesh.util.concatenate(walls), wall_rgb)]


def _place_indoor(wx, wy, classes, rng) -> list[SceneObject]:
    objects: list[SceneObject] = []
    footprints: list[tuple[float, float, float]] = []  # x, y, radius
    supports: list[SceneObject] = []
    order = [c for c in classes if c not in ON_TOP] + [c for c in classes if c in ON_TOP]
    for cls in order:
        obj_id = len(objects) + 1
        if cls in ON_TOP:
            free = [s for s in supports if s.cls in ON_TOP[cls] and not s.shape.get("_occupied")]
            if free:
                base = free[int(rng.integers(len(free)))]
                base.shape["_occupied"] = True
                top = float(base.mesh.bounds[1, 2])
                obj = make_object(obj_id, cls, rng, np.array([base.position[0], base.position[1], top]), base.yaw, INDOOR_CLASSES)
                objects.append(obj)
                continue
        for _ in range(400):
            probe = INDOOR_CLASSES[cls][0](np.random.default_rng(int(rng.integers(1 << 31))))[0]
            radius = 0.5 * float(np.hypot(probe[0], probe[1]))
            if cls in AGAINST_WALL:
                side = int(rng.integers(4))
                along = rng.uniform(-0.5, 0.5)
                margin = probe[1] / 2 + 0.05
                if side < 2:
                    x, y = (wx / 2 - margin) * (1 if side == 0 else -1), along * (wy - 2 * radius)
                    yaw = np.pi / 2 if side == 0 else -np.pi / 2
                else:
                    x, y = along * (wx - 2 * radius), (wy / 2 - margin) * (1 if side == 2 else -1)
                    yaw = np.pi if side == 2 else 0.0
                yaw += np.pi  # face into the room
            else:
                x = rng.uniform(-wx / 2 + radius + 0.1, wx / 2 - radius - 0.1)
                y = rng.uniform(-wy / 2 + radius + 0.1, wy / 2 - radius - 0.1)
                yaw = rng.uniform(-np.pi, np.pi)
            # keep the centre of the room free for the camera
            if np.hypot(x / (wx / 2), y / (wy / 2)) < 0.35:
                continue
            if all(np.hypot(x - fx, y - fy) > radius + fr + 0.15 for fx, fy, fr in footprints):
                break
        else:
            continue
        obj = make_object(obj_id, cls, rng, np.array([x, y, 0.0]), float(yaw), INDOOR_CLASSES)
        objects.append(obj)
        footprints.append((x, y, radius))
        if cls in sum(ON_TOP.values(), ()):
            supports.append(obj)
    for o in objects:
        o.shape.pop("_occupied", None)
    return objects


def _smooth_noise(n: int, rng: np.random.Generator, scale: float, width: int = 9) -> np.ndarray:
    """Low-frequency noise (n,): white noise convolved with a Hann window, unit-ish amplitude * scale."""
    raw = rng.standard_normal(n + 2 * width)
    win = np.hanning(2 * width + 1)
    win /= np.sqrt((win**2).sum())
    return scale * np.convolve(raw, win, mode="same")[width:width + n]


def handheld_loop(wx, wy, n, rng, radius_frac, direction, height=1.5) -> np.ndarray:
    """A handheld-like loop around the room centre looking outwards at the furniture: (n, 4, 4)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) * direction + rng.uniform(-np.pi, np.pi)
    rx, ry = radius_frac * wx / 2, radius_frac * wy / 2
    x = rx * np.cos(t) + _smooth_noise(n, rng, 0.05)
    y = ry * np.sin(t) + _smooth_noise(n, rng, 0.05)
    z = height + _smooth_noise(n, rng, 0.04)
    yaw = np.arctan2(y, x) + direction * 0.5 + _smooth_noise(n, rng, 0.12)  # outwards, slightly ahead
    pitch = np.deg2rad(18.0) + _smooth_noise(n, rng, 0.05)  # positive pitch about y tilts the view down
    roll = _smooth_noise(n, rng, 0.03)
    return np.stack([camera_pose(x[i], y[i], z[i], yaw[i], pitch[i], roll[i]) for i in range(n)])


def make_replica(seed: int, cfg: SceneConfig, path_world_from_cam: np.ndarray | None = None,
                 path_times: np.ndarray | None = None) -> Scene:
    rng = np.random.default_rng(seed)
    layout = list(ROOM_LAYOUTS)[int(rng.integers(len(ROOM_LAYOUTS)))]
    wx, wy, classes = ROOM_LAYOUTS[layout]
    wx, wy = wx * rng.uniform(0.95, 1.1), wy * rng.uniform(0.95, 1.1)
    structure = _room_structure(wx, wy, rng)
    objects = _place_indoor(wx, wy, list(classes), rng)
    w, h, K = intrinsics(REPLICA_FULL, 1.0 if cfg.full_resolution else cfg.replica_scale)
    if path_world_from_cam is None:
        map_path = handheld_loop(wx, wy, cfg.replica_map_frames, rng, 0.22, +1)
        query_path = handheld_loop(wx, wy, cfg.replica_query_frames, rng, 0.3, -1, height=1.35)
        map_t = np.arange(len(map_path)) / 10.0
    else:
        map_path, map_t = path_world_from_cam, path_times
        query_path = _reverse_offset_path(map_path, rng, 0.25)
    query_t = np.arange(len(query_path)) / 10.0
    return Scene(SceneKind.REPLICA, seed, layout, objects, structure,
                 [Traversal("map", map_path, map_t), Traversal("query", query_path, query_t)], w, h, K, 8.0,
                 {"room_size": [round(wx, 4), round(wy, 4)]})


def _reverse_offset_path(path: np.ndarray, rng: np.random.Generator, offset_m: float) -> np.ndarray:
    """A different traversal through the same place: the path driven backwards with a lateral offset."""
    pos, yaw, tilt = split_yaw_tilt(path[::-1])
    yaw = yaw + np.pi
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], 1)
    pos = pos + offset_m * left + np.stack([_smooth_noise(len(pos), rng, 0.03) for _ in range(3)], 1)
    return compose_yaw_tilt(pos, yaw, tilt)


# ------------------------------------------------------------------ kitti


def _street_structure(path_xy: np.ndarray) -> list[Structure]:
    lo, hi = path_xy.min(0) - 40, path_xy.max(0) + 40
    ground = trimesh.creation.box(extents=(hi[0] - lo[0], hi[1] - lo[1], 0.02))
    ground.apply_translation(((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, -0.01))
    return [Structure(ground, (95, 95, 100))]


def _place_street(path: np.ndarray, rng: np.random.Generator) -> list[SceneObject]:
    pos = path[:, :3, 3]
    seg = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    objects: list[SceneObject] = []
    placed: list[tuple[float, float, float]] = []
    along = 4.0
    while along < s[-1] - 2:
        i = int(np.searchsorted(s, along))
        i = min(max(i, 1), len(pos) - 1)
        tangent = pos[i, :2] - pos[i - 1, :2]
        tangent /= max(np.linalg.norm(tangent), 1e-9)
        normal = np.array([-tangent[1], tangent[0]])
        heading = float(np.arctan2(tangent[1], tangent[0]))
        for side in (-1, 1):
            if rng.random() < 0.25:
                continue
            cls = str(rng.choice(["car", "car", "pole", "traffic sign", "tree", "tree", "trash bin", "building", "bench"]))
            lateral = {"car": 3.6, "pole": 5.5, "traffic sign": 5.0, "tree": 7.0, "trash bin": 5.8,
                       "building": 15.0, "bench": 6.2}[cls] + rng.uniform(-0.3, 0.5)
            xy = pos[i, :2] + side * lateral * normal + tangent * rng.uniform(-1.5, 1.5)
            # never on any part of the road
            if np.min(np.linalg.norm(pos[:, :2] - xy, axis=1)) < lateral - 0.8:
                continue
            radius = 9.0 if cls == "building" else (2.5 if cls in ("car", "tree") else 1.0)
            if any(np.hypot(xy[0] - px, xy[1] - py) < radius + pr for px, py, pr in placed):
                continue
            yaw = heading + (0.0 if cls == "car" else (side * np.pi / 2 if cls in ("building", "bench") else rng.uniform(-np.pi, np.pi)))
            objects.append(make_object(len(objects) + 1, cls, rng, np.array([xy[0], xy[1], 0.0]), float(yaw), STREET_CLASSES))
            placed.append((float(xy[0]), float(xy[1]), radius))
        along += rng.uniform(6.0, 10.0)
    return objects


def make_kitti(seed: int, cfg: SceneConfig, path_world_from_cam: np.ndarray | None = None,
               path_times: np.ndarray | None = None) -> Scene:
    rng = np.random.default_rng(seed)
    if path_world_from_cam is None:
        kitti = read_kitti_poses(DEFAULT_KITTI_POSES)
        sl = slice(cfg.kitti_start, cfg.kitti_start + cfg.kitti_frames, cfg.kitti_stride)
        path_world_from_cam = WORLD_FROM_KITTI @ kitti[sl]
        path_times = np.arange(len(path_world_from_cam)) * 0.1 * cfg.kitti_stride
    n = len(path_world_from_cam)
    if n < 4:
        raise UsageError(f"--path: a kitti scene needs at least 4 poses, got {n}")
    w, h, K = intrinsics(KITTI_FULL, 1.0 if cfg.full_resolution else cfg.kitti_scale)
    objects = _place_street(path_world_from_cam, rng)
    structure = _street_structure(path_world_from_cam[:, :2, 3])
    # query: the same road driven again in the other lane, in the same direction, at another pace
    pos, yaw, tilt = split_yaw_tilt(path_world_from_cam)
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], 1)
    resample = np.linspace(0, n - 1, int(n * 0.9))
    idx0 = np.floor(resample).astype(int); frac = resample - idx0; idx1 = np.minimum(idx0 + 1, n - 1)
    qpos = pos[idx0] * (1 - frac)[:, None] + pos[idx1] * frac[:, None] + cfg.kitti_query_offset_m * left[idx0]
    dyaw = np.angle(np.exp(1j * (yaw[idx1] - yaw[idx0])))
    qyaw = yaw[idx0] + frac * dyaw + _smooth_noise(len(resample), rng, 0.01)
    query = compose_yaw_tilt(qpos, qyaw, tilt[idx0])
    return Scene(SceneKind.KITTI, seed, "street", objects, structure,
                 [Traversal("map", path_world_from_cam, np.asarray(path_times, dtype=np.float64)),
                  Traversal("query", query, np.arange(len(query)) * 0.1 * cfg.kitti_stride / 0.9)],
                 w, h, K, 40.0)


def make_scene(kind: SceneKind | str, seed: int, cfg: SceneConfig = SceneConfig(), path: Path | None = None) -> Scene:
    """Build a scene of `kind`; `path` (KITTI poses, Replica traj.txt or TUM file) replaces the camera path."""
    kind = SceneKind.parse(kind)
    world_from_cam = times = None
    if path is not None:
        world_from_cam, times = read_trajectory_any(Path(path))
    return (make_kitti if kind is SceneKind.KITTI else make_replica)(seed, cfg, world_from_cam, times)
