"""Per-kind settings in one typed place: what differs between a room and a street.

Every value a stage needs that depends on the scene kind lives here, defaults in code; one optional TOML
file overrides any of them (`--profile FILE`):

    [kitti.filter]
    obs_sigma_m = 1.0
    [replica.perception]
    voxel_m = 0.04

Stages keep their own config dataclasses; the experiments layer builds them from these fields.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import UsageError
from .types import SceneKind


@dataclass(frozen=True)
class PerceptionProfile:
    """Detections -> object observations (mapper and query side alike)."""

    voxel_m: float = 0.025
    cluster_m: float = 0.05  # denoising connectivity grid
    overlap_m: float = 0.05  # mapper: spatial overlap distance
    min_points: int = 20
    max_depth_m: float = 8.0


@dataclass(frozen=True)
class MappingProfile:
    min_detections: int = 3
    sim_threshold: float = 1.2  # association: spatial + visual similarity above this (ConceptGraphs: 1.2)


@dataclass(frozen=True)
class FilterProfile:
    planar: bool = False
    obs_sigma_m: float = 0.15
    obs_sigma_range: float = 0.02
    init_sigma_xy_m: float = 0.3
    init_sigma_yaw_rad: float = 0.15
    global_margin_m: float = 1.0
    estimate_radius_m: float = 1.0
    typical_range_m: float = 4.0
    alpha_fast: float = 0.3  # augmented MCL: the short-term likelihood average (injection when it drops)
    inject_logweight: float = 0.0  # log prior weight of an injected particle (MCLConfig.inject_logweight)
    planar_z_noise: float = 0.0  # planar filters: vertical motion noise / horizontal (MCLConfig.planar_z_noise)


@dataclass(frozen=True)
class EvalProfile:
    success_threshold_m: float = 0.5  # a frame is localized when its position error is below this
    match_radius_m: float = 0.5  # map-quality matching of objects without instance ids
    vpr_positive_m: float = 1.5  # place recognition: a database image within this distance ...
    vpr_positive_deg: float = 45.0  # ... and this heading difference is a positive


@dataclass(frozen=True)
class KindProfile:
    kind: SceneKind
    perception: PerceptionProfile = field(default_factory=PerceptionProfile)
    mapping: MappingProfile = field(default_factory=MappingProfile)
    filter: FilterProfile = field(default_factory=FilterProfile)
    eval: EvalProfile = field(default_factory=EvalProfile)


_INDOOR = dict(perception=PerceptionProfile(), mapping=MappingProfile(), filter=FilterProfile(), eval=EvalProfile())
DEFAULT_PROFILES: dict[SceneKind, KindProfile] = {
    SceneKind.REPLICA: KindProfile(SceneKind.REPLICA, **_INDOOR),
    SceneKind.APARTMENT: KindProfile(SceneKind.APARTMENT, **_INDOOR),
    SceneKind.KITTI: KindProfile(
        SceneKind.KITTI,
        # chosen on validation scene kitti seed 100 (benchmarks/tune_mapper.py): stereo depth noise needs a
        # looser spatial match than RGB-D
        perception=PerceptionProfile(voxel_m=0.2, cluster_m=0.4, overlap_m=1.0, min_points=10, max_depth_m=40.0),
        mapping=MappingProfile(min_detections=2, sim_threshold=1.0),
        # inject_logweight chosen on validation scenes kitti 100-103 (benchmarks/tune_filter.py --param
        # inject_logweight --values 0,-5,-10): with 0, particles injected at look-alike cars took the estimate in
        # 2 of 8 tracking runs (APE 31.9 m); with -10 none diverged (0.90 m), global 0.89 success vs 0.84.
        # planar_z_noise on the same scenes (--param planar_z_noise --values 0,0.3,1): with 0 the height follows
        # odometry alone and drifts (tracking 0.90 m, global success 0.89); 0.3: 0.58 m, 0.95, no run diverged;
        # 1: one of 8 tracking runs diverged (3.63 m)
        filter=FilterProfile(planar=True, obs_sigma_m=0.8, obs_sigma_range=0.03, init_sigma_xy_m=1.0,
                             init_sigma_yaw_rad=0.05, global_margin_m=5.0, estimate_radius_m=5.0, typical_range_m=20.0,
                             inject_logweight=-10.0, planar_z_noise=0.3),
        eval=EvalProfile(success_threshold_m=2.0, match_radius_m=3.0, vpr_positive_m=25.0, vpr_positive_deg=90.0)),
}


def _override(obj, table: dict, where: str):
    if not isinstance(table, dict):
        raise UsageError(f"{where}: expected a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in table.items():
        if key not in fields or key == "kind":
            raise UsageError(f"{where}: unknown setting {key!r} (known: {', '.join(k for k in fields if k != 'kind')})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _override(current, value, f"{where}.{key}")
        elif isinstance(current, bool):
            if not isinstance(value, bool):
                raise UsageError(f"{where}.{key}: expected true or false, got {value!r}")
            changes[key] = value
        elif isinstance(current, (int, float)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value == value or value < 0:
                raise UsageError(f"{where}.{key}: expected a non-negative number, got {value!r}")
            changes[key] = type(current)(value)
        else:
            changes[key] = value
    return replace(obj, **changes)


def load_profile(kind: SceneKind, path: Path | None = None) -> KindProfile:
    """The default profile of `kind`, with the `[<kind>.*]` tables of a TOML file applied on top."""
    profile = DEFAULT_PROFILES[SceneKind(kind)]
    if path is None:
        return profile
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise UsageError(f"--profile: cannot read {path} ({e.strerror or e})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"--profile: {path} is not TOML ({e})") from None
    unknown = set(data) - {k.value for k in SceneKind}
    if unknown:
        raise UsageError(f"--profile: {path}: unknown scene kind table(s) {sorted(unknown)}")
    return _override(profile, data.get(profile.kind.value, {}), f"{path}:[{profile.kind.value}]")
