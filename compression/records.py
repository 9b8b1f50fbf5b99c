"""Object records of a `.ssrz` container, the part every layout shares:

    RECORDS = u32 n records, then per record:
        u32 record length | payload | u32 CRC32(payload)
        payload = u32 id | 3 x i32 centroid (mm) | 3 x u16 extent (cm) | u16 vector length | vector bytes
                  | u16 caption length | caption bytes
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import ContainerError

from .framing import Reader, Writer

_REC = struct.Struct("<I3i3HH")  # id, centroid mm, extent cm, vector length
RECORD_OVERHEAD = 4 + _REC.size + 2 + 4  # record length, fixed fields, caption length, CRC32
MAX_FIELD_BYTES = 65535


@dataclass
class Record:
    id: int
    centroid: np.ndarray  # (3,) metres, quantized to mm
    extent: np.ndarray  # (3,) metres, quantized to cm
    vector: bytes  # the stored vector (image methods: the encoded crop)
    caption: bytes  # the caption stream, empty for methods without captions

    @property
    def payload_bytes(self) -> int:
        """What the paper counts as memory per element: vector + caption bytes."""
        return len(self.vector) + len(self.caption)


def quantize_centroid(c: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(c) * 1000.0).astype(np.int64)


def quantize_extent(e: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(e) * 100.0), 0, 65535).astype(np.int64)


def record_bytes(r: Record) -> bytes:
    """One record as stored: length, payload, CRC32."""
    c, e = quantize_centroid(r.centroid), quantize_extent(r.extent)
    if len(r.vector) > MAX_FIELD_BYTES or len(r.caption) > MAX_FIELD_BYTES:
        raise ContainerError(f"record {r.id}: vector or caption longer than {MAX_FIELD_BYTES} bytes")
    if not np.all(np.isfinite(r.centroid)) or np.abs(c).max(initial=0) >= 2**31:
        raise ContainerError(f"record {r.id}: centroid {r.centroid} is out of the container's range (±2147 km)")
    payload = _REC.pack(r.id, *c.tolist(), *e.tolist(), len(r.vector)) + r.vector + struct.pack("<H", len(r.caption)) \
        + r.caption
    return struct.pack("<I", len(payload)) + payload + struct.pack("<I", zlib.crc32(payload))


def write_records(w: Writer, records: list[Record]) -> Writer:
    w.u32(len(records))
    for r in records:
        w.raw(record_bytes(r))
    return w


def read_record(r: Reader, i: int, want_vector: int | None, needs_caption: bool) -> Record:
    """Record i at the reader's position. want_vector: the vector length the header implies (None: unknown);
    needs_caption: every record must carry a caption stream."""
    what = f"record {i}"
    payload = r.take(r.u32(f"{what} length"), what)
    if zlib.crc32(payload) != r.u32(f"{what} checksum"):
        r.fail(f"{what} checksum mismatch (corrupt)")
    if len(payload) < _REC.size + 2:
        r.fail(f"{what} too short")
    oid, cx, cy, cz, ex, ey, ez, vlen = _REC.unpack(payload[:_REC.size])
    p = _REC.size
    vec = payload[p:p + vlen]
    p += vlen
    if len(vec) != vlen or p + 2 > len(payload):
        r.fail(f"{what} (object {oid}) vector length {vlen} overruns the record")
    if want_vector is not None and vlen != want_vector:
        r.fail(f"{what} (object {oid}) vector is {vlen} bytes, the header implies {want_vector}")
    clen = struct.unpack("<H", payload[p:p + 2])[0]
    p += 2
    cap = payload[p:p + clen]
    if len(cap) != clen or p + clen != len(payload):
        r.fail(f"{what} (object {oid}) caption length {clen} does not fit the record")
    if needs_caption and clen < 2:
        r.fail(f"{what} (object {oid}) has no caption stream")
    return Record(oid, np.array([cx, cy, cz]) / 1000.0, np.array([ex, ey, ez]) / 100.0, vec, cap)


def read_records(r: Reader, n: int, want_vector: int | None, needs_caption: bool) -> list[Record]:
    records, ids = [], set()
    for i in range(n):
        rec = read_record(r, i, want_vector, needs_caption)
        if rec.id in ids:
            r.fail(f"record {i}: object id {rec.id} appears twice")
        ids.add(rec.id)
        records.append(rec)
    return records
