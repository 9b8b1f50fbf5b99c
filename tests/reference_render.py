"""The renderer's shading as numpy computed it before the compiled pass (scenes/render.py::_shade), kept as the
reference the compiled pass must reproduce byte for byte (tests/test_scenes.py)."""

from __future__ import annotations

import numpy as np

from ssrloc.scenes.render import AMBIENT, LIGHT_DIR, SKY, RenderOutput


def render_numpy(renderer, world_from_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> RenderOutput:
    t, gid, normal, d_world, origin = renderer.cast(world_from_cam, K, width, height)  # the same rays and hits
    gid = gid.astype(np.int64)
    miss = ~np.isfinite(t) | (t > renderer._max_depth)
    gid = np.where(miss, len(renderer._inst) - 1, gid)
    depth = np.where(miss, 0.0, t).astype(np.float32)
    lam = np.abs(normal @ LIGHT_DIR)
    view = np.abs(np.sum(normal * d_world, -1)) / np.linalg.norm(d_world, axis=-1)
    shade = AMBIENT + (1 - AMBIENT) * (0.7 * lam + 0.3 * view)
    pat = renderer._pattern[gid]
    tex = np.ones(pat.shape)
    for code in (1, 2, 3):
        m = pat == code
        if not m.any():
            continue
        p = origin + d_world[m] * t[m][:, None]
        f = renderer._freq[gid[m]]
        if code == 1:
            tex[m] = 0.5 + 0.5 * np.sign(np.sin(f * (p[:, 0] + p[:, 1] + 0.5 * p[:, 2])))
        elif code == 2:
            tex[m] = (np.floor(f * 0.5 * p[:, 0]) + np.floor(f * 0.5 * p[:, 1]) + np.floor(f * 0.5 * p[:, 2])) % 2
        else:
            tex[m] = 0.5 + 0.5 * np.sin(f * 3.0 * p[:, 2] + 2.0 * np.sin(f * p[:, 0]))
    tex = 0.75 + 0.25 * tex
    rgb = renderer._albedo[gid] * (shade * tex)[..., None]
    rgb = np.where(miss[..., None], SKY, rgb)
    return RenderOutput(rgb=np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8), depth_m=depth,
                        instance_id=renderer._inst[gid].astype(np.int32))
