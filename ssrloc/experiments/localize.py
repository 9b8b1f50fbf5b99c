"""`ssrloc localize`: decode a container, perceive a query traversal, run the particle filter."""

from __future__ import annotations

import base64
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssrloc.compression import (Container, DecodedMap, decode_captions, decode_container, is_portable_text_codec,
                                load_text_codec, load_text_embedder, read_codec, read_container)
from ssrloc.core.config import check_value
from ssrloc.core.errors import ContainerError, OutputError, ResultError, UsageError
from ssrloc.core.io import atomic_output, check_output
from ssrloc.core.types import FrameObservations, LocalizationMode, Progress, Sequence, progress_for
from ssrloc.mapping import make_caption_backend, make_feature_backend, make_segmenter, perceive_sequence
from ssrloc.mapping.features import check_device
from ssrloc.mcl import FilterMap, LocalizationResult, QueryFrame, localize, unexplained_share, write_trajectories
from ssrloc.mcl.filter import MCL_RULES
from ssrloc.mcl.viz import RerunLogger
from ssrloc.scenes import Dataset, load_dataset

from .cache import feature_cache_dir, keep_cached, read_cached
from .profile import KindProfile, Settings, load_profile, with_particles
from .settings import DEFAULTS


def parse_mode(mode: LocalizationMode | str, param: str = "mode") -> LocalizationMode:
    try:
        return LocalizationMode(mode)
    except ValueError:
        raise UsageError(f"unknown mode {mode!r}; choose one of {', '.join(m.value for m in LocalizationMode)}",
                         param=param) from None


def check_particles(particles: int | None) -> int | None:
    """The filter's own rule for `particles` (its working memory grows with particles x observations x
    candidates); None: the profile's count, checked where it is resolved."""
    return None if particles is None else check_value("particles", particles, MCL_RULES["particles"])


@dataclass
class Perceived:
    """A query traversal perceived once (detections, features, captions), reused by every run."""

    dataset: Dataset
    sequence: Sequence
    observations: list[FrameObservations]
    profile: KindProfile


def open_query(dataset: Path, traversal: str | None, profile: Settings | Path | None = None) -> tuple[Dataset, Sequence, KindProfile]:
    """Load the dataset and pick the query traversal (cheap: no model is loaded); `profile`: the run's Settings
    (or a TOML path), resolved for the dataset's kind."""
    ds = load_dataset(Path(dataset))
    seq = ds.traversal(traversal, "query")
    return ds, seq, load_profile(ds.kind, profile)


def perceive_query(ds: Dataset, seq: Sequence, prof: KindProfile, *, features: str = DEFAULTS.features,
                   captions: str = DEFAULTS.captions, segmenter: str = DEFAULTS.segmenter, seed: int = DEFAULTS.seed,
                   embedder=None, device: str = DEFAULTS.device, progress: Progress = None,
                   feature_cache: Path | None = None) -> Perceived:
    obs = perceive_sequence(seq, make_segmenter(segmenter, ds.truth, seq.name),
                            make_feature_backend(features, ds.truth, device, cache=feature_cache_dir(feature_cache),
                                                 sim=prof.sensor),
                            make_caption_backend(captions, ds.truth, device=device), prof.perception,
                            np.random.default_rng(seed + 1000), embedder=embedder, progress=progress_for(progress, "observe"))
    if not any(len(o) for o in obs):
        raise ResultError(f"{ds.root}: no detections in any frame of '{seq.name}' (check depth, intrinsics, segmenter)")
    return Perceived(ds, seq, obs, prof)


def perceived_observations(dataset: Path, profile: Settings | Path | None, features: str, captions: str,
                           segmenter: str) -> list[FrameObservations]:
    """The query traversal's observations without caption embeddings, as `perceive_query` makes them: a
    module-level call for a worker process (`eval` perceives the query there while it maps)."""
    ds, seq, prof = open_query(dataset, None, profile)
    return perceive_query(ds, seq, prof, features=features, captions=captions, segmenter=segmenter).observations


@dataclass
class CaptionCache:
    """Caption streams by caption set, and decoded captions by container caption identity: a scene's captions
    are encoded once per text codec (every caption method stores the same streams) and each container's
    captions are decoded once, reused across dims, modes and seeds. `encodes` / `decodes` count the real work.
    folder: also kept there across processes (eval's cache, cache.py): streams by the codec's identity, the float
    kernels they were coded under and the caption set; decoded captions by the container's caption identity (a
    lossless decode that passed its checks is the captions themselves, whichever machine decoded it)."""

    streams: dict[tuple[str, str], list[bytes]] = field(default_factory=dict)
    captions: dict[str, list[str]] = field(default_factory=dict)
    encodes: int = 0
    decodes: int = 0
    folder: Path | None = None

    def _file(self, kind: str, key: str) -> Path | None:
        return None if self.folder is None else self.folder / kind / f"{hashlib.sha256(key.encode()).hexdigest()}.json"

    def encode(self, text_codec, texts: list[str], progress: Progress = None) -> list[bytes]:

        key = (text_codec.identity, hashlib.sha256("\x00".join(texts).encode()).hexdigest())
        if key not in self.streams:
            path = self._file("streams", f"{key[0]}\x00{getattr(text_codec, 'kernels', None)}\x00{key[1]}")
            kept = read_cached(path)
            try:
                streams = [base64.b64decode(b, validate=True) for b in kept] if len(kept) == len(texts) else None
            except (TypeError, ValueError):  # not a list of base64 strings: coded again
                streams = None
            if streams is not None:
                self.streams[key] = streams
            else:
                self.streams[key] = text_codec.encode_many(texts, progress=progress_for(progress, "encode captions"))
                self.encodes += 1
                keep_cached(path, [base64.b64encode(b).decode() for b in self.streams[key]])
        return self.streams[key]

    def get(self, container: Container, text_codec, name: str, progress: Progress = None) -> list[str]:
        key = container.caption_key()
        if key not in self.captions:
            path = self._file("decoded", key)
            kept = read_cached(path)
            if isinstance(kept, list) and all(isinstance(c, str) for c in kept):
                self.captions[key] = kept
            else:
                self.captions[key] = decode_captions(container, text_codec, name, progress_for(progress, "decode captions"))
                self.decodes += 1
                keep_cached(path, self.captions[key])
        return self.captions[key]


def attach_codec(container: Container, codec: Path | None, name: str) -> Container:
    """A container with its shared codec attached (--codec), or as it is; a shared container without its
    codec, or a codec given to a container that carries its own, is a named error."""
    if codec is not None:
        return container.with_codec(read_codec(Path(codec)), name)
    if container.shared:
        raise ContainerError(f"{name}: its codec is the shared codec {container.header['codec_identity'][:16]}, "
                             "which it does not carry; pass the .ssrc file as `codec`")
    return container


def load_model(loader, name: str, progress: Progress = None, **kw):
    """loader(name, **kw) under a one-step progress bar (model loads are one opaque call; the LM takes ~20 s)."""
    bar = progress_for(progress, f"load {kw.get('lm', name)}")
    if bar:
        bar(0, 1)
    model = loader(name, **kw)
    if bar:
        bar(1, 1)
    return model


def caption_codec(container: Container, lm: str = DEFAULTS.lm, progress: Progress = None):
    """The text codec a container's captions were coded with (None when it stores none)."""
    if not container.method.uses_caption:
        return None
    tc = container.header["text_codec"]
    named = {"raw-utf8": "raw", "zlib": "zlib", "brotli": "brotli", "zstd": "zstd"}.get(tc)
    if named:
        return load_text_codec(named)
    # the portable coder for its own containers, the float coder for a container of the float coder
    return load_model(load_text_codec, "llmzip" if is_portable_text_codec(tc) else "llmzip-float", progress, lm=lm)


def decode_map(container: Container, dims: int | None = None, *, lm: str = DEFAULTS.lm,
               text_model: str = DEFAULTS.text_model, cache: CaptionCache | None = None, name: str = "map",
               device: str = DEFAULTS.device, progress: Progress = None) -> DecodedMap:
    """Decode with the models the container needs (LLMZip + text embedder, a pixel backend), loaded once."""
    m = container.method
    text_codec = caption_codec(container, lm, progress)
    embedder = load_model(load_text_embedder, text_model, progress) if m.uses_caption else None
    extractor = None
    if m.image:
        if container.header["feature_backend"] == "sim":
            raise UsageError(f"{name}: {m.name} re-extracts features from pixels; map with --features "
                             "efficientnet-lite0 or hf:<model> (the sim sensor model has no pixels to read)")
        extractor = make_feature_backend(container.header["feature_backend"], device=device)
    captions = (cache or CaptionCache()).get(container, text_codec, name, progress) if m.uses_caption else None
    return decode_container(container, dims, text_codec=text_codec, text_embedder=embedder, extractor=extractor,
                            captions=captions, name=name)


def filter_map(decoded) -> FilterMap:
    """A decoded map (or a control's) as the filter reads it."""
    codec = getattr(decoded, "codec", None)
    return FilterMap(np.asarray(decoded.centroids, np.float64).reshape(-1, 3),
                     np.asarray(decoded.extents, np.float64).reshape(-1, 3), np.asarray(decoded.match, np.float32),
                     tuple(decoded.captions), getattr(decoded, "similarity_std", None),
                     None if codec is None else codec.method.association_spread)


def shared_query(decoded, features: np.ndarray, caption_emb: np.ndarray | None, shared: dict | None, tag) -> np.ndarray:
    """decoded.query(features, caption_emb); with `shared` (a dict kept across the maps of one traversal), a codec
    whose sizes are prefixes of one projection (SSR) computes it once per `tag` (these observations) for every
    size: the same numbers."""
    codec = getattr(decoded, "codec", None)
    if shared is None or codec is None or not codec.method.prefix_projection or decoded.layout is not None:
        return decoded.query(features, caption_emb)
    named = shared.get(id(codec))  # its weights' hash, once per codec object (held here: the id stays its own)
    if named is None or named[0] is not codec:
        named = shared[id(codec)] = (codec, codec.weights_hash)
    key = (named[1], tag)
    if key not in shared:
        shared[key] = codec.full_projection(features, caption_emb)
    return decoded.query(features, caption_emb, full=shared[key])


def query_frames(decoded, observations: list[FrameObservations], shared: dict | None = None) -> list[QueryFrame]:
    """Every frame's observations turned into match vectors comparable with `decoded`'s, once (shared: as
    `shared_query`, tagged by frame). The per-frame products are small: one BLAS thread (the same numbers; a
    second thread mostly waits, and beside the filter's worker processes it made them 4x slower)."""
    from threadpoolctl import threadpool_limits

    m = decoded.match.shape[1]
    with threadpool_limits(1, user_api="blas"):
        if getattr(decoded, "by_truth", False):  # the oracle control: by ground-truth instance id
            return [QueryFrame(o.centroids_cam, decoded.truth_query(o.gt_ids)) for o in observations]
        return [QueryFrame(o.centroids_cam, shared_query(decoded, o.features, o.caption_emb, shared, ("frame", i))
                           if len(o) else np.zeros((0, m), np.float32)) for i, o in enumerate(observations)]


def run_localization(perceived: Perceived, decoded, *, particles: int | None = None,
                     seed: int = DEFAULTS.seed, mode: LocalizationMode | str = DEFAULTS.mode, observe: bool = True,
                     rrd: str | None = None, spawn: bool = False, frames: list[QueryFrame] | None = None,
                     progress: Progress = None) -> LocalizationResult:
    """One filter run. `decoded`: a DecodedMap or a control map (controls.py); `frames`: its query frames when
    already computed; observe=False: odometry only; particles None: the profile's."""
    prof = perceived.profile
    logger = RerunLogger(rrd, spawn) if (rrd or spawn) else None
    frames = frames if frames is not None else query_frames(decoded, perceived.observations)
    return localize(perceived.sequence, frames, filter_map(decoded), with_particles(prof, check_particles(particles)),
                    np.random.default_rng(seed), mode=mode, logger=logger,
                    success_threshold_m=prof.eval.success_threshold_m, observe=observe,
                    progress=progress_for(progress, "localize"))


def map_use_notes(updated: float, unmapped: float, unexplained: float | None, ev, map_name: str = "the map") -> list[str]:
    """What a run's figures say of the map's part in it: a note where the filter hardly used the map (updates on
    < 10 % of frames, > 90 % of the observations gated as unmapped: its APE is then dead reckoning's) and where the
    map does not explain what the robot saw (EvalProfile.wrong_map_share: a map of another scene, or a run that
    never found its place)."""
    notes = []
    if updated < 0.10:
        notes.append(f"the map was hardly used: observation updates on {100 * updated:.0f}% of frames (the APE is "
                     "mostly dead reckoning's)")
    if unmapped > 0.90:
        notes.append(f"{100 * unmapped:.0f}% of the observations were gated as unmapped: the filter ran on odometry")
    if unexplained is not None and np.isfinite(unexplained) and unexplained > ev.wrong_map_share:
        notes.append(f"{map_name} does not explain the observations: {100 * unexplained:.0f}% have no map object that "
                     f"looks like them within {ev.match_radius_m:g} m of where they land under the run's estimate (a "
                     f"right map of this kind: below {100 * ev.wrong_map_share:.0f}%) — is it this scene's map, and "
                     "did the run find its place?")
    return notes


@dataclass
class LocalizeSummary:
    ape_rmse_m: float
    rot_err_deg: float
    success_rate: float
    convergence_frame: int
    frames: int
    ms_per_update: float
    method: str
    dims: int
    bytes_per_object: float
    file_bytes_per_object: float
    traversal: str
    mode: str
    frames_to_converge: int  # from the start (global) or the kidnapping (kidnapped); -1: never
    tilt_source: str  # roll/pitch from the measured gravity, or the ground truth when the dataset has none
    coverage: float  # share of frames whose true position lies in the particle cloud's 95 % region
    p95_error_m: float  # 95th percentile of the position error
    jumps: int  # frames where the estimate moved > 2 m further than the camera did
    updated: float  # share of frames with an observation update (AMCL gating, frames without detections)
    unmapped: float = 0.0  # share of the traversal's observations the unmapped gate left out (tracking)
    unexplained: float | None = None  # share of observations landing (under the estimate) far from every map object
    motion_source: str = ""  # where the filter's motion noise came from (mcl.filter.motion_from_odometry)
    note: str | None = None
    trajectories: list[str] | None = None
    rrd: str | None = None
    rrd_bytes_per_frame: float | None = None


def localize_dataset(*, dataset: Path, map_path: Path, dims: int | None = None, particles: int | None = None,
                     features: str = DEFAULTS.features, captions: str = DEFAULTS.captions,
                     segmenter: str = DEFAULTS.segmenter, traversal: str | None = None, seed: int = DEFAULTS.seed,
                     mode: LocalizationMode | str = DEFAULTS.mode, rrd: Path | None = None, spawn: bool = False,
                     traj_out: Path | None = None, lm: str = DEFAULTS.lm, text_model: str = DEFAULTS.text_model,
                     profile: Settings | Path | None = None, overwrite: bool = False, device: str = DEFAULTS.device,
                     codec: Path | None = None, progress: Progress = None) -> LocalizeSummary:
    """Arguments, outputs and the dataset are validated before any model is loaded. profile: the run's Settings
    (the CLI's) or a TOML path; particles: a count over the profile's (None: the profile's)."""
    check_particles(particles)
    check_device(device)
    mode = parse_mode(mode)
    inputs = [Path(dataset), Path(map_path)]
    if rrd is not None:
        check_output(Path(rrd), what="rrd", overwrite=overwrite, inputs=inputs)
    traj_paths = [Path(f"{traj_out}.{t}.{f}") for t in ("est", "gt") for f in ("tum", "kitti")] if traj_out else []
    for p in traj_paths:
        check_output(p, what="traj_out", overwrite=overwrite, inputs=inputs)
    ds, seq, prof = open_query(Path(dataset), traversal, profile)
    container = attach_codec(read_container(Path(map_path)), codec, str(map_path))
    if container.header["feature_backend"] != features:
        raise UsageError(f"{map_path} holds vectors of {container.header['feature_backend']} features; the query's "
                         f"must come from the same backend, not {features}", param="features")
    if dims is not None:
        container.truncated(dims)  # validates --dims before the models load
    decoded = decode_map(container, dims, lm=lm, text_model=text_model, name=str(map_path), device=device,
                         progress=progress)
    if len(decoded.ids) == 0:
        raise ResultError(f"{map_path}: the container holds no objects; there is nothing to localize against")
    embedder = load_text_embedder(text_model) if container.method.needs_text else None
    perceived = perceive_query(ds, seq, prof, features=features, captions=captions, segmenter=segmenter, seed=seed,
                               embedder=embedder, device=device, progress=progress)
    frames = query_frames(decoded, perceived.observations)
    if rrd is not None:
        with atomic_output(Path(rrd), what="rrd", overwrite=overwrite, inputs=inputs) as tmp:
            try:
                res = run_localization(perceived, decoded, particles=particles, seed=seed, mode=mode,
                                       rrd=str(tmp), spawn=spawn, frames=frames, progress=progress)
            except OutputError as e:  # name the output the user gave, not its temporary
                raise OutputError(str(e).replace(str(tmp), str(rrd)), param=None) from None
    else:
        res = run_localization(perceived, decoded, particles=particles, seed=seed, mode=mode, spawn=spawn,
                               frames=frames, progress=progress)
    m = res.metrics
    if not math.isfinite(m.ape_rmse_m):
        raise ResultError(f"{map_path}: localization produced a non-finite estimate (APE {m.ape_rmse_m})")
    written = None
    if traj_out:
        written = [str(p) for p in write_trajectories(Path(traj_out), res, overwrite=overwrite)]
    out = LocalizeSummary(round(m.ape_rmse_m, 4), round(m.rot_err_deg, 3), round(m.success_rate, 4), m.convergence_frame,
                          m.frames, round(res.ms_per_update, 3), decoded.codec.name, decoded.dims,
                          round(decoded.bytes.payload_bytes, 3), round(decoded.bytes.file_bytes_per_object, 3), seq.name,
                          LocalizationMode(mode).value, m.frames_to_converge, res.tilt_source, round(m.coverage, 4),
                          round(m.p95_m, 4), m.jumps, round(float(res.updated.mean()), 4),
                          round(float(res.gated.sum()) / max(sum(len(perceived.observations[f]) for f in res.frames), 1), 4),
                          motion_source=res.motion_source, trajectories=written,
                          rrd=None if rrd is None else str(rrd),
                          rrd_bytes_per_frame=None if rrd is None else round(Path(rrd).stat().st_size / m.frames, 1))
    out.unexplained = round(unexplained_share(res, frames, filter_map(decoded), prof.eval.match_radius_m), 4)
    notes = map_use_notes(out.updated, out.unmapped, out.unexplained, prof.eval, str(map_path))
    if len(ds.traversals) == 1:
        notes.append("the dataset has one traversal: the query is the same frames as the map")
    elif seq is ds.traversal(None, "map"):
        notes.append(f"'{seq.name}' is the traversal the map is built from: the filter sees the very frames that "
                     "made the map (an optimistic APE, not a localization result)")
    if "odometry synthesized" in seq.source:
        notes.append(f"'{seq.name}' has no odometry.txt: odometry was synthesized from its ground-truth poses with "
                     "the default drift (seed 0)")
    out.note = "; ".join(notes) or None
    return out
