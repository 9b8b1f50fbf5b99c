"""CPU renderer on open3d's RaycastingScene: RGB (shaded, textured albedo), metric depth, instance ids.

No GPU, no display. Rays are built so that t_hit is the z-depth directly (direction z = 1 in camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .generate import Scene

LIGHT_DIR = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
AMBIENT = 0.35


@dataclass
class RenderOutput:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32, 0 where nothing within range
    instance_id: np.ndarray  # (H, W) int32, 0 = background / structure


class Renderer:
    """Holds one RaycastingScene for a Scene; `render` is pure given the pose."""

    def __init__(self, scene: Scene):
        import open3d as o3d

        self._o3d = o3d
        self._rs = o3d.t.geometry.RaycastingScene()
        self._max_depth = scene.max_depth_m
        albedo, inst, pattern, freq = [], [], [], []
        for s in scene.structure:
            self._add(s.mesh)
            albedo.append(s.rgb); inst.append(0); pattern.append(0); freq.append(0.0)
        pattern_code = {"plain": 0, "stripes": 1, "checker": 2, "grain": 3}
        for o in scene.objects:
            self._add(o.mesh)
            albedo.append(o.rgb); inst.append(o.id); pattern.append(pattern_code[o.pattern]); freq.append(o.pattern_freq)
        # index 0..G-1 by geometry id; one extra row for misses
        self._albedo = np.vstack([np.asarray(albedo, np.float32) / 255.0, np.zeros((1, 3), np.float32)])
        self._inst = np.asarray(inst + [0], np.int32)
        self._pattern = np.asarray(pattern + [0], np.int32)
        self._freq = np.asarray(freq + [0.0], np.float32)
        self._rays_key, self._rays = None, None

    def _add(self, mesh) -> int:
        v = self._o3d.core.Tensor(np.asarray(mesh.vertices, np.float32))
        f = self._o3d.core.Tensor(np.asarray(mesh.faces, np.uint32))
        return self._rs.add_triangles(v, f)

    def _camera_rays(self, K: np.ndarray, width: int, height: int) -> np.ndarray:
        """(H, W, 3) ray directions in the camera frame (z = 1), kept for the last intrinsics asked for."""
        key = (width, height, K.tobytes())
        if self._rays_key != key:
            u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
            self._rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            self._rays_key = key
        return self._rays

    def render(self, world_from_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> RenderOutput:
        d_cam = self._camera_rays(np.asarray(K, np.float64), width, height)
        rot, origin = world_from_cam[:3, :3], world_from_cam[:3, 3]
        d_world = d_cam @ rot.T
        rays = np.empty(d_world.shape[:-1] + (6,), np.float32)
        rays[..., :3] = origin
        rays[..., 3:] = d_world
        hit = self._rs.cast_rays(self._o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        normal = hit["primitive_normals"].numpy()
        miss = ~np.isfinite(t) | (t > self._max_depth)
        gid = np.where(miss, len(self._inst) - 1, gid)
        depth = np.where(miss, 0.0, t).astype(np.float32)

        # Lambertian shading with a two-sided normal, plus a procedural texture in world coordinates
        # (each pattern evaluated only on the pixels that show it).
        lam = np.abs(normal @ LIGHT_DIR)
        view = np.abs(np.sum(normal * d_world, -1)) / np.linalg.norm(d_world, axis=-1)
        shade = AMBIENT + (1 - AMBIENT) * (0.7 * lam + 0.3 * view)
        pat = self._pattern[gid]
        tex = np.ones(pat.shape)
        for code in (1, 2, 3):
            m = pat == code
            if not m.any():
                continue
            p = origin + d_world[m] * t[m][:, None]  # a pixel with a pattern is a hit
            f = self._freq[gid[m]]
            if code == 1:  # stripes
                tex[m] = 0.5 + 0.5 * np.sign(np.sin(f * (p[:, 0] + p[:, 1] + 0.5 * p[:, 2])))
            elif code == 2:  # checker
                tex[m] = (np.floor(f * 0.5 * p[:, 0]) + np.floor(f * 0.5 * p[:, 1]) + np.floor(f * 0.5 * p[:, 2])) % 2
            else:  # grain
                tex[m] = 0.5 + 0.5 * np.sin(f * 3.0 * p[:, 2] + 2.0 * np.sin(f * p[:, 0]))
        tex = 0.75 + 0.25 * tex
        rgb = self._albedo[gid] * (shade * tex)[..., None]
        sky = np.array([0.62, 0.72, 0.85], np.float32)
        rgb = np.where(miss[..., None], sky, rgb)
        return RenderOutput(
            rgb=np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8),
            depth_m=depth,
            instance_id=self._inst[gid].astype(np.int32),
        )
