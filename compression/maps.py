"""Whole maps through a codec: an object map into a `.ssrz` container (`build_container`), and a container
back into what the filter compares (`decode_container` -> `DecodedMap`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ssrloc.core.errors import CodecError, ContainerError, UsageError

from .budget import (MAX_SIZES, TAG_BYTES, ObservationNoise, Option, allocate, allocate_consistent, allocation_histogram, blocks,
                     map_rows, option_scales, option_values, options_for, pack_vector, query_rows, scales_from_json,
                     scales_to_json, unpack_vector)
from .container import ByteStats, Container, byte_stats, is_portable_text_codec, text_codec_matches, to_bytes
from .methods import MapCodec
from .quantize import vector_bytes
from .records import Record
from .ssr2 import ViewSet


class MapLike(Protocol):
    """What `build_container` reads of an object map (mapping.ObjectMap satisfies it)."""

    objects: list  # each with .id, .centroid (3,), .extent (3,), .crop (h, w, 3) uint8 | None
    features: np.ndarray  # (N, D)
    captions: list[str]
    feature_backend: str
    caption_backend: str


def build_container(object_map: MapLike, codec: MapCodec, dims: int, text_codec=None, text_embedder=None,
                    map_text_emb: np.ndarray | None = None, progress=None, shared_identity: str | None = None,
                    caption_streams: list[bytes] | None = None, made_by: dict | None = None) -> bytes:
    """Encode a map with a fitted codec at `dims` (image methods: the quality level); captions through
    `text_codec` when the method stores them (or `caption_streams`, the same captions already encoded by that
    codec). shared_identity: the codec is this `.ssrc` file, which the container references by its identity
    instead of carrying the weights."""
    m = codec.method
    if m.image:
        missing = [o.id for o in object_map.objects if o.crop is None]
        if missing:
            what = "no stored crops" if len(missing) == len(object_map.objects) else \
                f"no stored crop for {len(missing)} of {len(object_map.objects)} objects (ids {missing[:5]}" + \
                ("…" if len(missing) > 5 else "") + ")"
            raise ContainerError(f"{m.name}: the object map has {what} (re-run `ssrloc map`)")
        vectors = codec.encode_images([o.crop for o in object_map.objects], dims)
    else:
        vectors = codec.encode_vectors(object_map.features, map_text_emb, dims)
    if m.uses_caption:
        if text_codec is None or text_embedder is None:
            raise UsageError(f"{m.name} stores captions: pass a text codec and a text embedder", param="text_codec")
        captions = caption_streams if caption_streams is not None else \
            text_codec.encode_many(object_map.captions, progress=progress)
        if len(captions) != len(object_map.objects):
            raise UsageError(f"{len(captions)} caption streams for {len(object_map.objects)} objects",
                             param="caption_streams")
    else:
        captions = [b""] * len(object_map.objects)
    header = _header(object_map, codec, dims, text_codec, text_embedder, shared_identity, made_by)
    records = [Record(o.id, o.centroid, o.extent, v, c) for o, v, c in zip(object_map.objects, vectors, captions)]
    return to_bytes(header, {} if shared_identity is not None else codec.params, records)


def _header(object_map: MapLike, codec: MapCodec, dims: int, text_codec, text_embedder, shared_identity,
            made_by: dict | None = None) -> dict:
    m = codec.method
    header = {
        "format": "ssrz", "method": m.name, "dims": list(codec.dims), "stored_dims": int(dims), "bits": codec.bits,
        "feature_dim": codec.feature_dim, "text_weight": codec.text_weight, "weights_hash": codec.weights_hash,
        "text_codec": text_codec.identity if m.uses_caption else None,
        "text_model": text_embedder.fingerprint if m.uses_caption else None,
        "feature_backend": object_map.feature_backend, "caption_backend": object_map.caption_backend,
        "objects": len(object_map.objects), "codec": "map" if shared_identity is None else "shared",
        "vector_code": codec.vector_code,
    }
    if shared_identity is not None:
        header["codec_identity"] = shared_identity
    if m.uses_caption and getattr(text_codec, "kernels", None):  # LLMZip: under which float kernels it coded
        header["text_codec_kernels"] = text_codec.kernels
    if made_by is not None:  # how it was made (settings, version, commit): what `inspect` shows
        header["made_by"] = made_by
    return header


@dataclass
class Allocation:
    """What `build_budget_container` chose: per object its option, and the proxy it maximised."""

    choices: list[Option]
    value: float  # Σ w_i p_i(o_i) (budget.py)
    richest_value: float  # the same at the richest option for every object
    target_bytes: float

    @property
    def histogram(self) -> dict[str, int]:
        return allocation_histogram(self.choices)


PROXY_STARTS = {"uniform": (None,), "richest": ("richest",), "both": (None, "richest")}  # allocate_consistent's


def build_budget_container(object_map: MapLike, codec: MapCodec, budget_total: float, *, tau: float,
                           rng: np.random.Generator, noise: ObservationNoise = ObservationNoise(), text_codec=None,
                           text_embedder=None, map_text_emb: np.ndarray | None = None,
                           caption_streams: list[bytes] | None = None, rounds: int = 1, proxy: str = "richest",
                           views: ViewSet | None = None, value: str = "p", progress=None,
                           made_by: dict | None = None) -> tuple[bytes, Allocation]:
    """Encode a map under a byte budget (budget.py): `budget_total` payload bytes for the whole map (vector fields
    with their tag byte + caption streams). `caption_streams`: every caption already coded by `text_codec`
    (their lengths are the caption costs; the kept captions are coded again as one set). tau: the filter's
    association temperature on standardized similarities (the value proxy's τ); rng, noise: the proxy's simulated
    views (budget.py); rounds: allocation rounds, each valuing the options against the previous round's allocation
    (`budget.allocate_consistent`); proxy: the first round's values, "uniform" (each option valued as in a map
    stored uniformly at it), "richest" (every other object at its richest option, the first budgets' proxy) or
    "both" (each start, the better realised allocation kept); views: the map's single views as the proxy's
    observations (None: each object's fused feature, perturbed by `noise`); value: "p" or "logp"
    (`budget.option_values`)."""
    if proxy not in PROXY_STARTS:
        raise UsageError(f"{proxy!r} is not a value proxy ({', '.join(PROXY_STARTS)})", param="proxy")
    if not (isinstance(rounds, int) and rounds >= 1):
        raise UsageError(f"allocation rounds must be an integer >= 1, got {rounds!r}", param="rounds")
    m = codec.method
    if m.image or not m.nested:
        raise UsageError(f"{m.name} is not a nested vector method; a budget has no sizes to choose", param="budget")
    n = len(object_map.objects)
    if m.uses_caption and (text_codec is None or text_embedder is None or map_text_emb is None):
        raise UsageError(f"{m.name} stores captions: pass a text codec, a text embedder and the caption embeddings",
                         param="text_codec")
    options = options_for(codec.dims, m.uses_caption)
    sizes = sorted({o.dims for o in options})
    if len(sizes) > MAX_SIZES:
        raise UsageError(f"{len(sizes)} sizes; a budgeted container holds at most {MAX_SIZES}", param="dims")
    # an object at c stores what a uniform map cut to c stores: the prefix of its largest vector (Container.truncated)
    full = codec.encode_vectors(object_map.features, map_text_emb, max(sizes))
    if codec.entropy:
        levels = codec.decode_levels(full, max(sizes))
        blobs = {c: codec.encode_levels(levels[:, :c]) for c in sizes if c}
    else:
        blobs = {c: [b[:vector_bytes(c, codec.bits)] for b in full] for c in sizes if c}
    decoded = {c: codec.decode_vectors(b, c) for c, b in blobs.items()}
    decoded[0] = np.zeros((n, 0), np.float32)
    streams = None
    if m.uses_caption:
        streams = caption_streams if caption_streams is not None else \
            text_codec.encode_many(object_map.captions, progress=progress)
    cap_len = np.array([len(s) for s in streams]) if streams is not None else np.zeros(n)
    costs = np.array([[TAG_BYTES + (len(blobs[o.dims][i]) if o.dims else 0) + (cap_len[i] if o.caption else 0)
                       for o in options] for i in range(n)], float)
    det = np.array([max(1, int(getattr(o, "n_detections", 1))) for o in object_map.objects], float)
    text_dim = None if map_text_emb is None else map_text_emb.shape[1]
    scales = option_scales(codec, options, decoded, map_text_emb, text_dim)

    def value_of(others):  # the proxy with the other objects where an allocation puts them (budget.py)
        return option_values(codec, options, object_map.features, map_text_emb, decoded, det / det.mean(), tau, scales,
                             noise, rng, others=others if others is None or isinstance(others, str)
                             else [options[k] for k in others], views=views, value=value)

    _, values = allocate_consistent(costs, value_of, float(budget_total), rounds, starts=PROXY_STARTS[proxy])
    target = float(budget_total)
    for _ in range(4):  # kept captions are coded as one set: their streams can differ a little from the lengths used
        choice = allocate(costs, values, target)
        picked = [options[k] for k in choice]
        kept = [i for i, o in enumerate(picked) if o.caption]
        caps = [b""] * n
        if kept:
            coded = text_codec.encode_many([object_map.captions[i] for i in kept], progress=progress)
            for i, c in zip(kept, coded):
                caps[i] = c
        vecs = [pack_vector(o, sizes, blobs[o.dims][i] if o.dims else b"") for i, o in enumerate(picked)]
        spent = sum(len(v) + len(c) for v, c in zip(vecs, caps))
        if spent <= budget_total:
            break
        target -= spent - budget_total
    else:
        raise CodecError(f"budget {budget_total:.0f} bytes: the kept captions' streams kept exceeding it")
    header = _header(object_map, codec, max(codec.dims), text_codec, text_embedder, None, made_by)
    header["budget"] = {"sizes": sizes, "target_bytes": float(budget_total), "scales": scales_to_json(scales)}
    records = [Record(o.id, o.centroid, o.extent, v, c) for o, v, c in zip(object_map.objects, vecs, caps)]
    k_rich = max(range(len(options)), key=lambda k: (options[k].dims, options[k].caption))
    alloc = Allocation(picked, float(values[np.arange(n), choice].sum()), float(values[:, k_rich].sum()),
                       float(budget_total))
    return to_bytes(header, codec.params, records), alloc


@dataclass
class DecodedMap:
    """What the filter uses. centroids, extents : (N, 3); match : (N, M) unit rows; vectors : (N, c) for vector
    methods, None for image methods (whose match rows are features re-extracted from the decoded crops)."""

    ids: np.ndarray
    centroids: np.ndarray
    extents: np.ndarray
    vectors: np.ndarray | None
    captions: list[str]
    match: np.ndarray
    codec: MapCodec
    dims: int
    bytes: ByteStats
    choices: list[Option] | None = None  # a budgeted map: each object's option (budget.py)
    layout: list | None = None  # ... and its match space's blocks

    @property
    def similarity_std(self) -> float | None:
        """The spread of observation-to-map similarities where the map fixes it: a budgeted map's are
        standardized per option (budget.py), so 1; None for a uniform map (the filter measures it)."""
        return None if self.choices is None else 1.0

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None, full: np.ndarray | None = None) -> np.ndarray:
        """Live observations (K, D) -> (K, M) match vectors comparable with `match`. full: the codec's
        `full_projection` of these features, where the caller has it (maps at several sizes share it)."""
        if self.layout is not None:
            return query_rows(self.codec, features, caption_emb, self.layout)
        return self.codec.query(features, caption_emb, self.dims, full)


def decode_captions(container: Container, text_codec, name: str = "container", progress=None) -> list[str]:
    """The container's captions as text (methods that store them), or empty strings. progress(done, total)."""
    if not container.method.uses_caption:
        return [""] * len(container.records)
    if text_codec is None:
        raise ContainerError(f"{name}: method {container.method.name} needs a text codec to decode")
    stored = container.header["text_codec"]
    if not text_codec_matches(stored, text_codec.identity):
        def family(ident):
            return "the portable coder" if is_portable_text_codec(ident) else "a float coder" \
                if ident not in ("raw-utf8", "zlib", "brotli", "zstd") else "a reference codec"
        raise ContainerError(f"{name}: captions were coded by text codec {stored} ({family(stored)}), this decoder is "
                             f"{text_codec.identity} ({family(text_codec.identity)}: another coder, LM, context or "
                             "settings); refusing to decode")
    coded, here = container.header.get("text_codec_kernels"), getattr(text_codec, "kernels", None)
    if coded is not None and here is not None and coded != here:  # before a token is decoded
        raise ContainerError(f"{name}: its captions were coded by the float coder {stored} under {coded} float kernels "
                             f"and this process runs {here}: the float LM gives other probabilities under other kernels, "
                             "so they cannot be decoded here (nothing is corrupt); on a machine of the coder's kernels "
                             f"(e.g. ATEN_CPU_CAPABILITY={coded.rsplit(' ', 1)[-1].lower()}), `ssrloc recode` moves them "
                             "to the portable coder, which decodes on any machine")
    kept = [i for i, r in enumerate(container.records) if r.caption or not container.budgeted]
    try:  # a budgeted container codes only the captions it keeps, as one set in container order
        texts = text_codec.decode_many([container.records[i].caption for i in kept], progress=progress)
    except CodecError as e:
        hint = "" if coded is not None or here is None else \
            (f" — or coded under other float kernels than this process's {here} (the container does not record its "
             "coder's; ssrloc records them since the settings rework)")
        raise ContainerError(f"{name}: {e}{hint}") from None
    out = [""] * len(container.records)
    for i, t in zip(kept, texts):
        out[i] = t
    return out


def decode_container(container: Container, dims: int | None = None, *, text_codec=None, text_embedder=None,
                     extractor=None, captions: list[str] | None = None, name: str = "container") -> DecodedMap:
    """Decode a container, at a smaller nested prefix `dims` if given. `captions`: already decoded captions
    of this container (see `Container.caption_key`); `extractor`: the pixel feature backend the image
    methods re-extract features with."""
    if dims is not None:
        container = container.truncated(int(dims))
    h = container.header
    codec = container.codec()
    m = codec.method
    if codec.weights_hash != h["weights_hash"]:
        raise ContainerError(f"{name}: codec weights hash mismatch (the parameters do not belong to this header)")
    emb = None
    if m.uses_caption:
        if text_embedder is None:
            raise ContainerError(f"{name}: method {m.name} needs a text embedder to decode")
        if h["text_model"] != text_embedder.fingerprint:
            raise ContainerError(f"{name}: made with another text embedding model ({str(h['text_model'])[:12]}… vs "
                                 f"{text_embedder.fingerprint[:12]}…); refusing to decode")
        if captions is None:
            captions = decode_captions(container, text_codec, name)
        elif len(captions) != len(container.records):
            raise UsageError(f"{name}: {len(captions)} cached captions for {len(container.records)} records",
                             param="captions")
        emb = text_embedder.embed(captions)
    else:
        captions = [""] * len(container.records)
    if container.budgeted:
        return _decode_budgeted(container, codec, captions, emb, name)
    blobs = [r.vector for r in container.records]
    try:
        if m.image:
            if extractor is None:
                raise UsageError(f"{name}: {m.name} re-extracts features from pixels; a pixel feature backend is needed",
                                 param="features")
            vecs, match = None, extractor.embed_crops(codec.decode_images(blobs))
        else:
            vecs = codec.decode_vectors(blobs, container.dims)
            match = codec.match_vectors(vecs, emb)
    except CodecError as e:
        raise ContainerError(f"{name}: {e}") from None
    recs = container.records
    return DecodedMap(np.array([r.id for r in recs], np.int64), np.array([r.centroid for r in recs]).reshape(-1, 3),
                      np.array([r.extent for r in recs]).reshape(-1, 3), vecs, captions, match, codec, container.dims,
                      byte_stats(container))


def budget_choices(container: Container, name: str = "container") -> tuple[list[Option], list[bytes]]:
    """A budgeted container's per-record options and vector bytes; ContainerError naming the record."""
    sizes = container.header["budget"]["sizes"]
    out = [unpack_vector(r.vector, sizes, bool(r.caption), f"{name}: record {i} (object {r.id})")
           for i, r in enumerate(container.records)]
    return [o for o, _ in out], [b for _, b in out]


def decode_budget_vectors(container: Container, codec: MapCodec, name: str = "container"):
    """-> (options, per-record decoded vectors (c_i,) or None): every stored vector decoded at its own size."""
    choices, blobs = budget_choices(container, name)
    vecs: list[np.ndarray | None] = [None] * len(choices)
    for c in sorted({o.dims for o in choices if o.dims}):
        idx = [i for i, o in enumerate(choices) if o.dims == c]
        try:
            for i, v in zip(idx, codec.decode_vectors([blobs[i] for i in idx], c)):
                vecs[i] = v
        except CodecError as e:
            raise ContainerError(f"{name}: {e}") from None
    return choices, vecs


def _decode_budgeted(container: Container, codec: MapCodec, captions: list[str], emb, name: str) -> DecodedMap:
    choices, vecs = decode_budget_vectors(container, codec, name)
    scales = scales_from_json(container.header["budget"].get("scales"), name)
    if not set(choices) <= set(scales):
        raise ContainerError(f"{name}: header budget scales lack options {sorted(o.label for o in set(choices) - set(scales))}")
    layout = blocks(choices, None if emb is None else emb.shape[1])
    match = map_rows(codec, choices, vecs, emb, layout, scales)
    recs = container.records
    return DecodedMap(np.array([r.id for r in recs], np.int64), np.array([r.centroid for r in recs]).reshape(-1, 3),
                      np.array([r.extent for r in recs]).reshape(-1, 3), None, captions, match, codec, container.dims,
                      byte_stats(container), choices, layout)
