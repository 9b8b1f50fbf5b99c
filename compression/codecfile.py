"""The `.ssrc` shared codec: a vector method fitted once on a training corpus, identified by its weights
hash, shared by every robot the way the language model is, and never resent with a map.

    magic "SSRC" | u16 version | u32 header length | header JSON | u32 CRC32(header)
    u32 params length | params (safetensors) | u32 CRC32(params) | u32 CRC32 of every byte before it

(the framing of framing.py, the same as a version-2 `.ssrz` container's)

Header: method, dims, bits, feature_dim, text_weight, weights_hash (the identity a container references),
feature_backend and text_model (what the features / caption embeddings must come from) and provenance
(training maps, objects, scene kinds and seeds, so that evaluation can refuse to test on them).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from ssrloc.core.errors import ContainerError

from .framing import Reader, Writer, read_bytes
from .header import check_codec_fields, header_checker, is_int, validate_params, vector_code_of  # a container's checks
from .methods import METHODS, MapCodec, get_method

MAGIC = b"SSRC"
VERSION = 1


def codec_identity(weights_hash: str, feature_backend: str, text_model: str | None, vector_code: str) -> str:
    """What a container of a shared codec references: the parameters and every field that changes how its
    vectors are decoded or matched (the features they come from, the caption embedder, the vector code)."""
    return hashlib.sha256(f"{weights_hash}|{feature_backend}|{text_model}|{vector_code}".encode()).hexdigest()


@dataclass
class SharedCodec:
    codec: MapCodec
    header: dict

    @property
    def identity(self) -> str:
        return self.header["identity"]

    @property
    def training_seeds(self) -> dict[str, list[int]]:
        """kind -> scene seeds the codec was trained on."""
        return {k: list(v) for k, v in self.header["provenance"].get("scene_seeds", {}).items()}


def codec_to_bytes(codec: MapCodec, *, feature_backend: str, text_model: str | None, provenance: dict) -> bytes:
    if not codec.method.shareable:
        raise ContainerError(f"{codec.name}: has no trained parameters to share")
    header = {"format": "ssrc", "method": codec.name, "dims": list(codec.dims), "bits": codec.bits,
              "feature_dim": codec.feature_dim, "text_weight": codec.text_weight, "weights_hash": codec.weights_hash,
              "feature_backend": feature_backend, "text_model": text_model, "provenance": provenance,
              "vector_code": codec.vector_code,
              "identity": codec_identity(codec.weights_hash, feature_backend, text_model, codec.vector_code)}
    return Writer(MAGIC, VERSION).json(header).tensors(codec.params).finish()


def codec_from_bytes(data: bytes, name: str = "<codec>") -> SharedCodec:
    r = Reader(data, name)
    r.start(MAGIC, (VERSION,), "an .ssrc codec file")
    if not r.file_crc_ok():
        r.fail("file checksum mismatch (corrupt or truncated)")
    header = r.json("header")
    params = r.tensors("codec parameters")
    r.end()
    _validate_header(header, name)
    validate_params(header, params, name)
    codec = MapCodec(get_method(header["method"]), tuple(header["dims"]), int(header["bits"]), int(header["feature_dim"]),
                     params, float(header["text_weight"]), vector_code=vector_code_of(header))
    if codec.weights_hash != header["weights_hash"]:
        raise ContainerError(f"{name}: weights hash mismatch (the parameters do not belong to this header)")
    if header["identity"] != codec_identity(header["weights_hash"], header["feature_backend"], header["text_model"],
                                            codec.vector_code):
        raise ContainerError(f"{name}: identity does not cover its header (feature backend, text model or vector code "
                             "changed after it was made)")
    return SharedCodec(codec, header)


def _validate_header(h, name: str) -> None:
    bad = header_checker(h, name, ("method", "dims", "bits", "feature_dim", "text_weight", "weights_hash",
                                   "feature_backend", "text_model", "provenance", "identity"))
    if not isinstance(h["identity"], str) or len(h["identity"]) != 64:
        bad("identity is not a sha256 hex digest")
    if h["method"] not in METHODS or not METHODS[h["method"]].shareable:
        bad(f"method {str(h['method'])[:40]!r} is not a shareable vector method")
    check_codec_fields(h, bad)
    if not isinstance(h["feature_backend"], str) or not (h["text_model"] is None or isinstance(h["text_model"], str)):
        bad("feature_backend / text_model are not strings")
    if not isinstance(h["provenance"], dict):
        bad("provenance is not an object")
    seeds = h["provenance"].get("scene_seeds", {})
    if not isinstance(seeds, dict) or not all(isinstance(v, list) and all(is_int(s) for s in v)
                                              for v in seeds.values()):
        bad("provenance.scene_seeds is not {kind: [seeds]}")


def read_codec(path: Path) -> SharedCodec:
    return codec_from_bytes(read_bytes(path, "codec file"), str(path))
