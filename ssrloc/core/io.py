"""One rule for every output: complete or absent.

`atomic_output(path, ...)` yields a temporary sibling to write into (a file path or a folder); on success
it is fsynced and renamed over `path`; on any failure, KeyboardInterrupt included, it is removed and
`path` is untouched. An existing output is refused unless `overwrite`; an output that is (or contains, or
lies inside) one of the command's inputs is always refused. Temporaries left by a killed process are
swept the next time the same output is written.

Two writers of one output: a run holds `.<name>.lock` (its pid) beside the output for its lifetime, so a second
run of any command given the same output stops at once, naming the first; and the final rename refuses when the
output was created or replaced meanwhile by anything else (a writer that takes no lock), so nothing another process
wrote is replaced unseen. A lock whose process is gone is taken over.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import tempfile
import time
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


def _identity(path: Path):
    """What the output is now: None (absent), or (inode, mtime) of the file or folder there."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns


def _take_lock(parent: Path, name: str, what: str, path: Path) -> Path:
    """`.<name>.lock` beside the output, created exclusively with this pid; OutputError naming the holder when a
    live process holds it."""
    lock = parent / f".{name}.lock"
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                holder = int(lock.read_text().strip() or "0")
            except (OSError, ValueError):
                holder = 0
            if holder == os.getpid():
                raise OutputError(f"{path} is being written by this process already (an output given twice)",
                                  param=what) from None
            if holder <= 0:  # empty: a writer between creating its lock and writing its pid, unless it is old
                with contextlib.suppress(OSError):
                    if time.time() - lock.stat().st_mtime < 10.0:
                        raise OutputError(f"{path} is being written by another ssrloc process (its lock {lock} was "
                                          "just taken); wait for it to finish or choose another output", param=what)
            alive = holder > 0
            if alive:
                try:
                    os.kill(holder, 0)
                except ProcessLookupError:
                    alive = False
                except PermissionError:
                    pass
            if alive:
                raise OutputError(f"{path} is being written by another ssrloc process (pid {holder}, lock {lock}); "
                                  "wait for it to finish or choose another output", param=what) from None
            with contextlib.suppress(OSError):  # its writer is gone: take it over
                lock.unlink()
            continue
        except OSError as e:  # a read-only or full file system
            raise OutputError(f"cannot write {path} ({e.strerror or e})", param=what) from None
        try:
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
        except OSError as e:  # a full disk: no lock, no output
            with contextlib.suppress(OSError):
                lock.unlink()
            raise OutputError(f"cannot write {path} ({e.strerror or e})", param=what) from None
        return lock
    raise OutputError(f"cannot take the lock {lock} of {path}", param=what)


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
    except OSError as e:
        raise OutputError(f"cannot write {path} ({e.strerror or e})", param=what) from None
    lock = _take_lock(parent, path.name, what, path)
    try:
        with _locked_output(path, parent, what, folder) as tmp:
            yield tmp
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()


@contextlib.contextmanager
def _locked_output(path: Path, parent: Path, what: str, folder: bool) -> Iterator[Path]:
    seen = _identity(path)  # what was there when the run began (checked again before the rename)
    try:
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
        if _identity(path) != seen:
            raise OutputError(f"{path} was {'created' if seen is None else 'replaced'} by another process while this "
                              "run wrote its output; refusing to replace it (this run's output is discarded)",
                              param=what)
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


def final_path(path: Path) -> Path:
    """`path` as it will read once every atomic output it lies in is renamed into place: each temporary component
    `.<name>.tmp-<pid>-<random>` becomes `<name>` (what a report records of a dataset written beside it)."""
    parts = [re.sub(r"^\.(.+)\.tmp-\d+-[^/]*$", r"\1", p) for p in Path(path).parts]
    return Path(*parts) if parts else Path(path)


def replace_atomic(path: Path, data: bytes) -> None:
    """A cache file: `data` at `path`, complete or absent — written to a temporary sibling, flushed to disk and renamed
    over `path` (no lock, no overwrite check: the caches' files are keyed by their content's inputs). The temporary is
    removed on failure; OSError (a full or read-only disk) is the caller's to swallow or raise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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
