"""Shared fixtures: tiny generated scenes (session scope), the default scenes and their maps, and the offline
models, each built or loaded once per test session."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the CLI does: spinning OpenMP waits collapse on a busy CI box
# Under pytest-xdist each worker (and every process it starts) gets its share of the cores for torch's and numba's
# thread pools, not all of them: two workers at two threads each on two cores took 391 s against 364 s so
# (stop 46, one run each, idle). What pins its own count keeps it: LLMZip codes at its codec's thread count,
# SSR-FL nodes at cores // nodes.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    _SHARE = str(max(1, (os.cpu_count() or 1) // _WORKERS))
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(_var, _SHARE)

from ssrloc.compression import load_text_embedder  # noqa: E402


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (`-n 2 --dist loadgroup`, the README's test command) the tests of one default scene run
    on one worker, so each default scene is built once per session, not once per worker."""
    for item in items:
        if item.get_closest_marker("xdist_group"):
            continue
        names = set(getattr(item, "fixturenames", ()))
        for kind in ("kitti", "replica"):
            if f"default_{kind}" in names:
                item.add_marker(pytest.mark.xdist_group(kind))
                break


@pytest.fixture(scope="session")
def small_replica(tmp_path_factory):
    from ssrloc.scenes import SceneConfig, make_scene, write_scene

    scene = make_scene("replica", 3, SceneConfig(objects=24, frames=10))
    out = tmp_path_factory.mktemp("scenes") / "replica_small"
    write_scene(scene, out)
    return scene, out


@pytest.fixture(scope="session")
def ideal_replica(tmp_path_factory):
    """A tiny room seen by ideal sensors (no odometry drift, gravity, depth or detector noise)."""
    from ssrloc.scenes import SceneConfig, make_scene, write_scene

    scene = make_scene("replica", 3, SceneConfig(objects=24, frames=10, ideal=("all",)))
    out = tmp_path_factory.mktemp("scenes") / "replica_ideal"
    write_scene(scene, out)
    return scene, out


def _default_scene_and_map(kind: str, tmp_path_factory):
    """The default scene of `kind` (seed 0), written once, and its sim/sim object map."""
    from ssrloc.experiments.make_map import map_dataset
    from ssrloc.experiments.make_scene import make_dataset

    out = tmp_path_factory.mktemp("scenes") / f"{kind}0"
    make_dataset(kind=kind, seed=0, out=out)
    omap, summary = map_dataset(dataset=out, out=out.parent / f"{kind}0_map")
    return out, omap, summary


@pytest.fixture(scope="session")
def default_replica(tmp_path_factory):
    return _default_scene_and_map("replica", tmp_path_factory)


@pytest.fixture(scope="session")
def default_kitti(tmp_path_factory):
    return _default_scene_and_map("kitti", tmp_path_factory)


@pytest.fixture(scope="session")
def llmzip():
    """The portable caption coder (the exact-integer SmolLM2), the default of new containers."""
    from ssrloc.compression import load_text_codec

    return load_text_codec("llmzip")


@pytest.fixture(scope="session")
def float_llmzip():
    """The float coder of earlier containers (`llmzip-float`)."""
    from ssrloc.compression import load_text_codec

    return load_text_codec("llmzip-float")


@pytest.fixture(scope="session")
def embedder():
    return load_text_embedder()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
