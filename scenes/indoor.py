"""Indoor scenes: a furnished room (`replica`) or an apartment of connected rooms (`apartment`).

A scene is built around a walkway: the camera's path, a loop through each room (and the doorways between
rooms). Furniture comes in sets (a workstation: desk, chair, monitor, bin; a dining set; a lounge; a bed
with a night cabinet; shelves against a wall ...) placed on a grid inside the loop and along the walls,
plus free-standing fillers (plants, lamps, bins, stools), never on the walkway. A set type repeated in a
room reuses its looks, so rooms hold rows of identical desks and chairs: groups of look-alikes that share
class, colour, material and shape and differ only by a small instance part. In an apartment, two rooms
may be mirror copies of each other: the same looks, the layout reflected. A reflection is not a rigid motion,
so the layout alone still tells the two rooms apart (geometry-only global success 0.77 on apartments 3-12,
against 0.43 in single rooms, whose rows of look-alikes are what stays ambiguous); their objects' descriptors
pair up across the rooms, so a descriptor cannot tell a chair from its mirror twin.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from ssrloc.core.geometry import camera_pose

from .objects import INDOOR_CLASSES, Look, SceneObject, draw_look, make_object, textured

if TYPE_CHECKING:
    import trimesh

WALL_HEIGHT_M = 2.7
CORRIDOR_FILLERS = ("potted plant", "trash bin", "stool")  # what a building's corridor holds, one every few metres
CORRIDOR_FILLER_EVERY_M = 3.0
WALKWAY_HALF_M = 0.6  # nothing is placed within this distance of the camera path
RING_INSET_M = 1.75  # the camera's loop runs this far from the walls
FRAME_SPACING_M = 0.1  # handheld camera: 1 m/s at 10 Hz


@dataclass(frozen=True)
class Item:
    """One object of a furniture set: class, offset (x, y) in the set frame, yaw offset, on top of item k."""

    cls: str
    dx: float = 0.0
    dy: float = 0.0
    dyaw: float = 0.0
    on: int | None = None


@dataclass(frozen=True)
class FurnitureSet:
    name: str
    size: tuple[float, float]  # footprint (x, y) in the set frame; the set's front faces -y
    items: tuple[Item, ...]
    wall: bool = False  # placed with its back (+y) against a wall


PI = np.pi
SETS = {
    "workstation": FurnitureSet("workstation", (1.6, 1.5), (Item("desk"), Item("chair", 0.0, -0.6, PI), Item("monitor", on=0),
                                                           Item("trash bin", 0.6, -0.45))),
    "dining": FurnitureSet("dining", (2.4, 2.3), (Item("table"), Item("chair", -0.4, -0.8, PI), Item("chair", 0.4, -0.8, PI),
                                                 Item("chair", -0.4, 0.8), Item("chair", 0.4, 0.8), Item("vase", on=0))),
    "lounge": FurnitureSet("lounge", (3.4, 2.6), (Item("sofa", 0.0, 0.75), Item("armchair", -1.25, -0.4, -PI / 2),
                                                 Item("armchair", 1.25, -0.4, PI / 2), Item("table", 0.0, -0.35),
                                                 Item("floor lamp", 1.45, 0.95))),
    "beds": FurnitureSet("beds", (2.2, 2.4), (Item("bed"), Item("cabinet", 0.0, 1.25))),
    "study": FurnitureSet("study", (1.5, 1.4), (Item("table"), Item("chair", 0.0, -0.6, PI), Item("stool", 0.0, 0.6))),
    "shelf": FurnitureSet("shelf", (1.3, 0.5), (Item("bookshelf"),), wall=True),
    "cabinet": FurnitureSet("cabinet", (1.3, 0.7), (Item("cabinet"), Item("vase", on=0)), wall=True),
    "media": FurnitureSet("media", (1.9, 0.6), (Item("tv stand"), Item("monitor", on=0)), wall=True),
    "wall desk": FurnitureSet("wall desk", (1.7, 1.3), (Item("desk", 0.0, 0.25), Item("chair", 0.0, -0.4, PI),
                                                       Item("monitor", on=0)), wall=True),
    "wall sofa": FurnitureSet("wall sofa", (2.4, 1.0), (Item("sofa"),), wall=True),
}
FILLERS = ("potted plant", "floor lamp", "trash bin", "stool", "armchair", "chair")
ISLAND_EXTRAS = ("study", "dining", "workstation")  # the odd set in a grid of the room's main type
ROOM_TYPES = {
    # name: (island sets, wall sets, fillers): the island set type is repeated on a grid
    "office": (("workstation",), ("shelf", "cabinet", "shelf", "wall desk"), ("potted plant", "trash bin", "floor lamp")),
    "living_room": (("lounge", "dining"), ("shelf", "media", "cabinet", "wall sofa"), ("potted plant", "floor lamp", "stool")),
    "bedroom": (("beds",), ("cabinet", "shelf", "wall desk"), ("floor lamp", "potted plant", "armchair")),
    "classroom": (("study",), ("shelf", "cabinet"), ("potted plant", "trash bin", "chair")),
}


@dataclass
class Room:
    """An axis-aligned room: centre (x, y), size (x, y), its type, and doorways (wall side, offset along it)."""

    centre: np.ndarray
    size: np.ndarray
    kind: str
    doors: list[tuple[str, float]] = field(default_factory=list)

    @property
    def lo(self) -> np.ndarray:
        return self.centre - self.size / 2

    @property
    def hi(self) -> np.ndarray:
        return self.centre + self.size / 2


# ------------------------------------------------------------------ walkway (the camera path)
def _ring(room: Room, inset: float, n_corner: int = 6) -> np.ndarray:
    """A closed rounded-rectangle loop at `inset` from the walls, counter-clockwise: (K, 2)."""
    lo, hi = room.lo + inset, room.hi - inset
    r = min(0.8, 0.45 * float(min(hi - lo)))
    pts = []
    corners = [(hi[0] - r, lo[1] + r, -PI / 2), (hi[0] - r, hi[1] - r, 0.0), (lo[0] + r, hi[1] - r, PI / 2),
               (lo[0] + r, lo[1] + r, PI)]
    for cx, cy, a0 in corners:
        for a in np.linspace(a0, a0 + PI / 2, n_corner):
            pts.append((cx + r * np.cos(a), cy + r * np.sin(a)))
    return np.array(pts)


def _resample(poly: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1], spacing)
    return np.column_stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])])


def walkway(rooms: list[Room], doors: list[np.ndarray], rng: np.random.Generator, direction: int, inset: float,
            ) -> np.ndarray:
    """The camera path through `rooms` in this order: in each a full loop at `inset` from the walls (turning
    `direction` = +1 counter-clockwise, -1 clockwise), continued to the point nearest the doorway
    `doors[k]` into the next room, then through it. (K, 2) waypoints."""
    pts: list[np.ndarray] = []
    entry = None
    for k, room in enumerate(rooms):
        ring = _ring(room, inset)[::direction]
        start = int(rng.integers(len(ring))) if entry is None else int(np.argmin(np.linalg.norm(ring - entry, axis=1)))
        loop = np.roll(ring, -start, axis=0)
        pts += list(loop) + [loop[0]]
        if k + 1 < len(rooms):
            door = np.asarray(doors[k], float)
            step = np.array([np.sign(rooms[k + 1].centre[0] - room.centre[0]) * 0.7, 0.0])
            exit_i = int(np.argmin(np.linalg.norm(loop - door, axis=1)))
            pts += list(loop[1:exit_i + 1]) + [door - step, door, door + step]
            entry = door + step
    return np.array(pts)


def corridor_walkway(rooms: list[Room], corridor: Room, order: list[int], rng: np.random.Generator, direction: int,
                     inset: float, start_in_room: bool) -> np.ndarray:
    """The camera path of a building whose rooms open onto one corridor (each room's doorway on its -y wall, the
    corridor's matching ones on its +y wall): rooms visited in `order`, each entered from the corridor, walked round
    once at `inset` from its walls (turning `direction`) from the ring point nearest its doorway and left the way it was
    entered; between rooms, along the corridor's middle. `start_in_room`: the walk starts inside the first room (at a
    random point of its loop) instead of in the corridor at that room's door. (K, 2) waypoints."""
    y_mid = float(corridor.centre[1])
    pts: list[np.ndarray] = []
    for k, i in enumerate(order):
        room = rooms[i]
        off = next(o for s, o in room.doors if s == "-y")
        door = np.array([room.centre[0] + off, room.lo[1]])
        inside, outside = door + [0.0, 0.7], door - [0.0, 0.7]
        ring = _ring(room, inset)[::direction]
        at_door = int(np.argmin(np.linalg.norm(ring - inside, axis=1)))
        if k == 0 and start_in_room:
            loop = np.roll(ring, -int(rng.integers(len(ring))), axis=0)
            to_door = int(np.argmin(np.linalg.norm(loop - inside, axis=1)))
            pts += list(loop) + [loop[0]] + list(loop[1:to_door + 1])
        else:
            pts += [np.array([door[0], y_mid]), outside, door, inside]
            loop = np.roll(ring, -at_door, axis=0)
            pts += list(loop) + [loop[0]]
        pts += [inside, door, outside, np.array([door[0], y_mid])]
    return np.array(pts)


def camera_path(walk_xy: np.ndarray, rng: np.random.Generator, height: float, sweep_rad: float, spacing: float,
                ) -> np.ndarray:
    """Handheld camera poses along a walkway: heading along the path, a slow yaw sweep to look at both sides,
    pitched down ~15°, with hand shake. (N, 4, 4) world_from_cam."""
    xy = _resample(walk_xy, spacing)
    n = len(xy)
    xy = xy + np.stack([_smooth(n, rng, 0.03), _smooth(n, rng, 0.03)], 1)
    d = np.gradient(xy, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.convolve(np.pad(heading, 6, mode="edge"), np.ones(13) / 13, mode="valid")
    s = np.arange(n) * spacing
    yaw = heading + sweep_rad * np.sin(2 * PI * s / 7.0 + rng.uniform(0, 2 * PI)) + _smooth(n, rng, 0.08)
    z = height + _smooth(n, rng, 0.04)
    pitch = np.deg2rad(15.0) + _smooth(n, rng, 0.05)
    roll = _smooth(n, rng, 0.03)
    return np.stack([camera_pose(xy[i, 0], xy[i, 1], z[i], yaw[i], pitch[i], roll[i]) for i in range(n)])


@dataclass(frozen=True)
class HandheldMotion:
    """A person carrying an RGB-D camera (`scene --motion handheld`): slow walking with pauses, turning in place
    and looking around at each pause, hand shake, at the camera's frame rate. Speeds in m/s, angles in rad."""

    rate_hz: float = 30.0
    speed_mps: float = 0.45
    speed_wobble: float = 0.25  # relative, slow
    pause_every_m: float = 5.0  # mean walking distance between pauses
    pause_s: tuple[float, float] = (2.0, 5.0)
    turn_rad: tuple[float, float] = (0.8, 2.2)  # turning in place at a pause: out to this angle and back
    look_rad: float = 0.45  # slow look-around sweep while walking (amplitude)
    shake_m: float = 0.004  # hand shake: position (per axis) and rotation, correlated over ~0.1 s
    shake_rad: float = 0.006
    bob_m: float = 0.008  # vertical bob at the step frequency
    step_hz: float = 1.8


def handheld_path(walk_xy: np.ndarray, rng: np.random.Generator, height: float, motion: HandheldMotion = HandheldMotion(),
                  max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera poses of a person walking the walkway `walk_xy` (K, 2) with `motion`: (N, 4, 4) world_from_cam,
    (N,) timestamps at the frame rate, and the walkway points covered (M, 2) (all of it unless `max_frames`
    cuts the traversal short)."""
    dt = 1.0 / motion.rate_hz
    fine = _resample(walk_xy, 0.01)
    seg = np.linalg.norm(np.diff(fine, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(arc[-1])
    # the arc length travelled at each frame: walking with a slowly varying speed, pausing every few metres
    s_of_t, turn_of_t = [0.0], [0.0]
    s, next_pause = 0.0, float(rng.exponential(motion.pause_every_m))
    phase = rng.uniform(0, 2 * PI)
    while s < total and (max_frames is None or len(s_of_t) < max_frames):
        if s >= next_pause:  # pause: turn in place out to an angle and back, then walk on
            n = int(rng.uniform(*motion.pause_s) / dt)
            ang = float(rng.uniform(*motion.turn_rad)) * float(rng.choice([-1.0, 1.0]))
            prof = ang * 0.5 * (1 - np.cos(2 * PI * np.arange(1, n + 1) / n))
            s_of_t += [s] * n
            turn_of_t += list(prof)
            next_pause = s + float(rng.exponential(motion.pause_every_m)) + 0.5
            continue
        v = motion.speed_mps * (1 + motion.speed_wobble * np.sin(phase + 2 * PI * 0.15 * len(s_of_t) * dt))
        s = min(total, s + max(v, 0.05) * dt)
        s_of_t.append(s)
        turn_of_t.append(0.0)
    s_t = np.asarray(s_of_t[:max_frames] if max_frames else s_of_t)
    turn = np.asarray(turn_of_t[:len(s_t)])
    n = len(s_t)
    xy = np.column_stack([np.interp(s_t, arc, fine[:, 0]), np.interp(s_t, arc, fine[:, 1])])
    tan = np.gradient(fine, axis=0)
    heading_fine = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
    heading_fine = np.convolve(np.pad(heading_fine, 40, mode="edge"), np.ones(81) / 81, mode="valid")  # ~0.8 m
    heading = np.interp(s_t, arc, heading_fine)
    t = np.arange(n) * dt
    walking = np.r_[0.0, np.diff(s_t)] > 0
    look = motion.look_rad * np.sin(2 * PI * t / 9.0 + rng.uniform(0, 2 * PI)) + _smooth(n, rng, 0.1, 45)
    width = max(1, int(0.1 / dt))  # ~0.1 s correlation of the hand shake
    xy = xy + np.stack([_smooth(n, rng, motion.shake_m, width) for _ in range(2)], 1) + \
        np.stack([_smooth(n, rng, 0.02, 60) for _ in range(2)], 1)  # and a slow sway
    yaw = heading + look + turn + _smooth(n, rng, motion.shake_rad, width)
    z = height + motion.bob_m * np.sin(2 * PI * motion.step_hz * t) * walking + _smooth(n, rng, motion.shake_m, width) \
        + _smooth(n, rng, 0.03, 90)
    pitch = np.deg2rad(15.0) + 0.2 * np.sin(2 * PI * t / 13.0 + rng.uniform(0, 2 * PI)) * (1 - 0.5 * walking) \
        + _smooth(n, rng, motion.shake_rad, width)
    roll = _smooth(n, rng, 0.03, 45) + _smooth(n, rng, motion.shake_rad, width)
    poses = np.stack([camera_pose(xy[i, 0], xy[i, 1], z[i], yaw[i], pitch[i], roll[i]) for i in range(n)])
    covered = fine[: int(np.searchsorted(arc, s_t[-1], side="right"))]
    return poses, t, covered


def offset_walk(walk_xy: np.ndarray, offset_m: float) -> np.ndarray:
    """The walkway (K, 2) shifted `offset_m` to its left (perpendicular to the direction of travel)."""
    d = np.gradient(walk_xy, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return walk_xy + offset_m * np.column_stack([-d[:, 1], d[:, 0]])


def _smooth(n: int, rng: np.random.Generator, scale: float, width: int = 9) -> np.ndarray:
    """Low-frequency noise (n,): white noise convolved with a Hann window, unit-ish amplitude * scale."""
    raw = rng.standard_normal(n + 2 * width)
    win = np.hanning(2 * width + 1)
    win /= np.sqrt((win**2).sum())
    return scale * np.convolve(raw, win, mode="same")[width:width + n]


# ------------------------------------------------------------------ furnishing
@dataclass
class _Placer:
    """Free-space bookkeeping: axis-aligned footprints of what is placed, and the walkway to keep clear."""

    rooms: list[Room]
    walk: np.ndarray  # (K, 2) samples of every walkway
    boxes: list[np.ndarray] = field(default_factory=list)  # (2, 2) lo/hi

    def __post_init__(self):
        self._tree = cKDTree(self.walk)

    def free(self, lo: np.ndarray, hi: np.ndarray, margin: float = 0.08) -> bool:
        if not any(np.all(lo >= r.lo + 0.03) and np.all(hi <= r.hi - 0.03) for r in self.rooms):
            return False
        c, half = (lo + hi) / 2, (hi - lo) / 2
        for i in self._tree.query_ball_point(c, float(np.linalg.norm(half)) + WALKWAY_HALF_M):
            q = np.abs(self.walk[i] - c) - half
            if np.linalg.norm(np.maximum(q, 0.0)) < WALKWAY_HALF_M:
                return False
        return all(np.any(lo >= b[1] + margin) or np.any(hi <= b[0] - margin) for b in self.boxes)


def _rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


class Furnisher:
    """Places sets and fillers, one look per set type and item (so repeated sets are look-alike groups)."""

    def __init__(self, rng: np.random.Generator, placer: _Placer):
        self.rng, self.placer = rng, placer
        self.objects: list[SceneObject] = []
        self.looks: dict[tuple, tuple[Look, int]] = {}
        self._next_group = 1

    def _look(self, key: tuple, cls: str, share: bool) -> tuple[Look, int]:
        if not share:
            return draw_look(cls, self.rng, INDOOR_CLASSES), 0
        if key not in self.looks:
            self.looks[key] = (textured(draw_look(cls, self.rng, INDOOR_CLASSES), self.rng), self._next_group)
            self._next_group += 1
        return self.looks[key]

    def place_set(self, fs: FurnitureSet, centre: np.ndarray, yaw: float, share: bool, scope: str) -> bool:
        size = np.asarray(fs.size)
        ext = np.abs(_rot2(yaw)) @ size / 2
        lo, hi = centre - ext, centre + ext
        if not self.placer.free(lo, hi):
            return False
        self.placer.boxes.append(np.stack([lo, hi]))
        placed: list[SceneObject] = []
        for k, item in enumerate(fs.items):
            look, group = self._look((scope, fs.name, k), item.cls, share)
            if item.on is not None:
                base = placed[item.on] if item.on < len(placed) else None
                if base is None:
                    continue
                pos = np.array([base.position[0], base.position[1], float(base.mesh.bounds[1, 2])])
            else:
                xy = centre + _rot2(yaw) @ np.array([item.dx, item.dy])
                pos = np.array([xy[0], xy[1], 0.0])
            placed.append(make_object(len(self.objects) + 1, look, self.rng, pos, yaw + item.dyaw, INDOOR_CLASSES, group))
            self.objects.append(placed[-1])
        return True

    def place_filler(self, cls: str, room: Room, share: bool, scope: str, tries: int = 60) -> bool:
        look, group = self._look((scope, "filler", cls), cls, share)
        probe = INDOOR_CLASSES[cls][0](np.random.default_rng(look.shape_seed))[0]
        half = np.array(probe[:2]) / 2 * 1.05
        for _ in range(tries):
            xy = self.rng.uniform(room.lo + half + 0.05, room.hi - half - 0.05)
            if self.placer.free(xy - half, xy + half):
                self.placer.boxes.append(np.stack([xy - half, xy + half]))
                self.objects.append(make_object(len(self.objects) + 1, look, self.rng, np.array([xy[0], xy[1], 0.0]),
                                                float(self.rng.uniform(-PI, PI)), INDOOR_CLASSES, group))
                return True
        return False


def furnish_room(f: Furnisher, room: Room, budget: int, scope: str, rng: np.random.Generator) -> None:
    """Fill one room with about `budget` objects: island sets on a grid inside the walkway loop (one set
    type repeated, with an occasional other type), sets along the walls, then free-standing fillers
    (at most ~20 % of the budget)."""
    islands, walls, fillers = ROOM_TYPES[room.kind]
    start = len(f.objects)
    inner_lo, inner_hi = room.lo + RING_INSET_M + WALKWAY_HALF_M, room.hi - RING_INSET_M - WALKWAY_HALF_M
    primary = SETS[islands[int(rng.integers(len(islands)))]]
    others = [SETS[n] for n in ISLAND_EXTRAS if n != primary.name]
    pitch = np.asarray(primary.size) + 0.9
    counts = np.maximum(((inner_hi - inner_lo + 0.9) // pitch).astype(int), 0)
    island_budget = int(budget * 0.55)
    if np.all(counts > 0):
        origin = (inner_lo + inner_hi) / 2 - (counts - 1) * pitch / 2
        face = float(rng.choice([0.0, PI]))
        for j in range(counts[1]):
            for i in range(counts[0]):
                if len(f.objects) - start >= island_budget:
                    break
                fs = primary if rng.random() < 0.75 else others[int(rng.integers(len(others)))]
                f.place_set(fs, origin + pitch * np.array([i, j]), face + (j % 2) * PI * (fs.name == "lounge"),
                            rng.random() < 0.85, scope)
    wall_budget = int(budget * 0.82)
    for side in range(4):  # sets along the walls, their backs to the wall
        wall_len = float(room.size[1] if side % 2 == 0 else room.size[0])
        along = -wall_len / 2 + 0.2
        while along < wall_len / 2 - 0.2 and len(f.objects) - start < wall_budget:
            fs = SETS[walls[int(rng.integers(len(walls)))]]
            w, d = fs.size
            if along + w > wall_len / 2 - 0.2:
                break
            t = along + w / 2
            if side == 0:    # +x wall, front faces -x
                c, yaw = np.array([room.hi[0] - d / 2 - 0.05, room.centre[1] + t]), PI / 2
            elif side == 1:  # +y wall
                c, yaw = np.array([room.centre[0] - t, room.hi[1] - d / 2 - 0.05]), 0.0
            elif side == 2:  # -x wall
                c, yaw = np.array([room.lo[0] + d / 2 + 0.05, room.centre[1] - t]), -PI / 2
            else:            # -y wall
                c, yaw = np.array([room.centre[0] + t, room.lo[1] + d / 2 + 0.05]), PI
            placed = f.place_set(fs, c, yaw, rng.random() < 0.65, scope)
            along += (w if placed else 0.3) + rng.uniform(0.05, 0.4)
    misses = 0
    while len(f.objects) - start < budget and misses < 60:  # fillers: repeated looks and singletons
        cls = (fillers + FILLERS)[int(rng.integers(len(fillers) + len(FILLERS)))]
        misses = 0 if f.place_filler(cls, room, rng.random() < 0.5, scope) else misses + 1


def room_structure(rooms: list[Room], rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, tuple[int, int, int]]]:
    """Floor, ceiling and walls (with doorway gaps) of every room: [(mesh, rgb)]."""
    import trimesh  # imported where meshes are built (objects.py)
    out = []
    wall_rgb = tuple(int(v) for v in rng.integers(170, 230, 3))
    for r in rooms:
        floor = trimesh.creation.box(extents=(r.size[0], r.size[1], 0.02))
        floor.apply_translation((r.centre[0], r.centre[1], -0.01))
        ceil = trimesh.creation.box(extents=(r.size[0], r.size[1], 0.02))
        ceil.apply_translation((r.centre[0], r.centre[1], WALL_HEIGHT_M + 0.01))
        out.append((floor, tuple(int(v) for v in rng.integers(90, 160, 3))))
        out.append((ceil, (235, 235, 235)))
        walls = []
        for side in ("+x", "-x", "+y", "-y"):
            axis = 0 if side[1] == "x" else 1
            length = float(r.size[1 - axis])
            pos = r.hi[axis] if side[0] == "+" else r.lo[axis]
            gaps = sorted(o for s, o in r.doors if s == side)
            edges = [-length / 2] + [g for o in gaps for g in (o - 0.55, o + 0.55)] + [length / 2]
            for a, b in zip(edges[::2], edges[1::2]):
                if b - a < 0.05:
                    continue
                ext = [0.0, 0.0, WALL_HEIGHT_M]
                ext[axis], ext[1 - axis] = 0.04, b - a
                w = trimesh.creation.box(extents=ext)
                centre = [0.0, 0.0, WALL_HEIGHT_M / 2]
                centre[axis] = pos
                centre[1 - axis] = r.centre[1 - axis] + (a + b) / 2
                w.apply_translation(centre)
                walls.append(w)
        out.append((trimesh.util.concatenate(walls), wall_rgb))
    return out


def room_size_for(objects: int, rng: np.random.Generator) -> np.ndarray:
    """Room footprint (x, y) that holds about `objects` pieces of furniture (~1.15 m² each)."""
    area = max(objects, 8) * 1.15 + 25.0
    aspect = rng.uniform(1.15, 1.45)
    return np.array([np.sqrt(area * aspect), np.sqrt(area / aspect)])


TWINS = ("mirror", "rotate")


def furnish(rooms: list[Room], walks: list[np.ndarray], objects: int, rng: np.random.Generator,
            mirror_pairs: list[tuple[int, int]] = (), twin: str = "mirror",
            copies: tuple[int, list[int]] | None = None, variants: int = 2,
            corridor: Room | None = None) -> list[SceneObject]:
    """Furnish every room with about `objects` objects in total (split by floor area). A (a, b) pair in
    `mirror_pairs` makes room b a copy of room a with the same looks: its layout mirrored about the x axis
    (`twin` mirror: geometry still tells the rooms apart, a reflection being no rigid motion) or rotated by 180
    degrees about the rooms' centres (`rotate`: the two layouts are congruent, only the looks' instances and
    the rest of the apartment can tell them apart). `copies` (template, rooms): a building's rooms, each the
    template's furniture translated (same looks, every object a look-alike of its counterparts), then made to differ
    by `variants` objects: one recoloured, the rest added (a plant, a lamp) where there is room. A building's
    `corridor`: the stretch in front of the template room gets a few fillers along its walls (one look per class, as a
    building's plants and bins are), every other room's stretch their translated copies: the corridor repeats too."""
    placer = _Placer(rooms + ([corridor] if corridor is not None else []), np.vstack([_resample(w, 0.2) for w in walks]))
    f = Furnisher(rng, placer)
    if copies is not None:
        src, dsts = copies
        furnish_room(f, rooms[src], objects // len(rooms), f"room{src}", rng)
        for k in dsts:
            _copy_room(f, rooms[src], rooms[k], rng)
        if corridor is not None:
            stretch = [Room(np.array([r.centre[0], corridor.centre[1]]), np.array([r.size[0], corridor.size[1]]),
                            "corridor") for r in rooms]
            for i in range(max(1, int(round(stretch[src].size[0] / CORRIDOR_FILLER_EVERY_M)))):
                f.place_filler(CORRIDOR_FILLERS[i % len(CORRIDOR_FILLERS)], stretch[src], True, "corridor")
            for k in dsts:
                _copy_room(f, stretch[src], stretch[k], rng)
        for k in [src, *dsts]:
            _vary_room(f, rooms[k], variants, f"room{k}", rng)
        return f.objects
    areas = np.array([float(np.prod(r.size)) for r in rooms])
    budgets = np.maximum(np.round(objects * areas / areas.sum()).astype(int), 1)
    mirrored = {b: a for a, b in mirror_pairs}
    for k, room in enumerate(rooms):
        if k in mirrored:
            _mirror_room(f, rooms[mirrored[k]], room, rng, rotate=twin == "rotate")
            continue
        furnish_room(f, room, int(budgets[k]), f"room{k}", rng)
    return f.objects


def _mirror_room(f: Furnisher, src: Room, dst: Room, rng: np.random.Generator, rotate: bool = False) -> None:
    """Copy src's furniture into dst mirrored about the shared wall (x), or rotated by 180 degrees about the
    rooms' centres (`rotate`), same looks and groups."""
    copies = [o for o in f.objects if np.all(np.asarray(o.position[:2]) >= src.lo) and np.all(np.asarray(o.position[:2]) <= src.hi)]
    for o in copies:
        x = dst.centre[0] - (o.position[0] - src.centre[0])
        y = dst.centre[1] + (-1.0 if rotate else 1.0) * (o.position[1] - src.centre[1])
        pos = np.array([x, y, o.position[2]])
        look = Look(o.cls, o.colour, o.material, o.pattern, o.pattern_freq, 0, o.latent)
        group = o.group
        if group == 0:  # a singleton's mirror copy becomes a pair of look-alikes
            group = f._next_group
            f._next_group += 1
            o.group = group
        new = make_object(len(f.objects) + 1, look, rng, pos, o.yaw + PI if rotate else PI - o.yaw, INDOOR_CLASSES, group)
        # same shape as the original: rebuild the mesh from the original, mirrored (or rotated)
        mesh = o.mesh.copy()
        if rotate:
            mesh.apply_translation(-np.array([src.centre[0], src.centre[1], 0.0]))
            mesh.apply_transform(np.diag([-1.0, -1.0, 1.0, 1.0]))
            mesh.apply_translation(np.array([dst.centre[0], dst.centre[1], 0.0]))
        else:
            mesh.apply_translation(-np.array([src.centre[0], 0.0, 0.0]))
            mesh.apply_transform(np.diag([-1.0, 1.0, 1.0, 1.0]))
            mesh.apply_translation(np.array([dst.centre[0], dst.centre[1] - src.centre[1], 0.0]))
            mesh.invert()  # a reflection turns the faces inside out
        new.mesh, new.size, new.shape = mesh, o.size, dict(o.shape)
        f.objects.append(new)


def _in_room(o: SceneObject, room: Room) -> bool:
    return bool(np.all(np.asarray(o.position[:2]) >= room.lo) and np.all(np.asarray(o.position[:2]) <= room.hi))


def _copy_room(f: Furnisher, src: Room, dst: Room, rng: np.random.Generator) -> None:
    """Copy src's furniture into dst translated by the rooms' offset: the same shapes and looks, each copy a member of
    its original's look-alike group (a singleton and its copies become a group)."""
    shift = np.array([*(dst.centre - src.centre), 0.0])
    for o in [o for o in f.objects if _in_room(o, src)]:
        if o.group == 0:
            o.group = f._next_group
            f._next_group += 1
        look = Look(o.cls, o.colour, o.material, o.pattern, o.pattern_freq, 0, o.latent)
        new = make_object(len(f.objects) + 1, look, rng, np.asarray(o.position) + shift, o.yaw, INDOOR_CLASSES, o.group)
        new.mesh, new.size, new.shape = o.mesh.copy(), o.size, dict(o.shape)
        new.mesh.apply_translation(shift)
        f.placer.boxes.append(np.stack([new.mesh.bounds[0, :2], new.mesh.bounds[1, :2]]))
        f.objects.append(new)


def _vary_room(f: Furnisher, room: Room, variants: int, scope: str, rng: np.random.Generator) -> None:
    """Make one room of a building its own: its first variant recolours one object (another colour of its class, its
    own appearance: no look-alike any more), the others add a free-standing object of a look of its own."""
    if variants <= 0:
        return
    mine = [o for o in f.objects if _in_room(o, room) and len(INDOOR_CLASSES[o.cls][2]) > 1]
    if mine:
        o = mine[int(rng.integers(len(mine)))]
        colours = [c for c in INDOOR_CLASSES[o.cls][2] if c != o.colour]
        look = Look(o.cls, colours[int(rng.integers(len(colours)))], o.material, o.pattern, o.pattern_freq, 0,
                    tuple(float(v) for v in rng.standard_normal(len(o.latent))))
        new = make_object(o.id, look, rng, np.asarray(o.position), o.yaw, INDOOR_CLASSES, 0)
        new.mesh, new.size, new.shape = o.mesh, o.size, dict(o.shape)
        f.objects[o.id - 1] = new
    for _ in range(variants - 1):
        for cls in rng.permutation(["potted plant", "floor lamp", "armchair", "stool"]):
            if f.place_filler(str(cls), room, False, scope):
                break
