"""How the cells of an evaluation run: serially, in worker processes on this machine (`--workers N`), or
as Ray tasks on a cluster (`--ray auto|ADDRESS`; Ray is the one distributed engine, no scheduler of our own).
Every cell is deterministic, so all three give the same results, cell by cell.

`submit` starts a scene's cells and returns at once (the serial runner runs them when asked for the results), so
`eval` prepares the next scene while the workers localize in the last one; `call` runs one function in a worker
the same way (a scene's query perception while the caller maps it)."""

from __future__ import annotations

import os
import pickle
import socket
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable

from ssrloc.core.errors import BackendError, UsageError

from .cells import SceneBundle, run_cell

Cells = list[tuple[int, str, int]]
Stores = dict[tuple[int, str, int], str] | None  # cell -> where its worker writes its metrics (the run cache)
Bar = Callable[[int, int], None] | None


class Pending:
    """A scene's cells in flight: `result(progress)` waits for them (cell key -> metrics); `cancel()` drops them."""

    def __init__(self, collect: Callable[[Bar], dict], cancel: Callable[[], None] = lambda: None):
        self._collect, self._cancel = collect, cancel

    def result(self, progress: Bar = None) -> dict:
        return self._collect(progress)

    def cancel(self) -> None:
        self._cancel()


class Streams:
    """One scene's cells submitted in parts (as each method's maps are ready) and collected as one: `pending()`
    waits for every part (their results merged, progress over all of them); `cancel()` drops them all."""

    def __init__(self):
        self.parts: list[tuple[int, Pending]] = []

    def add(self, n: int, part: Pending) -> None:
        self.parts.append((n, part))

    def cancel(self) -> None:
        for _, part in self.parts:
            part.cancel()

    def pending(self) -> Pending:
        total = sum(n for n, _ in self.parts)

        def collect(progress: Bar) -> dict:
            out: dict = {}
            try:
                for n, part in self.parts:
                    done = len(out)
                    out.update(part.result((lambda a, b, done=done: progress(done + a, total)) if progress else None))
            except BaseException:
                self.cancel()
                raise
            return out

        return Pending(collect, self.cancel)


class Runner:
    """How cells run: `submit` starts them, `run` waits for them. `slots`: how many tasks run at once (eval prepares
    that many scenes as tasks when it is over 1)."""

    name = "runner"
    slots = 1

    def submit(self, bundle: SceneBundle, cells: Cells, particles: int, stores: Stores = None) -> Pending:
        raise NotImplementedError

    def run(self, bundle: SceneBundle, cells: Cells, particles: int, progress: Bar = None) -> dict:
        return self.submit(bundle, cells, particles).result(progress)

    def call(self, fn: Callable, *args) -> Pending:
        """`fn(*args)` (a module-level function: it may run in a worker) beside the caller's own work; here, when
        its result is asked for. `result()` gives what fn returned or raises what it raised."""
        return Pending(lambda progress: fn(*args))


class SerialRunner(Runner):
    name = "serial"

    def submit(self, bundle: SceneBundle, cells: Cells, particles: int, stores: Stores = None) -> Pending:
        def collect(progress: Bar) -> dict:
            out = {}
            for i, (k, mode, seed) in enumerate(cells):
                out[(k, mode, seed)] = run_cell(bundle, k, mode, seed, particles, (stores or {}).get((k, mode, seed)))
                if progress:
                    progress(i + 1, len(cells))
            return out

        return Pending(collect)


_WORKER_BUNDLE: dict[str, SceneBundle] = {}


_BLAS_LIMIT: list = []


def _one_thread_per_process() -> None:
    """One process per core: numba's kernels and BLAS's products on one thread each (no oversubscription; a BLAS
    product's numbers do not depend on its thread count, checked on eval's results)."""
    import numba
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    if not _BLAS_LIMIT:
        _BLAS_LIMIT.append(threadpool_limits(1, user_api="blas"))  # held: the limit stays for the process's life


def _worker_cell(path: str, k: int, mode: str, seed: int, particles: int, store: str | None) -> tuple[tuple, dict]:
    if path not in _WORKER_BUNDLE:
        _WORKER_BUNDLE.clear()
        with open(path, "rb") as f:
            _WORKER_BUNDLE[path] = pickle.load(f)
    return (k, mode, seed), run_cell(_WORKER_BUNDLE[path], k, mode, seed, particles, store)


class ProcessRunner(Runner):
    """Cells in `workers` processes (spawned: no inherited threads); the scene is pickled once to a temporary
    file each worker loads once."""

    name = "processes"

    def __init__(self, workers: int):
        if workers < 1:
            raise UsageError(f"must be >= 1, got {workers}", param="workers")
        import multiprocessing as mp

        self.workers = self.slots = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_one_thread_per_process)

    def submit(self, bundle: SceneBundle, cells: Cells, particles: int, stores: Stores = None) -> Pending:
        fd, path = tempfile.mkstemp(prefix="ssrloc-scene-", suffix=".pkl")
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump(bundle, f, protocol=pickle.HIGHEST_PROTOCOL)
            futures = [self.pool.submit(_worker_cell, path, k, mode, seed, particles, (stores or {}).get((k, mode, seed)))
                       for k, mode, seed in cells]
        except BaseException:
            os.unlink(path)
            raise

        def collect(progress: Bar) -> dict:
            try:
                out = {}
                for i, fut in enumerate(as_completed(futures)):
                    key, res = fut.result()
                    out[key] = res
                    if progress:
                        progress(i + 1, len(cells))
                return out
            finally:
                cancel()

        def cancel() -> None:
            for fut in futures:
                fut.cancel()
            if os.path.exists(path):
                os.unlink(path)

        return Pending(collect, cancel)

    def call(self, fn: Callable, *args) -> Pending:
        fut = self.pool.submit(fn, *args)
        return Pending(lambda progress: fut.result(), fut.cancel)

    def __del__(self):
        pool = getattr(self, "pool", None)
        if pool is not None:
            pool.shutdown(cancel_futures=True)


class RayRunner(Runner):
    """Cells as Ray tasks. `address`: 'auto' joins a running cluster (`ray start --head`) or, when none runs,
    starts a local one; anything else is a cluster address (ray://host:port or host:port)."""

    name = "ray"

    def __init__(self, address: str):
        try:
            import ray
        except ImportError:
            raise BackendError("Ray is not installed (pip install 'ray>=2.9')", param="ray") from None
        self.ray = ray
        if address != "auto":
            _check_reachable(address)  # also when this process already runs Ray: an explicit address must answer
        if not ray.is_initialized():
            kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
            if address == "auto":
                try:
                    ray.init(address="auto", **kw)
                except (ConnectionError, RuntimeError, ValueError):
                    ray.init(**kw)  # no cluster running: a local one on this machine
            else:
                ray.init(address=address, **kw)
        self._task = ray.remote(num_cpus=1)(_ray_cell)
        self._call = ray.remote(num_cpus=1)(_ray_call)
        self.slots = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def submit(self, bundle: SceneBundle, cells: Cells, particles: int, stores: Stores = None) -> Pending:
        ray = self.ray
        ref = ray.put(bundle)
        pending = {self._task.remote(ref, k, mode, seed, particles, (stores or {}).get((k, mode, seed))): (k, mode, seed)
                   for k, mode, seed in cells}

        def collect(progress: Bar) -> dict:
            out = {}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for d in done:
                    out[pending.pop(d)] = ray.get(d)
                if progress:
                    progress(len(out), len(cells))
            return out

        def cancel() -> None:
            for r in list(pending):
                ray.cancel(r)
            pending.clear()

        return Pending(collect, cancel)

    def call(self, fn: Callable, *args) -> Pending:
        ray = self.ray
        ref = self._call.remote(fn, *args)  # retried on another worker when its worker dies (Ray's task retries)
        return Pending(lambda progress: ray.get(ref), lambda: ray.cancel(ref))


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in seconds on an address nothing answers at (ray.init would retry for minutes)."""
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise UsageError(f"{address!r} is not auto or HOST:PORT (a Ray head's GCS address, e.g. 10.0.0.5:6379)", param="ray")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise BackendError(f"no Ray head answers at {address} ({e.strerror or e})", param="ray") from None


def _ray_cell(bundle: SceneBundle, k: int, mode: str, seed: int, particles: int, store: str | None) -> dict:
    _one_thread_per_process()
    return run_cell(bundle, k, mode, seed, particles, store)


def _ray_call(fn: Callable, *args):
    _one_thread_per_process()
    return fn(*args)


class CachedRunner(Runner):
    """Another runner's cells, each looked up in a run cache first (cache.RunCache): a cached run is not run again,
    and each run that does is written to the cache by the process that ran it, the moment it ends."""

    def __init__(self, inner: Runner, cache):
        self.inner, self.cache, self.name, self.slots = inner, cache, inner.name, inner.slots

    def submit(self, bundle: SceneBundle, cells: Cells, particles: int, stores: Stores = None) -> Pending:
        c = self.cache
        keys = c.entry_keys(bundle, sorted({k for k, _, _ in cells}))
        hits, misses, paths = {}, [], {}
        for cell in cells:
            key = c.key(keys[cell[0]], cell[1], cell[2], particles)
            got = c.get(key)
            if got is not None:
                hits[cell] = got
            else:
                misses.append(cell)
                paths[cell] = str(c.path(key))
        c.reused += len(hits)
        c.executed += len(misses)
        part = self.inner.submit(bundle, misses, particles, paths) if misses else None

        def collect(progress: Bar) -> dict:
            out = dict(hits)
            if part is not None:
                out.update(part.result((lambda a, b: progress(len(hits) + a, len(cells))) if progress else None))
            elif progress:
                progress(len(cells), len(cells))
            return out

        return Pending(collect, part.cancel if part is not None else (lambda: None))

    def call(self, fn: Callable, *args) -> Pending:
        return self.inner.call(fn, *args)


def make_runner(workers: int = 1, ray: str | None = None):
    """serial (workers 1), a process pool on this machine, or Ray tasks."""
    if ray is not None:
        if not ray.strip():
            raise UsageError("give auto or HOST:PORT, not an empty address", param="ray")
        return RayRunner(ray)
    return SerialRunner() if workers <= 1 else ProcessRunner(workers)
