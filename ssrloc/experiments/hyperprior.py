"""The learned image codec's training images: frames rendered from scenes no result is reported on.

`compression.hyperprior` cannot render (the stages import only the core); this module registers the provider
it calls on a cache miss. The scenes are seeds 300-301 of the indoor kind and 300 of the street kind (the
test scenes are 0-12, validation 100-101, the fleet corpora 200-): every `TRAIN_STRIDE`-th frame of their map
traversals, as the renderer draws them (the crops a map stores come from the same renderer).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ssrloc.compression import hyperprior
from ssrloc.core.types import SceneKind
from ssrloc.scenes import make_scene
from ssrloc.scenes.render import Renderer

TRAIN_SCENES = ((SceneKind.REPLICA, 300), (SceneKind.REPLICA, 301), (SceneKind.KITTI, 300))
TRAIN_STRIDE = 4
TRAIN_FRAMES = 60  # per scene


def training_images(cfg: hyperprior.HyperpriorConfig, progress: Callable[[int, int], None] | None = None
                    ) -> list[np.ndarray]:
    """Rendered RGB frames (uint8) of the training scenes; the same images on every call."""
    if cfg.data != "render-v1":
        raise ValueError(f"hyperprior: unknown training data {cfg.data!r}")
    images = []
    for kind, seed in TRAIN_SCENES:
        scene = make_scene(kind, seed)
        renderer = Renderer(scene)
        poses = scene.traversals[0].world_from_cam[::TRAIN_STRIDE][:TRAIN_FRAMES]
        for pose in poses:
            images.append(renderer.render(pose, scene.K, scene.width, scene.height).rgb)
            if progress:
                progress(len(images), len(TRAIN_SCENES) * TRAIN_FRAMES)
    return images


hyperprior.set_training_images(training_images)
