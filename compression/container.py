"""The `.ssrz` map container: what a robot receives. Two layouts share the records:

version 2, a container that carries its own codec (fitted on this map):

    magic "SSRZ" | u16 2 | u32 header length | header JSON (UTF-8) | u32 CRC32(header)
    u32 params length | params (safetensors bytes: the codec's weights and quantization ranges) | u32 CRC32
    RECORDS | u32 CRC32 of every byte before it

version 3, a container of a shared `.ssrc` codec (codecfile.py), which holds everything the codec already
states (method, fitted dims, bits, feature dim, text weight, feature backend, text embedder) only once, in
the codec file, so a map pays 34 fixed bytes + 8 for an LLMZip identity + its caption backend's name:

    magic "SSRZ" | u16 3 | 16 B codec identity (the first 128 bits of its weights hash) | u16 stored dims
    | u8 text codec (0 none, 1 llmzip followed by the first 64 bits of its identity, 2 raw-utf8, 3 zlib,
    4 brotli, 5 zstd) | u8 length + caption backend (ASCII) | RECORDS | u32 CRC32 of every byte before it

    RECORDS = u32 n records, then per record:
        u32 record length | payload | u32 CRC32(payload)
        payload = u32 id | 3 x i32 centroid (mm) | 3 x u16 extent (cm) | u16 vector length | vector bytes
                  | u16 caption length | caption bytes

A version-2 header carries the codec identity (method, dims, bits, feature dim, SSR/PCA/AE weights hash,
the LLMZip identity with its LM fingerprint, the text embedder fingerprint); a version-3 container gets
the same header from its codec (`Container.with_codec`, which checks the identity). The reader validates
every length, checksum and header field (the same validation `inspect` runs) and raises `ContainerError`
naming the record; `decode_container` refuses a container whose codec identity differs from the
decoder's models. Byte statistics are computed in one place, `byte_stats`.
"""

from __future__ import annotations

import hashlib
import json
import struct
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from ssrloc.core.errors import CodecError, ContainerError, UsageError

from .methods import METHODS, MapCodec, get_method
from .quantize import BITS, vector_bytes

MAGIC = b"SSRZ"
VERSION = 2  # carries its codec
SHARED_VERSION = 3  # references a shared codec
SHARED_ID_BYTES = 16  # of the codec's weights hash
TEXT_ID_BYTES = 8  # of the LLMZip identity
_TEXT_TAGS = {None: 0, "llmzip": 1, "raw-utf8": 2, "zlib": 3, "brotli": 4, "zstd": 5}
_TEXT_NAMES = {v: k for k, v in _TEXT_TAGS.items()}
_REC = struct.Struct("<I3i3HH")  # id, centroid mm, extent cm, vector length
RECORD_OVERHEAD = 4 + _REC.size + 2 + 4  # record length, fixed fields, caption length, CRC32
MAX_HEADER_BYTES = 1 << 20
MAX_DIMS = 65535


@dataclass
class Record:
    id: int
    centroid: np.ndarray  # (3,) metres, quantized to mm
    extent: np.ndarray  # (3,) metres, quantized to cm
    vector: bytes  # the stored vector (image methods: the encoded crop)
    caption: bytes  # LLMZip stream, empty for methods without captions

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
        """Stored vector size (image methods: the quality level)."""
        return int(self.header["stored_dims"])

    @property
    def method(self):
        if "method" not in self.header:
            raise ContainerError(f"container: its codec is the shared codec {self.header['weights_hash'][:16]}, "
                                 "which states the method; pass the .ssrc file with --codec")
        return METHODS[self.header["method"]]

    @property
    def shared(self) -> bool:
        """The codec is a shared `.ssrc` file the container references by identity (no weights inside)."""
        return self.header.get("codec", "map") == "shared"

    def with_codec(self, shared, name: str = "container") -> "Container":
        """This container with its shared codec's parameters attached, after checking the identity."""
        if not self.shared:
            raise UsageError(f"--codec: {name} carries its own codec ({self.method.name}); it needs no codec file")
        h, c = self.header, shared.codec
        if not shared.identity.startswith(h["weights_hash"]):
            raise ContainerError(f"{name}: needs shared codec {h['weights_hash'][:16]}, the codec file is "
                                 f"{shared.identity[:16]} ({c.name} {list(c.dims)} at {c.bits} bits)")
        m = c.method
        if m.uses_caption != (h["text_codec"] is not None):
            raise ContainerError(f"{name}: the shared {m.name} codec {'stores' if m.uses_caption else 'has no'} "
                                 f"captions, the container {'has none' if m.uses_caption else 'has a text codec'}")
        sh = shared.header
        full = dict(h, method=c.name, dims=list(c.dims), bits=c.bits, feature_dim=c.feature_dim,
                    text_weight=c.text_weight, weights_hash=shared.identity, text_model=sh["text_model"],
                    feature_backend=sh["feature_backend"])
        validate_header(full, name)  # the stored size against the codec's sizes among the rest
        want = vector_bytes(h["stored_dims"], c.bits)
        for i, rec in enumerate(self.records):
            if len(rec.vector) != want:
                raise ContainerError(f"{name}: record {i} (object {rec.id}) vector is {len(rec.vector)} bytes, the "
                                     f"codec implies {want}")
        return Container(full, dict(c.params), self.records)

    def codec(self) -> MapCodec:
        h = self.header
        if self.shared and not self.params:
            raise ContainerError(f"container: its codec is the shared codec {h['weights_hash'][:16]}, which it does "
                                 "not carry; pass the .ssrc file with --codec")
        return MapCodec(get_method(h["method"]), tuple(h["dims"]), int(h["bits"]), int(h["feature_dim"]), self.params,
                        float(h["text_weight"]))

    def truncated(self, dims: int) -> "Container":
        """The container a robot would receive at `dims` (< stored) of a nested method: every vector cut to its
        first ceil(dims * bits / 8) bytes. A new, valid container; this one is unchanged."""
        if dims == self.dims:
            return self
        m = self.method
        if m.image or not m.nested:
            raise UsageError(f"--dims: the container holds {m.name} at {self.dims}; it is not nested, so it "
                             f"decodes only at {self.dims}")
        if not 1 <= dims <= self.dims:
            raise UsageError(f"--dims: the container holds {self.dims} dims of {m.name}; cannot decode {dims}")
        nb = vector_bytes(dims, int(self.header["bits"]))
        return Container(dict(self.header, stored_dims=int(dims)), self.params,
                         [replace(r, vector=r.vector[:nb]) for r in self.records])

    def caption_key(self) -> str:
        """Identity of the caption streams (for caching decoded captions across dims, modes and seeds)."""
        h = hashlib.sha256(str(self.header.get("text_codec")).encode())
        for r in self.records:
            h.update(len(r.caption).to_bytes(4, "little")); h.update(r.caption)
        return h.hexdigest()


@dataclass(frozen=True)
class ByteStats:
    """Exact byte accounting of one container. Per-object figures are means over its records."""

    objects: int
    vector_bytes: float  # the stored vector (or image) per object
    caption_bytes: float  # the LLMZip caption per object
    record_overhead_bytes: int  # id, quantized centroid and extent, lengths, CRC32, per record
    fixed_bytes: int  # magic, header, codec parameters (weights, PCA basis, ranges), counts, file CRC
    file_bytes: int

    @property
    def payload_bytes(self) -> float:
        """The paper's memory per element: vector + caption bytes per object."""
        return self.vector_bytes + self.caption_bytes

    @property
    def file_bytes_per_object(self) -> float:
        return self.file_bytes / self.objects if self.objects else float("nan")


def byte_stats(container: Container) -> ByteStats:
    n = len(container.records)
    data_len = len(to_bytes(container.header, {} if container.shared else container.params, container.records))
    vec = float(np.mean([len(r.vector) for r in container.records])) if n else 0.0
    cap = float(np.mean([len(r.caption) for r in container.records])) if n else 0.0
    records = sum(RECORD_OVERHEAD + r.payload_bytes for r in container.records)
    return ByteStats(n, vec, cap, RECORD_OVERHEAD, data_len - records, data_len)


def quantize_centroid(c: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(c) * 1000.0).astype(np.int64)


def quantize_extent(e: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(e) * 100.0), 0, 65535).astype(np.int64)


def _params_bytes(params: dict[str, np.ndarray]) -> bytes:
    from safetensors.numpy import save

    return save({k: np.ascontiguousarray(v) for k, v in sorted(params.items())}) if params else b""


def text_codec_matches(stored: str, identity: str) -> bool:
    """A container's text codec field against a decoder's identity (a version-3 container stores a prefix)."""
    return identity == stored or (len(stored) == 2 * TEXT_ID_BYTES and identity.startswith(stored))


def _shared_prelude(header: dict) -> bytes:
    """Version 3: what a container of a shared codec states beyond its codec (module docstring)."""
    try:
        ident = bytes.fromhex(header["weights_hash"])[:SHARED_ID_BYTES]
    except ValueError:
        raise ContainerError(f"weights_hash {header['weights_hash']!r} is not hex") from None
    tc = header["text_codec"]
    if tc is None or tc in _TEXT_TAGS:
        text = bytes([_TEXT_TAGS[tc]])
    else:  # an LLMZip identity (hex)
        text = bytes([_TEXT_TAGS["llmzip"]]) + bytes.fromhex(tc)[:TEXT_ID_BYTES]
    cb = header["caption_backend"].encode("ascii", "replace")
    if len(cb) > 255 or len(ident) != SHARED_ID_BYTES or not 1 <= header["stored_dims"] <= MAX_DIMS:
        raise ContainerError(f"caption backend {header['caption_backend'][:40]!r} (over 255 bytes), weights hash or "
                             f"stored dims {header['stored_dims']} do not fit a shared-codec container")
    return (MAGIC + struct.pack("<H", SHARED_VERSION) + ident + struct.pack("<H", header["stored_dims"]) + text
            + bytes([len(cb)]) + cb)


def to_bytes(header: dict, params: dict[str, np.ndarray], records: list[Record]) -> bytes:
    if header.get("codec", "map") == "shared":
        if params:
            raise ContainerError("a container of a shared codec carries no codec parameters")
        out = bytearray(_shared_prelude(header))
    else:
        hb = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
        pb = _params_bytes(params)
        out = bytearray(MAGIC + struct.pack("<HI", VERSION, len(hb)) + hb + struct.pack("<I", zlib.crc32(hb)))
        out += struct.pack("<I", len(pb)) + pb + struct.pack("<I", zlib.crc32(pb))
    out += struct.pack("<I", len(records))
    for r in records:
        c, e = quantize_centroid(r.centroid), quantize_extent(r.extent)
        if len(r.vector) > 65535 or len(r.caption) > 65535:
            raise ContainerError(f"record {r.id}: vector or caption longer than 65535 bytes")
        if np.abs(c).max(initial=0) >= 2**31:
            raise ContainerError(f"record {r.id}: centroid {r.centroid} is out of the container's range (±2147 km)")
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


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def check_codec_fields(h: dict, bad) -> None:
    """The codec identity fields a container header and a `.ssrc` header share; bad(msg) raises."""
    dims = h["dims"]
    if not isinstance(dims, list) or not dims or not all(_is_int(c) and 1 <= c <= MAX_DIMS for c in dims) \
            or dims != sorted(set(dims)):
        bad(f"dims {str(dims)[:40]} are not increasing integers in 1..{MAX_DIMS}")
    if h["bits"] not in BITS or not _is_int(h["bits"]):
        bad(f"bits {h['bits']!r} not in {BITS}")
    fd = h["feature_dim"]
    if not _is_int(fd) or not 1 <= fd <= 1 << 16:
        bad(f"feature_dim {fd!r} is impossible")
    tw = h["text_weight"]
    if not isinstance(tw, (int, float)) or isinstance(tw, bool) or not 0.0 <= tw <= 1.0:
        bad(f"text_weight {tw!r} is not in [0, 1]")
    if not isinstance(h["weights_hash"], str) or len(h["weights_hash"]) != 64:
        bad("weights_hash is not a sha256 hex digest")


def header_checker(header, name: str, keys: tuple[str, ...]):
    """-> bad(msg), which raises ContainerError naming the file; first checks `header` is an object with `keys`."""
    def bad(msg):
        raise ContainerError(f"{name}: header {msg}")

    if not isinstance(header, dict):
        bad("is not a JSON object")
    for key in keys:
        if key not in header:
            bad(f"has no {key!r}")
    return bad


def validate_header(header, name: str) -> dict:
    """Types, ranges and required keys of a container header; raises ContainerError naming the field."""
    bad = header_checker(header, name, ("method", "dims", "stored_dims", "bits", "feature_dim", "text_weight",
                                        "weights_hash", "objects", "text_codec", "text_model", "feature_backend",
                                        "caption_backend"))
    if header["method"] not in METHODS:
        bad(f"method {header['method']!r} is unknown (known: {', '.join(METHODS)})")
    m = METHODS[header["method"]]
    check_codec_fields(header, bad)
    dims, fd = header["dims"], header["feature_dim"]
    sd = header["stored_dims"]
    if not _is_int(sd) or not (sd in dims or (m.nested and 1 <= sd <= max(dims))):
        bad(f"stored_dims {sd!r} is not one of the fitted sizes {dims}")
    if not m.image and m.name != "pca-text" and max(dims) > fd:
        bad(f"dims {max(dims)} exceed feature_dim {fd}")
    if not _is_int(header["objects"]) or header["objects"] < 1:
        bad(f"objects {header['objects']!r} is not a count of at least one object (an empty map cannot localize)")
    if header.get("codec", "map") not in ("map", "shared") or (header.get("codec") == "shared" and m.image):
        bad(f"codec {header.get('codec')!r} is not 'map' or 'shared' (vector methods only)")
    if m.uses_caption and not (isinstance(header["text_codec"], str) and isinstance(header["text_model"], str)):
        bad(f"of a {m.name} container names no text codec / text model")
    for key in ("feature_backend", "caption_backend"):
        if not isinstance(header[key], str):
            bad(f"{key} is not a string")
    return header


def _expected_params(header: dict) -> dict[str, tuple[int, ...] | None]:
    """The parameter tensors a header implies (shape, or None where only the rank is known)."""
    m, dims, fd = METHODS[header["method"]], header["dims"], header["feature_dim"]
    out: dict[str, tuple[int, ...] | None] = {}
    if not m.image:
        for c in ([max(dims)] if m.nested else dims):
            out[f"q.lo{c}"] = out[f"q.hi{c}"] = (c,)
    if m.name in ("pca-image", "pca-image+llmzip"):
        out["pca.mean"], out["pca.components"] = (fd,), (max(dims), fd)
    elif m.name == "pca-text":
        out["pca.mean"], out["pca.components"] = None, None
    return out


def validate_params(header: dict, params: dict[str, np.ndarray], name: str) -> None:
    """Every parameter the method needs is there with the right shape and finite values."""
    m = METHODS[header["method"]]
    for key, shape in _expected_params(header).items():
        if key not in params:
            raise ContainerError(f"{name}: codec parameters lack {key!r} for {m.name}")
        if shape is not None and tuple(params[key].shape) != shape:
            raise ContainerError(f"{name}: codec parameter {key!r} has shape {tuple(params[key].shape)}, expected {shape}")
    for key, v in params.items():
        if v.dtype.kind != "f" or not np.all(np.isfinite(v)):
            raise ContainerError(f"{name}: codec parameter {key!r} is not finite floating point")
    if m.name in ("ssr", "ae-image"):
        prefixes = ["g."] if m.name == "ssr" else [f"ae{c}." for c in header["dims"]]
        for prefix in prefixes:
            layers = sorted(int(k[len(prefix):].split(".")[0]) for k in params if k.startswith(prefix) and k.endswith(".weight"))
            if not layers or layers != list(range(0, 2 * len(layers), 2)):
                raise ContainerError(f"{name}: codec parameters lack the {prefix}* network layers")
            d_in = header["feature_dim"]
            for i in layers:
                w, b = params[f"{prefix}{i}.weight"], params.get(f"{prefix}{i}.bias")
                if w.ndim != 2 or w.shape[1] != d_in or b is None or b.shape != (w.shape[0],):
                    raise ContainerError(f"{name}: codec parameter {prefix}{i}.weight/bias has the wrong shape")
                d_in = w.shape[0]
            need = max(header["dims"]) if m.name == "ssr" else int(prefix[2:-1])
            if d_in < need:
                raise ContainerError(f"{name}: {prefix}* outputs {d_in} dims, the header needs {need}")


def _read_own_codec(r: _Reader, name: str) -> tuple[dict, dict[str, np.ndarray]]:
    """Version 2: the JSON header and the codec parameters."""
    from safetensors import SafetensorError
    from safetensors.numpy import load

    hlen = r.u32("header length")
    if hlen > MAX_HEADER_BYTES:
        raise ContainerError(f"{name}: header length {hlen} is more than {MAX_HEADER_BYTES} bytes (corrupt)")
    hb = r.take(hlen, "header")
    if zlib.crc32(hb) != r.u32("header checksum"):
        raise ContainerError(f"{name}: header checksum mismatch (corrupt)")
    try:
        header = json.loads(hb)
    except (ValueError, RecursionError):
        raise ContainerError(f"{name}: header is not JSON") from None
    validate_header(header, name)
    if header.get("codec", "map") == "shared":
        raise ContainerError(f"{name}: a version-{VERSION} container names a shared codec (corrupt or forged)")
    pb = r.take(r.u32("params length"), "codec parameters")
    if zlib.crc32(pb) != r.u32("params checksum"):
        raise ContainerError(f"{name}: codec parameter checksum mismatch (corrupt)")
    try:
        params = dict(load(pb)) if pb else {}
    except (SafetensorError, ValueError) as e:
        raise ContainerError(f"{name}: codec parameters unreadable ({e})") from None
    validate_params(header, params, name)
    return header, params


def _read_shared_prelude(r: _Reader, name: str) -> dict:
    """Version 3: the fields a container of a shared codec states (the rest comes with the codec)."""
    ident = r.take(SHARED_ID_BYTES, "codec identity").hex()
    sd = struct.unpack("<H", r.take(2, "stored dims"))[0]
    tag = r.take(1, "text codec")[0]
    if tag not in _TEXT_NAMES:
        raise ContainerError(f"{name}: text codec tag {tag} is unknown (corrupt)")
    text = r.take(TEXT_ID_BYTES, "text codec identity").hex() if _TEXT_NAMES[tag] == "llmzip" else _TEXT_NAMES[tag]
    cb = r.take(r.take(1, "caption backend length")[0], "caption backend")
    if sd < 1:
        raise ContainerError(f"{name}: stored_dims 0 (corrupt)")
    return {"format": "ssrz", "codec": "shared", "weights_hash": ident, "stored_dims": sd, "text_codec": text,
            "caption_backend": cb.decode("ascii", "replace")}


def from_bytes(data: bytes, name: str = "<bytes>") -> Container:
    r = _Reader(data, name)
    if r.take(4, "magic") != MAGIC:
        raise ContainerError(f"{name}: not an .ssrz container (bad magic)")
    version = struct.unpack("<H", r.take(2, "version"))[0]
    if version not in (VERSION, SHARED_VERSION):
        raise ContainerError(f"{name}: container version {version}, this reader knows {VERSION} and {SHARED_VERSION}")
    # the whole-file check first, so a corruption anywhere is reported even if it hits a length field
    whole_bad = len(data) < 4 or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]
    if version == SHARED_VERSION:
        if whole_bad:  # its prelude has no checksum of its own
            raise ContainerError(f"{name}: file checksum mismatch (corrupt or truncated)")
        header, params = _read_shared_prelude(r, name), {}
    else:
        header, params = _read_own_codec(r, name)
    n = r.u32("record count")
    if version == SHARED_VERSION:
        if n < 1:
            raise ContainerError(f"{name}: no records (an empty map cannot localize)")
        header["objects"] = n
    elif n != header["objects"]:
        raise ContainerError(f"{name}: {n} records but the header says {header['objects']}")
    # vector lengths are checked against the header here when it states the method, else by with_codec
    m = METHODS.get(header.get("method"))
    want_vec = None if m is None or m.image else vector_bytes(header["stored_dims"], header["bits"])
    records, ids = [], set()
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
        if want_vec is not None and vlen != want_vec:
            raise ContainerError(f"{name}: {what} (object {oid}) vector is {vlen} bytes, the header implies {want_vec}")
        clen = struct.unpack("<H", payload[p:p + 2])[0]; p += 2
        cap = payload[p:p + clen]
        if len(cap) != clen or p + clen != len(payload):
            raise ContainerError(f"{name}: {what} (object {oid}) caption length {clen} does not fit the record")
        if header["text_codec"] is not None and (m is None or m.uses_caption) and clen < 2:
            raise ContainerError(f"{name}: {what} (object {oid}) has no caption stream")
        if oid in ids:
            raise ContainerError(f"{name}: {what}: object id {oid} appears twice")
        ids.add(oid)
        records.append(Record(oid, np.array([cx, cy, cz]) / 1000.0, np.array([ex, ey, ez]) / 100.0, vec, cap))
    r.u32("file checksum")
    if r.pos != len(data):
        raise ContainerError(f"{name}: {len(data) - r.pos} trailing bytes after the file checksum")
    if whole_bad:
        raise ContainerError(f"{name}: file checksum mismatch (corrupt)")
    return Container(header, params, records)


def read_bytes(path: Path, what: str = "file") -> bytes:
    """A container or codec file's bytes, or a ContainerError naming it."""
    path = Path(path)
    if not path.is_file():
        raise ContainerError(f"{path}: {what} not found")
    try:
        return path.read_bytes()
    except OSError as e:
        raise ContainerError(f"{path}: unreadable ({e.strerror or e})") from None


def read_container(path: Path) -> Container:
    return from_bytes(read_bytes(path), str(path))


# ------------------------------------------------------------------ building and decoding whole maps
class MapLike(Protocol):
    """What `build_container` reads of an object map (mapping.ObjectMap satisfies it)."""

    objects: list  # each with .id, .centroid (3,), .extent (3,), .crop (h, w, 3) uint8 | None
    features: np.ndarray  # (N, D)
    captions: list[str]
    feature_backend: str
    caption_backend: str


def build_container(object_map: MapLike, codec: MapCodec, dims: int, text_codec=None, text_embedder=None,
                    map_text_emb: np.ndarray | None = None, progress=None, shared: bool = False) -> bytes:
    """Encode a map with a fitted codec at `dims` (image methods: the quality level); captions through
    `text_codec` when the method stores them. shared: the codec is a `.ssrc` file the container references
    by its weights hash instead of carrying the weights."""
    m = codec.method
    if m.image:
        if any(o.crop is None for o in object_map.objects):
            raise ContainerError(f"{m.name}: the object map has no stored crops (re-run `ssrloc map`)")
        vectors = codec.encode_images([o.crop for o in object_map.objects], dims)
    else:
        vectors = codec.encode_vectors(object_map.features, map_text_emb, dims)
    if m.uses_caption:
        if text_codec is None or text_embedder is None:
            raise UsageError(f"{m.name} stores captions: pass a text codec and a text embedder")
        captions = text_codec.encode_many(object_map.captions, progress=progress)
    else:
        captions = [b""] * len(object_map.objects)
    header = {
        "format": "ssrz", "method": m.name, "dims": list(codec.dims), "stored_dims": int(dims), "bits": codec.bits,
        "feature_dim": codec.feature_dim, "text_weight": codec.text_weight, "weights_hash": codec.weights_hash,
        "text_codec": text_codec.identity if m.uses_caption else None,
        "text_model": text_embedder.fingerprint if m.uses_caption else None,
        "feature_backend": object_map.feature_backend, "caption_backend": object_map.caption_backend,
        "objects": len(object_map.objects), "codec": "shared" if shared else "map",
    }
    records = [Record(o.id, o.centroid, o.extent, v, c) for o, v, c in zip(object_map.objects, vectors, captions)]
    return to_bytes(header, {} if shared else codec.params, records)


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
            raise UsageError(f"{name}: {len(captions)} cached captions for {len(container.records)} records")
        emb = text_embedder.embed(captions)
    else:
        captions = [""] * len(container.records)
    blobs = [r.vector for r in container.records]
    try:
        if m.image:
            if extractor is None:
                raise UsageError(f"{name}: {m.name} re-extracts features from pixels; a pixel feature backend is needed")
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
