"""SSR-FL (torch.distributed, gloo): what crosses the process group, agreement with centralized training,
and a killed worker stopping the job with a named error and no codec file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ssrloc import UsageError
from ssrloc.compression import SSRConfig, read_codec
from ssrloc.experiments.codecs import train_codec
from ssrloc.experiments.federated import train_codec_federated

from helpers import synthetic_map

CFG = SSRConfig(epochs=6, hidden=32)


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    d = tmp_path_factory.mktemp("fl")
    rng = np.random.default_rng(3)
    paths = []
    for seed in (300, 301, 302, 303):
        p = d / f"map{seed}"
        synthetic_map(rng, 40 + 10 * (seed - 300), seed, d=32, captions=True).save(p)
        paths.append(p)
    return d, paths


def test_only_parameters_cross_the_process_group(maps):
    """Each rank logs every tensor it sends: G's flattened weights (initial broadcast and one FedAvg per round),
    the object count, the round's loss, the quantization min / max, the histogram of quantization levels per
    dimension (the entropy code's prior: counts, not objects) and the provenance, nothing shaped like the
    node's objects (N × 32 features or N × 384 caption embeddings)."""
    d, paths = maps
    logs = d / "logs"
    logs.mkdir()
    s = train_codec_federated(maps=paths, world_size=2, dims=[4, 8], bits=8, out=d / "fl2.ssrc", ssr_cfg=CFG,
                              local_epochs=2, log_dir=logs)
    assert s.objects == 40 + 50 + 60 + 70 and s.maps == 4
    prov = read_codec(d / "fl2.ssrc").header["provenance"]
    assert prov["node_objects"] == [40 + 60, 50 + 70]  # round-robin shards: maps 0, 2 and 1, 3
    assert sorted(prov["scene_seeds"]["replica"]) == [300, 301, 302, 303]
    for rank in (0, 1):
        log = json.loads((logs / f"rank{rank}.json").read_text())
        p, n = log["param_count"], log["objects"]
        allowed = {"G initial weights": [p], "object counts": [1], "G weights": [p], "loss": [1], "q.lo8": [8],
                   "q.hi8": [8], "q.hist8": [8, 256], "provenance": []}
        names = [e[0] for e in log["sent"]]
        assert names.count("G weights") == 3  # 6 epochs, averaged every 2
        for name, shape, _ in log["sent"]:
            assert name in allowed and list(shape) == allowed[name], (name, shape)
            assert n not in shape
        assert p > 32 * 32  # the weights are what is large, not the objects


def test_one_node_federated_equals_centralized_training(maps, tmp_path):
    """With one node FedAvg is the identity: the same weights, bit for bit, as `train_codec` — at the same torch
    thread count: the node runs at cpu_count // world_size threads, so the centralized fit runs at that too,
    whatever an earlier test in this process left (LLMZip pins its codec's thread count)."""
    import os

    import torch

    _, paths = maps
    fed = train_codec_federated(maps=paths, world_size=1, dims=[4, 8], bits=8, out=tmp_path / "f.ssrc", ssr_cfg=CFG)
    old = torch.get_num_threads()
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    try:
        cen = train_codec(maps=paths, method="ssr", dims=[4, 8], bits=8, out=tmp_path / "c.ssrc", ssr_cfg=CFG)
    finally:
        torch.set_num_threads(old)
    assert fed.identity == cen.identity
    assert read_codec(tmp_path / "c.ssrc").header["provenance"]["hyperparameters"]["kl"] == "forward"


def test_federated_refuses_more_nodes_than_maps(maps, tmp_path):
    _, paths = maps
    with pytest.raises(UsageError, match="^federated: 5: only 4 maps"):
        train_codec_federated(maps=paths, world_size=5, dims=[4], bits=8, out=tmp_path / "x.ssrc", ssr_cfg=CFG)
    assert not (tmp_path / "x.ssrc").exists()


def _children(pid: int) -> list[int]:
    """Direct children of pid, from /proc."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def test_a_killed_worker_stops_the_job_with_a_named_error_and_no_codec(maps, tmp_path):
    _, paths = maps
    out = tmp_path / "killed.ssrc"
    cmd = [sys.executable, "-m", "ssrloc.cli", "train-codec", "--maps", *map(str, paths), "--federated", "2",
           "--epochs", "100000", "--dims", "4", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        workers = []
        while time.time() < deadline and len(workers) < 2:
            workers = [c for c in _children(p.pid)
                       if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()] if p.poll() is None else []
            time.sleep(0.5)
        assert len(workers) == 2, p.communicate()[1][-2000:]
        time.sleep(8)  # let them join the group and train
        os.kill(workers[1], signal.SIGKILL)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1
    assert "killed by signal SIGKILL" in err and "no codec was written" in err, err[-2000:]
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("*.tmp*"))
