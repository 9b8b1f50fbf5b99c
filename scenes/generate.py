"""Procedural scenes: `replica` (one furnished room), `apartment` (connected rooms) and `kitti` (a street
along any window of the real KITTI 00 drive, up to all 4541 poses).

Every function takes an explicit `numpy.random.Generator`; same seed, same scene, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ssrloc.core.camera import KITTI_FULL, REPLICA_FULL, WORLD_FROM_KITTI, intrinsics
from ssrloc.core.errors import UsageError
from ssrloc.core.formats import read_kitti_poses, read_trajectory_any
from ssrloc.core.geometry import compose_yaw_tilt, make_pose, split_yaw_tilt
from ssrloc.core.sensing import Sensing, default_sensing
from ssrloc.core.truth import CAPTION_DETAILS, MOTIONS
from ssrloc.core.types import SceneKind

from . import indoor, street
from .objects import SceneObject

if TYPE_CHECKING:
    import trimesh

DEFAULT_KITTI_POSES = Path(__file__).resolve().parent / "data" / "kitti_00_gt_poses.txt"
TUM_FR2_DESK = Path(__file__).resolve().parent / "data" / "tum_fr2_desk_orb.txt"  # a real handheld path (data/README.md)
KITTI_FRAME_DT_S = 0.1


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

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.world_from_cam[:, :3, 3], axis=0), axis=1).sum())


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
    sensing: Sensing = field(default_factory=Sensing)
    extra: dict = field(default_factory=dict)

    def object(self, obj_id: int) -> SceneObject:
        return self.objects[obj_id - 1]


@dataclass(frozen=True)
class SceneConfig:
    """Scene generation settings (defaults in code). `None` means the kind's default."""

    full_resolution: bool = False
    replica_scale: float = 4.0  # indoor images: Replica's 1200x680 / 4
    kitti_scale: float = 2.0  # outdoor images: KITTI's 1241x376 / 2
    objects: int | None = None  # replica: 90, apartment: 150, building: 300 (kitti: set by the street length)
    rooms: int | None = None  # apartment: 3; building: 6
    variants: int = 2  # building: objects that make each room differ from the others (a recoloured one, an added one)
    layout: str = "corridor"  # building: rooms off one corridor (`corridor`), or in a row, each opening into the next (`row`)
    twin: str = "mirror"  # apartment: room 2 is room 1 mirrored about their wall, or rotated by 180 degrees (`rotate`)
    frames: int | None = None  # frames of the map traversal (indoor: spacing adapts; kitti: window poses / stride)
    length_m: float | None = None  # kitti window length (default 500 m); float("inf"): the whole path
    kitti_start: int = 0  # first pose of the window
    kitti_stride: int = 2  # every 2nd KITTI frame (0.2 s apart)
    kitti_lane_offset_m: float = 3.0  # the query drives the other lane
    frame_spacing_m: float = indoor.FRAME_SPACING_M
    ideal: tuple[str, ...] = ()  # sensor parts switched off: odometry, gravity, depth, detector, all
    motion: str = "walk"  # indoor camera motion: walk (10 Hz, 1 m/s) | handheld (indoor.HandheldMotion, 30 Hz)
    sensor_strength: float = 1.0  # the sim feature sensor's instance-signal strength (1: efficientnet-lite0)
    caption_detail: str = "attributes"  # what the sim captioner says: class | colour | attributes | relations


HANDHELD_SALT = 104_729  # the handheld paths draw from their own stream: the same seed furnishes the same room


DEFAULT_OBJECTS = {SceneKind.REPLICA: 90, SceneKind.APARTMENT: 150, SceneKind.BUILDING: 300}
DEFAULT_ROOMS = {SceneKind.APARTMENT: 3, SceneKind.BUILDING: 6}
BUILDING_TYPES = ("office", "classroom", "bedroom")  # rooms a floor repeats: offices, classrooms, hotel rooms
BUILDING_LAYOUTS = ("corridor", "row")
CORRIDOR_WIDTH_M = 2.4
BUILDING_SPACING_M = 0.25  # a building's walk: a frame every 25 cm (2.5 m/s at 10 Hz: six rooms of 50 objects in ~780 frames)
DEFAULT_KITTI_LENGTH_M = 500.0


def _structure(meshes) -> list[Structure]:
    return [Structure(m, rgb) for m, rgb in meshes]


# ------------------------------------------------------------------ indoor
def _indoor_cameras(walk: np.ndarray, rng, cfg: SceneConfig, height: float, frames: int | None) -> np.ndarray:
    spacing = cfg.frame_spacing_m
    if frames is not None:
        length = float(np.linalg.norm(np.diff(walk, axis=0), axis=1).sum())
        spacing = length / max(frames, 2)
    poses = indoor.camera_path(walk, rng, height, np.deg2rad(55.0), spacing)
    return poses[:frames] if frames is not None else poses


def make_indoor(kind: SceneKind, seed: int, cfg: SceneConfig, path_world_from_cam: np.ndarray | None = None,
                path_times: np.ndarray | None = None) -> Scene:
    rng = np.random.default_rng(seed)
    n_obj = cfg.objects if cfg.objects is not None else DEFAULT_OBJECTS[kind]
    if n_obj < 1 or n_obj > 5000:
        raise UsageError(f"must be in 1..5000, got {n_obj}", param="objects")
    types = list(indoor.ROOM_TYPES)
    mirror: list[tuple[int, int]] = []
    copies: tuple[int, list[int]] | None = None  # building: (template room, the rooms that repeat it)
    hall: list[indoor.Room] = []  # building, corridor layout: the corridor the rooms open onto
    start_room: int | None = None  # ... and the room its query traversal starts in
    if cfg.layout not in BUILDING_LAYOUTS:
        raise UsageError(f"unknown layout {cfg.layout!r}; choose one of {', '.join(BUILDING_LAYOUTS)}", param="layout")
    if cfg.layout != "corridor" and kind is not SceneKind.BUILDING:
        raise UsageError(f"a layout arranges a building's rooms; a {kind.value} scene has none", param="layout")
    if kind is SceneKind.BUILDING and cfg.frames is None and path_world_from_cam is None:
        cfg = replace(cfg, frame_spacing_m=max(cfg.frame_spacing_m, BUILDING_SPACING_M))
    if cfg.motion not in MOTIONS:
        raise UsageError(f"unknown motion {cfg.motion!r}; choose one of {', '.join(MOTIONS)}", param="motion")
    if cfg.twin not in indoor.TWINS:
        raise UsageError(f"unknown twin {cfg.twin!r}; choose one of {', '.join(indoor.TWINS)}", param="twin")
    if path_world_from_cam is not None and cfg.motion != "walk":
        raise UsageError("a path file is its own motion; give `motion` only for generated paths", param="motion")
    motion = "path" if path_world_from_cam is not None else cfg.motion
    if path_world_from_cam is not None:
        path_world_from_cam = level_path(path_world_from_cam)
        xy = path_world_from_cam[:, :2, 3]
        # the room holds the path and what the camera looks at: each camera's view LOOK_M ahead on the floor plane
        fwd = path_world_from_cam[:, :2, 2]
        fwd = fwd / np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-9)
        seen = np.concatenate([xy, xy + LOOK_M * fwd])
        lo, hi = seen.min(0) - indoor.RING_INSET_M, seen.max(0) + indoor.RING_INSET_M
        rooms = [indoor.Room((lo + hi) / 2, np.maximum(hi - lo, 3.0), types[int(rng.integers(len(types)))])]
        map_path, map_t = path_world_from_cam, np.asarray(path_times, float)
        query_path = reverse_offset_path(map_path, rng, 0.25)
        query_t = map_t[-1] - map_t[::-1]  # the same pace, backwards
        walks = [xy, query_path[:, :2, 3]]
    else:
        if kind is SceneKind.BUILDING:
            rooms, doors, copies, hall = building_rooms(n_obj, cfg.rooms or DEFAULT_ROOMS[kind], rng, cfg.layout)
        elif kind is SceneKind.APARTMENT:
            k = max(2, int(cfg.rooms or DEFAULT_ROOMS[kind]))
            if k > 8:
                raise UsageError(f"an apartment has 2..8 rooms, got {k}", param="rooms")
            per = indoor.room_size_for(n_obj // k, rng)
            kinds = [types[int(rng.integers(len(types)))] for _ in range(k)]
            kinds[1] = kinds[0]
            mirror = [(0, 1)]  # two mirror-image rooms: the layout repeats itself
            sizes = [per] * 2 + [indoor.room_size_for(n_obj // k, rng) for _ in range(k - 2)]
            depth = max(s[1] for s in sizes)
            sizes = [np.array([s[0], depth]) for s in sizes]
            x = -sum(s[0] for s in sizes) / 2
            rooms = []
            for s, t in zip(sizes, kinds):
                rooms.append(indoor.Room(np.array([x + s[0] / 2, 0.0]), s, t))
                x += s[0]
            doors = []
            for a, b in zip(rooms, rooms[1:]):
                y = float(rng.uniform(-depth / 2 + 1.3, depth / 2 - 1.3)) if not doors else float(rng.uniform(-1.0, 1.0))
                doors.append(np.array([a.hi[0], y]))
                a.doors.append(("+x", y - a.centre[1]))
                b.doors.append(("-x", y - b.centre[1]))
        else:
            rooms = [indoor.Room(np.zeros(2), indoor.room_size_for(n_obj, rng), types[int(rng.integers(len(types)))])]
            doors = []
        if hall:  # the map walks the rooms off the corridor in order; the query starts inside a room drawn here
            start_room = int(rng.integers(len(rooms)))
            order = list(range(start_room, len(rooms))) + list(range(start_room - 1, -1, -1))
            map_walk = indoor.corridor_walkway(rooms, hall[0], list(range(len(rooms))), rng, +1, indoor.RING_INSET_M, False)
            query_walk = indoor.corridor_walkway(rooms, hall[0], order, rng, -1, indoor.RING_INSET_M - 0.3, True)
        else:
            map_walk = indoor.walkway(rooms, doors, rng, +1, indoor.RING_INSET_M)
            query_walk = indoor.walkway(rooms[::-1], doors[::-1], rng, -1, indoor.RING_INSET_M - 0.3)
        walks = [map_walk, query_walk]
        map_path = _indoor_cameras(map_walk, rng, cfg, 1.5, cfg.frames)
        map_t = np.arange(len(map_path)) / 10.0
        query_path = _indoor_cameras(query_walk, rng, cfg, 1.35, None if cfg.frames is None else int(cfg.frames * 0.8))
        query_t = np.arange(len(query_path)) / 10.0
        if motion == "handheld":  # the walking paths above are drawn all the same: the room is the walking scene's
            hrng = np.random.default_rng([seed, HANDHELD_SALT])
            hm = indoor.HandheldMotion()
            map_path, map_t, covered = indoor.handheld_path(map_walk, hrng, 1.5, hm, cfg.frames)
            query_path, query_t, _ = indoor.handheld_path(indoor.offset_walk(covered[::-1], 0.3), hrng, 1.35, hm)
    objects = indoor.furnish(rooms, walks, n_obj, rng, mirror, cfg.twin, copies, cfg.variants, hall[0] if hall else None)
    structure = _structure(indoor.room_structure(rooms + hall, rng))
    w, h, K = intrinsics(REPLICA_FULL, 1.0 if cfg.full_resolution else cfg.replica_scale)
    return Scene(kind, seed, "+".join(r.kind for r in rooms), objects, structure,
                 [Traversal("map", map_path, np.asarray(map_t, float)), Traversal("query", query_path, query_t)],
                 w, h, K, 8.0, default_sensing(kind, motion).without(cfg.ideal),
                 {"rooms": [{"type": r.kind, "centre": np.round(r.centre, 4).tolist(), "size": np.round(r.size, 4).tolist()}
                            for r in rooms], "motion": motion, **({"twin": cfg.twin} if mirror else {}),
                  **({"copies_of_room": copies[0], "variants": cfg.variants, "layout": cfg.layout} if copies else {}),
                  **({"corridor": {"centre": np.round(hall[0].centre, 4).tolist(), "size": np.round(hall[0].size, 4).tolist()},
                      "query_starts_in_room": start_room} if hall else {})})


def building_rooms(objects: int, k: int, rng: np.random.Generator, layout: str = "corridor",
                   ) -> tuple[list, list, tuple[int, list[int]], list]:
    """A floor of k rooms of one type and size in a row along x, so that every room is a translated copy of the one
    template (a middle room). `row`: each door between neighbours at the same place of their shared wall (the
    template has both doors, so its furniture clears every room's doorways). `corridor`: every room's one door at
    the same place of its -y wall, onto a corridor (`CORRIDOR_WIDTH_M`) that runs along the row.
    -> (rooms, doors between neighbours, (template, copies), [the corridor] or [])."""
    if not 2 <= k <= 16:
        raise UsageError(f"a building has 2..16 rooms, got {k}", param="rooms")
    size = indoor.room_size_for(max(objects // k, 8), rng)
    kind = BUILDING_TYPES[int(rng.integers(len(BUILDING_TYPES)))]
    x0 = -k * size[0] / 2
    template = 1 if k >= 3 else 0
    if layout == "corridor":
        door_x = float(rng.uniform(-size[0] / 2 + 1.0, size[0] / 2 - 1.0))
        rooms = [indoor.Room(np.array([x0 + (i + 0.5) * size[0], size[1] / 2]), size.copy(), kind, [("-y", door_x)])
                 for i in range(k)]
        hall = indoor.Room(np.array([0.0, -CORRIDOR_WIDTH_M / 2]), np.array([k * size[0], CORRIDOR_WIDTH_M]), "corridor",
                           [("+y", float(r.centre[0] + door_x)) for r in rooms])
        return rooms, [], (template, [i for i in range(k) if i != template]), [hall]
    door_y = float(rng.uniform(-size[1] / 2 + 1.3, size[1] / 2 - 1.3))
    rooms = [indoor.Room(np.array([x0 + (i + 0.5) * size[0], 0.0]), size.copy(), kind) for i in range(k)]
    doors = []
    for a, b in zip(rooms, rooms[1:]):
        doors.append(np.array([a.hi[0], door_y]))
        a.doors.append(("+x", door_y))
        b.doors.append(("-x", door_y))
    return rooms, doors, (template, [i for i in range(k) if i != template]), []


LOOK_M = 1.5  # a path's room reaches this far past where its cameras look (the walls they see hold objects)


def level_path(world_from_cam: np.ndarray) -> np.ndarray:
    """Put a handheld trajectory in a z-up world with the floor at z = 0: rotate so that the cameras' mean
    "up" (-y of the OpenCV camera) is +z, and shift so the median camera height is 1.4 m. (A TUM
    trajectory's motion-capture frame need not be z-up.)"""
    up = -np.mean(world_from_cam[:, :3, 1], axis=0)
    up /= max(np.linalg.norm(up), 1e-9)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(up, z), float(up @ z)
    if np.linalg.norm(v) < 1e-9:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        rot = np.eye(3) + vx + vx @ vx / (1 + c)
    out = make_pose(rot, np.zeros(3)) @ world_from_cam
    out[:, 2, 3] += 1.4 - np.median(out[:, 2, 3])
    out[:, :2, 3] -= out[:, :2, 3].mean(0)
    return out


def reverse_offset_path(path: np.ndarray, rng: np.random.Generator, offset_m: float) -> np.ndarray:
    """A different traversal through the same place: the path driven backwards with a lateral offset."""
    pos, yaw, tilt = split_yaw_tilt(path[::-1])
    yaw = yaw + np.pi
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], 1)
    pos = pos + offset_m * left + np.stack([indoor._smooth(len(pos), rng, 0.03) for _ in range(3)], 1)
    return compose_yaw_tilt(pos, yaw, tilt)


# ------------------------------------------------------------------ kitti
def kitti_window(poses: np.ndarray, cfg: SceneConfig) -> np.ndarray:
    """The window of KITTI poses (KITTI axes) the street is built along: from `kitti_start`, `length_m`
    of driving (default 500 m; inf: to the end) or `frames` frames at `kitti_stride`."""
    if not 0 <= cfg.kitti_start < len(poses) - 4:
        raise UsageError(f"must be in 0..{len(poses) - 5}, got {cfg.kitti_start}", param="start")
    rest = poses[cfg.kitti_start:]
    if cfg.frames is not None:
        n = cfg.frames * cfg.kitti_stride
    else:
        length = DEFAULT_KITTI_LENGTH_M if cfg.length_m is None else cfg.length_m
        if not length > 0:
            raise UsageError(f"must be positive or 'all', got {length}", param="length_m")
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rest[:, :3, 3], axis=0), axis=1))])
        n = int(np.searchsorted(s, length)) + 1
    return rest[:n:cfg.kitti_stride]


def make_kitti(seed: int, cfg: SceneConfig, path_world_from_cam: np.ndarray | None = None,
               path_times: np.ndarray | None = None) -> Scene:
    if cfg.motion != "walk":
        raise UsageError(f"a street is driven; {cfg.motion!r} is an indoor camera motion", param="motion")
    rng = np.random.default_rng(seed)
    if path_world_from_cam is None:
        window = kitti_window(read_kitti_poses(DEFAULT_KITTI_POSES), cfg)
        path_world_from_cam = WORLD_FROM_KITTI @ window
        path_times = np.arange(len(path_world_from_cam)) * KITTI_FRAME_DT_S * cfg.kitti_stride
    n = len(path_world_from_cam)
    if n < 4:
        raise UsageError(f"a kitti scene needs at least 4 poses, got {n}", param="path")
    w, h, K = intrinsics(KITTI_FULL, 1.0 if cfg.full_resolution else cfg.kitti_scale)
    path_xy = path_world_from_cam[:, :2, 3]
    objects = street.place_street(path_xy, rng, cfg.kitti_lane_offset_m)
    structure = _structure(street.street_structure(path_xy))
    # query: the same road driven again in the other lane, in the same direction, at another pace
    pos, yaw, tilt = split_yaw_tilt(path_world_from_cam)
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], 1)
    resample = np.linspace(0, n - 1, int(n * 0.9))
    idx0 = np.floor(resample).astype(int)
    frac = resample - idx0
    idx1 = np.minimum(idx0 + 1, n - 1)
    qpos = pos[idx0] * (1 - frac)[:, None] + pos[idx1] * frac[:, None] + cfg.kitti_lane_offset_m * left[idx0]
    dyaw = np.angle(np.exp(1j * (yaw[idx1] - yaw[idx0])))
    qyaw = yaw[idx0] + frac * dyaw + indoor._smooth(len(resample), rng, 0.01)
    query = compose_yaw_tilt(qpos, qyaw, tilt[idx0])
    dt = float(np.median(np.diff(path_times))) if len(path_times) > 1 else KITTI_FRAME_DT_S
    return Scene(SceneKind.KITTI, seed, "street", objects, structure,
                 [Traversal("map", path_world_from_cam, np.asarray(path_times, dtype=np.float64)),
                  Traversal("query", query, np.arange(len(query)) * dt / 0.9)],
                 w, h, K, 40.0, default_sensing(SceneKind.KITTI).without(cfg.ideal), {"motion": "drive"})


def make_scene(kind: SceneKind | str, seed: int, cfg: SceneConfig = SceneConfig(), path: Path | None = None,
               body_from_cam: np.ndarray | None = None) -> Scene:
    """Build a scene of `kind`; `path` (KITTI poses, Replica traj.txt or TUM file) replaces the camera path: the
    camera's poses, or a rig body's with `body_from_cam` (formats.read_extrinsic)."""
    kind = SceneKind.parse(kind)
    if not (isinstance(cfg.sensor_strength, (int, float)) and 0 <= cfg.sensor_strength <= 100):
        raise UsageError(f"must be a number in [0, 100], got {cfg.sensor_strength!r}", param="sensor_strength")
    if cfg.caption_detail not in CAPTION_DETAILS:
        raise UsageError(f"choose one of {', '.join(CAPTION_DETAILS)}, got {cfg.caption_detail!r}", param="caption_detail")
    world_from_cam = times = None
    if path is not None:
        world_from_cam, times = read_trajectory_any(Path(path), body_from_cam)
    scene = make_kitti(seed, cfg, world_from_cam, times) if kind is SceneKind.KITTI else \
        make_indoor(kind, seed, cfg, world_from_cam, times)
    scene.extra.update(sensor_strength=float(cfg.sensor_strength), caption_detail=cfg.caption_detail)
    if path is not None:
        scene.extra["path_frame"] = "camera (x right, y down, z forward)" if body_from_cam is None else \
            "body; camera = body @ body_from_camera " + str(np.round(body_from_cam, 6).tolist())
    return scene
