"""`ssrloc scene`: generate a dataset in the standard layouts."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.core.errors import UsageError
from ssrloc.core.formats import read_extrinsic
from ssrloc.core.io import check_output
from ssrloc.core.types import Progress, SceneKind, progress_for
from ssrloc.scenes import SceneConfig, make_scene, write_scene


@dataclass
class SceneSummary:
    out: str
    kind: str
    seed: int
    motion: str
    objects: int
    frames: dict[str, int]  # traversal name -> frames
    length_m: dict[str, float]  # traversal name -> path length
    width: int
    height: int
    seconds: float
    topdown: str
    path_frame: str | None = None  # with a path file: whose poses it holds (the camera's, or a body's + extrinsic)


def make_dataset(*, kind: SceneKind | str, seed: int, out: Path, path: Path | None = None, full_resolution: bool = False,
                 objects: int | None = None, frames: int | None = None, length_m: float | None = None, start: int = 0,
                 rooms: int | None = None, variants: int | None = None, layout: str | None = None, twin: str = "mirror", ideal: tuple[str, ...] = (), motion: str = "walk", sensor_strength: float = 1.0,
                 caption_detail: str = "attributes", overwrite: bool = False, body_to_camera: Path | None = None,
                 progress: Progress = None) -> SceneSummary:
    """Generate and write a dataset. objects: replica / apartment / building size; rooms: apartment (3) / building
    (6); variants: building, the objects that make each room its own (2); layout: building, its rooms off a corridor
    (`corridor`) or each opening into the next (`row`); frames: map-traversal frames (handheld: the map traversal is cut after this many); length_m: kitti window (inf: the whole KITTI 00 path); start:
    first KITTI pose; ideal: sensor parts switched off; motion: walk | handheld (indoor kinds); body_to_camera: with
    `path`, the rig's body-to-camera extrinsic (a 4x4 text file or a EuRoC sensor.yaml): the path's poses are then the
    body's (formats.read_extrinsic), else the camera's."""
    t0 = time.perf_counter()
    if frames is not None and not 4 <= frames <= 100_000:
        raise UsageError(f"must be in 4..100000, got {frames}", param="frames")
    if path is not None and not Path(path).is_file():
        raise UsageError(f"{path} is not a file", param="path")
    if path is not None and (frames is not None or length_m is not None):  # was silently ignored
        raise UsageError(f"a scene around {path} takes its frames from the path's poses (cut the file to shorten it)",
                         param="frames" if frames is not None else "length_m")
    if body_to_camera is not None and path is None:
        raise UsageError("a body-to-camera extrinsic applies to the poses of a `path` file", param="body_to_camera")
    if variants is not None and SceneKind.parse(kind) is not SceneKind.BUILDING:
        raise UsageError(f"variants make a building's rooms differ; a {SceneKind.parse(kind).value} scene has none",
                         param="variants")
    if variants is not None and not (isinstance(variants, int) and 0 <= variants <= 20):
        raise UsageError(f"must be in 0..20, got {variants!r}", param="variants")
    if layout is not None and SceneKind.parse(kind) is not SceneKind.BUILDING:
        raise UsageError(f"a layout arranges a building's rooms; a {SceneKind.parse(kind).value} scene has none",
                         param="layout")
    body_from_cam = read_extrinsic(Path(body_to_camera)) if body_to_camera is not None else None
    check_output(Path(out), what="out", overwrite=overwrite, inputs=[path] if path else [])
    cfg = SceneConfig(full_resolution=full_resolution, objects=objects, frames=frames, length_m=length_m,
                      kitti_start=start, rooms=rooms, **({} if variants is None else {"variants": variants}),
                      **({} if layout is None else {"layout": layout}), twin=twin, ideal=tuple(ideal), motion=motion, sensor_strength=sensor_strength,
                      caption_detail=caption_detail)
    scene = make_scene(SceneKind.parse(kind), seed, cfg, path, body_from_cam)
    write_scene(scene, Path(out), overwrite=overwrite, progress=progress_for(progress, "render"))
    lengths = {t.name: round(float(np.linalg.norm(np.diff(t.world_from_cam[:, :3, 3], axis=0), axis=1).sum()), 2)
               for t in scene.traversals}
    return SceneSummary(str(out), scene.kind.value, seed, scene.extra.get("motion", "walk"), len(scene.objects),
                        {t.name: len(t.world_from_cam) for t in scene.traversals}, lengths, scene.width, scene.height,
                        round(time.perf_counter() - t0, 3), str(Path(out) / "topdown.png"), scene.extra.get("path_frame"))
