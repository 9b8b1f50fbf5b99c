"""rerun logging: a thin edge module. Entity paths are constants; a do-nothing logger when disabled.

Static once: the map (boxes with short labels, the decoded caption as a component), the ground-truth path,
the blueprint (3D view, camera image, APE and ESS plots). Per frame: particles coloured by weight, the
estimate's new path segment, the camera (frustum at the true pose) and its image (the JPEG/PNG bytes of
the dataset file, not re-encoded), the current detections placed with the estimate and lines to the map
objects they are associated with, APE and effective sample size.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ssrloc.core.errors import OutputError
from ssrloc.core.geometry import transform_points

WORLD = "world"
MAP_OBJECTS = "world/map/objects"
PARTICLES = "world/particles"
GT_PATH = "world/path/ground_truth"
EST_PATH = "world/path/estimate"
DETECTIONS = "world/detections"
ASSOCIATIONS = "world/associations"
CAMERA = "world/camera"
CAMERA_IMAGE = "world/camera/image"
APE = "metrics/ape_m"
ESS = "metrics/ess"
ENTITY_PATHS = (MAP_OBJECTS, PARTICLES, GT_PATH, EST_PATH, DETECTIONS, ASSOCIATIONS, CAMERA, CAMERA_IMAGE, APE, ESS)
MAX_PARTICLES_SHOWN = 3000


def short_label(caption: str, n: int = 24) -> str:
    """'A brown wooden table.\\nIt stands ...' -> 'brown wooden table'."""
    first = caption.split("\n", 1)[0].strip().rstrip(".")
    first = re.sub(r"^(a|an|the|this is a|this is an)\s+", "", first, flags=re.IGNORECASE)
    return first[:n]


class NullLogger:
    def log_map(self, *a, **k): ...
    def log_frame(self, *a, **k): ...
    def close(self): ...


class RerunLogger:
    """Logs one localization run to a .rrd file (`rrd`) and/or a spawned viewer (`spawn`)."""

    def __init__(self, rrd: str | None = None, spawn: bool = False, app_id: str = "ssrloc"):
        import rerun as rr
        import rerun.blueprint as rrb

        self.rr, self.rrb = rr, rrb
        self._rrd = rrd
        self.rec = rr.RecordingStream(app_id)
        if spawn:
            self.rec.spawn()
        # A file is written by this process, not by rerun's writer thread: the recording is kept in memory and
        # written at close(), so a full disk or a file-size limit is an OSError here (named, within seconds) instead
        # of a writer thread that can block the flush forever (1 of 6 tries hung for 120 s under `ulimit -f 500`).
        self._memory = self.rec.memory_recording() if rrd else None
        self.rec.send_blueprint(self.blueprint())
        self.rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._prev = None

    def blueprint(self):
        rrb = self.rrb
        everything = rrb.VisibleTimeRange("frame", start=rrb.TimeRangeBoundary.infinite(),
                                          end=rrb.TimeRangeBoundary.cursor_relative())
        return rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial3DView(origin=WORLD, name="map, particles, paths", time_ranges=[everything]),
            rrb.Vertical(rrb.Spatial2DView(origin=CAMERA_IMAGE, name="camera"),
                         rrb.TimeSeriesView(origin=APE, name="APE [m]"),
                         rrb.TimeSeriesView(origin=ESS, name="effective sample size")),
            column_shares=[3, 2]), collapse_panels=True)

    def log_map(self, centroids: np.ndarray, extents: np.ndarray, captions: list[str]) -> None:
        rr = self.rr
        self.map_c = np.asarray(centroids, np.float64).reshape(-1, 3)
        labels = [short_label(c) for c in captions]
        self.rec.log(MAP_OBJECTS, rr.Boxes3D(centers=centroids, half_sizes=np.maximum(extents, 0.02) / 2, labels=labels),
                     rr.AnyValues(caption=list(captions)), static=True)

    def log_frame(self, i: int, particles_xyz: np.ndarray, logw: np.ndarray, est_pose: np.ndarray, gt_pose: np.ndarray,
                  sequence, frame_index: int, observations, association, ape_m: float, ess: float) -> None:
        rr = self.rr
        self.rec.set_time("frame", sequence=i)
        if i == 0:
            self.rec.log(GT_PATH, rr.LineStrips3D([sequence.world_from_cam[:, :3, 3]], colors=[(0, 200, 0)]), static=True)
        step = max(1, len(particles_xyz) // MAX_PARTICLES_SHOWN)
        w = np.exp(logw[::step] - logw.max())
        colours = np.column_stack([255 * w, 80 + 0 * w, 255 * (1 - w)]).astype(np.uint8)
        self.rec.log(PARTICLES, rr.Points3D(particles_xyz[::step], colors=colours, radii=0.02))
        cur = est_pose[:3, 3]
        if self._prev is not None:
            self.rec.log(EST_PATH, rr.LineStrips3D([[self._prev, cur]], colors=[(230, 60, 60)]))
        self._prev = cur
        self.rec.log(CAMERA, rr.Transform3D(translation=gt_pose[:3, 3], mat3x3=gt_pose[:3, :3]))
        self.rec.log(CAMERA, rr.Pinhole(image_from_camera=sequence.K, width=sequence.width, height=sequence.height))
        path = sequence.rgb_path(frame_index) if sequence.rgb_path is not None else None
        if path is not None and Path(path).is_file():
            self.rec.log(CAMERA_IMAGE, rr.EncodedImage(path=path))
        elif sequence.load_frame is not None:
            self.rec.log(CAMERA_IMAGE, rr.Image(sequence[frame_index].rgb).compress(jpeg_quality=85))
        if len(observations):
            world = transform_points(est_pose, observations.centroids_cam)
            self.rec.log(DETECTIONS, rr.Points3D(world, radii=0.06, colors=[(255, 200, 0)]))
            self.rec.log(ASSOCIATIONS, rr.LineStrips3D(self._links(world, association), colors=[(255, 200, 0)]))
        else:
            self.rec.log(DETECTIONS, rr.Clear(recursive=False))
            self.rec.log(ASSOCIATIONS, rr.Clear(recursive=False))
        self.rec.log(APE, rr.Scalars(ape_m))
        self.rec.log(ESS, rr.Scalars(ess))

    def _links(self, world: np.ndarray, association) -> list[np.ndarray]:
        """Each detection to the nearest of its candidate map objects."""
        if association is None:
            return []
        g, assoc = association
        links = []
        for j, w in enumerate(world):
            if assoc.sp_n[j] > 0:
                cand = assoc.sp_idx[j, :assoc.sp_n[j]]
            else:
                cand = np.flatnonzero(np.isfinite(assoc.dense_la[assoc.dense_row[j]]))
            if len(cand):
                n = cand[np.argmin(np.linalg.norm(self.map_c[cand] - w, axis=1))]
                links.append(np.stack([w, self.map_c[n]]))
        return links

    def close(self) -> None:
        try:
            self.rec.flush(timeout_sec=30.0)  # the spawned viewer's connection, if any, is given 30 s at most
            data = self._memory.drain_as_bytes() if self._memory is not None else None
            self.rec.disconnect()
        except RuntimeError as e:  # rerun's sink failed
            raise OutputError(f"{self._rrd or 'rerun'}: writing the recording failed ({e})") from None
        if data is not None:
            try:
                with open(self._rrd, "wb") as f:
                    f.write(data)
            except OSError as e:  # disk full, file too large, removed folder: the caller removes the partial file
                raise OutputError(f"{self._rrd}: writing the recording failed ({e.strerror or e})") from None
