"""The `.ssrc` shared codec: a vector method fitted once on a training corpus, identified by its weights
hash, shared by every robot the way the language model is, and never resent with a map.

    magic "SSRC" | u16 version | u32 header length | header JSON | u32 CRC32(header)
    u32 params length | params (safetensors) | u32 CRC32(params) | u32 CRC32 of every byte before it

Header: method, dims, bits, feature_dim, text_weight, weights_hash (the identity a container references),
feature_backend and text_model (what the features / caption embeddings must come from) and provenance
(training maps, objects, scene kinds and seeds, so that evaluation can refuse to test on them).
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrloc.core.errors import ContainerError

from .container import check_codec_fields, header_checker, read_bytes, validate_params  # the checks a container gets
from .methods import METHODS, MapCodec, get_method

MAGIC = b"SSRC"
VERSION = 1
MAX_HEADER_BYTES = 1 << 20


@dataclass
class SharedCodec:
    codec: MapCodec
    header: dict

    @property
    def identity(self) -> str:
        return self.header["weights_hash"]

    @property
    def training_seeds(self) -> dict[str, list[int]]:
        """kind -> scene seeds the codec was trained on."""
        return {k: list(v) for k, v in self.header["provenance"].get("scene_seeds", {}).items()}


def codec_to_bytes(codec: MapCodec, *, feature_backend: str, text_model: str | None, provenance: dict) -> bytes:
    from safetensors.numpy import save

    if codec.method.image:
        raise ContainerError(f"{codec.name}: image methods have no trained parameters to share")
    header = {"format": "ssrc", "method": codec.name, "dims": list(codec.dims), "bits": codec.bits,
              "feature_dim": codec.feature_dim, "text_weight": codec.text_weight, "weights_hash": codec.weights_hash,
              "feature_backend": feature_backend, "text_model": text_model, "provenance": provenance}
    hb = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    pb = save({k: np.ascontiguousarray(v) for k, v in sorted(codec.params.items())}) if codec.params else b""
    out = bytearray(MAGIC + struct.pack("<HI", VERSION, len(hb)) + hb + struct.pack("<I", zlib.crc32(hb)))
    out += struct.pack("<I", len(pb)) + pb + struct.pack("<I", zlib.crc32(pb))
    out += struct.pack("<I", zlib.crc32(bytes(out)))
    return bytes(out)


def codec_from_bytes(data: bytes, name: str = "<codec>") -> SharedCodec:
    from safetensors import SafetensorError
    from safetensors.numpy import load

    def take(pos: int, n: int, what: str) -> bytes:
        if n < 0 or pos + n > len(data):
            raise ContainerError(f"{name}: truncated in {what} (needs {n} bytes at offset {pos}, file has {len(data)})")
        return data[pos:pos + n]

    if take(0, 4, "magic") != MAGIC:
        raise ContainerError(f"{name}: not an .ssrc codec file (bad magic)")
    version = struct.unpack("<H", take(4, 2, "version"))[0]
    if version != VERSION:
        raise ContainerError(f"{name}: codec file version {version}, this reader knows {VERSION}")
    if len(data) < 4 or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0]:
        raise ContainerError(f"{name}: file checksum mismatch (corrupt or truncated)")
    hlen = struct.unpack("<I", take(6, 4, "header length"))[0]
    if hlen > MAX_HEADER_BYTES:
        raise ContainerError(f"{name}: header length {hlen} is more than {MAX_HEADER_BYTES} bytes (corrupt)")
    hb = take(10, hlen, "header")
    pos = 10 + hlen
    if zlib.crc32(hb) != struct.unpack("<I", take(pos, 4, "header checksum"))[0]:
        raise ContainerError(f"{name}: header checksum mismatch (corrupt)")
    pos += 4
    plen = struct.unpack("<I", take(pos, 4, "params length"))[0]
    pb = take(pos + 4, plen, "codec parameters")
    pos += 4 + plen
    if zlib.crc32(pb) != struct.unpack("<I", take(pos, 4, "params checksum"))[0]:
        raise ContainerError(f"{name}: codec parameter checksum mismatch (corrupt)")
    if pos + 8 != len(data):
        raise ContainerError(f"{name}: {len(data) - pos - 8} bytes of trailing data")
    try:
        header = json.loads(hb)
    except (ValueError, RecursionError):
        raise ContainerError(f"{name}: header is not JSON") from None
    _validate_header(header, name)
    try:
        params = dict(load(pb)) if pb else {}
    except (SafetensorError, ValueError) as e:
        raise ContainerError(f"{name}: codec parameters unreadable ({e})") from None
    validate_params(header, params, name)
    codec = MapCodec(get_method(header["method"]), tuple(header["dims"]), int(header["bits"]), int(header["feature_dim"]),
                     params, float(header["text_weight"]))
    if codec.weights_hash != header["weights_hash"]:
        raise ContainerError(f"{name}: weights hash mismatch (the parameters do not belong to this header)")
    return SharedCodec(codec, header)


def _validate_header(h, name: str) -> None:
    bad = header_checker(h, name, ("method", "dims", "bits", "feature_dim", "text_weight", "weights_hash",
                                   "feature_backend", "text_model", "provenance"))
    if h["method"] not in METHODS or METHODS[h["method"]].image:
        bad(f"method {h['method']!r} is not a vector method")
    check_codec_fields(h, bad)
    if not isinstance(h["provenance"], dict):
        bad("provenance is not an object")
    seeds = h["provenance"].get("scene_seeds", {})
    if not isinstance(seeds, dict) or not all(isinstance(v, list) and all(isinstance(s, int) for s in v)
                                              for v in seeds.values()):
        bad("provenance.scene_seeds is not {kind: [seeds]}")


def read_codec(path: Path) -> SharedCodec:
    return codec_from_bytes(read_bytes(path, "codec file"), str(path))
