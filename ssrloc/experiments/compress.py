"""`ssrloc compress` and `ssrloc inspect`: object map -> `.ssrz` container, and a container's summary."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ssrloc.compression import (DEFAULT_VECTOR_CODE, SharedCodec, SSRConfig, build_container, byte_stats, decode_captions, fit,
                                from_bytes, get_method, load_text_codec, load_text_embedder, read_container, to_bytes)
from ssrloc.compression.budget import VALUE_KINDS, ObservationNoise, allocation_histogram, check_budget
from ssrloc.compression.container import is_portable_text_codec, text_codec_matches
from ssrloc.compression.maps import build_budget_container, decode_budget_vectors
from ssrloc.compression.records import record_bytes
from ssrloc.compression.ssr2 import SSR2Config, ViewSet
from ssrloc.core.errors import CodecError, ContainerError, MapError, ResultError, UsageError
from ssrloc.core.io import check_output, write_bytes_atomic
from ssrloc.core.types import Progress, progress_for
from ssrloc.mapping import ObjectMap
from ssrloc.mcl.filter import association_temperature

from .localize import CaptionCache, attach_codec, caption_codec, load_model
from .profile import KindProfile, Settings, map_profile
from .provenance import container_record
from .settings import DEFAULTS


@dataclass
class CompressSummary:
    out: str | None
    method: str
    dims: list[int]  # fitted sizes (image methods: quality levels)
    stored_dims: int
    bits: int
    objects: int
    bytes_per_object: dict[int, float]  # size -> payload (vector + caption) bytes per object
    vector_bytes: dict[int, float]
    caption_bytes: float
    file_bytes: int  # the container as written (at stored_dims)
    file_bytes_per_object: float
    record_overhead_bytes: int
    fixed_bytes: int  # header + codec parameters + counts + checksum
    train_s: float
    payload_bytes_per_object: float | None = None  # a budgeted container: its mean payload (vector field + caption)
    budget_bytes_per_object: float | None = None  # ... the budget it was given
    allocation: dict[str, int] | None = None  # ... how many objects got each option (dims, +caption)
    value: float | None = None  # ... the proxy the allocation maximised, as a share of the richest option's (logp:
    # the ratio of their geometric-mean association probabilities)
    fit: dict | None = None  # ssr2: {views it trained on, epoch kept, held-out views' R@1 at the PCA start and kept}


def compress_map(*, map_dir: Path | None = None, object_map: ObjectMap | None = None, method: str = DEFAULTS.method,
                 dims: list[int] = list(DEFAULTS.dims), bits: int = DEFAULTS.bits, out: Path | None = None,
                 seed: int = DEFAULTS.seed, lm: str = DEFAULTS.lm, text_model: str = DEFAULTS.text_model,
                 text_codec: str = DEFAULTS.text_codec, ssr_cfg: SSRConfig | None = None, overwrite: bool = False,
                 codec: SharedCodec | None = None, caption_cache: CaptionCache | None = None,
                 vector_code: str = DEFAULT_VECTOR_CODE, budget: float | None = None, budget_total: float | None = None,
                 budget_noise: ObservationNoise = ObservationNoise(), budget_rounds: int = 1,
                 budget_proxy: str = "richest", budget_observe: str = "auto", budget_value: str = "logp",
                 ssr2_cfg: SSR2Config | None = None, profile: "Settings | KindProfile | Path | None" = None,
                 progress: Progress = None) -> tuple[bytes, CompressSummary]:
    """Fit `method` on the map once for every size in `dims` and encode the map at the largest, or, with `budget`
    (mean payload bytes per object) or `budget_total` (payload bytes of the map), each object at the size and
    with or without its caption that a byte budget buys it (compression/budget.py). Captions go
    through `text_codec` (llmzip; raw, zlib, brotli, zstd for ablations), encoded once per caption set when a
    `caption_cache` is given. budget_rounds, budget_proxy: the allocator's rounds and first
    values (`maps.build_budget_container`); budget_observe: what the value proxy observes, "views" (the map's own
    single views; an error where it kept none), "fused" (each object's fused feature, perturbed by `budget_noise`)
    or "auto" (views where the map kept them, else fused); budget_value: "logp" (the log of the association
    probability) or "p" (the probability; `budget.option_values`). The defaults (auto:logp) were chosen on
    validation streets and rooms (README, "Byte budgets"). vector_code: arith (entropy-coded vectors, never longer) or fixed.
    profile: the run's Settings (the CLI's; or a TOML path), resolved for the map's kind (its scene record), or a
    KindProfile already resolved (eval's): how SSR and ssr2 train and the budget's association temperature (the kind's
    filter); ssr_cfg, ssr2_cfg: a library caller's configs over it. codec: a shared `.ssrc` codec
    (train_codec) used instead of fitting: method, sizes and bits are its own, and the container references
    it by identity instead of carrying its weights."""
    if codec is not None:
        method, dims, bits = codec.codec.name, list(codec.codec.dims), codec.codec.bits
    m = get_method(method)
    check_budget(m, budget, budget_total)
    if budget_observe not in BUDGET_OBSERVE:
        raise UsageError(f"{budget_observe!r}: the budget proxy observes {' or '.join(BUDGET_OBSERVE)}",
                         param="budget_observe")
    if budget_value not in VALUE_KINDS:
        raise UsageError(f"{budget_value!r}: a budget value is {' or '.join(VALUE_KINDS)}", param="budget_value")
    budgeted = budget is not None or budget_total is not None
    if budgeted and codec is not None:
        raise UsageError("a budgeted container carries its own codec (its records' sizes are its own); compress "
                         "without `codec`", param="budget")
    if out is not None:
        check_output(Path(out), what="out", overwrite=overwrite, inputs=[p for p in (map_dir,) if p is not None])
    omap = object_map if object_map is not None else ObjectMap.load(Path(map_dir))
    prof = profile if isinstance(profile, KindProfile) else map_profile(omap.scene, profile)
    ssr_cfg, ssr2_cfg = ssr_cfg or prof.ssr, ssr2_cfg or prof.ssr2
    if len(omap) == 0:
        raise ResultError(f"{map_dir or 'the map'}: the object map has no objects; nothing to compress")
    if (m.uses_caption or m.needs_text) and omap.caption_backend == "none":
        raise UsageError(f"{method} stores or embeds captions, and {map_dir or 'the map'} was mapped with `captions` "
                         "none; use an image-only method (full, pca-image, ae-image, jpeg, jp2, hyperprior) or map "
                         "with a captioner", param="method")
    if m.image and map_dir is not None and any(o.crop is None for o in omap.objects):
        missing = [o.id for o in omap.objects if o.crop is None]
        raise MapError(f"{map_dir}: {method} stores each object's crop, and "
                             + ("no object has one" if len(missing) == len(omap) else
                                f"{len(missing)} of {len(omap)} objects have none: " +
                                ", ".join(str(Path(map_dir) / 'crops' / f'{i}.png') for i in missing[:3]) +
                                (" …" if len(missing) > 3 else "")) + " (re-run `ssrloc map`)")
    if m.image and omap.feature_backend == "sim":
        raise UsageError(f"{method}: re-extracting features from decoded crops needs a pixel feature backend "
                         "(map with `features` efficientnet-lite0 or hf:<model>)", param="method")
    embedder = load_model(load_text_embedder, text_model, progress) if m.needs_text else None
    sizes = m.fit_sizes(dims, omap.features.shape[1], embedder.dim if embedder else None)
    if len(m.size_groups(sizes)) > 1:
        raise UsageError(f"{method} fits one {'quality' if m.image else 'model'} per size; give one size per container",
                         param="quality" if m.image else "dims")
    text_emb = embedder.embed(omap.captions) if embedder else None
    shared = codec
    if shared is not None:
        check_shared_codec(shared, omap.feature_backend, omap.features.shape[1], embedder)
        codec = shared.codec
    else:
        codec = fit(method, omap.features, text_emb, sizes, bits, ssr_cfg=ssr_cfg, seed=seed,
                    progress=progress_for(progress, f"fit {method}"), vector_code=vector_code,
                    views=map_views(omap, embedder) if m.uses_views else None, ssr2_cfg=ssr2_cfg)
    stored = max(codec.dims)
    tc = streams = None
    if m.uses_caption:
        tc = load_model(load_text_codec, text_codec, progress, lm=lm) if text_codec.startswith("llmzip") \
            else load_text_codec(text_codec)
        if caption_cache is not None:
            streams = caption_cache.encode(tc, omap.captions, progress)
    alloc = None
    if budgeted:
        if streams is None and tc is not None:
            streams = tc.encode_many(omap.captions, progress=progress_for(progress, "encode captions"))
        cfg = prof.filter  # the kind's filter's association temperature rule
        pv = None
        has_views = omap.views is not None and len(omap.views) > 0
        if budget_observe == "views" or (budget_observe == "auto" and has_views):
            if not has_views:
                raise UsageError(f"{map_dir or 'the map'} kept no single views (mapped with keep_views 0): the budget "
                                 "proxy cannot observe them; use budget_observe 'fused'", param="budget_observe")
            pv = map_views(omap, embedder)
        data, alloc = build_budget_container(
            omap, codec, budget * len(omap) if budget is not None else budget_total,
            tau=association_temperature(np.zeros((0, 1)), cfg.tau, cfg.tau_spread, similarity_std=1.0),
            rng=np.random.default_rng(seed), noise=budget_noise, text_codec=tc, text_embedder=embedder,
            map_text_emb=text_emb, caption_streams=streams, rounds=budget_rounds, proxy=budget_proxy, views=pv,
            value=budget_value, made_by=container_record(prof),
            progress=progress_for(progress, "encode kept captions"))
    else:
        data = build_container(omap, codec, stored, tc, embedder, text_emb, progress_for(progress, "encode captions"),
                               shared_identity=None if shared is None else shared.identity, caption_streams=streams,
                               made_by=None if shared is not None else container_record(prof))
    if out is not None:
        write_bytes_atomic(Path(out), data, overwrite=overwrite, inputs=[p for p in (map_dir,) if p is not None])
    cont = from_bytes(data)
    if shared is not None:
        cont = cont.with_codec(shared)
    full = byte_stats(cont)
    sizes = {int(c): byte_stats(cont.truncated(c)) for c in codec.dims} if m.nested and not budgeted else {stored: full}
    summary = CompressSummary(
        None if out is None else str(out), m.name, list(codec.dims), stored, codec.bits, len(omap),
        {c: round(s.payload_bytes, 3) for c, s in sizes.items()}, {c: round(s.vector_bytes, 3) for c, s in sizes.items()},
        round(full.caption_bytes, 3), full.file_bytes, round(full.file_bytes_per_object, 3), full.record_overhead_bytes,
        full.fixed_bytes, round(codec.train_s, 3))
    if "s2.fit" in codec.params:
        epoch, r0, r1, n = (float(x) for x in codec.params["s2.fit"])
        summary = replace(summary, fit={"views": int(n), "epoch": int(epoch), "held_r1_start": None if r0 < 0 else r0,
                                        "held_r1": None if r1 < 0 else r1})
    if alloc is not None:
        summary = replace(summary, payload_bytes_per_object=round(full.payload_bytes, 3),
                          budget_bytes_per_object=round(alloc.target_bytes / len(omap), 3), allocation=alloc.histogram,
                          value=round(alloc.value / alloc.richest_value if budget_value == "p"
                                      else float(np.exp((alloc.value - alloc.richest_value) / len(omap))), 4))
    return data, summary


BUDGET_OBSERVE = ("auto", "views", "fused")  # what the budget's value proxy observes (compress_map)


def parse_budget_proxy(text: str, param: str = "budget_proxy") -> tuple[str, str]:
    """'OBSERVE:VALUE' (e.g. 'views:logp') -> (budget_observe, budget_value) of compress_map; UsageError naming
    `param` otherwise."""
    parts = str(text).split(":")
    if len(parts) != 2 or parts[0] not in BUDGET_OBSERVE or parts[1] not in VALUE_KINDS:
        raise UsageError(f"{text!r} is not OBSERVE:VALUE (OBSERVE {' or '.join(BUDGET_OBSERVE)}, VALUE "
                         f"{' or '.join(VALUE_KINDS)})", param=param)
    return parts[0], parts[1]


def map_views(omap: ObjectMap, embedder):
    """The map's single views with their captions embedded (ssr2's training inputs, the budget proxy's
    observations), or None where it kept none; embedder None: no caption columns."""
    v = omap.views
    if v is None or len(v) == 0:
        return None
    text = embedder.embed(v.captions) if embedder is not None else np.zeros((len(v), 0), np.float32)
    return ViewSet(v.features, text, v.owner.astype(np.int64))


@dataclass
class AppendSummary:
    out: str
    objects: int  # records after the append
    appended: int  # new objects added as records
    updated: int  # records replaced by a re-observation (same object, within match_radius_m)
    untouched: int  # records whose bytes are unchanged (with LLMZip captions, a re-coded caption is a change)
    file_bytes: int
    bytes_per_object: float


def append_map(*, to: Path, map_dir: Path, codec: SharedCodec, match_radius_m: float = 0.5, lm: str = DEFAULTS.lm,
               text_model: str = DEFAULTS.text_model, progress: Progress = None) -> AppendSummary:
    """Grow the shared-codec container `to` by the objects of `map_dir`: an object whose centroid lies within
    `match_radius_m` of a record's (the nearest, each record at most once) is a re-observation and replaces that
    record in place (keeping its id); every other object is appended with a fresh id. Nothing is retrained and
    the codec identity is unchanged; untouched records keep their vectors and geometry byte for byte (captions are
    coded again as one set: a float LLMZip stream depends on the captions coded beside it; a portable one does not,
    so its untouched captions come back as the same bytes). The new container
    replaces the old one atomically: a killed append leaves the old file as it was."""
    if not (isinstance(match_radius_m, (int, float)) and 0 <= match_radius_m <= 1e3):
        raise UsageError(f"must be a distance in [0, 1000] metres, got {match_radius_m!r}", param="match_radius_m")
    to = Path(to)
    old = read_container(to)
    if not old.shared:
        raise UsageError(f"{to} carries its own codec; only a container of a shared codec (`codec`) can grow "
                         "without refitting", param="to")
    cont = old.with_codec(codec, str(to))
    omap = ObjectMap.load(Path(map_dir))
    check_shared_codec(codec, omap.feature_backend, omap.features.shape[1], None)
    if omap.caption_backend != cont.header["caption_backend"]:
        raise UsageError(f"{map_dir} has {omap.caption_backend} captions, {to} {cont.header['caption_backend']}",
                         param="append")
    data, _ = compress_map(object_map=omap, codec=codec, lm=lm, text_model=text_model, progress=progress)
    raw = from_bytes(data)
    for key in ("text_codec", "stored_dims"):
        if raw.header[key] != old.header[key]:
            raise UsageError(f"{to} has {key} {old.header[key]}, the appended objects {raw.header[key]} (another LM, "
                             "text codec or size)", param="append")
    new = raw.with_codec(codec)
    records = list(cont.records)
    tc = caption_codec(cont, lm, progress)
    texts = decode_captions(cont, tc, str(to), progress) if tc is not None else None
    centroids = np.array([r.centroid for r in records]).reshape(-1, 3)
    taken: set[int] = set()
    next_id = max(r.id for r in records) + 1
    updated = appended = 0
    for j, rec in enumerate(new.records):
        d = np.linalg.norm(centroids - rec.centroid, axis=1) if len(centroids) else np.zeros(0)
        d[list(taken)] = np.inf
        k = int(np.argmin(d)) if len(d) else -1
        if k >= 0 and d[k] <= match_radius_m:
            records[k] = replace(rec, id=records[k].id)
            taken.add(k)
            updated += 1
        else:
            records.append(replace(rec, id=next_id))
            next_id += 1
            appended += 1
            k = len(records) - 1
        if texts is not None:  # the caption of record k is now this object's (k == len(texts): a new record)
            texts[k:k + 1] = [omap.captions[j]]
    if texts is not None:
        # a float LLMZip stream depends on the captions coded beside it (in container order), so the merged set is
        # coded again as one (an independent code — the portable LLMZip, zlib — gives the same bytes again)
        streams = tc.encode_many(texts, progress=progress_for(progress, "encode captions"))
        records = [replace(r, caption=c) for r, c in zip(records, streams)]
    header = dict(old.header, objects=len(records))
    out = to_bytes(header, {}, records)
    from_bytes(out, str(to)).with_codec(codec, str(to))  # what is written reads back whole
    write_bytes_atomic(to, out, overwrite=True, inputs=[Path(map_dir)])
    before = {r.id: record_bytes(r) for r in old.records}
    untouched = sum(before.get(r.id) == record_bytes(r) for r in records)
    return AppendSummary(str(to), len(records), appended, updated, untouched, len(out),
                         round(byte_stats(from_bytes(out).with_codec(codec)).payload_bytes, 3))


@dataclass
class InspectSummary:
    ok: bool
    path: str
    method: str
    objects: int
    dims: int  # stored size
    fitted_dims: list[int]
    bits: int
    bytes_per_object: float
    vector_bytes: float
    caption_bytes: float
    file_bytes: int
    file_bytes_per_object: float
    record_overhead_bytes: int
    fixed_bytes: int
    weights_hash: str
    text_codec: str | None
    feature_backend: str
    captions_verified: bool = False  # every caption stream decoded and its checksum matched
    codec: str = "map"  # "map": the weights are inside; "shared": the .ssrc file it references
    payload_bytes_per_object: float | None = None  # a budgeted container: mean vector field + caption bytes
    allocation: dict[str, int] | None = None  # ... objects per option (dims, "+caption", "caption" alone)
    made_by: dict | None = None  # how it was made: version, commit, kind, settings changed from the kind's, digest
    text_codec_kernels: str | None = None  # the float kernels a float LLMZip coded its captions under


def check_shared_codec(shared: SharedCodec, feature_backend: str, feature_dim: int, embedder) -> None:
    """A shared codec applies only to features (and caption embeddings) from the backends it was trained on."""
    h = shared.header
    if h["feature_backend"] != feature_backend or h["feature_dim"] != feature_dim:
        raise UsageError(f"trained on {h['feature_backend']} features ({h['feature_dim']}-d); this map has "
                         f"{feature_backend} features ({feature_dim}-d)", param="codec")
    if embedder is not None and h["text_model"] != embedder.fingerprint:
        raise UsageError(f"trained with caption embeddings {str(h['text_model'])[:40]}, this is "
                         f"{embedder.fingerprint[:40]}", param="codec")


def inspect_container(path: Path, *, captions: bool = True, lm: str = DEFAULTS.lm, codec: Path | None = None,
                      progress: Progress = None) -> InspectSummary:
    """Validate a container exactly as decoding does (header, parameters, every record, and, with `captions`,
    every caption stream through its text codec, which loads the LM) and summarise it. A container of a
    shared codec needs that codec (`codec`) to be checked whole."""
    c = attach_codec(read_container(Path(path)), codec, str(path))
    if c.codec().weights_hash != c.header["weights_hash"]:
        raise ContainerError(f"{path}: codec weights hash mismatch (the parameters do not belong to this header)")
    allocation = None
    if c.budgeted:  # every record's option and vector, at its own size
        allocation = allocation_histogram(decode_budget_vectors(c, c.codec(), str(path))[0])
    elif not c.method.image:  # every stored vector decodes (an entropy-coded one has no fixed length to check)
        try:
            c.codec().decode_vectors([r.vector for r in c.records], c.dims)
        except CodecError as e:
            raise ContainerError(f"{path}: {e}") from None
    if captions and c.method.uses_caption:
        decode_captions(c, caption_codec(c, lm, progress), str(path), progress_for(progress, "decode captions"))
    s, h = byte_stats(c), c.header
    return InspectSummary(True, str(path), h["method"], len(c.records), h["stored_dims"], h["dims"], h["bits"],
                          round(s.payload_bytes, 3), round(s.vector_bytes, 3), round(s.caption_bytes, 3), s.file_bytes,
                          round(s.file_bytes_per_object, 3), s.record_overhead_bytes, s.fixed_bytes,
                          h["weights_hash"][:16], h["text_codec"], h["feature_backend"],
                          captions and c.method.uses_caption, c.header.get("codec", "map"),
                          round(s.payload_bytes, 3) if c.budgeted else None, allocation, h.get("made_by"),
                          h.get("text_codec_kernels"))


@dataclass
class RecodeSummary:
    out: str
    objects: int
    captions: int  # caption streams coded again
    coded_by: str  # the input's caption coder identity
    coder: str  # the output's (the portable coder)
    already_portable: bool  # the input's captions were the portable coder's already (copied as they are)
    caption_bytes_before: float  # mean caption stream bytes per record
    caption_bytes_after: float
    file_bytes: int


def recode_container(path: Path, out: Path, *, lm: str = DEFAULTS.lm, codec: Path | None = None,
                     overwrite: bool = False, progress: Progress = None) -> RecodeSummary:
    """Re-code a container's captions with the portable LLMZip coder (its streams decode on any machine): the
    captions are decoded with the coder that wrote them (a float coder's only under its own float kernels, a
    named error elsewhere), coded again, and written to `out` with the same records otherwise (vectors,
    geometry, ids, header, codec) and the new coder's identity. `out` is checked before any work and written
    atomically; the input is never touched."""
    path, out = Path(path), Path(out)
    check_output(out, what="out", overwrite=overwrite, inputs=[path])
    raw = read_container(path)
    c = attach_codec(raw, codec, str(path))
    if not c.method.uses_caption:
        raise UsageError(f"{path}: method {c.method.name} stores no captions; nothing to re-code", param="container")
    old = caption_codec(c, lm, progress)
    portable = load_model(load_text_codec, "llmzip", progress, lm=lm)
    stored = c.header["text_codec"]
    kept = [i for i, r in enumerate(c.records) if r.caption or not c.budgeted]
    before = float(np.mean([len(r.caption) for r in c.records])) if c.records else 0.0
    if is_portable_text_codec(stored):
        if not text_codec_matches(stored, portable.identity):
            raise ContainerError(f"{path}: its captions were coded by the portable coder {stored}, this one is "
                                 f"{portable.identity} (another LM or settings); refusing to re-code")
        data = to_bytes(raw.header, raw.params, raw.records)
        write_bytes_atomic(out, data, overwrite=overwrite, inputs=[path])
        return RecodeSummary(str(out), len(c.records), 0, stored, portable.identity, True, before, before, len(data))
    texts = decode_captions(c, old, str(path), progress_for(progress, "decode captions"))
    streams = portable.encode_many([texts[i] for i in kept], progress=progress_for(progress, "encode captions"))
    records = list(raw.records)
    for i, s in zip(kept, streams):
        records[i] = replace(records[i], caption=s)
    header = {k: v for k, v in raw.header.items() if k != "text_codec_kernels"}
    header["text_codec"] = portable.identity
    data = to_bytes(header, raw.params, records)
    back = from_bytes(data, str(out))  # what is written reads back whole, and its captions are the same texts
    if decode_captions(attach_codec(back, codec, str(out)), portable, str(out)) != texts:
        raise CodecError(f"{out}: the re-coded captions do not decode to the originals (not written)")
    write_bytes_atomic(out, data, overwrite=overwrite, inputs=[path])
    after = float(np.mean([len(r.caption) for r in records])) if records else 0.0
    return RecodeSummary(str(out), len(records), len(streams), stored, portable.identity, False, before, after, len(data))
