"""The `.ssrz` map container: what a robot receives.

    magic "SSRZ" | u16 version | u32 header length | header JSON (UTF-8) | u32 CRC32(header)
    u32 params length | params (safetensors bytes: the codec's weights and quantization ranges) | u32 CRC32
    u32 n records, then per record:
        u32 record length | payload | u32 CRC32(payload)
        payload = u32 id | 3 x i32 centroid (mm) | 3 x u16 extent (cm) | u16 vector length | vector bytes
                  | u16 caption length | caption bytes
    u32 CRC32 of every byte before it

The header carries the codec identity (method, dims, bits, feature dim, SSR/PCA/AE weights hash, the
LLMZip identity with its LM fingerprint, the text embedder fingerprint). The reader validates every
length and checksum and raises `ContainerError` naming the record; `decode_container` refuses a
container whose codec identity differs from the decoder's models.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.errors import CodecError, ContainerError

from .methods import MapCodec

MAGIC = b"SSRZ"
VERSION = 1
_REC = struct.Struct("<I3i3HH")  # id, centroid mm, extent cm, vector length


@dataclass
class Record:
    id: int
    centroid: np.ndarray  # (3,) metres, quantized to mm
    extent: np.ndarray  # (3,) metres, quantized to cm
    vector: bytes
    caption: bytes

    @property
    def payload_bytes(self) -> int:
        """What the paper counts as memory per element: vector + caption bytes."""
        return len(self.vector) + len(self.caption)


@dataclass
class Container:
    header: dict
    params: dict[str, np.ndarray]
    records: list[Record]

    @property
    def dims(self) -> int:
        return int(self.header["stored_dims"])

    def codec(self) -> MapCodec:
        h = self.header
        return MapCodec(h["method"], tuple(h["dims"]), int(h["bits"]), int(h["feature_dim"]), self.params,
                        float(h["text_weight"]))


def quantize_centroid(c: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(c) * 1000.0).astype(np.int64)


def quantize_extent(e: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(e) * 100.0), 0, 65535).astype(np.int64)


def _params_bytes(params: dict[str, np.ndarray]) -> bytes:
    from safetensors.numpy import save

    return save({k: np.ascontiguousarray(v) for k, v in sorted(params.items())})


def to_bytes(header: dict, params: dict[str, np.ndarray], records: list[Record]) -> bytes:
    hb = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    pb = _params_bytes(params)
    out = bytearray(MAGIC + struct.pack("<HI", VERSION, len(hb)) + hb + struct.pack("<I", zlib.crc32(hb)))
    out += struct.pack("<I", len(pb)) + pb + struct.pack("<I", zlib.crc32(pb))
    out += struct.pack("<I", len(records))
    for r in records:
        c, e = quantize_centroid(r.centroid), quantize_extent(r.extent)
        if len(r.vector) > 65535 or len(r.caption) > 65535:
            raise ContainerError(f"record {r.id}: vector or caption longer than 65535 bytes")
        payload = _REC.pack(r.id, *c.tolist(), *e.tolist(), len(r.vector)) + r.vector + struct.pack("<H", len(r.caption)) + r.caption
        out += struct.pack("<I", len(payload)) + payload + struct.pack("<I", zlib.crc32(payload))
    out += struct.pack("<I", zlib.crc32(bytes(out)))
    return bytes(out)


class _Reader:
    def __init__(self, data: bytes, name: str):
        self.data, self.pos, self.name = data, 0, name

    def take(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise ContainerError(f"{self.name}: truncated in {what} (needs {n} bytes at offset {self.pos}, file has {len(self.data)})")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def u32(self, what: str) -> int:
        return struct.unpack("<I", self.take(4, what))[0]


def from_bytes(data: bytes, name: str = "<bytes>") -> Container:
    from safetensors import SafetensorError
    from safetensors.numpy import load

    r = _Reader(data, name)
    if r.take(4, "magic") != MAGIC:
        raise ContainerError(f"{name}: not an .ssrz container (bad magic)")
    version = struct.unpack("<H", r.take(2, "version"))[0]
    if version != VERSION:
        raise ContainerError(f"{name}: container version {version}, this reader knows {VERSION}")
    if len(data) < 4 or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]:
        # a whole-file check first, so a corruption anywhere is reported even if it hits a length field
        whole_bad = True
    else:
        whole_bad = False
    hb = r.take(r.u32("header length"), "header")
    if zlib.crc32(hb) != r.u32("header checksum"):
        raise ContainerError(f"{name}: header checksum mismatch (corrupt)")
    try:
        header = json.loads(hb)
    except ValueError:
        raise ContainerError(f"{name}: header is not JSON") from None
    pb = r.take(r.u32("params length"), "codec parameters")
    if zlib.crc32(pb) != r.u32("params checksum"):
        raise ContainerError(f"{name}: codec parameter checksum mismatch (corrupt)")
    try:
        params = dict(load(pb)) if pb else {}
    except SafetensorError as e:
        raise ContainerError(f"{name}: codec parameters unreadable ({e})") from None
    n = r.u32("record count")
    if n != header.get("objects"):
        raise ContainerError(f"{name}: {n} records but the header says {header.get('objects')}")
    records = []
    for i in range(n):
        what = f"record {i}"
        payload = r.take(r.u32(f"{what} length"), what)
        if zlib.crc32(payload) != r.u32(f"{what} checksum"):
            raise ContainerError(f"{name}: {what} checksum mismatch (corrupt)")
        if len(payload) < _REC.size + 2:
            raise ContainerError(f"{name}: {what} too short")
        oid, cx, cy, cz, ex, ey, ez, vlen = _REC.unpack(payload[:_REC.size])
        p = _REC.size
        vec = payload[p:p + vlen]; p += vlen
        if len(vec) != vlen or p + 2 > len(payload):
            raise ContainerError(f"{name}: {what} (object {oid}) vector length {vlen} overruns the record")
        clen = struct.unpack("<H", payload[p:p + 2])[0]; p += 2
        cap = payload[p:p + clen]
        if len(cap) != clen or p + clen != len(payload):
            raise ContainerError(f"{name}: {what} (object {oid}) caption length {clen} does not fit the record")
        records.append(Record(oid, np.array([cx, cy, cz]) / 1000.0, np.array([ex, ey, ez]) / 100.0, vec, cap))
    r.u32("file checksum")
    if r.pos != len(data):
        raise ContainerError(f"{name}: {len(data) - r.pos} trailing bytes after the file checksum")
    if whole_bad:
        raise ContainerError(f"{name}: file checksum mismatch (corrupt)")
    return Container(header, params, records)


def write_container(path: Path, data: bytes) -> None:
    """Atomic write: a reader never sees half a container."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def read_container(path: Path) -> Container:
    path = Path(path)
    if not path.is_file():
        raise ContainerError(f"{path}: file not found")
    return from_bytes(path.read_bytes(), str(path))


# ------------------------------------------------------------------ building and decoding whole maps
def build_container(object_map, codec: MapCodec, dims: int, text_codec=None, text_embedder=None,
                    map_text_emb: np.ndarray | None = None) -> bytes:
    """Encode an ObjectMap with a fitted codec at `dims` (captions through `text_codec` if the method uses them)."""
    feats = object_map.features
    if codec.method in ("jpeg", "jp2"):
        if any(o.crop is None for o in object_map.objects):
            raise ContainerError(f"{codec.method}: the object map has no stored crops (re-run `ssrloc map`)")
        vectors = codec.encode_crops([o.crop for o in object_map.objects], dims)
    else:
        vectors = codec.encode_vectors(feats, map_text_emb, dims)
    captions = text_codec.encode_many(object_map.captions) if codec.uses_caption else [b""] * len(object_map)
    header = {
        "format": "ssrz", "method": codec.method, "dims": list(codec.dims), "stored_dims": int(dims), "bits": codec.bits,
        "feature_dim": codec.feature_dim, "text_weight": codec.text_weight, "weights_hash": codec.weights_hash,
        "text_codec": getattr(text_codec, "identity", None) if codec.uses_caption else None,
        "text_model": text_embedder.fingerprint if (text_embedder is not None and codec.uses_caption) else None,
        "feature_backend": object_map.feature_backend, "caption_backend": object_map.caption_backend,
        "objects": len(object_map),
    }
    records = [Record(o.id, o.centroid, o.extent, v, c) for o, v, c in zip(object_map.objects, vectors, captions)]
    return to_bytes(header, codec.params, records)


@dataclass
class DecodedMap:
    """What the filter uses. centroids, extents : (N, 3); vectors : (N, c); match : (N, M) unit rows."""

    ids: np.ndarray
    centroids: np.ndarray
    extents: np.ndarray
    vectors: np.ndarray
    captions: list[str]
    match: np.ndarray
    codec: MapCodec
    dims: int
    bytes_per_object: float
    caption_bytes: float = 0.0


def decode_container(container: Container, text_codec=None, text_embedder=None, name: str = "container",
                     extractor=None) -> DecodedMap:
    """`extractor`: the pixel feature backend that image-codec baselines (jpeg, jp2) re-extract features with."""
    h = container.header
    codec = container.codec()
    codec.extractor = extractor
    if codec.weights_hash != h["weights_hash"]:
        raise ContainerError(f"{name}: codec weights hash mismatch (the parameters do not belong to this header)")
    captions = [""] * len(container.records)
    emb = None
    if codec.uses_caption:
        if text_codec is None or text_embedder is None:
            raise ContainerError(f"{name}: method {codec.method} needs a text codec and a text embedder to decode")
        if h["text_codec"] != text_codec.identity:
            raise ContainerError(f"{name}: captions were coded by text codec {h['text_codec']}, this decoder is "
                                 f"{text_codec.identity} (another LM, context or settings); refusing to decode")
        if h["text_model"] != text_embedder.fingerprint:
            raise ContainerError(f"{name}: made with another text embedding model ({str(h['text_model'])[:12]}… vs "
                                 f"{text_embedder.fingerprint[:12]}…); refusing to decode")
        try:
            captions = text_codec.decode_many([r.caption for r in container.records])
        except CodecError as e:
            raise ContainerError(f"{name}: {e}") from None
        emb = text_embedder.embed(captions)
    c = container.dims
    try:
        vecs = codec.decode_vectors([r.vector for r in container.records], c)
    except CodecError as e:
        raise ContainerError(f"{name}: {e}") from None
    recs = container.records
    return DecodedMap(
        np.array([r.id for r in recs]), np.array([r.centroid for r in recs]).reshape(-1, 3),
        np.array([r.extent for r in recs]).reshape(-1, 3), vecs, captions, codec.match_vectors(vecs, emb), codec, c,
        float(np.mean([r.payload_bytes for r in recs])) if recs else 0.0,
        float(np.mean([len(r.caption) for r in recs])) if recs else 0.0)
