"""CPU renderer on open3d's RaycastingScene: RGB (shaded, textured albedo), metric depth, instance ids.

No GPU, no display. Rays are built so that t_hit is the z-depth directly (direction z = 1 in camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .generate import Scene

LIGHT_DIR = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
AMBIENT = 0.35
SKY = np.array([0.62, 0.72, 0.85], np.float32)  # where nothing is hit within range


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

    def cast(self, world_from_cam: np.ndarray, K: np.ndarray, width: int, height: int):
        """The rays of one pose and what they hit: (t_hit, geometry ids, normals, world ray directions, origin)."""
        d_cam = self._camera_rays(np.asarray(K, np.float64), width, height)
        rot, origin = world_from_cam[:3, :3], world_from_cam[:3, 3]
        d_world = d_cam @ rot.T
        rays = np.empty(d_world.shape[:-1] + (6,), np.float32)
        rays[..., :3] = origin
        rays[..., 3:] = d_world
        hit = self._rs.cast_rays(self._o3d.core.Tensor(rays))
        return hit["t_hit"].numpy(), hit["geometry_ids"].numpy(), hit["primitive_normals"].numpy(), d_world, origin

    def render(self, world_from_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> RenderOutput:
        t, gid, normal, d_world, origin = self.cast(world_from_cam, K, width, height)
        h, w = t.shape
        rgb = np.empty((h, w, 3), np.uint8)
        depth = np.empty((h, w), np.float32)
        inst = np.empty((h, w), np.int32)
        _shade(t.reshape(-1), gid.reshape(-1), normal.reshape(-1, 3), d_world.reshape(-1, 3),
               np.ascontiguousarray(origin, np.float64), self._max_depth, self._albedo, self._inst, self._pattern,
               self._freq, LIGHT_DIR, SKY, rgb.reshape(-1, 3), depth.reshape(-1), inst.reshape(-1))
        return RenderOutput(rgb=rgb, depth_m=depth, instance_id=inst)


@numba.njit(cache=True, nogil=True, fastmath=False)
def _shade(t, gid, normal, d_world, origin, max_depth, albedo, inst, pattern, freq, light, sky, rgb, depth,
           inst_out):  # pragma: no cover - compiled
    """Per pixel: depth (0 on a miss), instance id, and the colour: Lambertian shading with a two-sided normal
    and a procedural texture in world coordinates (stripes, checker, grain), sky where nothing is hit. Every
    operation is the float64 one the numpy version did, in its order (its output, byte for byte)."""
    miss_row = len(inst) - 1
    for i in range(len(t)):
        ti = t[i]
        if not np.isfinite(ti) or ti > max_depth:
            depth[i] = 0.0
            inst_out[i] = inst[miss_row]
            for c in range(3):
                rgb[i, c] = np.uint8(min(max(np.float64(sky[c]) * 255.0 + 0.5, 0.0), 255.0))
            continue
        g = np.int64(gid[i])
        depth[i] = np.float32(ti)
        inst_out[i] = inst[g]
        n0, n1, n2 = np.float64(normal[i, 0]), np.float64(normal[i, 1]), np.float64(normal[i, 2])
        d0, d1, d2 = d_world[i, 0], d_world[i, 1], d_world[i, 2]
        lam = abs(n0 * light[0] + n1 * light[1] + n2 * light[2])
        view = abs(n0 * d0 + n1 * d1 + n2 * d2) / np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        shade = AMBIENT + (1 - AMBIENT) * (0.7 * lam + 0.3 * view)
        tex = 1.0
        code = pattern[g]
        if code != 0:
            tt = np.float64(ti)
            p0, p1, p2 = origin[0] + d0 * tt, origin[1] + d1 * tt, origin[2] + d2 * tt
            f = np.float64(freq[g])
            if code == 1:  # stripes
                tex = 0.5 + 0.5 * np.sign(np.sin(f * (p0 + p1 + 0.5 * p2)))
            elif code == 2:  # checker
                tex = (np.floor(f * 0.5 * p0) + np.floor(f * 0.5 * p1) + np.floor(f * 0.5 * p2)) % 2
            else:  # grain; f · 3 rounded to float32 first, as numpy's float32 array times a Python float was
                tex = 0.5 + 0.5 * np.sin(np.float64(np.float32(freq[g] * np.float32(3.0))) * p2 + 2.0 * np.sin(f * p0))
        tex = 0.75 + 0.25 * tex
        k = shade * tex
        for c in range(3):
            rgb[i, c] = np.uint8(min(max(np.float64(albedo[g, c]) * k * 255.0 + 0.5, 0.0), 255.0))
