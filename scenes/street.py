"""Outdoor scenes: a street built along a driving path (any window of KITTI 00, up to all of it).

Streets repeat themselves: runs of parked cars of a few models, street lights of one design every
25-35 m, rows of identical trees, façades that share a colour. Each repeated kind is a look-alike group
(class, colour, material and shape shared, a small instance part apart). Nothing is placed on the road:
every object keeps its distance from every point of the path (KITTI 00 crosses itself).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .objects import STREET_CLASSES, Look, SceneObject, draw_look, make_object, textured

if TYPE_CHECKING:
    import trimesh

LATERAL = {"car": 3.4, "pole": 5.4, "traffic sign": 5.2, "tree": 7.8, "trash bin": 5.8, "building": 15.0, "bench": 6.3}
RADIUS = {"car": 2.6, "pole": 0.6, "traffic sign": 0.7, "tree": 2.0, "trash bin": 0.6, "building": 5.5, "bench": 1.1}
# objects keep apart within their own line along the street (a disc per object); lines are metres apart
LINE = {"car": "kerb", "pole": "sidewalk", "traffic sign": "sidewalk", "trash bin": "sidewalk", "bench": "sidewalk",
        "tree": "verge", "building": "facade"}


def street_structure(path_xy: np.ndarray) -> list[tuple[trimesh.Trimesh, tuple[int, int, int]]]:
    import trimesh  # imported where meshes are built (objects.py)
    lo, hi = path_xy.min(0) - 40, path_xy.max(0) + 40
    ground = trimesh.creation.box(extents=(hi[0] - lo[0], hi[1] - lo[1], 0.02))
    ground.apply_translation(((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, -0.01))
    return [(ground, (95, 95, 100))]


def offset_path(path_xy: np.ndarray, offset_m: float) -> np.ndarray:
    """The path shifted `offset_m` to its left (the other lane)."""
    d = np.gradient(path_xy, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return path_xy + offset_m * np.column_stack([-d[:, 1], d[:, 0]])


class _Street:
    def __init__(self, path_xy: np.ndarray, rng: np.random.Generator, lane_offset_m: float):
        self.rng = rng
        self.pos = path_xy
        self.lane_offset = lane_offset_m
        seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.road = cKDTree(np.vstack([path_xy, offset_path(path_xy, lane_offset_m)]))  # both lanes
        lines = set(LINE.values())
        self._pts: dict[str, list[np.ndarray]] = {ln: [] for ln in lines}
        self._radii: dict[str, list[float]] = {ln: [] for ln in lines}
        self._trees: dict[str, cKDTree | None] = {ln: None for ln in lines}
        self.objects: list[SceneObject] = []
        self.looks: dict[str, list[tuple[Look, int]]] = {}
        self.next_group = 1

    def frame_at(self, along: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = int(np.clip(np.searchsorted(self.s, along), 1, len(self.pos) - 1))
        tangent = self.pos[i] - self.pos[i - 1]
        tangent = tangent / max(np.linalg.norm(tangent), 1e-9)
        return self.pos[i], tangent, np.array([-tangent[1], tangent[0]])

    def look(self, cls: str, n_models: int) -> tuple[Look, int]:
        """One of the street's few models of `cls` (a look-alike group)."""
        models = self.looks.setdefault(cls, [])
        if len(models) < n_models and (not models or self.rng.random() < 0.5):
            models.append((textured(draw_look(cls, self.rng, STREET_CLASSES), self.rng), self.next_group))
            self.next_group += 1
        return models[int(self.rng.integers(len(models)))]

    def _free(self, xy: np.ndarray, radius: float, lateral: float, line: str) -> bool:
        d, _ = self.road.query(xy)
        if d < lateral - 0.9:  # never on any part of the road
            return False
        pts, radii = self._pts[line], self._radii[line]
        tree = self._trees[line]
        if tree is None or tree.n != len(pts):
            tree = self._trees[line] = cKDTree(np.asarray(pts).reshape(-1, 2))
        near = tree.query_ball_point(xy, radius + 8.0) if tree.n else []
        # the last few additions are not in the cached tree yet only if it was built earlier: it never is
        return all(np.linalg.norm(pts[i] - xy) >= radius + radii[i] for i in near)

    def add(self, cls: str, along: float, side: int, look: tuple[Look, int] | None, jitter: float = 0.3,
            yaw_rel: float | None = None) -> bool:
        c, tangent, normal = self.frame_at(along)
        lateral = LATERAL[cls] + self.rng.uniform(-jitter, jitter) + (self.lane_offset if side > 0 else 0.0)
        xy = c + side * lateral * normal
        if not self._free(xy, RADIUS[cls], LATERAL[cls], LINE[cls]):
            return False
        heading = float(np.arctan2(tangent[1], tangent[0]))
        if yaw_rel is None:
            yaw_rel = {"car": 0.0, "building": 0.0, "bench": side * np.pi / 2}.get(cls)
            if yaw_rel is None:
                yaw_rel = float(self.rng.uniform(-np.pi, np.pi))
        look_, group = look if look is not None else (draw_look(cls, self.rng, STREET_CLASSES), 0)
        self.objects.append(make_object(len(self.objects) + 1, look_, self.rng, np.array([xy[0], xy[1], 0.0]),
                                        heading + yaw_rel, STREET_CLASSES, group))
        self._pts[LINE[cls]].append(xy)
        self._radii[LINE[cls]].append(RADIUS[cls])
        return True


def place_street(path_xy: np.ndarray, rng: np.random.Generator, lane_offset_m: float, density: float = 1.0,
                 ) -> list[SceneObject]:
    """Furnish both sides of the path (the left side beyond the other lane, `lane_offset_m` to the left), in
    lines along the street: parked-car runs at the kerb; street lights, signs, bins and benches on the
    sidewalk; rows of trees on the verge; façades behind. `density` shortens the gaps."""
    st = _Street(path_xy, rng, lane_offset_m)
    length = st.s[-1]
    gap = 1.0 / max(density, 1e-3)
    for side in (-1, 1):
        along = rng.uniform(0, 8)
        while along < length - 4:  # façades, a few colours repeated
            st.add("building", along, side, st.look("building", 4) if rng.random() < 0.7 else None, jitter=1.0)
            along += rng.uniform(11.0, 16.0)
        along = rng.uniform(2, 10)
        while along < length - 4:  # runs of parked cars of a few models
            if rng.random() < 0.6:
                for _ in range(int(rng.integers(3, 10))):
                    st.add("car", along, side, st.look("car", 5), jitter=0.2)
                    along += rng.uniform(5.3, 6.3)
            along += rng.uniform(3.0, 12.0) * gap
        along = rng.uniform(0, 30)
        while along < length - 4:  # the sidewalk: street lights of one design, signs, bins, benches
            cls = str(rng.choice(["pole", "pole", "trash bin", "traffic sign", "bench"]))
            st.add(cls, along, side, st.look(cls, 1 if cls == "pole" else 2) if rng.random() < 0.8 else None)
            along += rng.uniform(6.0, 16.0) * gap
        along = rng.uniform(0, 10)
        while along < length - 4:  # rows of identical trees
            if rng.random() < 0.6:
                tree = st.look("tree", 2)
                for _ in range(int(rng.integers(3, 8))):
                    st.add("tree", along, side, tree, jitter=0.4)
                    along += rng.uniform(6.5, 8.5)
            along += rng.uniform(4.0, 15.0) * gap
    return st.objects
