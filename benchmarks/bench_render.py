"""Render frames/s at the default and full resolutions (replica and kitti)."""
import time

from ssrloc.scenes import SceneConfig, make_scene
from ssrloc.scenes.render import Renderer

for kind in ("replica", "kitti"):
    for full in (False, True):
        scene = make_scene(kind, 0, SceneConfig(full_resolution=full))
        r = Renderer(scene)
        poses = scene.traversals[0].world_from_cam[:20]
        t = time.perf_counter()
        for p in poses:
            r.render(p, scene.K, scene.width, scene.height)
        dt = time.perf_counter() - t
        print(f"{kind:8s} {scene.width}x{scene.height}: {len(poses) / dt:6.1f} frames/s")
