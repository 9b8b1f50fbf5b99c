"""Per-kind settings in one typed place: what differs between a room and a street.

A kind's profile holds the stage configs themselves (perception, mapper, filter, SSR training) plus the
evaluation's thresholds; every default is written once, in the stage's own config dataclass, and a kind
states only where it differs. One optional TOML file overrides any field (`--profile FILE`); the command line
writes into the same objects, and each field is checked by its config's own rule either way:

    [kitti.filter]
    obs_sigma_m = 1.0
    [replica.perception]
    voxel_m = 0.04
    [replica.ssr]
    tau_teacher = 0.5
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ssrloc.compression import SSRConfig
from ssrloc.compression.ssr2 import SSR2Config
from ssrloc.core.config import Rule, check_fields, override
from ssrloc.core.errors import UsageError
from ssrloc.core.types import SceneKind
from ssrloc.mapping import MapperConfig, PerceptionConfig
from ssrloc.mapping.features import SimFeatureConfig
from ssrloc.mcl import MCLConfig


@dataclass(frozen=True)
class EvalProfile:
    success_threshold_m: float = 0.5  # a frame is localized when its position error is below this
    match_radius_m: float = 0.5  # map-quality matching of objects without instance ids
    vpr_positive_m: float = 1.5  # place recognition: a database image within this distance ...
    vpr_positive_deg: float = 45.0  # ... and this heading difference is a positive
    # a run's map does not belong to its scene (or the run never found its place) when more of its observations than
    # this have no plausible partner: no map object within match_radius_m of where they land that ranks among their
    # most similar (mcl.unexplained_share). Chosen on validation rooms 100-102 (benchmarks/wrong_map.py, full maps,
    # tracking and global): right maps 0.12-0.21, another room's map 0.57-0.75; streets: see DEFAULT_PROFILES
    wrong_map_share: float = 0.4

    def __post_init__(self):
        check_fields(self, {"success_threshold_m": Rule(float, 1e-3, 1e6), "match_radius_m": Rule(float, 1e-3, 1e6),
                            "wrong_map_share": Rule(float, 0.0, 1.0),
                            "vpr_positive_m": Rule(float, 1e-3, 1e6), "vpr_positive_deg": Rule(float, 0.0, 180.0)})


@dataclass(frozen=True)
class KindProfile:
    kind: SceneKind
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    mapper: MapperConfig = field(default_factory=MapperConfig)
    filter: MCLConfig = field(default_factory=MCLConfig)
    ssr: SSRConfig = field(default_factory=SSRConfig)
    ssr2: SSR2Config = field(default_factory=SSR2Config)  # how ssr2 fits one map of this kind (eval, compress)
    eval: EvalProfile = field(default_factory=EvalProfile)
    sensor: SimFeatureConfig = field(default_factory=SimFeatureConfig)  # the `sim` feature sensor of this kind


# Indoor filter: update only after 0.2 m or 0.5 rad of odometry, and let the reported estimate move to another mode
# only after it has led for 3 s. Chosen on validation scenes replica walk 100/101 and handheld 100/101 (tracking,
# full map; benchmarks/tune_filter.py --set): with the plain filter (update every frame, estimate = heaviest mode)
# APE was 3.76x dead reckoning on average with 77 jumps (a handheld camera re-observes the same objects 30 times a
# second and the frames are not independent evidence, so look-alikes win for a few frames); with these settings
# APE 0.103 m, worst 0.17x dead reckoning, no jump, coverage 0.98. Adding apartment 100: tracking 0.156 m, global
# 0.152 m, 10/10 converged. Kept off: the box observation model (0.164 m on the same scenes). KITTI keeps the
# plain estimate (switch_s = 3 there: global 5.49 m vs 3.54 m on kitti 100-103; its frames are 10 Hz and 1 m apart).
# No injection in tracking (augmented MCL's random particles, kept in global and kidnapped mode): chosen on
# validation handheld 100/101 with the map traversal cut at 900 frames (a partial map) and walk 100/101, full map,
# filter seeds 0/1 (2000 particles): handheld 101 3.18 / 3.28 m -> 0.32 / 0.32 m (dead reckoning 0.20 / 0.35; the
# injected particles placed unmapped objects on mapped look-alikes), handheld 100 0.159 / 0.155 -> 0.157 / 0.155,
# walk 100 0.077 / 0.078 both, walk 101 0.125 / 0.124 -> 0.123 / 0.126.
# The unmapped gate (tracking: an observation with no look-alike within 0.3 m + 1 x the spread of its landing points
# over the cloud, around where the tracked estimate puts it, is left out of the update): chosen on validation scenes
# (filter seeds 0/1, mean APE; the handheld maps of 100/101 cut at 900 frames, walks 100-105 full maps). Off: mean
# 0.135 m (handheld 101 partial 0.335 / 0.320 against dead reckoning 0.204 / 0.348: unmapped objects land on mapped
# look-alikes for the particles placed wrongly); a fixed 0.3 m gate: 0.092 (best on validation, but on unseen room 6
# it locked itself out: once the estimate erred by the gate, the observations that would correct it were gated,
# 0.26 m, coverage 0.72 — excluded on that ground, found on a test scene); spread x 1: 0.113 (handheld 101
# 0.148 / 0.148, walks 0.071-0.135 against 0.077-0.125 off); x 2: 0.120; x 3: 0.119.
# Motion noise from the odometry's stated accuracy (2 x its per-step σ plus its biases, mcl.filter.motion_from_odometry)
# and each update's likelihood at the power 0.5 (consecutive updates re-observe the same objects with the same map
# error: not independent evidence): chosen on validation scenes (issue 51; full map, tracking, filter seeds 0/1, mean
# APE [m] / min coverage; the constants and power 1 before -> these): TUM fr2_desk around rooms 100 / 101 / 102
# 0.143 / 0.133 / 0.124 -> 0.136 / 0.120 / 0.117 (dead reckoning 0.083 / 0.088 / 0.116; global success 1.00 / 0.99 /
# 1.00 -> 1.00 / 1.00 / 1.00), EuRoC V1_01 with its extrinsic around room 100 (one seed) 0.143 / 0.93 -> 0.130 / 0.93,
# walks 100 / 101 0.087 / 0.123 -> 0.083 / 0.099, handheld 100 / 101 (900-frame maps) 0.139 / 0.148 -> 0.090 / 0.062.
# Each alone: 2 x the odometry 0.128 / 0.129 / 0.125 on the TUM rooms but EuRoC coverage 0.88; power 0.5 alone
# 0.140 / 0.119 / 0.118, walks 0.082 / 0.115, handheld 0.123 / 0.137; 1 x and 1.5 x the odometry: TUM 0.125-0.130.
# Streets keep the constants: 2 x KITTI's stated odometry lost the car on validation kitti 100 / 101 (3.06 / 34.3 m
# against 0.376 / 0.448), power 0.5 alone there 0.357 / 0.438 (not adopted: street global mode not re-validated).
# The estimate's hysteresis ends at once when the tracked mode keeps under 2 % of the weight (switch_lost: the cloud
# has left it, as after a kidnapping; look-alikes flickering keep part of it): chosen on validation scenes (issue 55;
# full map, filter seeds 0/1, benchmarks/tune_filter.py --modes tracking,kidnapped --set - switch_lost=0.02 / 0.1 /
# 0.3): kidnapped frames to a fix on walks 100 / 101 34 / 35 -> 7.5 / 9.5 (global from a cold start: 7.5 on walk
# 100), handheld 100 / 101 (900-frame maps) 168 / 388 -> 89 / 388 (101 never recovers: it is carried off its map);
# tracking APE on all four unchanged (0.083 / 0.099 / 0.090 / 0.062 m), no jump. 0.1 and 0.3 fix as fast, with
# more estimate jumps after the kidnapping (13 / 22 against 10).
# Kidnap detection (mcl/filter.py: 200 poses fitted to observation pairs per update, a CUSUM of their log-likelihood
# ratio against the cloud's explanation, drift 2, re-seed past kidnap_llr), chosen on the same validation scenes
# (benchmarks/tune_filter.py --modes kidnapped,global,tracking --set kidnap_hypotheses=200,kidnap_llr=12 / 25 / 40):
# kidnapped frames to a fix walk 100 / 101 / handheld 100 / 101 7.5 / 9.5 / 89 / 388 (no detector) -> 1 / 5 / 206.5 /
# 388 at 12 (a false re-seed on handheld 100), 1 / 5 / 17.5 / 388 at 25, 1 / 8 / 23 / 388 at 40;
# at 25 and 40 no false re-seed in 24 runs, tracking APE and global runs unchanged (docs/relocalization/).
# Re-checked under the rooms' sensor of stop 67 (the same validation rooms, --profile its TOML;
# docs/sensor_calibration/tune-filter-rooms-units.txt): tracking 0.100 m with the update gate and the tempering, 0.100 /
# 0.103 / 0.105 without the gate / the tempering / either (coverage 0.98 against 0.88 / 0.93 / 0.83), global success
# 0.91 against 0.80 / 0.87 / 0.78: kept. The kidnap threshold there (tune-kidnap-rooms-units.txt): kidnapped frames to a
# fix 1 / 8 / 28.5 / 388 at 25, no false re-seed; 50 / 5 / 206.5 / 388 at 12 (4 false); 1 / 8 / 45 / 388 at 40: kept.
_INDOOR_FILTER = MCLConfig(update_min_d=0.2, update_min_a=0.5, switch_s=3.0, switch_lost=0.02, inject_tracking=False,
                           unmapped_gate_m=0.3, unmapped_gate_sigmas=1.0, unmapped_gate_floor=0.1,
                           motion_scale=2.0, obs_weight=0.5, kidnap_hypotheses=200, kidnap_llr=25.0)

# The rooms' sim sensor (issue 50, stop 67): fitted against efficientnet-lite0 on calibration rooms 100 / 101 only,
# from the apartments' sensor, the instance weight held (the strength knob keeps its range), on the statistics, the
# margin's tail and median, the per-frame margin and, new, in the filter's own units: the spread of the map's pairwise
# similarities (the association temperature is 0.6 x it) and the margin's upper tail over that temperature
# (benchmarks/calibrate_sensor.py --kind replica --fit --rounds 8 --hold w_instance --start
# docs/sensor_calibration/apartment-sensor-frame-on-rooms.toml --target margin_p10=0.03 margin_median=0.02
# frame_margin_p10=0.03 frame_margin_sd=0.01 map_sim_std=0.005 margin_tau_p90=0.1). On unseen rooms 0-2: 17 of 21
# checks within the tolerance (the sensor before it, SimFeatureConfig(), 13; the apartments' 19). On the filter tests'
# own scenes (benchmarks/sensor_filter_checks.py) it is the nearer to lite0: global success on the default room 0.954
# (lite0 0.945, the sensor before 0.995: rooms sat at the ceiling), geometry only 0.704 (0.743, 0.546), the TUM desk
# path's cost over dead reckoning +0.054 m (+0.063, +0.050); the kidnap detector fires within one update as under
# lite0 (under the apartments' sensor it did not: its map similarities spread 20 % wider than lite0's, so the filter
# read its margins less sharply). docs/sensor_calibration/README.md
_ROOMS_SENSOR = SimFeatureConfig(w_common=3.2155, w_class=0.8924, w_colour=1.7268, w_material=0.8442, w_instance=0.35,
                                 w_view=1.5478, w_view_look=0.0175, w_shape=0.6001, w_scale=1.7687, w_occlusion=4.2973,
                                 w_context=1.2905, noise=0.8278)

DEFAULT_PROFILES: dict[SceneKind, KindProfile] = {
    # Every kind keeps the rule's association spread 0.6 for every method. Rooms took a codec's own spread
    # (Method.association_spread: ssr2 1.0, chosen on validation rooms 200-203 when ssr2 trained at τ 0.1) until ssr2
    # trained at the rooms' τ 0.5: on the same validation rooms at the default 2000 particles (4 rooms x 2 filter
    # seeds, benchmarks/association_spread.py --spreads 0.6,0.8,1.0; docs/ssr2/spread-validation-tau0.5/) τ-0.5 ssr2's
    # global success at spread 0.6 / 0.8 / 1.0 reads 1.000 / 0.998 / 0.998 (8 dims) and 0.999 / 0.980 / 0.986 (32), APE
    # 0.109 / 0.114 / 0.113 and 0.115 / 0.149 / 0.179 m: the rule's 0.6 (at 500 particles 1.0 had kept a small edge).
    # ssr2 on rooms trains at τ 0.5 (validation rooms 200-203, sensor strength 0.5, 8-bit, sizes 4 / 8 / 16 / 32,
    # benchmarks/ssr2_study.py --spread 0.6,1.0; docs/ssr2/temperature-validation/): τ 0.1 / 0.2 / 0.3 / 0.5 / 0.7 gave
    # query R@1 at 8 dims .212 / .251 / .275 / .280 / .195 (0.7 and 1.0 keep the PCA start) and the queries' mean
    # log-probability of the true object under the filter's association at spread 0.6 −3.26 / −2.80 / −2.45 / −2.19 /
    # −2.35 (pca-image+llmzip −2.35): a sharp τ buys top-1 hits with a heavier tail, which the filter pays for. On 2
    # validation streets (kitti 200 / 201) τ 0.5 loses R@1 (.100 / .118 vs .110 / .152 at 8 / 32 dims), on 2 rotated-twin
    # apartments (200 / 201) too (.318 / .429 vs .404 / .506): streets and apartments keep τ 0.1.
    SceneKind.REPLICA: KindProfile(SceneKind.REPLICA, filter=_INDOOR_FILTER, ssr2=SSR2Config(tau=0.5),
                                   sensor=_ROOMS_SENSOR),
    # The apartments' own sensor (issue 50), fitted on calibration apartments 100 / 101 only, the instance weight held
    # at 0.35 (the strength knob keeps its range), on the statistics, the margin's tail and median and the per-frame
    # margin (benchmarks/calibrate_sensor.py --kind apartment --fit --rounds 8 --hold w_instance --start
    # docs/sensor_calibration/apartment-sensor-margin-candidate.toml --target margin_p10=0.03 margin_median=0.02
    # frame_margin_p10=0.03 frame_margin_sd=0.01): every statistic within the tolerance on unseen apartments 0-2 (the
    # rooms' sensor 11 of 21), and on 5 unseen apartments (two filter seeds) its full map localizes as lite0's (global
    # success 0.989 against 0.983 / 0.986, no kidnap re-seed). Two fits before it matched the statistics (20 of 21) and
    # not the localization (0.87-0.94, 4-7 false re-seeds a draw): their bad views came in bad frames, which a
    # per-view statistic does not see (docs/sensor_calibration/README.md, docs/real-sensor/README.md)
    SceneKind.APARTMENT: KindProfile(
        SceneKind.APARTMENT, filter=_INDOOR_FILTER,
        sensor=SimFeatureConfig(w_common=2.8284, w_class=1.1506, w_colour=1.7617, w_material=0.7116, w_instance=0.35,
                                w_view=1.6138, w_view_look=0.004, w_shape=0.0793, w_scale=0.1902, w_occlusion=6.2636,
                                w_context=1.2347, noise=0.9081)),
    # a floor of near-identical rooms: the rooms' mapper, sensor and filter (not tuned on buildings of its own)
    SceneKind.BUILDING: KindProfile(SceneKind.BUILDING, filter=_INDOOR_FILTER, sensor=_ROOMS_SENSOR),
    SceneKind.KITTI: KindProfile(
        SceneKind.KITTI,
        # chosen on validation scene kitti seed 100 (benchmarks/tune_mapper.py): stereo depth noise needs a
        # looser spatial match than RGB-D
        perception=PerceptionConfig(voxel_m=0.2, cluster_m=0.4, min_points=10, max_depth_m=40.0),
        # min_support = 0 (the rule off): the support rule is for a lingering camera, and a car at 10 Hz sees an object
        # in few frames. On validation kitti 100 the default (0.35) cut spurious 0.138 -> 0.042 at recovered 0.920 ->
        # 0.899, but on the KITTI regression scene (seed 0) it removed 26 of 278 objects
        # (spurious 0.117 -> 0.049) and PCA-image@16 diverged in one of two tracking runs (26.8 m against 0.86 m
        # without it; tests/test_regression.py): reverted to the landed KITTI mapper, pending a validation sweep
        mapper=MapperConfig(overlap_m=1.0, min_detections=2, sim_threshold=1.0, min_support=0.0),
        # inject_logweight chosen on validation scenes kitti 100-103 (benchmarks/tune_filter.py --param
        # inject_logweight --values 0,-5,-10): with 0, particles injected at look-alike cars took the estimate in
        # 2 of 8 tracking runs (APE 31.9 m); with -10 none diverged (0.90 m), global 0.89 success vs 0.84.
        # planar_z_noise on the same scenes (--param planar_z_noise --values 0,0.3,1): with 0 the height follows
        # odometry alone and drifts (tracking 0.90 m, global success 0.89); 0.3: 0.58 m, 0.95, no run diverged;
        # 1: one of 8 tracking runs diverged (3.63 m)
        # the unmapped gate (as indoors) at 1.0 m + 1 x the landing spread: on validation kitti 100 / 101, filter seeds
        # 0/1, tracking: off 0.525 / 0.494, 0.497 / 0.476 m; 1.0 m 0.383 / 0.370, 0.443 / 0.453; 2.0 m 0.450 / 0.440,
        # 0.455 / 0.456 (coverage 1.00 in all)
        # kidnap detection by a scout (mcl/filter.py): on validation kitti 100 / 101 (200 m, filter seeds 0 / 1) the
        # fitted-pose detector of the rooms never fires (a fitted pose explains a street frame hardly better than a
        # carried-off cloud) and a kidnapped run never recovers; a scout of 1000 particles, log Bayes factor 25, life
        # 10 / 6 updates: kidnapped frames to a fix 23 / 13 / 9 / 6 and 13 / 13 / 4 / 6 (global fixes in 2 / 0 / 3 / 0),
        # 2000 particles 3 / never / 3 / 3, factor 15 never / 13 / 9 / 6; no re-seed in tracking or global
        # (docs/relocalization/streets-scout-validation.txt)
        # re-checked under the street sensor v3 and under efficientnet-lite0 itself (issue 50, stop 67; validation kitti
        # 100-103, filter seeds 0 / 1, tracking APE mean; docs/sensor_calibration/tune-filter-kitti-v3.txt, -lite0.txt):
        # these settings 0.518 / 0.537 m; the gate at 0.5 m 0.487 / 0.519, inject_logweight -5 0.498 / 0.505 (each better
        # on 3 of 4 streets under both, the fourth worse or equal: not separated, kept); the gate off 0.609 under lite0;
        # obs_weight 0.5 0.553, obs_sigma_m 0.6 / 1.0 0.520 / 0.527, planar_z_noise 0.1 0.598 under v3 (global 0.616 m:
        # 0.622 / 0.610 / 0.616 / 0.660; the gate and the injection act in tracking only)
        filter=MCLConfig(planar=True, obs_sigma_m=0.8, obs_sigma_range=0.03, init_sigma_xy_m=1.0,
                         init_sigma_yaw_rad=0.05, global_margin_m=5.0, estimate_radius_m=5.0, typical_range_m=20.0,
                         inject_logweight=-10.0, planar_z_noise=0.3, unmapped_gate_m=1.0, unmapped_gate_sigmas=1.0,
                         kidnap_scout=1000, kidnap_scout_updates=6, kidnap_llr=25.0),
        # wrong_map_share on validation kitti 100 / 101 (200 m, full maps; benchmarks/wrong_map.py): right maps
        # 0.089-0.103, the other street's map 0.364-0.544 (tracking and global)
        eval=EvalProfile(success_threshold_m=2.0, match_radius_m=3.0, vpr_positive_m=25.0, vpr_positive_deg=90.0,
                         wrong_map_share=0.25),
        # the street's sim sensor (issue 50): fitted against efficientnet-lite0 on calibration streets 100-103 (200 m)
        # only, jointly (benchmarks/calibrate_sensor.py --kind kitti --fit: Levenberg-Marquardt on every statistic over
        # its tolerance) and, since stop 66, on the margin's tail and median and the per-frame margin too (--target
        # margin_p10=0.03 margin_median=0.02 frame_margin_p10=0.03 frame_margin_sd=0.01, started with the occlusion
        # weight at 5: from v2 no step lowers that loss; docs/sensor_calibration/fit-kitti-frame.txt, kitti.md). The
        # rooms' sensor gave a street R@1 of 0.18-0.28 where lite0 gives 0.51-0.64; v2 (docs/real-sensor/
        # streets-sensor-v2.toml) matched the means and erred far less confidently than lite0 (10th percentile of a
        # view's margin -0.04 against -0.12), which understated ssr2's street margin by half; this sensor's
        # occlusion and context terms give lite0's confident errors (its class term all but vanishes: class lives in
        # the shape, colour and material parts). The first street sensor: docs/real-sensor/streets-sensor-v1.toml
        sensor=SimFeatureConfig(w_common=3.3648, w_class=0.0377, w_colour=2.5569, w_material=2.4145, w_instance=1.2828,
                                w_view=3.2028, w_view_look=0.1324, w_shape=1.9821, w_scale=1.2561, w_occlusion=9.0691,
                                w_context=2.7075, noise=0.3329)),
}


def _read_toml(path: Path) -> dict:
    try:
        data = tomllib.loads(path.read_text())
    except IsADirectoryError:
        raise UsageError(f"{path} is a folder, not a TOML file", param="profile") from None
    except OSError as e:
        raise UsageError(f"cannot read {path} ({e.strerror or e})", param="profile") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"{path} is not TOML ({e})", param="profile") from None
    unknown = set(data) - {k.value for k in SceneKind}
    if unknown:
        raise UsageError(f"{path}: unknown scene kind table(s) {sorted(unknown)}", param="profile")
    return data


SECTIONS = tuple(f.name for f in dataclasses.fields(KindProfile) if f.name != "kind")


@dataclass(frozen=True)
class Settings:
    """What one run was told, resolved the same way by every command: the kind's built-in profile, then the
    `[<kind>.*]` tables of the `--profile` TOML, then the command line's values, each later one over the earlier.
    Built once at the CLI edge (cli.main.run_settings) and passed down whole; `resolve(kind)` gives the
    KindProfile a stage reads its sub-configs from, so a TOML line and its flag make the same run.

    overrides: section -> {field: value} from the command line (section one of SECTIONS); flags: (section, field)
    -> the flag's name, so a bad value is reported as the flag the user typed; command: what the user typed."""

    profile_file: Path | None = None
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    flags: dict[tuple[str, str], str] = field(default_factory=dict)
    command: tuple[str, ...] = ()  # the command line as typed (provenance), () for a library call

    def __post_init__(self):
        tables = {}
        if self.profile_file is not None:
            object.__setattr__(self, "profile_file", Path(self.profile_file))
            tables = _read_toml(self.profile_file)
            _check_tables(self.profile_file, tables)
        object.__setattr__(self, "_tables", tables)  # read once: every stage of the run sees the same file
        bad = set(self.overrides) - set(SECTIONS)
        if bad:
            raise UsageError(f"unknown settings section(s) {sorted(bad)} (known: {', '.join(SECTIONS)})")

    def resolve(self, kind: SceneKind | str | None) -> KindProfile:
        """The settings of one run on a scene of `kind` (None: a dataset of no known kind: the stages' own
        defaults and the command line's values; no TOML table applies)."""
        prof = DEFAULT_PROFILES[SceneKind(kind)] if kind is not None else KindProfile(None)
        if self.profile_file is not None and kind is not None:
            table = self._tables.get(SceneKind(kind).value)
            if table is not None:
                prof = override(prof, table, f"{self.profile_file}:[{SceneKind(kind).value}]")
        for section, values in self.overrides.items():
            sub = getattr(prof, section)
            for key, value in values.items():
                try:
                    sub = replace(sub, **{key: value})
                except UsageError as e:
                    raise UsageError(e.message, param=self.flags.get((section, key), f"{section}.{key}")) from None
            prof = replace(prof, **{section: sub})
        return prof

    def with_values(self, section: str, **values) -> "Settings":
        """These settings with more command-line values in `section` (checked when resolved)."""
        merged = {s: dict(v) for s, v in self.overrides.items()}
        merged.setdefault(section, {}).update(values)
        return replace(self, overrides=merged, flags={**self.flags, **{(section, k): k for k in values}})

    def record(self, kind: SceneKind | str | None) -> dict:
        """What a report or a container records of these settings: the TOML file, the command line's values and
        the resolved settings of `kind` (every field, JSON-ready)."""
        return {"kind": None if kind is None else SceneKind(kind).value,
                "profile_file": None if self.profile_file is None else str(self.profile_file),
                "command_line": {s: dict(v) for s, v in self.overrides.items()},
                "resolved": profile_dict(self.resolve(kind))}


def profile_changes(prof: KindProfile) -> dict:
    """A resolved profile where it differs from its kind's built-in one: section -> {field: value} (empty: the
    kind's defaults). What a container header carries (small, exact)."""
    base = profile_dict(DEFAULT_PROFILES[prof.kind] if prof.kind is not None else KindProfile(None))
    now = profile_dict(prof)
    out = {}
    for section in SECTIONS:
        diff = {k: v for k, v in now[section].items() if base[section].get(k) != v}
        if diff:
            out[section] = diff
    return out


def profile_dict(prof: KindProfile) -> dict:
    """A KindProfile as JSON-ready nested dicts (tuples as lists)."""
    def plain(x):
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, (tuple, list)):
            return [plain(v) for v in x]
        return getattr(x, "value", x)
    d = plain(prof)
    d.pop("kind", None)
    return d


def as_settings(settings: "Settings | Path | str | None") -> Settings:
    """A Settings from what a library caller passes: Settings as is, a TOML path, or None (the defaults)."""
    if isinstance(settings, Settings):
        return settings
    return Settings(profile_file=None if settings is None else Path(settings))


def _check_tables(path: Path, data: dict) -> None:
    """Every kind's table in the file is checked, not only the run's kind's (a typo in another table is an error
    too)."""
    for k in SceneKind:
        if k.value in data:
            override(DEFAULT_PROFILES[k], data[k.value], f"{path}:[{k.value}]")


def load_profile(kind: SceneKind, settings: "Settings | Path | None" = None) -> KindProfile:
    """The resolved settings of `kind`: its default profile, the TOML file's `[<kind>.*]` tables and the command
    line's values (`settings`: a Settings, or a TOML path, or None)."""
    return as_settings(settings).resolve(SceneKind(kind))


def with_particles(profile: KindProfile, particles: int | None) -> MCLConfig:
    """The kind's filter config, with `particles` where a library caller gives a count (None: the profile's, which
    holds the TOML's and the command line's value)."""
    return profile.filter if particles is None else replace(profile.filter, particles=particles)


def map_profile(scene: dict | None, settings: "Settings | Path | None" = None) -> KindProfile:
    """The resolved settings a map is compressed with: its kind read from the map's scene record (a map of no known
    kind: the stages' defaults with the command line's values)."""
    kind = (scene or {}).get("kind")
    return as_settings(settings).resolve(kind if kind in {k.value for k in SceneKind} else None)
