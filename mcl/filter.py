"""Monte-Carlo localization against a decompressed object map (DESIGN §6).

State per particle: x, y, z, yaw (world); roll and pitch come from gravity (the frame's tilt).
Weights live in the log domain. Augmented MCL (Thrun et al., Probabilistic Robotics §8.3.5) injects
random particles when the short-term likelihood drops below the long-term one (kidnapped robot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from ssrloc.core.geometry import BODY_FROM_CV, rot_z, rotation_angle, split_yaw_tilt, wrap_angle

from .resampling import effective_sample_size, systematic_resample

LOG_2PI = np.log(2 * np.pi)


@dataclass(frozen=True)
class MCLConfig:
    particles: int = 2000
    planar: bool = False
    init_sigma_xy_m: float = 0.3
    init_sigma_z_m: float = 0.05
    init_sigma_yaw_rad: float = 0.15
    motion_trans_per_m: float = 0.08
    motion_trans_floor_m: float = 0.01
    motion_rot_per_rad: float = 0.08
    motion_rot_per_m: float = 0.01
    motion_rot_floor_rad: float = 0.005
    obs_sigma_m: float = 0.15
    obs_sigma_extent: float = 0.2  # sigma grows with the map object's size
    obs_sigma_range: float = 0.02  # and with the observation's range
    top_k: int = 5
    tau: float = 0.05  # softmax temperature of semantic association
    outlier_logp: float = -9.0  # log density of the outlier term
    resample_ess: float = 0.5
    alpha_slow: float = 0.02
    alpha_fast: float = 0.3
    max_inject: float = 0.2
    global_margin_m: float = 1.0


class ParticleFilter:
    """Particles as arrays: xyz (P, 3), yaw (P,), log-weights (P,)."""

    def __init__(self, cfg: MCLConfig, rng: np.random.Generator, map_centroids: np.ndarray, map_extents: np.ndarray,
                 map_match: np.ndarray):
        self.cfg, self.rng = cfg, rng
        self.map_c = np.asarray(map_centroids, np.float64)
        self.map_sigma = np.sqrt(cfg.obs_sigma_m**2 + (cfg.obs_sigma_extent * np.linalg.norm(map_extents, axis=1)) ** 2)
        self.map_match = np.asarray(map_match, np.float32)
        self.xyz = np.zeros((cfg.particles, 3))
        self.yaw = np.zeros(cfg.particles)
        self.logw = np.full(cfg.particles, -np.log(cfg.particles))
        self.w_slow = self.w_fast = None
        self.z_ref = 0.0

    # ------------------------------------------------------------- initialisation
    def init_tracking(self, world_from_cam: np.ndarray) -> None:
        pos, yaw, _ = split_yaw_tilt(world_from_cam)
        c, P = self.cfg, self.cfg.particles
        self.xyz = pos + self.rng.standard_normal((P, 3)) * [c.init_sigma_xy_m, c.init_sigma_xy_m, c.init_sigma_z_m]
        self.yaw = wrap_angle(yaw + self.rng.standard_normal(P) * c.init_sigma_yaw_rad)
        self.logw = np.full(P, -np.log(P))
        self.z_ref = float(pos[2])

    def _uniform(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        lo = self.map_c[:, :2].min(0) - self.cfg.global_margin_m
        hi = self.map_c[:, :2].max(0) + self.cfg.global_margin_m
        xy = self.rng.uniform(lo, hi, (n, 2))
        z = self.z_ref + self.rng.standard_normal(n) * self.cfg.init_sigma_z_m
        return np.column_stack([xy, z]), self.rng.uniform(-np.pi, np.pi, n)

    def init_global(self, camera_height_m: float) -> None:
        """Particles spread over the map's extent; the camera height above the floor is known."""
        self.z_ref = camera_height_m
        self.xyz, self.yaw = self._uniform(self.cfg.particles)
        self.logw = np.full(self.cfg.particles, -np.log(self.cfg.particles))

    # ------------------------------------------------------------- motion
    def predict(self, odom_prev_from_cur: np.ndarray, tilt_prev: np.ndarray, tilt_cur: np.ndarray) -> None:
        """Apply the noisy odometry increment to every particle, then add motion noise ∝ translation, rotation."""
        c, P = self.cfg, self.cfg.particles
        # world_from_cam_prev per particle: Rz(yaw) · tilt_prev · body_from_cv
        r_prev = rot_z(self.yaw) @ (tilt_prev @ BODY_FROM_CV[:3, :3])  # (P, 3, 3)
        t = odom_prev_from_cur[:3, 3]
        self.xyz = self.xyz + r_prev @ t  # x_cur = x_prev + R_prev t
        r_cur = r_prev @ odom_prev_from_cur[:3, :3]
        world_from_body = r_cur @ BODY_FROM_CV[:3, :3].T
        yaw = np.arctan2(world_from_body[:, 1, 0], world_from_body[:, 0, 0])
        dist = float(np.linalg.norm(t))
        ang = float(rotation_angle(odom_prev_from_cur[:3, :3]))
        sig_t = c.motion_trans_per_m * dist + c.motion_trans_floor_m
        sig_r = c.motion_rot_per_rad * ang + c.motion_rot_per_m * dist + c.motion_rot_floor_rad
        noise = self.rng.standard_normal((P, 3)) * sig_t
        if c.planar:
            noise[:, 2] = 0.0
        self.xyz = self.xyz + noise
        self.yaw = wrap_angle(yaw + self.rng.standard_normal(P) * sig_r)
        self._estimate = None

    # ------------------------------------------------------------- observation
    def observation_loglik(self, centroids_cam: np.ndarray, query_match: np.ndarray, tilt: np.ndarray) -> np.ndarray:
        """Per particle: Σ_j log( Σ_{k in top-k(j)} softmax(sim_jk / τ) · N(r_pjk; σ_k) + outlier ).  -> (P,)"""
        c = self.cfg
        J = len(centroids_cam)
        if J == 0 or len(self.map_c) == 0:
            return np.zeros(c.particles)
        sim = query_match @ self.map_match.T  # (J, N)
        k = min(c.top_k, sim.shape[1])
        top = np.argpartition(-sim, k - 1, axis=1)[:, :k]  # (J, k)
        s = np.take_along_axis(sim, top, 1) / c.tau
        assoc = np.exp(s - logsumexp(s, axis=1, keepdims=True))  # (J, k)
        # observation in the gravity-aligned, yaw-free frame: g = tilt · body_from_cv · o
        g = (centroids_cam @ (tilt @ BODY_FROM_CV[:3, :3]).T).astype(np.float32)  # (J, 3)
        cy, sy = np.cos(self.yaw).astype(np.float32)[:, None], np.sin(self.yaw).astype(np.float32)[:, None]
        xyz = self.xyz.astype(np.float32)
        mc = self.map_c[top].astype(np.float32)  # (J, k, 3)
        sig = self.map_sigma[top] + c.obs_sigma_range * np.linalg.norm(centroids_cam, axis=1)[:, None]  # (J, k)
        # log N(r; σ) + log a = scale · |r|² + const, per (j, k)
        scale = (-0.5 / sig**2).astype(np.float32)
        const = (np.log(assoc) - 3 * np.log(sig) - 1.5 * LOG_2PI).astype(np.float32)
        wx = xyz[:, 0:1] + cy * g[None, :, 0] - sy * g[None, :, 1]  # (P, J) world position of each observation
        wy = xyz[:, 1:2] + sy * g[None, :, 0] + cy * g[None, :, 1]
        wz = xyz[:, 2:3] + g[None, :, 2]
        r2 = np.square(wx[:, :, None] - mc[None, :, :, 0])
        r2 += np.square(wy[:, :, None] - mc[None, :, :, 1])
        r2 += np.square(wz[:, :, None] - mc[None, :, :, 2])  # (P, J, k)
        x = r2 * scale + const  # (P, J, k)
        top_x = x.max(axis=2)
        log_mix = top_x + np.log(np.exp(x - top_x[:, :, None]).sum(axis=2))  # logsumexp over k
        return np.logaddexp(log_mix, np.float32(c.outlier_logp)).sum(1, dtype=np.float64)

    def update(self, centroids_cam: np.ndarray, query_match: np.ndarray, tilt: np.ndarray) -> dict:
        c = self.cfg
        ll = self.observation_loglik(centroids_cam, query_match, tilt)
        self.logw = self.logw + ll
        self.logw -= logsumexp(self.logw)
        info = {"observations": int(len(centroids_cam)), "injected": 0}
        if len(centroids_cam):
            # augmented MCL on the mean per-observation likelihood
            w_avg = float(np.exp((logsumexp(ll) - np.log(c.particles)) / len(centroids_cam)))
            if self.w_slow is None:
                self.w_slow = self.w_fast = w_avg
            self.w_slow += c.alpha_slow * (w_avg - self.w_slow)
            self.w_fast += c.alpha_fast * (w_avg - self.w_fast)
        w = np.exp(self.logw)
        self._estimate = self._weighted_mean(w)  # the posterior before resampling / injecting random particles
        ess = effective_sample_size(w)
        info["ess"] = ess
        if ess < c.resample_ess * c.particles:
            idx = systematic_resample(w, self.rng)
            self.xyz, self.yaw = self.xyz[idx], self.yaw[idx]
            self.logw = np.full(c.particles, -np.log(c.particles))
            inject = 0.0 if self.w_slow is None else min(c.max_inject, max(0.0, 1.0 - self.w_fast / max(self.w_slow, 1e-300)))
            n = int(self.rng.binomial(c.particles, inject)) if inject > 0 else 0
            if n:
                sel = self.rng.choice(c.particles, n, replace=False)
                self.xyz[sel], self.yaw[sel] = self._uniform(n)
            info["injected"] = n
        return info

    # ------------------------------------------------------------- estimate
    def _weighted_mean(self, w: np.ndarray) -> tuple[np.ndarray, float]:
        return w @ self.xyz, float(np.arctan2(w @ np.sin(self.yaw), w @ np.cos(self.yaw)))

    def estimate(self) -> tuple[np.ndarray, float]:
        """Weighted mean position (3,) and circular-mean yaw of the last update's posterior (before any
        resampling and random-particle injection), or of the current particles before the first update."""
        if getattr(self, "_estimate", None) is not None:
            return self._estimate
        return self._weighted_mean(np.exp(self.logw - logsumexp(self.logw)))

