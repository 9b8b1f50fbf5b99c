"""`ssrloc scene`: generate a dataset in the standard layouts."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.core.types import Progress, SceneKind, progress_for
from ssrloc.scenes import SceneConfig, make_scene, write_scene


@dataclass
class SceneSummary:
    out: str
    kind: str
    seed: int
    objects: int
    frames: dict[str, int]  # traversal name -> frames
    length_m: dict[str, float]  # traversal name -> path length
    width: int
    height: int
    seconds: float
    topdown: str


def make_dataset(*, kind: SceneKind | str, seed: int, out: Path, path: Path | None = None, full_resolution: bool = False,
                 overwrite: bool = False, progress: Progress = None) -> SceneSummary:
    t0 = time.perf_counter()
    scene = make_scene(SceneKind.parse(kind), seed, SceneConfig(full_resolution=full_resolution), path)
    write_scene(scene, Path(out), overwrite=overwrite, progress=progress_for(progress, "render"))
    lengths = {t.name: round(float(np.linalg.norm(np.diff(t.world_from_cam[:, :3, 3], axis=0), axis=1).sum()), 2)
               for t in scene.traversals}
    return SceneSummary(str(out), scene.kind.value, seed, len(scene.objects),
                        {t.name: len(t.world_from_cam) for t in scene.traversals}, lengths, scene.width, scene.height,
                        round(time.perf_counter() - t0, 3), str(Path(out) / "topdown.png"))
