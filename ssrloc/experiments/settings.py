"""The one set of defaults every command shares, and stage configs built from a kind's profile."""

from __future__ import annotations

from dataclasses import dataclass

from ssrloc.core.profile import KindProfile
from ssrloc.mapping import MapperConfig, PerceptionConfig
from ssrloc.mcl import MCLConfig


@dataclass(frozen=True)
class Defaults:
    """Defaults of the command line and the library functions behind it (one place, every command)."""

    features: str = "sim"
    captions: str = "sim"
    segmenter: str = "auto"
    device: str = "cpu"  # torch pixel backends (efficientnet-lite0, hf:); LLMZip always codes on the CPU
    lm: str = "smollm2"
    text_model: str = "all-minilm-l6-v2"
    method: str = "ssr"
    methods: tuple[str, ...] = ("full", "ssr", "pca-image", "ae-image", "pca-text", "pca-image+llmzip")
    dims: tuple[int, ...] = (4, 8, 16, 32)
    bits: int = 8
    particles: int = 2000
    max_particles: int = 200_000  # ~ 200k x 30 observations x 5 candidates x 4 B = 120 MB of working memory
    seeds: int = 2  # filter seeds per scene
    seed: int = 0
    mode: str = "global"  # tracking | global | kidnapped (DESIGN §8: the default of eval and demo)
    modes: tuple[str, ...] = ("tracking", "global")
    scenes: int = 1  # scene seeds per eval (with --kind); a DATASET argument is one scene
    jpeg_qualities: tuple[int, ...] = (5, 20, 50, 90)  # JPEG quality 1..100
    jp2_qualities: tuple[int, ...] = (20, 28, 36)  # JPEG 2000 target PSNR, dB


DEFAULTS = Defaults()


def perception_config(profile: KindProfile) -> PerceptionConfig:
    p = profile.perception
    return PerceptionConfig(voxel_m=p.voxel_m, cluster_m=p.cluster_m, min_points=p.min_points, max_depth_m=p.max_depth_m)


def mapper_config(profile: KindProfile) -> MapperConfig:
    p = profile.perception
    return MapperConfig(voxel_m=p.voxel_m, overlap_m=p.overlap_m, min_detections=profile.mapping.min_detections,
                        sim_threshold=profile.mapping.sim_threshold)


def mcl_config(profile: KindProfile, particles: int) -> MCLConfig:
    f = profile.filter
    return MCLConfig(particles=particles, planar=f.planar, obs_sigma_m=f.obs_sigma_m, obs_sigma_range=f.obs_sigma_range,
                     init_sigma_xy_m=f.init_sigma_xy_m, init_sigma_yaw_rad=f.init_sigma_yaw_rad,
                     global_margin_m=f.global_margin_m, estimate_radius_m=f.estimate_radius_m,
                     typical_range_m=f.typical_range_m, alpha_fast=f.alpha_fast,
                     inject_logweight=f.inject_logweight, planar_z_noise=f.planar_z_noise)
