"""ConceptGraphs-style incremental object mapping (DESIGN §4).

Per frame, `perception.perceive` turns detections into denoised points, a centroid and a feature; the
mapper moves them to the world frame and associates each to existing objects by spatial overlap (fraction
of the detection's points within one voxel of the object's points, only where boxes intersect) plus visual
cosine similarity, summed, against a threshold; it fuses into the best match (count-weighted feature mean,
re-normalised; point union re-voxelised) or starts a new object. Every K frames it merges objects that
overlap strongly and agree in feature; at the end it drops objects with too few detections, then captions
each object from its best views.

With `keep_views` > 0 the map also keeps, per object, up to that many of the detections fused into it (spread
evenly over its detections in frame order): each one's own feature and its own single-view caption, associated
by the mapper itself (no ground truth) — the query-like inputs a learned codec trains on (`MapViews`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ssrloc.core.config import Rule, check_fields
from ssrloc.core.geometry import transform_points
from ssrloc.core.types import Sequence

from .captions import View, unify_captions
from .objectmap import MapObject, MapViews, ObjectMap
from .nearness import PointGrid
from .perception import Percept, PerceptionConfig, perceive, robust_box, voxel_downsample
from .segment import Detection


@dataclass(frozen=True)
class MapperConfig:
    """Association, fusion and pruning (the voxel size is the perception's: `PerceptionConfig.voxel_m`)."""

    overlap_m: float = 0.05  # a point overlaps an object within this distance of its points (~2 voxels: depth noise)
    sim_threshold: float = 1.2  # ConceptGraphs: spatial overlap + visual similarity > 1.2
    merge_every: int = 20
    merge_overlap: float = 0.6  # merge when the smaller's points overlap the other's this much
    merge_iou: float = 0.4  # ... or their boxes overlap this much (IoU)
    merge_visual: float = 0.7  # and their features agree (ConceptGraphs: 0.7)
    min_detections: int = 3
    # support: an object is kept only if it was detected in at least this share of the frames that saw it
    # (its points projected inside the image, unoccluded, in range) from its first detection on: a 30 Hz camera
    # sees everything many times, so a fixed count keeps what a lingering detector's false positives add up to.
    # 0.35 chosen on validation scenes 100, 101 (benchmarks/tune_mapper.py --param min_support --values
    # 0,0.25,0.35,0.5): recovered - spurious best for rooms walked (0.940 / 0.089 against 0.952 / 0.208 at 0),
    # rooms handheld at 30 Hz (0.957 / 0.075 against 0.957 / 0.502) and streets (0.899 / 0.042 against 0.920 / 0.138)
    min_support: float = 0.35
    visibility_points: int = 64  # points of an object tested per frame for visibility
    max_points: int = 6000
    caption_views: int = 3
    keep_views: int = 16  # per object: detections kept with their own feature and caption (MapViews); 0 = none

    def __post_init__(self):
        check_fields(self, {"overlap_m": Rule(float, 0.0, 100.0), "sim_threshold": Rule(float, -10.0, 10.0),
                            "merge_every": Rule(int, 0, 10**6), "merge_overlap": Rule(float, 0.0, 1.0),
                            "merge_iou": Rule(float, 0.0, 1.0), "merge_visual": Rule(float, -1.0, 1.0),
                            "min_detections": Rule(int, 1, 10**6), "min_support": Rule(float, 0.0, 1.0),
                            "visibility_points": Rule(int, 1, 10**5), "max_points": Rule(int, 10, 10**7),
                            "caption_views": Rule(int, 1, 100), "keep_views": Rule(int, 0, 10**4)})


@dataclass
class Observation:
    """One detection in the world frame. points_world : (M, 3); feature : (D,); box : (2, 3) min/max."""

    frame_index: int
    detection: Detection
    points_world: np.ndarray
    feature: np.ndarray
    area: int
    crop_rgb: np.ndarray | None = None
    distance_m: float = 0.0

    @property
    def box(self) -> np.ndarray:
        return robust_box(self.points_world)

    @property
    def view(self) -> View:
        r0, c0, r1, c1 = self.detection.bbox
        h, w = self.detection.mask.shape
        gt = None if self.detection.spurious else self.detection.gt_id
        return View(gt, self.area, self.distance_m, r0 == 0 or c0 == 0 or r1 == h or c1 == w, self.crop_rgb)

    @staticmethod
    def from_percept(p: Percept, world_from_cam: np.ndarray) -> "Observation":
        return Observation(p.frame_index, p.detection, transform_points(world_from_cam, p.points_cam), p.feature,
                           p.area, p.crop_rgb, float(np.linalg.norm(p.centroid_cam)))


@dataclass
class _Object:
    points: np.ndarray
    feature_sum: np.ndarray
    n: int
    gt_ids: Counter
    views: list  # (area, frame_index, View) best views, largest first
    detections: list = field(default_factory=list)  # (frame_index, feature, View) of every detection fused in
    frames: set = field(default_factory=set)  # frames with a detection fused into it
    visible: int = 0  # frames that saw it (from its first detection on)
    _tree: cKDTree | None = field(default=None, repr=False)
    _grid: tuple | None = field(default=None, repr=False)  # (radius, PointGrid | None), built on first use
    box: np.ndarray | None = field(default=None, repr=False)  # (2, 3) min/max of points, kept up to date

    def __post_init__(self):
        self.box = robust_box(self.points)

    @property
    def feature(self) -> np.ndarray:
        return self.feature_sum / max(np.linalg.norm(self.feature_sum), 1e-12)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def grid(self, r: float) -> PointGrid | None:
        if self._grid is None or self._grid[0] != r:
            self._grid = (r, PointGrid.build(self.points, r))
        return self._grid[1]

    @property
    def support(self) -> float:
        """Share of the frames that saw it in which it was detected (1 when no visibility was recorded)."""
        return len(self.frames) / max(self.visible, len(self.frames), 1) if self.visible else 1.0


@dataclass(frozen=True)
class CameraView:
    """What the mapper needs to tell which objects a frame saw: the pose, intrinsics and depth (metres)."""

    world_from_cam: np.ndarray
    K: np.ndarray
    depth_m: np.ndarray
    max_depth_m: float = 8.0

    @staticmethod
    def of(frame, max_depth_m: float) -> "CameraView":
        return CameraView(frame.world_from_cam, frame.K, frame.depth_m, max_depth_m)


def visible_shares(points_world: np.ndarray, counts: np.ndarray, view: CameraView, tol_m: float) -> np.ndarray:
    """Per object, the share of its points a camera sees: `points_world` (M, 3) holds the objects' points one
    after the other (`counts` each). A point is seen when in front, inside the image, within range, and not
    behind what the depth image shows at its pixel (tolerance tol_m; pixels without depth count as unoccluded)."""
    cam = transform_points(np.linalg.inv(view.world_from_cam), points_world)
    z = cam[:, 2]
    ok = np.flatnonzero((z > 0.1) & (z < view.max_depth_m))
    seen = np.zeros(len(points_world), bool)
    if len(ok):
        uv = (cam[ok] @ view.K.T)[:, :2] / z[ok, None]
        h, w = view.depth_m.shape
        u, v = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = view.depth_m[v[inside], u[inside]]
        seen[ok[inside]] = (d <= 0) | (d >= z[ok[inside]] - tol_m)
    owner = np.repeat(np.arange(len(counts)), counts)
    return np.bincount(owner, weights=seen, minlength=len(counts)) / np.asarray(counts)


def spatial_overlap(points: np.ndarray, obj: _Object, voxel: float) -> float:
    """Fraction of `points` (N, 3) closer than one voxel to the object's points (on the object's point grid; the
    k-d tree where a grid cannot be built — the same decision either way, `nearness.py`)."""
    if len(points) == 0:
        return float("nan")
    grid = obj.grid(voxel)
    if grid is not None:
        return grid.count_within(points) / len(points)
    d, _ = obj.tree.query(points, k=1, distance_upper_bound=voxel)
    return float(np.isfinite(d).mean())


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """3D IoU of one (2, 3) box with (n, 2, 3) boxes -> (n,)."""
    lo, hi = np.maximum(box[0], boxes[:, 0]), np.minimum(box[1], boxes[:, 1])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    vol = lambda b: np.prod(np.clip(b[..., 1, :] - b[..., 0, :], 1e-9, None), axis=-1)  # noqa: E731
    return inter / (vol(box) + vol(boxes) - inter)


def _intersecting(box: np.ndarray, boxes: np.ndarray, margin: float) -> np.ndarray:
    """box (2, 3) against boxes (n, 2, 3) -> (n,) bool: the boxes overlap (grown by margin)."""
    if len(boxes) == 0:
        return np.zeros(0, bool)
    return np.all(box[0] - margin <= boxes[:, 1], axis=1) & np.all(boxes[:, 0] - margin <= box[1], axis=1)


class ObjectMapper:
    """Incremental mapper; `add(observations)` per frame, `finish(...)` for the ObjectMap."""

    def __init__(self, cfg: MapperConfig = MapperConfig(), voxel_m: float = PerceptionConfig().voxel_m):
        self.cfg, self.voxel_m = cfg, voxel_m
        self.objects: list[_Object] = []
        self.frames = 0

    def _new(self, ob: Observation) -> _Object:
        view = ob.view
        kept = [(ob.frame_index, ob.feature.astype(np.float32), view)] if self.cfg.keep_views else []
        return _Object(ob.points_world, ob.feature.astype(np.float64), 1, Counter([ob.detection.gt_id]),
                       [(ob.area, ob.frame_index, view)], frames={ob.frame_index}, detections=kept)

    def _fuse(self, obj: _Object, ob: Observation) -> None:
        self._absorb(obj, self._new(ob))

    def _absorb(self, a: _Object, b: _Object) -> None:
        """Merge b into a: feature sums add (count-weighted mean), points union re-voxelised, best views kept."""
        a.feature_sum = a.feature_sum + b.feature_sum
        a.n += b.n
        a.gt_ids += b.gt_ids
        a.frames |= b.frames
        a.visible = max(a.visible, b.visible)  # the same object: the frames that saw one saw the other
        a.points = self._cap(voxel_downsample(np.vstack([a.points, b.points]), self.voxel_m))
        a._tree, a._grid = None, None
        a.box = robust_box(a.points)
        a.views = sorted(a.views + b.views, key=lambda v: (-v[0], v[1]))[: self.cfg.caption_views]
        a.detections = a.detections + b.detections
        if len(a.detections) > 4 * self.cfg.keep_views:  # bounded memory (crops): thin to every other, in frame order
            a.detections = sorted(a.detections, key=lambda d: d[0])[::2]

    def _cap(self, pts: np.ndarray) -> np.ndarray:
        if len(pts) <= self.cfg.max_points:
            return pts
        return pts[np.linspace(0, len(pts) - 1, self.cfg.max_points).astype(int)]

    def _boxes(self) -> np.ndarray:
        return np.array([o.box for o in self.objects]).reshape(-1, 2, 3)

    def association_scores(self, ob: Observation, boxes: np.ndarray | None = None) -> np.ndarray:
        """(n_objects,) spatial overlap + visual cosine similarity; -inf where boxes do not intersect."""
        boxes = self._boxes() if boxes is None else boxes
        scores = np.full(len(boxes), -np.inf)
        box = ob.box
        near = np.flatnonzero(_intersecting(box, boxes, self.cfg.overlap_m))
        iou = box_iou(box, boxes[near]) if len(near) else np.zeros(0)
        for j, b_iou in zip(near, iou):
            obj = self.objects[j]
            spatial = max(spatial_overlap(ob.points_world, obj, self.cfg.overlap_m), float(b_iou))
            scores[j] = spatial + float(obj.feature @ ob.feature)
        return scores

    def add(self, observations: list[Observation], view: CameraView | None = None) -> None:
        """One frame's observations; `view` (the frame's camera) counts which objects it saw, for the support rule."""
        # ConceptGraphs: score every detection against the map as it was before this frame
        boxes = self._boxes()  # the map as it was before this frame
        for ob in observations:
            scores = self.association_scores(ob, boxes)
            j = int(np.argmax(scores)) if len(scores) else -1
            if j >= 0 and scores[j] > self.cfg.sim_threshold:
                self._fuse(self.objects[j], ob)
            else:
                self.objects.append(self._new(ob))
        if view is not None and self.cfg.min_support > 0:
            self._count_visible(view)
        self.frames += 1
        if self.cfg.merge_every and self.frames % self.cfg.merge_every == 0:
            self.merge_overlapping()

    def _count_visible(self, view: CameraView) -> None:
        """Every object at least 20 % of whose points (up to `visibility_points` of them, evenly picked) the
        frame sees counts one more frame that saw it; all objects in one projection."""
        if not self.objects:
            return
        k = self.cfg.visibility_points
        picks = [o.points if len(o.points) <= k else o.points[np.linspace(0, len(o.points) - 1, k).astype(int)]
                 for o in self.objects]
        shares = visible_shares(np.concatenate(picks), np.array([len(p) for p in picks]), view,
                                2 * self.cfg.overlap_m + 0.05)
        for o, share in zip(self.objects, shares):
            if share >= 0.2:
                o.visible += 1

    def merge_overlapping(self) -> None:
        """Merge pairs that overlap strongly (either direction) and agree in visual feature, in passes over
        the box-intersecting pairs (lowest index first) until a pass merges nothing."""
        while True:
            boxes = self._boxes()
            merged_into: dict[int, int] = {}
            for i in range(len(self.objects)):
                if i in merged_into:
                    continue
                for j in np.flatnonzero(_intersecting(boxes[i], boxes, self.cfg.overlap_m)):
                    j = int(j)
                    if j <= i or j in merged_into:
                        continue
                    a, b = self.objects[i], self.objects[j]
                    if float(a.feature @ b.feature) < self.cfg.merge_visual:
                        continue
                    small, big = (a, b) if len(a.points) <= len(b.points) else (b, a)
                    if spatial_overlap(small.points, big, self.cfg.overlap_m) < self.cfg.merge_overlap \
                            and float(box_iou(boxes[i], boxes[j:j + 1])[0]) < self.cfg.merge_iou:
                        continue
                    self._absorb(a, b)
                    merged_into[j] = i
                    boxes[i] = a.box
            if not merged_into:
                return
            self.objects = [o for k, o in enumerate(self.objects) if k not in merged_into]

    def finish(self, captioner, rng: np.random.Generator, feature_backend: str, source: str = "") -> ObjectMap:
        self.merge_overlapping()
        kept = [o for o in self.objects if len(o.frames) >= self.cfg.min_detections and o.support >= self.cfg.min_support]
        objs, feats = [], []
        for k, o in enumerate(kept):
            caption = unify_captions(captioner.caption_views([v[2] for v in o.views], rng))
            lo, hi = o.box
            gt = o.gt_ids.most_common(1)[0][0]
            objs.append(MapObject(k + 1, caption, (lo + hi) / 2, hi - lo, o.n, gt, o.points, o.views[0][2].crop))
            feats.append(o.feature)
        features = np.asarray(feats, np.float32).reshape(len(objs), -1) if feats else np.zeros((0, 1), np.float32)
        views = self._views(kept, captioner, rng) if self.cfg.keep_views and kept else None
        return ObjectMap(objs, features, feature_backend, getattr(captioner, "name", "?"), source, views=views)

    def _views(self, kept: list[_Object], captioner, rng: np.random.Generator) -> MapViews:
        """Up to keep_views detections per object, evenly spaced in frame order, each captioned on its own (one
        generator drawn from `rng` after the object captions, so the map's captions do not depend on keep_views)."""
        vrng = np.random.default_rng(int(rng.integers(2**63)))
        feats, owner, views = [], [], []
        for k, o in enumerate(kept):
            dets = sorted(o.detections, key=lambda d: d[0])
            pick = np.unique(np.linspace(0, len(dets) - 1, min(self.cfg.keep_views, len(dets))).round().astype(int))
            for i in pick:
                feats.append(dets[i][1])
                owner.append(k)
                views.append(dets[i][2])
        return MapViews(np.asarray(feats, np.float32), np.asarray(owner, np.int32), captioner.caption_views(views, vrng))


def build_map(sequence: Sequence, segmenter, feature_backend, captioner, rng: np.random.Generator,
              cfg: MapperConfig = MapperConfig(), perception: PerceptionConfig = PerceptionConfig(),
              progress: Callable[[int, int], None] | None = None) -> ObjectMap:
    """Map a whole traversal (known poses): perceive -> to world -> associate/fuse -> caption."""
    mapper = ObjectMapper(cfg, perception.voxel_m)
    for i, frame in enumerate(sequence):
        # best-view crops feed pixel captioners and the JPEG / JPEG 2000 map baselines
        percepts = perceive(frame, segmenter, feature_backend, perception, rng, keep_crops=True)
        mapper.add([Observation.from_percept(p, frame.world_from_cam) for p in percepts],
                   CameraView.of(frame, perception.max_depth_m))
        if progress:
            progress(i + 1, len(sequence))
    return mapper.finish(captioner, rng, feature_backend.name, sequence.source)
