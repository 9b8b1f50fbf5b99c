"""Compression: LLMZip captions, SSR and baseline codecs, the `.ssrz` container and its byte accounting."""

from .codecfile import SharedCodec, codec_from_bytes, codec_to_bytes, read_codec
from .container import ByteStats, Container, byte_stats, from_bytes, is_portable_text_codec, read_container, to_bytes
from .maps import DecodedMap, build_container, decode_captions, decode_container
from .methods import (IMAGE_METHODS, METHODS, REFERENCE, VECTOR_METHODS, MapCodec, Method, fit, fit_kinds, get_method,
                      is_reference, load_plugins, register_method)
from .quantize import BITS
from .retrieval import ranking_metrics, retrieval_metrics, similarity_replication
from .ssr import SSRConfig
from .ssr2 import SSR2Config
from .text import TEXT_CODECS, load_text_codec, load_text_embedder
from .vectorcode import DEFAULT_CODE as DEFAULT_VECTOR_CODE
from .vectorcode import VECTOR_CODES

__all__ = ["ByteStats", "Container", "DecodedMap", "build_container", "byte_stats", "decode_captions", "decode_container",
           "from_bytes", "is_portable_text_codec", "read_container", "to_bytes", "IMAGE_METHODS", "METHODS", "register_method", "load_plugins", "REFERENCE", "VECTOR_METHODS",
           "MapCodec", "Method", "fit", "fit_kinds", "get_method", "is_reference", "BITS", "ranking_metrics", "retrieval_metrics",
           "similarity_replication", "SSRConfig", "SSR2Config", "TEXT_CODECS", "load_text_codec", "load_text_embedder", "SharedCodec",
           "codec_from_bytes", "codec_to_bytes", "read_codec", "DEFAULT_VECTOR_CODE", "VECTOR_CODES"]
