"""rerun logging: a thin edge module. Entity paths are constants; a do-nothing logger when disabled."""

from __future__ import annotations

import numpy as np

WORLD = "world"
MAP_OBJECTS = "world/map/objects"
PARTICLES = "world/particles"
GT_PATH = "world/path/ground_truth"
EST_PATH = "world/path/estimate"
CAMERA = "world/camera"
CAMERA_IMAGE = "world/camera/image"
APE = "metrics/ape_m"
ENTITY_PATHS = (MAP_OBJECTS, PARTICLES, GT_PATH, EST_PATH, CAMERA, CAMERA_IMAGE, APE)


class NullLogger:
    def log_map(self, *a, **k): ...
    def log_frame(self, *a, **k): ...
    def close(self): ...


class RerunLogger:
    """Logs one localization run to a .rrd file (`rrd`) and/or a spawned viewer (`spawn`)."""

    def __init__(self, rrd: str | None = None, spawn: bool = False, app_id: str = "ssrloc", image_every: int = 5):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream(app_id)
        if spawn:
            self.rec.spawn()
        if rrd:
            self.rec.save(rrd)
        self.image_every = image_every
        self.rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_map(self, centroids: np.ndarray, extents: np.ndarray, captions: list[str]) -> None:
        rr = self.rr
        labels = [c.split("\n")[0][:60] for c in captions]
        self.rec.log(MAP_OBJECTS, rr.Boxes3D(centers=centroids, half_sizes=np.maximum(extents, 0.02) / 2, labels=labels),
                     static=True)

    def log_frame(self, i: int, particles_xyz: np.ndarray, logw: np.ndarray, gt_path: np.ndarray, est_path: np.ndarray,
                  world_from_cam: np.ndarray, K: np.ndarray, width: int, height: int, rgb: np.ndarray | None, ape_m: float) -> None:
        rr = self.rr
        self.rec.set_time("frame", sequence=i)
        w = np.exp(logw - logw.max())
        colours = np.column_stack([255 * w, 80 + 0 * w, 255 * (1 - w)]).astype(np.uint8)
        self.rec.log(PARTICLES, rr.Points3D(particles_xyz, colors=colours, radii=0.02))
        self.rec.log(GT_PATH, rr.LineStrips3D([gt_path], colors=[(0, 200, 0)]))
        self.rec.log(EST_PATH, rr.LineStrips3D([est_path], colors=[(230, 60, 60)]))
        self.rec.log(CAMERA, rr.Transform3D(translation=world_from_cam[:3, 3], mat3x3=world_from_cam[:3, :3]))
        self.rec.log(CAMERA, rr.Pinhole(image_from_camera=K, width=width, height=height))
        if rgb is not None and i % self.image_every == 0:
            self.rec.log(CAMERA_IMAGE, rr.Image(rgb))
        self.rec.log(APE, rr.Scalars(ape_m))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
