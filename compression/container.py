"""The `.ssrz` map container: what a robot receives. Two layouts share the records:

version 2, a container that carries its own codec (fitted on this map):

    magic "SSRZ" | u16 2 | u32 header length | header JSON (UTF-8) | u32 CRC32(header)
    u32 params length | params (safetensors bytes: the codec's weights and quantization ranges) | u32 CRC32
    RECORDS | u32 CRC32 of every byte before it

version 3, a container of a shared `.ssrc` codec (codecfile.py), which holds everything the codec already
states (method, fitted dims, bits, feature dim, text weight, feature backend, text embedder) only once, in
the codec file, so a map pays 34 fixed bytes + 8 for an LLMZip identity + its caption backend's name:

    magic "SSRZ" | u16 3 | 16 B codec identity (the first 128 bits of its weights hash) | u16 stored dims
    | u8 text codec (0 none, 1 float llmzip followed by the first 64 bits of its identity, 2 raw-utf8, 3 zlib,
    4 brotli, 5 zstd, 6 portable llmzip followed by the first 64 bits of its identity after `int:`)
    | u8 length + caption backend (ASCII) | RECORDS | u32 CRC32 of every byte before it

    RECORDS: records.py. The framing (magic, version, sections with CRCs, the file CRC): framing.py.

An LLMZip caption stream (llmzip.py) is a 1-byte checksum and arithmetic-coded tokens with 8-bit in-stream
checks after the 4th token and every 32nd. Work on a corrupt stream is bounded whatever its length (a record
holds up to 65 535 bytes): it is refused within 4 LM steps with probability 255/256, 32 steps with 1 − 2^-16,
64 with 1 − 2^-24, and never past min(1024, 16 + 16 per payload byte) tokens; a batch of streams stops at the
first that fails. (Measured: the forged-caption container of `tools/fuzz_cli.py`, 12 garbage streams, is refused
after 3 LM steps, ~1 s with the LM loaded.)

A version-2 header carries the codec identity (method, dims, bits, feature dim, SSR/PCA/AE weights hash,
the LLMZip identity with its LM fingerprint, the text embedder fingerprint); a version-3 container gets
the same header from its codec (`Container.with_codec`, which checks the identity). The reader validates
every length, checksum and header field (the same validation `inspect` runs) and raises `ContainerError`
naming the record; `maps.decode_container` refuses a container whose codec identity differs from the
decoder's models. Byte statistics are computed in one place, `byte_stats`.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, replace

import numpy as np

from ssrloc.core.errors import ContainerError, UsageError

from .framing import Reader, Writer, read_bytes
from .header import validate_header, validate_params, vector_code_of
from .methods import METHODS, MapCodec, get_method
from .quantize import vector_bytes
from .records import RECORD_OVERHEAD, Record, read_records, write_records
from .vectorcode import FIXED, entropy_coded

MAGIC = b"SSRZ"
VERSION = 2  # carries its codec
SHARED_VERSION = 3  # references a shared codec
SHARED_ID_BYTES = 16  # of the codec's weights hash
TEXT_ID_BYTES = 8  # of the LLMZip identity
_TEXT_TAGS = {None: 0, "llmzip": 1, "raw-utf8": 2, "zlib": 3, "brotli": 4, "zstd": 5, "llmzip-int": 6}
PORTABLE_PREFIX = "int:"  # a portable LLMZip identity: int: + hex (portable.py)
_TEXT_NAMES = {v: k for k, v in _TEXT_TAGS.items()}
MAX_DIMS = 65535

__all__ = ["Container", "ByteStats", "byte_stats", "to_bytes", "from_bytes", "read_container", "read_bytes", "Record",
           "RECORD_OVERHEAD", "text_codec_matches",
           "is_portable_text_codec"]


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
            raise ContainerError(f"container: its codec is the shared codec {self.header['codec_identity'][:16]}, "
                                 "which states the method; pass the .ssrc file as `codec`")
        return METHODS[self.header["method"]]

    @property
    def budgeted(self) -> bool:
        """Objects stored at sizes of their own under a byte budget (budget.py): each record's vector field
        starts with its option's tag, and a record may hold no vector or no caption."""
        return "budget" in self.header

    @property
    def shared(self) -> bool:
        """The codec is a shared `.ssrc` file the container references by identity (no weights inside)."""
        return self.header.get("codec", "map") == "shared"

    def with_codec(self, shared, name: str = "container") -> "Container":
        """This container with its shared codec's parameters attached, after checking the identity."""
        if not self.shared:
            raise UsageError(f"{name} carries its own codec ({self.method.name}); it needs no codec file", param="codec")
        h, c = self.header, shared.codec
        if not shared.identity.startswith(h["codec_identity"]):
            raise ContainerError(f"{name}: needs shared codec {h['codec_identity'][:16]}, the codec file is "
                                 f"{shared.identity[:16]} ({c.name} {list(c.dims)} at {c.bits} bits)")
        m = c.method
        if m.uses_caption != (h["text_codec"] is not None):
            raise ContainerError(f"{name}: the shared {m.name} codec {'stores' if m.uses_caption else 'has no'} "
                                 f"captions, the container {'has none' if m.uses_caption else 'has a text codec'}")
        sh = shared.header
        full = dict(h, method=c.name, dims=list(c.dims), bits=c.bits, feature_dim=c.feature_dim,
                    text_weight=c.text_weight, weights_hash=c.weights_hash, codec_identity=shared.identity,
                    text_model=sh["text_model"], feature_backend=sh["feature_backend"])
        full["vector_code"] = c.vector_code
        validate_header(full, name)  # the stored size against the codec's sizes among the rest
        want = c.vector_bytes(h["stored_dims"])
        for i, rec in enumerate(self.records):
            if want is not None and len(rec.vector) != want:
                raise ContainerError(f"{name}: record {i} (object {rec.id}) vector is {len(rec.vector)} bytes, the "
                                     f"codec implies {want}")
        return Container(full, dict(c.params), self.records)

    def codec(self) -> MapCodec:
        h = self.header
        if self.shared and not self.params:
            raise ContainerError(f"container: its codec is the shared codec {h['codec_identity'][:16]}, which it does "
                                 "not carry; pass the .ssrc file as `codec`")
        return MapCodec(get_method(h["method"]), tuple(h["dims"]), int(h["bits"]), int(h["feature_dim"]), self.params,
                        float(h["text_weight"]), vector_code=vector_code_of(h))

    def truncated(self, dims: int) -> "Container":
        """The container a robot would receive at `dims` (< stored) of a nested method: every vector cut to its
        first ceil(dims * bits / 8) bytes. A new, valid container; this one is unchanged."""
        if dims == self.dims:
            return self
        if self.budgeted:
            raise UsageError(f"the container was compressed under a byte budget: each object has its own size (up to "
                             f"{self.dims}), so it decodes as it is, not at {dims} dims", param="dims")
        m = self.method
        if not m.nested:
            raise UsageError(f"the container holds {m.name} at {self.dims}; it is not nested, so it decodes only at "
                             f"{self.dims}", param="dims")
        if not 1 <= dims <= self.dims:
            raise UsageError(f"the container holds {self.dims} dims of {m.name}; cannot decode {dims}", param="dims")
        header = dict(self.header, stored_dims=int(dims))
        codec = self.codec() if self.params else None
        if codec is not None and codec.entropy:  # an arithmetic code has no prefix: decode, keep the first dims, code
            levels = codec.decode_levels([r.vector for r in self.records], self.dims)[:, :dims]
            return Container(header, self.params, [replace(r, vector=v) for r, v in
                                                   zip(self.records, codec.encode_levels(levels))])
        if codec is None and vector_code_of(self.header) != FIXED:
            raise ContainerError("container: its vectors are entropy-coded under its shared codec's prior; attach the "
                                 "codec (`codec`) before cutting it to fewer dims")
        nb = vector_bytes(dims, int(self.header["bits"]))
        return Container(header, self.params, [replace(r, vector=r.vector[:nb]) for r in self.records])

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
    caption_bytes: float  # the caption stream per object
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


def text_codec_matches(stored: str, identity: str) -> bool:
    """A container's text codec field against a decoder's identity (a version-3 container stores a prefix)."""
    family = PORTABLE_PREFIX if stored.startswith(PORTABLE_PREFIX) else ""
    return identity == stored or (len(stored) == len(family) + 2 * TEXT_ID_BYTES and identity.startswith(stored))


def is_portable_text_codec(stored: str | None) -> bool:
    """Whether a container's captions were coded by the portable (exact-integer) LLMZip."""
    return isinstance(stored, str) and stored.startswith(PORTABLE_PREFIX)


def _shared_prelude(header: dict) -> bytes:
    """Version 3: what a container of a shared codec states beyond its codec (module docstring)."""
    try:
        ident = bytes.fromhex(header["codec_identity"])[:SHARED_ID_BYTES]
    except (ValueError, KeyError):
        raise ContainerError(f"codec identity {header.get('codec_identity')!r} is not hex") from None
    tc = header["text_codec"]
    try:
        if tc is None or tc in _TEXT_TAGS:
            text = bytes([_TEXT_TAGS[tc]])
        elif is_portable_text_codec(tc):
            text = bytes([_TEXT_TAGS["llmzip-int"]]) + bytes.fromhex(tc[len(PORTABLE_PREFIX):])[:TEXT_ID_BYTES]
        else:  # a float LLMZip identity (hex)
            text = bytes([_TEXT_TAGS["llmzip"]]) + bytes.fromhex(tc)[:TEXT_ID_BYTES]
    except ValueError:
        raise ContainerError(f"text codec identity {tc!r} is not hex") from None
    cb = header["caption_backend"].encode("ascii", "replace")
    if len(cb) > 255 or len(ident) != SHARED_ID_BYTES or not 1 <= header["stored_dims"] <= MAX_DIMS:
        raise ContainerError(f"caption backend {header['caption_backend'][:40]!r} (over 255 bytes), weights hash or "
                             f"stored dims {header['stored_dims']} do not fit a shared-codec container")
    return ident + struct.pack("<H", header["stored_dims"]) + text + bytes([len(cb)]) + cb


def to_bytes(header: dict, params: dict[str, np.ndarray], records: list[Record]) -> bytes:
    if header.get("codec", "map") == "shared":
        if params:
            raise ContainerError("a container of a shared codec carries no codec parameters")
        w = Writer(MAGIC, SHARED_VERSION).raw(_shared_prelude(header))
    else:
        w = Writer(MAGIC, VERSION).json(header).tensors(params)
    return write_records(w, records).finish()


def _read_own_codec(r: Reader, name: str) -> tuple[dict, dict[str, np.ndarray]]:
    """Version 2: the JSON header and the codec parameters."""
    header = validate_header(r.json("header"), name)
    if header.get("codec", "map") == "shared":
        r.fail(f"a version-{VERSION} container names a shared codec (corrupt or forged)")
    params = r.tensors("codec parameters")
    validate_params(header, params, name)
    return header, params


def _read_shared_prelude(r: Reader) -> dict:
    """Version 3: the fields a container of a shared codec states (the rest comes with the codec)."""
    ident = r.take(SHARED_ID_BYTES, "codec identity").hex()
    sd = r.u16("stored dims")
    tag = r.u8("text codec")
    if tag not in _TEXT_NAMES:
        r.fail(f"text codec tag {tag} is unknown (corrupt)")
    if _TEXT_NAMES[tag] == "llmzip":
        text = r.take(TEXT_ID_BYTES, "text codec identity").hex()
    elif _TEXT_NAMES[tag] == "llmzip-int":
        text = PORTABLE_PREFIX + r.take(TEXT_ID_BYTES, "text codec identity").hex()
    else:
        text = _TEXT_NAMES[tag]
    cb = r.take(r.u8("caption backend length"), "caption backend")
    if sd < 1:
        r.fail("stored_dims 0 (corrupt)")
    return {"format": "ssrz", "codec": "shared", "codec_identity": ident, "stored_dims": sd, "text_codec": text,
            "caption_backend": cb.decode("ascii", "replace")}


def from_bytes(data: bytes, name: str = "<bytes>") -> Container:
    r = Reader(data, name)
    version = r.start(MAGIC, (VERSION, SHARED_VERSION), "an .ssrz container")
    if version == SHARED_VERSION:
        if not r.file_crc_ok():  # its prelude has no checksum of its own
            r.fail("file checksum mismatch (corrupt or truncated)")
        header, params = _read_shared_prelude(r), {}
    else:
        header, params = _read_own_codec(r, name)
    n = r.u32("record count")
    if version == SHARED_VERSION:
        if n < 1:
            r.fail("no records (an empty map cannot localize)")
        header["objects"] = n
    elif n != header["objects"]:
        r.fail(f"{n} records but the header says {header['objects']}")
    # vector lengths are checked against the header here when it states the method, else by with_codec;
    # entropy-coded vectors have their own lengths (their decoder checks them)
    m = METHODS.get(header.get("method"))
    budgeted = "budget" in header  # each record's vector and caption are its own (budget.py)
    want_vec = None if m is None or m.image or budgeted or entropy_coded(vector_code_of(header), header["bits"]) \
        else vector_bytes(header["stored_dims"], header["bits"])
    records = read_records(r, n, want_vec, header["text_codec"] is not None and (m is None or m.uses_caption)
                           and not budgeted)
    r.end()
    return Container(header, params, records)


def read_container(path) -> Container:
    return from_bytes(read_bytes(path, "container file"), str(path))
