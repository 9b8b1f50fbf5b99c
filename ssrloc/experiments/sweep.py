"""How the cells of an evaluation run: serially, in worker processes on this machine (`--workers N`), or
as Ray tasks on a cluster (`--ray auto|ADDRESS`). Every cell is deterministic, so all three give the same
results, cell by cell."""

from __future__ import annotations

from typing import Callable

from .cells import SceneBundle, run_cell


class SerialRunner:
    name = "serial"

    def run(self, bundle: SceneBundle, cells: list[tuple[int, str, int]], particles: int,
            progress: Callable[[int, int], None] | None = None) -> dict:
        out = {}
        for i, (k, mode, seed) in enumerate(cells):
            out[(k, mode, seed)] = run_cell(bundle, k, mode, seed, particles)
            if progress:
                progress(i + 1, len(cells))
        return out
