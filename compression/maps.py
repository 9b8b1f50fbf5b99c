"""Whole maps through a codec: an object map into a `.ssrz` container (`build_container`), and a container
back into what the filter compares (`decode_container` -> `DecodedMap`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ssrloc.core.errors import CodecError, ContainerError, UsageError

from .container import ByteStats, Container, byte_stats, text_codec_matches, to_bytes
from .methods import MapCodec
from .records import Record


class MapLike(Protocol):
    """What `build_container` reads of an object map (mapping.ObjectMap satisfies it)."""

    objects: list  # each with .id, .centroid (3,), .extent (3,), .crop (h, w, 3) uint8 | None
    features: np.ndarray  # (N, D)
    captions: list[str]
    feature_backend: str
    caption_backend: str


def build_container(object_map: MapLike, codec: MapCodec, dims: int, text_codec=None, text_embedder=None,
                    map_text_emb: np.ndarray | None = None, progress=None, shared_identity: str | None = None,
                    caption_streams: list[bytes] | None = None) -> bytes:
    """Encode a map with a fitted codec at `dims` (image methods: the quality level); captions through
    `text_codec` when the method stores them (or `caption_streams`, the same captions already encoded by that
    codec). shared_identity: the codec is this `.ssrc` file, which the container references by its identity
    instead of carrying the weights."""
    m = codec.method
    if m.image:
        if any(o.crop is None for o in object_map.objects):
            raise ContainerError(f"{m.name}: the object map has no stored crops (re-run `ssrloc map`)")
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
    records = [Record(o.id, o.centroid, o.extent, v, c) for o, v, c in zip(object_map.objects, vectors, captions)]
    return to_bytes(header, {} if shared_identity is not None else codec.params, records)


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

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None) -> np.ndarray:
        """Live observations (K, D) -> (K, M) match vectors comparable with `match`."""
        return self.codec.query(features, caption_emb, self.dims)


def decode_captions(container: Container, text_codec, name: str = "container", progress=None) -> list[str]:
    """The container's captions as text (methods that store them), or empty strings. progress(done, total)."""
    if not container.method.uses_caption:
        return [""] * len(container.records)
    if text_codec is None:
        raise ContainerError(f"{name}: method {container.method.name} needs a text codec to decode")
    if not text_codec_matches(container.header["text_codec"], text_codec.identity):
        raise ContainerError(f"{name}: captions were coded by text codec {container.header['text_codec']}, this decoder is "
                             f"{text_codec.identity} (another LM, context or settings); refusing to decode")
    try:
        return text_codec.decode_many([r.caption for r in container.records], progress=progress)
    except CodecError as e:
        raise ContainerError(f"{name}: {e}") from None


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
