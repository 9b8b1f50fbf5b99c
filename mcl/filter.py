"""Monte-Carlo localization against a decompressed object map (DESIGN §6).

State per particle: x, y, z, yaw (world); roll and pitch come from the measured gravity (the frame's tilt).
Weights live in the log domain. The observation likelihood is `kernel.loglik_kernel`.

Global initialisation and kidnapped-robot recovery draw particles from the observations (sensor
resetting, Lenser & Veloso 2000; Mixture MCL, Thrun et al. 2001): pick an observation j, a candidate map
object n with probability ∝ its association prior a_jn, a yaw uniformly, and put the particle where the
observation would land on that object: x = m_n − Rz(ψ) g_j. With discriminative descriptors the few
candidates concentrate the particles; with look-alikes or none (geometry-only) they spread over every
object that could be meant. Augmented MCL (Probabilistic Robotics §8.3.5) decides how many to inject.

Kidnapping is detected from the data (`kidnap_hypotheses` > 0): at every update the filter also scores poses fitted to
two observations at once — observations j1, j2 on candidate objects n1, n2 fix the yaw (the bearing of m_n2 − m_n1
against that of g_j2 − g_j1) and the position (m_n1 − Rz(ψ) g_j1) — and compares the best of those farther than
twice `estimate_radius_m` from the cloud's heaviest mode with the best explanation here (the best particle, or a fitted pose
near the mode: a fitted pose is sharper than the nearest particle, which is no kidnapping): the log-likelihood ratio, a
CUSUM over updates (less `kidnap_drift` per update, never below 0). A cloud that holds the robot's pose explains a frame
as well as any pose elsewhere (look-alikes at most tie: the ratio stays near 0, or below); a cloud the robot has been
carried away from explains it by the outlier term alone, and the ratio is tens of nats at the first frame.
Past `kidnap_llr` the filter re-seeds as a global start does — every particle but a kept share (`reseed_keep`, drawn by
weight, so a false alarm keeps the old pose) placed at fitted poses — and weighs them on the same frame. The fitted
poses are drawn with their own generator (spawned from the filter's), so a detector that never fires leaves a run's
particles bit for bit as without it.

Where single frames cannot tell (a street: every observation matches every car a little, and a fitted pose explains a
frame hardly better than a wrong cloud), the evidence has to be summed over frames: a **scout** (`kidnap_scout`
particles) is a small filter started as a global start is, from one frame's observations, carried by the same odometry
and weighed by the same frames, on its own generator. Its frames' marginal likelihood against the cloud's is a log
Bayes factor summed since it started; past `kidnap_llr` with its heaviest mode far (twice `estimate_radius_m`) from
the cloud's, the cloud is re-seeded from the scout's particles. A scout that has come to agree with the cloud, or has
lived `kidnap_scout_updates` updates, is started afresh, so one is always looking elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.special import logsumexp

from ssrloc.core.config import Rule, check_fields
from ssrloc.core.geometry import BODY_FROM_CV, rotation_angle, split_yaw_tilt, wrap_angle

from .estimate import heaviest_mode
from .kernel import Association, associate, build_grid, dense_candidates, loglik_kernel
from .resampling import effective_sample_size, systematic_resample


@dataclass(frozen=True)
class MCLConfig:
    particles: int = 2000
    planar: bool = False
    # planar filters: vertical motion noise as a share of the horizontal (0: the height follows odometry alone,
    # and nothing the filter sees corrects its drift)
    planar_z_noise: float = 0.0
    init_sigma_xy_m: float = 0.3
    init_sigma_z_m: float = 0.05
    init_sigma_yaw_rad: float = 0.15
    motion_trans_per_m: float = 0.08
    motion_trans_floor_m: float = 0.01
    motion_rot_per_rad: float = 0.08
    motion_rot_per_m: float = 0.01
    motion_rot_floor_rad: float = 0.005
    # the motion noise from the odometry's stated accuracy (Sequence.odometry_noise) instead of the motion_* constants:
    # this many times its per-step σ, its slow biases added to the per-metre terms (motion_from_odometry). None: the
    # constants, on every traversal (as where the accuracy is not stated)
    motion_scale: float | None = None
    obs_sigma_m: float = 0.15
    obs_sigma_extent: float = 0.2  # sigma grows with the map object's size
    obs_box: float = 0.0  # box model: residuals outside this share of each map object's half extent (0: its centre)
    obs_sigma_range: float = 0.02  # and with the observation's range
    top_k: int = 5
    tau: float = 0.05  # softmax temperature of semantic association (used as is when tau_spread is None)
    # τ = tau_spread × std of the map's own pairwise match similarities: every codec's similarity space gets
    # the same relative temperature (PCA cosines spread over [-1, 1], CNN features over ~0.55 ± 0.08). 0.6
    # reproduces the τ = 0.05 chosen for full features on validation scenes (benchmarks/tune_filter.py).
    tau_spread: float | None = 0.6
    # take the map codec's own spread where its method states one (FilterMap.tau_spread) instead of tau_spread
    codec_tau_spread: bool = False
    prior: str = "relative"  # association prior normalisation (kernel.associate)
    outlier_logp: float = -9.0  # log density of the outlier term
    truncation_sigmas: float = 6.0  # dense candidates: within this many σ (the spatial grid's cell)
    typical_range_m: float = 4.0  # observation range used to size the grid cell
    resample_ess: float = 0.5
    alpha_slow: float = 0.02
    alpha_fast: float = 0.3
    max_inject: float = 0.2
    # log prior weight of an injected particle relative to a surviving one (0: the same weight, plain augmented
    # MCL). Negative: the prior odds of having been carried away; an injected hypothesis must explain the
    # observations that much better before it takes the estimate (a single frame of look-alikes should not).
    inject_logweight: float = 0.0
    # augmented MCL's injection in tracking mode too (global and kidnapped modes always inject). Off: AMCL's default
    # (its recovery_alpha_* are 0); a map that does not hold what the camera sees then cannot pull the cloud to look-alikes
    inject_tracking: bool = True
    # tracking: an observation with no look-alike in the map within unmapped_gate_m + unmapped_gate_sigmas x (the
    # spread of its landing points over the cloud) of where it lands under the tracked estimate is taken to show
    # something the map does not hold (a part of the scene its traversal did not see, a false detection) and is
    # left out of the update for every particle, so it cannot pull the cloud to a mapped look-alike elsewhere (0:
    # off). A validation gate, as in EKF data association: the measurement noise plus the state's uncertainty, so
    # a cloud that has grown uncertain widens its gate instead of locking out the observations that would correct
    # it. A look-alike: an object whose association weight is at least `unmapped_gate_floor` of the best match's
    unmapped_gate_m: float = 0.0
    unmapped_gate_sigmas: float = 1.0
    unmapped_gate_floor: float = 0.1
    global_uniform: float = 0.2  # share of the global initialisation drawn uniformly over the map
    global_margin_m: float = 1.0
    estimate_radius_m: float = 1.0  # the estimate is the weighted mean of the particles this close to the best
    # AMCL's update gating: an observation update only once the robot has moved this far or turned this much
    # since the last one (0, 0: every frame with observations)
    update_min_d: float = 0.0
    update_min_a: float = 0.0
    obs_weight: float = 1.0  # power of each update's likelihood (1: frames are independent evidence)
    switch_s: float = 0.0  # the estimate moves to another mode only after it has led this long (0: at once)
    # ... but at once when the tracked mode holds less than this share of the weight: the cloud has left it (a
    # kidnapped robot), so there is nothing to wait for (0: never; look-alikes flickering keep part of the weight)
    switch_lost: float = 0.0
    coverage_cell_m: float = 0.25  # the grid of the 95 % region the coverage check uses
    # kidnap detection (module docstring): fitted poses scored per update (0: off), the CUSUM's allowance per update
    # and its threshold [nats], the share of the old cloud a re-seed keeps
    kidnap_hypotheses: int = 0
    kidnap_drift: float = 2.0
    kidnap_llr: float = 12.0
    reseed_keep: float = 0.1
    kidnap_scout: int = 0  # scout particles (0: no scout)
    kidnap_scout_updates: int = 10  # a scout's longest life, in updates

    def __post_init__(self):
        check_fields(self, MCL_RULES)


_POS, _FRAC = Rule(float, 0.0, 1e6), Rule(float, 0.0, 1.0)
MCL_RULES = {
    "particles": Rule(int, 1, 200_000), "planar": Rule(bool), "planar_z_noise": Rule(float, 0.0, 100.0),
    "init_sigma_xy_m": _POS, "init_sigma_z_m": _POS, "init_sigma_yaw_rad": Rule(float, 0.0, 10.0),
    "motion_trans_per_m": _POS, "motion_trans_floor_m": _POS, "motion_rot_per_rad": _POS, "motion_rot_per_m": _POS,
    "motion_rot_floor_rad": _POS, "motion_scale": Rule(float, 0.1, 100.0, optional=True),
    "obs_sigma_m": Rule(float, 1e-4, 1e6), "obs_sigma_extent": _POS,
    "obs_sigma_range": _POS, "obs_box": Rule(float, 0.0, 1.0), "top_k": Rule(int, 1, 1000), "tau": Rule(float, 1e-6, 1e6),
    "tau_spread": Rule(float, 1e-6, 1e6, optional=True), "codec_tau_spread": Rule(bool), "prior": Rule(str, choices=("relative", "softmax")),
    "outlier_logp": Rule(float, -1e6, 1e6), "truncation_sigmas": Rule(float, 0.5, 100.0),
    "typical_range_m": Rule(float, 0.01, 1e6), "resample_ess": _FRAC, "alpha_slow": _FRAC, "alpha_fast": _FRAC,
    "max_inject": _FRAC, "inject_logweight": Rule(float, -1e6, 0.0), "inject_tracking": Rule(bool),
    "unmapped_gate_m": _POS, "unmapped_gate_sigmas": _POS,
    "unmapped_gate_floor": Rule(float, 1e-9, 1.0), "global_uniform": _FRAC,
    "global_margin_m": _POS, "estimate_radius_m": Rule(float, 1e-3, 1e6), "update_min_d": _POS,
    "update_min_a": Rule(float, 0.0, 2 * np.pi), "obs_weight": Rule(float, 1e-3, 1.0), "switch_s": Rule(float, 0.0, 1e6),
    "switch_lost": _FRAC,
    "coverage_cell_m": Rule(float, 1e-3, 1e3),
    "kidnap_hypotheses": Rule(int, 0, 100_000), "kidnap_drift": Rule(float, 0.0, 1e6), "kidnap_llr": Rule(float, 0.0, 1e6),
    "reseed_keep": _FRAC, "kidnap_scout": Rule(int, 0, 100_000), "kidnap_scout_updates": Rule(int, 1, 100_000),
}


def motion_from_odometry(cfg: MCLConfig, noise) -> tuple[MCLConfig, str]:
    """The filter's motion noise for odometry of stated accuracy `noise` (an OdometryNoise, or None: not stated):
    cfg.motion_scale × its per-step σ, with the slow biases it states (a scale error, a yaw drift per metre and its
    walk, a yaw error per radian turned) added to the per-metre and per-radian terms, so that a traversal whose
    odometry is good (a slow hand, a calibrated rig) keeps its cloud as tight as that odometry and the map pulls it
    only as far as the observations outweigh the motion; the per-frame floors stay per frame, as the odometry states
    them. -> (config, where its motion noise came from)."""
    if cfg.motion_scale is None:
        return cfg, "the filter's constants"
    if noise is None:
        return cfg, "the filter's constants (the odometry states no accuracy)"
    k = cfg.motion_scale
    return replace(cfg, motion_trans_per_m=k * (noise.trans_per_m + noise.scale_bias_sigma),
                   motion_trans_floor_m=k * noise.trans_floor_m,
                   motion_rot_per_rad=k * (noise.rot_per_rad + noise.yaw_scale_sigma),
                   motion_rot_per_m=k * (noise.rot_per_m + noise.yaw_bias_sigma_rad_per_m + noise.yaw_bias_walk),
                   motion_rot_floor_rad=k * noise.rot_floor_rad), f"{k:g} x the odometry's stated accuracy"


def association_temperature(map_match: np.ndarray, tau: float, spread: float | None, sample: int = 2000,
                            similarity_std: float | None = None) -> float:
    """τ of the association softmax: `tau`, or `spread` × the std of the map's off-diagonal match similarities
    (on up to `sample` objects, deterministic). Maps whose descriptors are all alike keep `tau`. similarity_std:
    that std as the map states it (a budgeted map's similarities are standardized: 1)."""
    if spread is not None and similarity_std is not None:
        return spread * similarity_std
    if spread is None or len(map_match) < 3:
        return tau
    m = map_match[np.linspace(0, len(map_match) - 1, min(sample, len(map_match))).astype(int)]
    s = m @ m.T
    std = float(s[np.triu_indices(len(s), 1)].std())
    return spread * std if std > 1e-6 else tau


class ParticleFilter:
    """Particles as arrays: xyz (P, 3), yaw (P,), log-weights (P,)."""

    def __init__(self, cfg: MCLConfig, rng: np.random.Generator, map_centroids: np.ndarray, map_extents: np.ndarray,
                 map_match: np.ndarray, similarity_std: float | None = None):
        self.cfg, self.rng = cfg, rng
        self.map_c = np.ascontiguousarray(map_centroids, np.float64).reshape(-1, 3)
        self.map_sigma = np.sqrt(cfg.obs_sigma_m**2 + (cfg.obs_sigma_extent * np.linalg.norm(map_extents, axis=1)) ** 2)
        self.map_match = np.asarray(map_match, np.float32)
        self.map_h = np.ascontiguousarray(0.5 * cfg.obs_box * np.asarray(map_extents, np.float64).reshape(-1, 3))
        sig = float(np.quantile(self.map_sigma, 0.9)) if len(self.map_sigma) else cfg.obs_sigma_m
        reach = float(np.quantile(np.linalg.norm(self.map_h[:, :2], axis=1), 0.9)) if len(self.map_h) else 0.0
        self.grid = build_grid(self.map_c, cfg.truncation_sigmas * (sig + cfg.obs_sigma_range * cfg.typical_range_m)
                               + reach)
        self.tau = association_temperature(self.map_match, cfg.tau, cfg.tau_spread, similarity_std=similarity_std)
        self.xyz = np.zeros((cfg.particles, 3))
        self.yaw = np.zeros(cfg.particles)
        self.logw = np.full(cfg.particles, -np.log(cfg.particles))
        self.w_slow = self.w_fast = None
        self.z_ref = 0.0
        self._estimate = None
        self._posterior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._last: tuple[np.ndarray, Association] | None = None
        self._prep: tuple | None = None  # the last update's observation terms, for scoring other poses (_score)
        self._detect_rng = rng.spawn(1)[0] if cfg.kidnap_hypotheses or cfg.kidnap_scout else None
        self._scout: list | None = None  # [xyz, yaw, log-weights, updates, log Bayes factor against the cloud]
        self.cusum = 0.0  # the kidnap detector's statistic [nats]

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

    def _from_observations(self, n: int, g: np.ndarray, assoc: Association, rng: np.random.Generator | None = None,
                           observed_height: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """n particles placed where observation j would land on a candidate object (sensor resetting); a planar
        filter's at the height it started at, or with `observed_height` at the height the observation implies."""
        rng = rng or self.rng
        js = rng.integers(len(g), size=n)
        objs = _draw_objects(js, assoc, rng)
        yaw = rng.uniform(-np.pi, np.pi, n)
        c, s = np.cos(yaw), np.sin(yaw)
        gj = g[js]
        xyz = self.map_c[objs] - np.column_stack([c * gj[:, 0] - s * gj[:, 1], s * gj[:, 0] + c * gj[:, 1], gj[:, 2]])
        xyz += rng.standard_normal((n, 3)) * self.map_sigma[objs, None] * [1.0, 1.0, 0.3]
        if self.cfg.planar and not observed_height:
            xyz[:, 2] = self.z_ref
        return xyz, yaw

    def _from_pairs(self, n: int, g: np.ndarray, assoc: Association,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n poses fitted to two observations each (module docstring), without noise; J >= 2."""
        J = len(g)
        j1 = rng.integers(J, size=n)
        j2 = (j1 + 1 + rng.integers(J - 1, size=n)) % J
        n1, n2 = _draw_objects(j1, assoc, rng), _draw_objects(j2, assoc, rng)
        dm, dg = self.map_c[n2, :2] - self.map_c[n1, :2], g[j2, :2] - g[j1, :2]
        yaw = np.arctan2(dm[:, 1], dm[:, 0]) - np.arctan2(dg[:, 1], dg[:, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        gj = g[j1]
        xyz = self.map_c[n1] - np.column_stack([c * gj[:, 0] - s * gj[:, 1], s * gj[:, 0] + c * gj[:, 1], gj[:, 2]])
        if self.cfg.planar:
            xyz[:, 2] = self.z_ref
        return xyz, wrap_angle(yaw)

    def init_global(self, camera_height_m: float, centroids_cam: np.ndarray | None = None,
                    query_match: np.ndarray | None = None, tilt: np.ndarray | None = None) -> None:
        """No initial pose: particles drawn from the first observations (and a share uniformly over the map's
        extent); the camera height above the floor is known."""
        c, P = self.cfg, self.cfg.particles
        self.z_ref = camera_height_m
        if centroids_cam is None or len(centroids_cam) == 0 or len(self.map_c) == 0:
            self.xyz, self.yaw = self._uniform(P)
        else:
            g, _ = self._gravity_frame(centroids_cam, tilt)
            assoc = associate(query_match @ self.map_match.T, self.tau, c.top_k, prior=c.prior)
            n_obs = P - int(round(c.global_uniform * P))
            xyz_o, yaw_o = self._from_observations(n_obs, g, assoc)
            xyz_u, yaw_u = self._uniform(P - n_obs)
            self.xyz, self.yaw = np.vstack([xyz_o, xyz_u]), np.concatenate([yaw_o, yaw_u])
        self.logw = np.full(P, -np.log(P))

    # ------------------------------------------------------------- motion
    def predict(self, odom_prev_from_cur: np.ndarray, tilt_prev: np.ndarray, tilt_cur: np.ndarray) -> None:
        """Apply the noisy odometry increment to every particle, then add motion noise ∝ translation, rotation."""
        c = self.cfg
        t = odom_prev_from_cur[:3, 3]
        dist = float(np.linalg.norm(t))
        ang = float(rotation_angle(odom_prev_from_cur[:3, :3]))
        sig_t = c.motion_trans_per_m * dist + c.motion_trans_floor_m
        sig_r = c.motion_rot_per_rad * ang + c.motion_rot_per_m * dist + c.motion_rot_floor_rad
        self.xyz, self.yaw = self._moved(self.xyz, self.yaw, odom_prev_from_cur, tilt_prev, sig_t, sig_r, self.rng)
        if self._scout is not None:
            self._scout[:2] = self._moved(*self._scout[:2], odom_prev_from_cur, tilt_prev, sig_t, sig_r, self._detect_rng)
        self._estimate = self._posterior = None

    def _moved(self, xyz: np.ndarray, yaw: np.ndarray, odom: np.ndarray, tilt_prev: np.ndarray, sig_t: float,
               sig_r: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        xyz, yaw = apply_odometry(xyz, yaw, odom, tilt_prev)
        noise = rng.standard_normal((len(yaw), 3)) * sig_t
        if self.cfg.planar:
            noise[:, 2] *= self.cfg.planar_z_noise
        return xyz + noise, wrap_angle(yaw + rng.standard_normal(len(yaw)) * sig_r)

    # ------------------------------------------------------------- observation
    @staticmethod
    def _gravity_frame(centroids_cam: np.ndarray, tilt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observations in the gravity-aligned, yaw-free frame: g = tilt · body_from_cv · o, and their ranges."""
        c = np.asarray(centroids_cam, np.float64)
        return np.ascontiguousarray(c @ (tilt @ BODY_FROM_CV[:3, :3]).T), np.linalg.norm(c, axis=1)

    def observation_loglik(self, centroids_cam: np.ndarray, query_match: np.ndarray, tilt: np.ndarray) -> np.ndarray:
        """Per particle: Σ_j log( Σ_{n ∈ C_pj} a_jn N(r_pjn; σ_nj) + outlier ).  -> (P,)"""
        c = self.cfg
        if len(centroids_cam) == 0 or len(self.map_c) == 0:
            self._last = None
            return np.zeros(c.particles)
        g, rng_m = self._gravity_frame(centroids_cam, tilt)
        assoc = associate(np.asarray(query_match, np.float32) @ self.map_match.T, self.tau, c.top_k, prior=c.prior)
        self._last = (g, assoc)
        self._prep = self._terms(g, rng_m, assoc)
        return self._score(self.xyz, self.yaw)

    def _terms(self, g: np.ndarray, rng_m: np.ndarray, assoc: Association) -> tuple:
        """The observation terms the kernel takes besides the poses."""
        c = self.cfg
        rterm = c.obs_sigma_range * rng_m
        # log a_jn + log N(r; σ_nj): r² · (−1/2σ²) + log a_jn − 3 log σ − 1.5 log 2π
        sp_sig = self.map_sigma[assoc.sp_idx] + rterm[:, None]
        sp_scale = -0.5 / sp_sig**2
        sp_const = assoc.sp_logprior - 3 * np.log(sp_sig) - 1.5 * np.log(2 * np.pi)
        dense_j = np.flatnonzero(assoc.dense_row >= 0)
        d_sig = self.map_sigma[None, :] + rterm[dense_j, None]
        d_scale = np.ascontiguousarray(-0.5 / d_sig**2)
        d_const = np.ascontiguousarray(assoc.dense_la - 3 * np.log(d_sig) - 1.5 * np.log(2 * np.pi))
        gr = self.grid
        cand_start, cand_items = dense_candidates(gr, assoc.dense_la)
        return (g, assoc.sp_n, assoc.sp_idx, sp_scale, sp_const, assoc.dense_row, d_scale, d_const, self.map_c, self.map_h,
                gr.origin, gr.cell, gr.shape[0], gr.shape[1], gr.start, gr.items, gr.obj_cell, cand_start, cand_items,
                float(c.outlier_logp))

    def _score(self, xyz: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Per pose (xyz (K, 3), yaw (K,)): the log-likelihood of the last update's observations.  -> (K,)"""
        return loglik_kernel(xyz[:, 0].copy(), xyz[:, 1].copy(), xyz[:, 2].copy(), np.ascontiguousarray(yaw),
                             *self._prep)

    def mapped(self, centroids_cam: np.ndarray, query_match: np.ndarray, tilt: np.ndarray, pos: np.ndarray, yaw: float,
               radius_m: float, sigmas: float, rel_floor: float) -> np.ndarray:
        """(J,) bool: observation j, placed by the pose (pos, yaw), lands within radius_m + sigmas x s_j of the box of
        one of its look-alikes (the objects whose association weight exp(sim / τ) is at least `rel_floor` of its
        best match's); s_j: the weighted spread (RMS distance from their mean) of its landing points over the
        current particles."""
        J = len(centroids_cam)
        if J == 0 or len(self.map_c) == 0:
            return np.zeros(J, bool)
        g, _ = self._gravity_frame(centroids_cam, tilt)
        pos = np.asarray(pos, np.float64)
        wx, wy = _landing(pos[None, :2], np.array([yaw]), g)
        w = np.column_stack([wx[0], wy[0], pos[2] + g[:, 2]])
        radius = np.full(J, float(radius_m))
        if sigmas > 0:
            xyz, pyaw, pw = self.posterior
            lx, ly = _landing(xyz[:, :2], pyaw, g)
            pw = pw / pw.sum()
            var = pw @ (lx - pw @ lx) ** 2 + pw @ (ly - pw @ ly) ** 2
            radius += sigmas * np.sqrt(np.maximum(var, 0.0))
        logits = (np.asarray(query_match, np.float32) @ self.map_match.T).astype(np.float64) / self.tau
        cand = logits >= logits.max(axis=1, keepdims=True) + np.log(rel_floor)
        r = np.maximum(np.abs(w[:, None, :] - self.map_c[None]) - self.map_h[None], 0.0)
        near = np.einsum("jna,jna->jn", r, r) <= radius[:, None] ** 2
        return (cand & near).any(axis=1)

    def update(self, centroids_cam: np.ndarray, query_match: np.ndarray, tilt: np.ndarray) -> dict:
        c = self.cfg
        ll = self.observation_loglik(centroids_cam, query_match, tilt)
        info = {"observations": int(len(centroids_cam)), "injected": 0, "reseeded": False}
        if c.kidnap_hypotheses and self._last is not None and len(centroids_cam) >= 2 and self._kidnapped(ll):
            ll = self._reseed()
            info["reseeded"] = True
        elif c.kidnap_scout and self._last is not None and self._scout_step(ll):
            ll = self._reseed(self._scout)
            info["reseeded"] = True
        if c.obs_weight != 1.0:
            ll = c.obs_weight * ll
        self.logw = self.logw + ll
        self.logw -= logsumexp(self.logw)
        if len(centroids_cam):
            # augmented MCL on the mean per-observation likelihood
            w_avg = float(np.exp((logsumexp(ll) - np.log(c.particles)) / len(centroids_cam)))
            if self.w_slow is None:
                self.w_slow = self.w_fast = w_avg
            self.w_slow += c.alpha_slow * (w_avg - self.w_slow)
            self.w_fast += c.alpha_fast * (w_avg - self.w_fast)
        w = np.exp(self.logw)
        self._posterior = (self.xyz, self.yaw, w)  # before resampling / injecting particles
        self._estimate = None  # computed when asked (estimate())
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
                if self._last is not None:
                    self.xyz[sel], self.yaw[sel] = self._from_observations(n, *self._last)
                else:
                    self.xyz[sel], self.yaw[sel] = self._uniform(n)
                if c.inject_logweight:
                    self.logw[sel] += c.inject_logweight
                    self.logw -= logsumexp(self.logw)
            info["injected"] = n
        return info

    def _kidnapped(self, ll: np.ndarray) -> bool:
        """The detector's step (module docstring) on the particles' log-likelihood `ll` of this frame (before
        `obs_weight`): True when the CUSUM passes its threshold (it is then reset)."""
        c = self.cfg
        g, assoc = self._last
        xyz, yaw = self._from_pairs(c.kidnap_hypotheses, g, assoc, self._detect_rng)
        fitted = self._score(xyz, yaw)
        centre, _, _ = heaviest_mode(self.xyz, self.yaw, np.exp(self.logw - logsumexp(self.logw)), c.estimate_radius_m)
        far = np.linalg.norm(xyz[:, :2] - centre[:2], axis=1) > 2 * c.estimate_radius_m
        if not far.any():
            return False
        here = max(float(ll.max()), float(fitted[~far].max(initial=-np.inf)))
        self.cusum = max(0.0, self.cusum + float(fitted[far].max()) - here - c.kidnap_drift)
        if self.cusum <= c.kidnap_llr:
            return False
        self.cusum = 0.0
        return True

    def _scout_step(self, ll: np.ndarray) -> bool:
        """The scout's step (module docstring) on the cloud's log-likelihood `ll` of this frame (before `obs_weight`):
        True when its log Bayes factor has passed `kidnap_llr` with its mode far from the cloud's."""
        c, rng = self.cfg, self._detect_rng
        g, assoc = self._last
        if self._scout is None or self._scout[3] >= c.kidnap_scout_updates:
            # this frame seeds it (no evidence), at the heights its observations imply: a street climbs
            xyz, yaw = self._from_observations(c.kidnap_scout, g, assoc, rng, observed_height=True)
            self._scout = [xyz, yaw, np.full(len(yaw), -np.log(len(yaw))), 0, 0.0]
            return False
        xyz, yaw, lw, k, bf = self._scout
        post = lw + self._score(xyz, yaw)
        bf += float(logsumexp(post) - (logsumexp(self.logw + ll) - logsumexp(self.logw)))
        lw = post - logsumexp(post)
        w = np.exp(lw)
        r = 2 * c.estimate_radius_m
        centre, _, mass = heaviest_mode(xyz, yaw, w, c.estimate_radius_m)
        main, _, _ = heaviest_mode(self.xyz, self.yaw, np.exp(self.logw - logsumexp(self.logw)), c.estimate_radius_m)
        far = float(np.linalg.norm(centre[:2] - main[:2])) > r
        if bf > c.kidnap_llr and far:
            self._scout = [xyz, yaw, lw, k + 1, bf]
            return True
        if not far and mass >= 0.5:  # it found what the cloud holds: look elsewhere from the next frame
            self._scout = None
            return False
        if effective_sample_size(w) < c.resample_ess * len(w):
            idx = systematic_resample(w, rng)
            xyz, yaw, lw = xyz[idx], yaw[idx], np.full(len(idx), -np.log(len(idx)))
        self._scout = [xyz, yaw, lw, k + 1, bf]
        return False

    def _reseed(self, scout: list | None = None) -> np.ndarray:
        """Every particle but a kept share placed at fitted poses (with the observation noise), or drawn from the
        `scout`'s weighted particles, the weights uniform, as a global start; the augmented-MCL averages restart.
        -> the new particles' log-likelihood of this frame."""
        c, P = self.cfg, self.cfg.particles
        keep = int(round(c.reseed_keep * P))
        w = np.exp(self.logw - logsumexp(self.logw))
        old = self.rng.choice(P, keep, p=w) if keep else np.zeros(0, np.int64)
        sigma = float(np.median(self.map_sigma)) * np.array([1.0, 1.0, 0.0 if c.planar else 0.3])
        if scout is None:
            g, assoc = self._last
            xyz, yaw = self._from_pairs(P - keep, g, assoc, self.rng)
            yaw_sigma = c.init_sigma_yaw_rad
        else:
            sw = np.exp(scout[2] - logsumexp(scout[2]))
            pick = self.rng.choice(len(sw), P - keep, p=sw)
            xyz, yaw = scout[0][pick], scout[1][pick]
            sigma, yaw_sigma = 0.5 * sigma, 0.5 * c.init_sigma_yaw_rad
            self._scout = None
        xyz = xyz + self.rng.standard_normal(xyz.shape) * sigma
        yaw = wrap_angle(yaw + self.rng.standard_normal(len(yaw)) * yaw_sigma)
        self.xyz, self.yaw = np.vstack([self.xyz[old], xyz]), np.concatenate([self.yaw[old], yaw])
        self.logw = np.full(P, -np.log(P))
        self.w_slow = self.w_fast = None
        return self._score(self.xyz, self.yaw)

    @property
    def last_association(self) -> tuple[np.ndarray, Association] | None:
        """(g (J, 3), association) of the last update's observations, or None."""
        return self._last

    # ------------------------------------------------------------- estimate
    @property
    def posterior(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xyz (P, 3), yaw (P,), normalised weights (P,)) of the last update before resampling, or of the
        current particles when no update has run since the last motion."""
        if self._posterior is not None:
            return self._posterior
        return self.xyz, self.yaw, np.exp(self.logw - logsumexp(self.logw))

    def estimate(self) -> tuple[np.ndarray, float]:
        """Weighted mean position (3,) and circular-mean yaw of the last update's posterior (before any
        resampling and particle injection), or of the current particles before the first update."""
        if self._estimate is None:
            xyz, yaw, w = self.posterior
            pos, ang, _ = heaviest_mode(xyz, yaw, w, self.cfg.estimate_radius_m)
            self._estimate = (pos, ang)
        return self._estimate


def _draw_objects(js: np.ndarray, assoc: Association, rng: np.random.Generator) -> np.ndarray:
    """For each observation index in js: a candidate map object drawn with probability ∝ its association prior."""
    objs = np.empty(len(js), np.int64)
    for j in np.unique(js):
        sel = np.flatnonzero(js == j)
        if assoc.sp_n[j] > 0:
            cand, lp = assoc.sp_idx[j, :assoc.sp_n[j]], assoc.sp_logprior[j, :assoc.sp_n[j]]
        else:
            row = assoc.dense_la[assoc.dense_row[j]]
            cand = np.flatnonzero(np.isfinite(row))
            lp = row[cand]
        p = np.exp(lp - lp.max())
        objs[sel] = cand[rng.choice(len(cand), size=len(sel), p=p / p.sum())]
    return objs


def _landing(xy: np.ndarray, yaw: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where observations g (J, 3) (gravity-aligned, yaw-free camera frame) land in the world for poses xy (P, 2),
    yaw (P,): x + Rz(yaw) g, as the kernel places them. -> (x (P, J), y (P, J))."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return xy[:, :1] + c * g[:, 0] - s * g[:, 1], xy[:, 1:2] + s * g[:, 0] + c * g[:, 1]


def apply_odometry(xyz: np.ndarray, yaw: np.ndarray, odom_prev_from_cur: np.ndarray,
                   tilt_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (xyz (P, 3), yaw (P,)) carried by one odometry increment without noise -> (xyz, yaw).
    world_from_cam_prev = Rz(yaw) · tilt_prev · body_from_cv; x_cur = x_prev + R_prev t. Only Rz depends on the
    particle, so the constant parts are multiplied once and each particle pays one planar rotation."""
    a = tilt_prev @ BODY_FROM_CV[:3, :3]
    v = a @ odom_prev_from_cur[:3, 3]  # the increment in the yaw-free world frame
    b = a @ odom_prev_from_cur[:3, :3] @ BODY_FROM_CV[:3, :3].T  # world_from_body = Rz(yaw) · b
    c, s = np.cos(yaw), np.sin(yaw)
    step = np.empty_like(xyz)
    step[:, 0] = c * v[0] - s * v[1]
    step[:, 1] = s * v[0] + c * v[1]
    step[:, 2] = v[2]
    return xyz + step, np.arctan2(s * b[0, 0] + c * b[1, 0], c * b[0, 0] - s * b[1, 0])
