"""What a codec header must say, checked field by field: the identity fields a `.ssrz` container header and a
`.ssrc` codec header share, the container header, and the codec parameters the header implies (the method's
own rules: `Method.check_params`). Every failure is a `ContainerError` naming the file and the field."""

from __future__ import annotations

import numpy as np

from ssrloc.core.errors import ContainerError

from .budget import MAX_SIZES
from .methods import METHODS
from .quantize import BITS
from .vectorcode import FIXED, VECTOR_CODES, entropy_coded

MAX_DIMS = 65535


def is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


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


def check_codec_fields(h: dict, bad) -> None:
    """The codec identity fields a container header and a `.ssrc` header share; bad(msg) raises."""
    if h["method"] not in METHODS:
        bad(f"method {str(h['method'])[:40]!r} is unknown (known: {', '.join(METHODS)})")
    m = METHODS[h["method"]]
    dims = h["dims"]
    if not isinstance(dims, list) or not dims or not all(is_int(c) and 1 <= c <= MAX_DIMS for c in dims) \
            or dims != sorted(set(dims)):
        bad(f"dims {str(dims)[:40]} are not increasing integers in 1..{MAX_DIMS}")
    if not is_int(h["bits"]) or h["bits"] not in BITS:
        bad(f"bits {h['bits']!r} not in {BITS}")
    fd = h["feature_dim"]
    if not is_int(fd) or not 1 <= fd <= 1 << 16:
        bad(f"feature_dim {fd!r} is impossible")
    limit = m.max_dims(fd, None)
    if limit is not None and max(dims) > limit:
        bad(f"dims {max(dims)} exceed {m.name}'s limit {limit}")
    tw = h["text_weight"]
    if not isinstance(tw, (int, float)) or isinstance(tw, bool) or not 0.0 <= tw <= 1.0:
        bad(f"text_weight {tw!r} is not in [0, 1]")
    if not isinstance(h["weights_hash"], str) or len(h["weights_hash"]) != 64:
        bad("weights_hash is not a sha256 hex digest")
    vector_code_of(h, bad)


CONTAINER_KEYS = ("method", "dims", "stored_dims", "bits", "feature_dim", "text_weight", "weights_hash", "objects",
                  "text_codec", "text_model", "feature_backend", "caption_backend")


def validate_header(header, name: str) -> dict:
    """Types, ranges and required keys of a container header; raises ContainerError naming the field."""
    bad = header_checker(header, name, CONTAINER_KEYS)
    check_codec_fields(header, bad)
    m = METHODS[header["method"]]
    dims, sd = header["dims"], header["stored_dims"]
    if not is_int(sd) or not (sd in dims or (m.nested and 1 <= sd <= max(dims))):
        bad(f"stored_dims {sd!r} is not one of the fitted sizes {dims}")
    if not is_int(header["objects"]) or header["objects"] < 1:
        bad(f"objects {header['objects']!r} is not a count of at least one object (an empty map cannot localize)")
    if header.get("codec", "map") not in ("map", "shared") or (header.get("codec") == "shared" and not m.shareable):
        bad(f"codec {header.get('codec')!r} is not 'map' or 'shared' (shareable methods only)")
    if m.uses_caption and not (isinstance(header["text_codec"], str) and isinstance(header["text_model"], str)):
        bad(f"of a {m.name} container names no text codec / text model")
    tk = header.get("text_codec_kernels")
    if tk is not None and not (isinstance(tk, str) and 0 < len(tk) <= 100):
        bad(f"text_codec_kernels {str(tk)[:40]!r} is not a kernel family name")
    if "made_by" in header and not isinstance(header["made_by"], dict):
        bad(f"made_by {str(header['made_by'])[:40]!r} is not an object")
    for key in ("feature_backend", "caption_backend"):
        if not isinstance(header[key], str):
            bad(f"{key} is not a string")
    if "budget" in header:
        check_budget_field(header, m, bad)
    return header


def check_budget_field(header: dict, m, bad) -> None:
    """A budgeted container's `budget`: its sizes (0 = no vector, only for caption methods) among the fitted ones."""
    b = header["budget"]
    if not isinstance(b, dict) or not isinstance(b.get("sizes"), list) or not isinstance(b.get("target_bytes"),
                                                                                        (int, float)):
        bad("budget is not an object with sizes and target_bytes")
    sizes, dims = b["sizes"], header["dims"]
    allowed = ([0] if m.uses_caption else []) + list(dims)
    if not m.nested or m.image or header.get("codec", "map") != "map":
        bad(f"budget on a {m.name} container (budgets are for nested methods with their own codec)")
    if not sizes or len(sizes) > MAX_SIZES or sizes != sorted(set(sizes)) or not all(is_int(c) and c in allowed for c in sizes):
        bad(f"budget sizes {str(sizes)[:40]} are not increasing sizes among {allowed}")
    if header["stored_dims"] != max(dims):
        bad(f"stored_dims {header['stored_dims']} of a budgeted container is not its largest size {max(dims)}")


def vector_code_of(header: dict, bad=None) -> str:
    """The header's vector code (fixed when absent: the layout before entropy-coded vectors)."""
    code = header.get("vector_code", FIXED)
    if code not in VECTOR_CODES and bad is not None:
        bad(f"vector_code {str(code)[:20]!r} is not one of {', '.join(VECTOR_CODES)}")
    return code


def validate_params(header: dict, params: dict[str, np.ndarray], name: str) -> None:
    """Every parameter the method needs is there, with the right shape and sane values (the method's rules), and
    the entropy code's priors when the vectors are entropy-coded."""
    m = METHODS[header["method"]]
    problem = m.check_params(params, tuple(header["dims"]), header["feature_dim"])
    if not problem and not m.image and entropy_coded(vector_code_of(header), header["bits"]):
        levels = 1 << header["bits"]
        for c in m.range_keys(tuple(header["dims"])):
            mode, decay = params.get(f"q.mode{c}"), params.get(f"q.decay{c}")
            if mode is None or decay is None or mode.shape != (c,) or decay.shape != (c,):
                problem = f"lack the entropy code's prior q.mode{c} / q.decay{c} of shape ({c},)"
            elif not (np.all(mode == np.round(mode)) and np.all((mode >= 0) & (mode < levels))
                      and np.all(decay == np.round(decay)) and np.all((decay >= 1) & (decay < 1 << 16))):
                problem = f"prior q.mode{c} / q.decay{c} is not integer levels / decays in range"
    if problem:
        raise ContainerError(f"{name}: codec parameters {problem}")
