"""One rule for every output: complete or absent.

`atomic_output(path, ...)` yields a temporary sibling to write into (a file path or a folder); on success
it is fsynced and renamed over `path`; on any failure, KeyboardInterrupt included, it is removed and
`path` is untouched. An existing output is refused unless `overwrite`; an output that is (or contains, or
lies inside) one of the command's inputs is always refused. Temporaries left by a killed process are
swept the next time the same output is written.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from .errors import OutputError, UsageError


def _overlaps(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


def check_output(path: Path, *, what: str, overwrite: bool, inputs: Iterable[Path] = ()) -> Path:
    """Validate an output path before any work is done: not an input, not existing unless `overwrite`."""
    path = Path(path)
    resolved = path.resolve()
    for inp in inputs:
        if inp is not None and _overlaps(resolved, Path(inp).resolve()):
            raise UsageError(f"{path} is (or overlaps) the input {inp}; refusing to write over an input", param=what)
    if path.is_symlink() or path.exists():
        if path.is_dir() and not path.is_symlink():
            if any(path.iterdir()) and not overwrite:
                raise UsageError(f"{path} exists and is not empty (pass `overwrite` to replace it)", param=what)
        elif not overwrite:
            raise UsageError(f"{path} exists (pass `overwrite` to replace it)", param=what)
    return path


def _sweep_stale(parent: Path, name: str) -> None:
    """Remove temporaries of `name` left by processes that no longer run."""
    for p in parent.glob(f".{name}.tmp-*"):
        try:
            pid = int(p.name.rsplit(".tmp-", 1)[1].split("-", 1)[0])
        except (IndexError, ValueError):
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        except PermissionError:
            pass


def _fsync_tree(path: Path) -> None:
    if path.is_dir():
        for root, _, files in os.walk(path):
            for f in files:
                fd = os.open(os.path.join(root, f), os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    elif path.exists():
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_output(path: Path, *, what: str = "out", overwrite: bool = False, inputs: Iterable[Path] = (),
                  folder: bool = False) -> Iterator[Path]:
    """Write `path` through a temporary sibling (a folder if `folder`), renamed into place on success."""
    path = check_output(path, what=what, overwrite=overwrite, inputs=inputs)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        _sweep_stale(parent, path.name)
        prefix = f".{path.name}.tmp-{os.getpid()}-"
        if folder:
            tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
        else:
            fd, name = tempfile.mkstemp(prefix=prefix, dir=parent)
            os.close(fd)
            tmp = Path(name)
    except OSError as e:
        raise OutputError(f"cannot write {path} ({e.strerror or e})", param=what) from None
    try:
        yield tmp
        _fsync_tree(tmp)
        if folder:
            os.chmod(tmp, 0o755)
            if path.exists() or path.is_symlink():
                old = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-{os.getpid()}-old-", dir=parent))
                os.replace(path, old / "x") if path.is_dir() and not path.is_symlink() else path.unlink()
                os.replace(tmp, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, path)
        else:
            os.chmod(tmp, 0o644)
            if path.is_dir() and not path.is_symlink():
                raise OutputError(f"{path} is a folder, expected a file path", param=what)
            os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise OutputError(f"cannot write {path} ({e.strerror or e})", param=what) from None
    except BaseException:
        _remove(tmp)
        raise


def _remove(tmp: Path) -> None:
    if tmp.is_dir() and not tmp.is_symlink():
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            tmp.unlink()


def write_bytes_atomic(path: Path, data: bytes, *, what: str = "out", overwrite: bool = False,
                       inputs: Iterable[Path] = ()) -> Path:
    with atomic_output(path, what=what, overwrite=overwrite, inputs=inputs) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def strict_json(value):
    """A JSON-able copy with every non-finite number (NaN, ±inf) as null: strict parsers refuse bare NaN."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", None) == 0:  # numpy scalars
        return strict_json(value.item())
    return value
