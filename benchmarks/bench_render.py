"""Render frames/s at the default and full resolutions (replica and kitti), the compiled shading raced against the
numpy formulation it replaced (tests/reference_render.py; the same bytes, checked here too), and the scenes' PNG
writer against Pillow's (level 1) on the frame's three images — each pair timed in one run, interleaved frame by
frame, so the ratio holds on a busy machine.

    python benchmarks/bench_render.py [--frames 20]
"""
import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from ssrloc.core.camera import KITTI_DEPTH_SCALE, REPLICA_DEPTH_SCALE
from ssrloc.core.images import png_bytes
from ssrloc.scenes import SceneConfig, make_scene
from ssrloc.scenes.dataset import _depth_u16, _instance_u16
from ssrloc.scenes.render import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from reference_render import render_numpy  # noqa: E402


def pillow_png(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG", optimize=False, compress_level=1)
    return buf.getvalue()


ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--frames", type=int, default=20)
a = ap.parse_args()
for kind in ("replica", "kitti"):
    for full in (False, True):
        scene = make_scene(kind, 0, SceneConfig(full_resolution=full))
        r = Renderer(scene)
        poses = scene.traversals[0].world_from_cam[:a.frames]
        r.render(poses[0], scene.K, scene.width, scene.height)  # compile / load the kernel first
        t = {"render": 0.0, "numpy": 0.0, "png": 0.0, "pillow": 0.0}
        size = {"png": 0, "pillow": 0}
        scale = KITTI_DEPTH_SCALE if kind == "kitti" else REPLICA_DEPTH_SCALE
        for p in poses:
            t0 = time.perf_counter()
            out = r.render(p, scene.K, scene.width, scene.height)
            t1 = time.perf_counter()
            ref = render_numpy(r, p, scene.K, scene.width, scene.height)
            t["render"] += t1 - t0
            t["numpy"] += time.perf_counter() - t1
            assert np.array_equal(out.rgb, ref.rgb) and np.array_equal(out.depth_m, ref.depth_m)
            images = (out.rgb, _depth_u16(out.depth_m, scale), _instance_u16(out.instance_id))
            for name, write in (("png", png_bytes), ("pillow", pillow_png)):
                t0 = time.perf_counter()
                size[name] += sum(len(write(im)) for im in images)
                t[name] += time.perf_counter() - t0
        n = len(poses)
        print(f"{kind:8s} {scene.width}x{scene.height}: {n / t['render']:6.1f} frames/s "
              f"({t['render'] / n * 1e3:.1f} ms; numpy shading {t['numpy'] / n * 1e3:.1f} ms, "
              f"{t['numpy'] / t['render']:.2f}x, same bytes) | PNG writer {t['png'] / n * 1e3:.1f} ms "
              f"{size['png'] / n / 1e3:.0f} kB a frame vs Pillow {t['pillow'] / n * 1e3:.1f} ms "
              f"{size['pillow'] / n / 1e3:.0f} kB ({t['pillow'] / t['png']:.2f}x)", flush=True)
