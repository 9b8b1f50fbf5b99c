"""The framing both file types share (`.ssrz` containers, `.ssrc` codecs): magic, version, length-prefixed
sections each with its CRC32, and a CRC32 of every byte before it at the end of the file.

    magic (4 B) | u16 version | SECTION ... | u32 CRC32 of every byte before it
    SECTION = u32 length | bytes | u32 CRC32(bytes)

`Writer` builds a file, `Reader` takes it apart with every length bounded by what the file holds; both
raise `ContainerError` naming the file and what was being read.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np

from ssrloc.core.errors import ContainerError

MAX_HEADER_BYTES = 1 << 20


class Writer:
    def __init__(self, magic: bytes, version: int):
        self.buf = bytearray(magic + struct.pack("<H", version))

    def raw(self, data: bytes) -> "Writer":
        self.buf += data
        return self

    def u32(self, v: int) -> "Writer":
        self.buf += struct.pack("<I", v)
        return self

    def section(self, data: bytes) -> "Writer":
        self.buf += struct.pack("<I", len(data)) + data + struct.pack("<I", zlib.crc32(data))
        return self

    def json(self, header: dict) -> "Writer":
        return self.section(json.dumps(header, sort_keys=True, separators=(",", ":")).encode())

    def tensors(self, params: dict[str, np.ndarray]) -> "Writer":
        """The codec parameters as safetensors bytes (empty when there are none)."""
        from safetensors.numpy import save

        return self.section(save({k: np.ascontiguousarray(v) for k, v in sorted(params.items())}) if params else b"")

    def finish(self) -> bytes:
        """The file: everything written, then the CRC32 of it."""
        return bytes(self.buf) + struct.pack("<I", zlib.crc32(self.buf))


class Reader:
    def __init__(self, data: bytes, name: str):
        self.data, self.pos, self.name = data, 0, name

    def fail(self, msg: str):
        raise ContainerError(f"{self.name}: {msg}")

    def take(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            self.fail(f"truncated in {what} (needs {n} bytes at offset {self.pos}, file has {len(self.data)})")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def u8(self, what: str) -> int:
        return self.take(1, what)[0]

    def u16(self, what: str) -> int:
        return struct.unpack("<H", self.take(2, what))[0]

    def u32(self, what: str) -> int:
        return struct.unpack("<I", self.take(4, what))[0]

    def start(self, magic: bytes, versions: tuple[int, ...], kind: str) -> int:
        """Magic and version -> the version."""
        if self.take(len(magic), "magic") != magic:
            self.fail(f"not {kind} (bad magic)")
        version = self.u16("version")
        if version not in versions:
            self.fail(f"{kind} version {version}, this reader knows {', '.join(map(str, versions))}")
        return version

    def file_crc_ok(self) -> bool:
        d = self.data
        return len(d) >= 4 and zlib.crc32(d[:-4]) == struct.unpack("<I", d[-4:])[0]

    def section(self, what: str, max_len: int | None = None) -> bytes:
        n = self.u32(f"{what} length")
        if max_len is not None and n > max_len:
            self.fail(f"{what} length {n} is more than {max_len} bytes (corrupt)")
        data = self.take(n, what)
        if zlib.crc32(data) != self.u32(f"{what} checksum"):
            self.fail(f"{what} checksum mismatch (corrupt)")
        return data

    def json(self, what: str = "header") -> dict:
        hb = self.section(what, MAX_HEADER_BYTES)
        try:
            return json.loads(hb)
        except (ValueError, RecursionError):
            self.fail(f"{what} is not JSON")

    def tensors(self, what: str = "codec parameters") -> dict[str, np.ndarray]:
        from safetensors import SafetensorError
        from safetensors.numpy import load

        pb = self.section(what)
        try:
            return dict(load(pb)) if pb else {}
        except (SafetensorError, ValueError) as e:
            self.fail(f"{what} unreadable ({e})")

    def end(self) -> None:
        """The file checksum is the last thing in the file."""
        self.u32("file checksum")
        if self.pos != len(self.data):
            self.fail(f"{len(self.data) - self.pos} trailing bytes after the file checksum")
        if not self.file_crc_ok():
            self.fail("file checksum mismatch (corrupt)")


def read_bytes(path: Path, what: str = "file") -> bytes:
    """A container or codec file's bytes, or a ContainerError naming it."""
    path = Path(path)
    if path.is_dir():
        hint = " (an object map folder: make a container of it with `ssrloc compress`)" \
            if (path / "objects.json").is_file() else ""
        raise ContainerError(f"{path}: is a folder, expected a {what}{hint}")
    if not path.is_file():
        raise ContainerError(f"{path}: {what} not found")
    try:
        return path.read_bytes()
    except OSError as e:
        raise ContainerError(f"{path}: unreadable ({e.strerror or e})") from None
