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


def _four_maps(d, rng, first_seed: int, views: bool = False):
    """Four synthetic maps of 40, 50, 60, 70 objects (scene seeds first_seed..+3), saved under d; with `views`,
    each with 4 single views per object."""
    paths = []
    for i in range(4):
        p = d / f"map{first_seed + i}"
        omap = synthetic_map(rng, 40 + 10 * i, first_seed + i, d=32, captions=True)
        (_with_views(omap, rng) if views else omap).save(p)
        paths.append(p)
    return d, paths


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    return _four_maps(tmp_path_factory.mktemp("fl"), np.random.default_rng(3), 300)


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
            # the workers are forks of the job's fork server, itself a child of the CLI
            servers = [c for c in _children(p.pid) if b"forkserver" in Path(f"/proc/{c}/cmdline").read_bytes()]
            workers = [w for srv in servers for w in _children(srv)] if p.poll() is None else []
            time.sleep(0.5)
        assert len(workers) == 2, p.communicate()[1][-2000:]
        time.sleep(5)  # let them join the group and train
        os.kill(workers[1], signal.SIGKILL)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1
    assert "killed by signal SIGKILL" in err and "no codec was written" in err, err[-2000:]
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("*.tmp*"))


def _with_views(omap, rng, k: int = 4, noise: float = 0.35):
    """omap with k single views per object: its feature plus noise, the object's own caption."""
    from ssrloc.core.geometry import unit_rows
    from ssrloc.mapping import MapViews

    owner = np.repeat(np.arange(len(omap)), k)
    vf = unit_rows(omap.features[owner] + noise * rng.normal(0, 1, (len(owner), omap.features.shape[1])))
    omap.views = MapViews(vf.astype(np.float32), owner.astype(np.int32), [omap.captions[i] for i in owner])
    return omap


@pytest.fixture(scope="module")
def view_maps(tmp_path_factory):
    return _four_maps(tmp_path_factory.mktemp("fl2"), np.random.default_rng(4), 310, views=True)


def test_ssr2_federated_sends_only_parameters_and_pooled_moments(view_maps):
    """ssr2's SSR-FL: the PCA start from the nodes' summed moments (count, feature sum, Σ x xᵀ: D × D, never N × D),
    FedAvg of G, its bias and the caption shares, the pooled held-out R@1 and the quantization ranges / level
    histograms — nothing shaped like a node's objects or views; the two nodes end with one codec (run_node checks)
    and the provenance records the views each node trained on."""
    d, paths = view_maps
    logs = d / "logs"
    logs.mkdir()
    s = train_codec_federated(maps=paths, world_size=2, method="ssr2", dims=[4, 8], bits=8, out=d / "s2fl.ssrc",
                              local_epochs=5, log_dir=logs)
    prov = read_codec(d / "s2fl.ssrc").header["provenance"]
    assert s.method == "ssr2" and prov["node_objects"] == [40 + 60, 50 + 70]
    assert prov["node_views"] == [4 * 100, 4 * 120] and prov["views"] == 4 * 220
    allowed = {"object counts": [1], "PCA feature sum": [32], "PCA second moments": [32, 32], "view counts": [3],
               "held-out R@1": [2], "s2.weight": [8, 32], "s2.bias": [8], "s2.share": [2], "q.lo8": [8], "q.hi8": [8],
               "q.hist8": [8, 256], "provenance": []}
    for rank in (0, 1):
        log = json.loads((logs / f"rank{rank}.json").read_text())
        names = [e[0] for e in log["sent"]]
        assert names.count("s2.weight") == 300 // 5  # the validated 300 epochs, averaged every 5
        assert names.count("held-out R@1") == 1 + 300 // 25  # the start, then every check_every epochs
        for name, shape, _ in log["sent"]:
            assert name in allowed and list(shape) == allowed[name], (name, shape)
            assert log["objects"] not in shape and 4 * log["objects"] not in shape


def test_one_node_ssr2_federated_trains_as_the_centralized_fit(view_maps, embedder):
    """One node in a gloo group of one: FedAvg is the identity and the start is PCA from moments (an eigensolver
    instead of an SVD), so the codec equals the centralized fit up to that rounding: the same epoch kept, the
    same held-out R@1, G within 1e-3 and the same retrieval of fresh views. The federated start alone is `pca`'s."""
    import torch
    import torch.distributed as dist

    from ssrloc.compression import fit
    from ssrloc.compression.federated import Channel, fit_ssr2_federated
    from ssrloc.compression.pca import pca, pca_from_moments
    from ssrloc.experiments.codecs import corpus_views, load_training_maps
    from ssrloc.experiments.federated import _free_port

    _, paths = view_maps
    omaps = load_training_maps(paths[:2])
    feats = np.concatenate([o.features for o in omaps])
    emb = embedder
    text = emb.embed([c for o in omaps for c in o.captions])
    views = corpus_views(omaps, emb)
    x = feats.astype(np.float64)
    mean, comps = pca_from_moments(len(x), x.sum(0), x.T @ x, 8)
    ref_mean, ref_comps = pca(feats, 8)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-6)
    np.testing.assert_allclose(comps, ref_comps, atol=1e-4)  # same directions and signs

    cen = fit("ssr2", feats, text, (4, 8), bits=8, views=views)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{_free_port()}", rank=0, world_size=1)
    try:
        before = torch.random.get_rng_state()
        fed, info = fit_ssr2_federated(feats, text, views, (4, 8), 8, Channel(0, 1))
        assert torch.equal(before, torch.random.get_rng_state())
    finally:
        dist.destroy_process_group()
    assert info["epoch"] == cen.params["s2.fit"][0] and info["views"] == len(views)
    assert info["held_r1"] == pytest.approx(float(cen.params["s2.fit"][2]), abs=1e-4)
    np.testing.assert_allclose(fed.params["s2.weight"], cen.params["s2.weight"], atol=1e-3)
    q = views.features[::3]
    for c in (4, 8):
        mf = fed.match_vectors(fed.decode_vectors(fed.encode_vectors(feats, text, c), c), text)
        mc = cen.match_vectors(cen.decode_vectors(cen.encode_vectors(feats, text, c), c), text)
        rf = (fed.query(q, views.text[::3], c) @ mf.T).argmax(1)
        rc = (cen.query(q, views.text[::3], c) @ mc.T).argmax(1)
        assert np.mean(rf == rc) >= 0.98, c


def test_train_codec_passes_ssr2_settings_and_refuses_ssrs(view_maps, tmp_path, capsys):
    """`train-codec --method ssr2 --epochs N` trains ssr2 for N epochs (its provenance says so, with the epoch
    kept); SSR's own `--kl` is refused by name and nothing is written."""
    from ssrloc.cli import main

    _, paths = view_maps
    out = tmp_path / "s2.ssrc"
    assert main(["train-codec", "--maps", *map(str, paths[:2]), "--method", "ssr2", "--dims", "4,8", "--epochs", "30",
                 "--out", str(out), "--quiet"]) == 0
    prov = read_codec(out).header["provenance"]
    assert prov["hyperparameters"]["epochs"] == 30 and 0 <= prov["epoch"] <= 30
    assert prov["held_r1"] >= prov["held_r1_start"]
    capsys.readouterr()
    assert main(["train-codec", "--maps", *map(str, paths[:2]), "--method", "ssr2", "--dims", "4", "--kl", "forward",
                 "--out", str(tmp_path / "x.ssrc")]) == 2  # a usage error
    assert "kl" in capsys.readouterr().err and not (tmp_path / "x.ssrc").exists()


def test_train_codec_per_kind_writes_one_codec_a_kind_with_one_projection(view_maps, tmp_path, capsys):
    """`train-codec --method ssr2 --per-kind`: maps of two scene kinds give OUT.replica.ssrc and OUT.kitti.ssrc,
    the same G, each its own offset, provenance naming its kind and every training seed; each compresses a map of
    its kind. Maps of one kind, another method, or SSR-FL are refused by name and nothing is written."""
    from ssrloc.cli import main
    from ssrloc.mapping import ObjectMap

    _, paths = view_maps
    street = tmp_path / "street"
    omap = ObjectMap.load(paths[3])
    omap.scene = {"kind": "kitti", "seed": 900}
    omap.save(street)
    out = tmp_path / "cross.ssrc"

    def argv(maps, *extra, to=out):
        return ["train-codec", "--maps", *map(str, maps), "--method", "ssr2", "--dims", "4,8", "--epochs", "10",
                "--per-kind", "--quiet", "--out", str(to), *extra]

    assert main(argv([paths[0], paths[1], street])) == 0
    room, kitti = read_codec(tmp_path / "cross.replica.ssrc"), read_codec(tmp_path / "cross.kitti.ssrc")
    assert np.array_equal(room.codec.params["s2.weight"], kitti.codec.params["s2.weight"])
    assert not np.allclose(room.codec.params["s2.bias"], kitti.codec.params["s2.bias"])
    assert room.identity != kitti.identity and not out.exists()
    for shared, kind in ((room, "replica"), (kitti, "kitti")):
        prov = shared.header["provenance"]
        assert prov["kind_offset"] == kind and prov["kinds"] == ["kitti", "replica"]
        assert shared.training_seeds == {"replica": [310, 311], "kitti": [900]}
    assert "kind_balance" not in room.header["provenance"]["hyperparameters"]
    assert main(argv([paths[0], paths[1], street], "--kind-balance", to=tmp_path / "bal.ssrc")) == 0
    bal = read_codec(tmp_path / "bal.replica.ssrc")
    assert bal.header["provenance"]["hyperparameters"]["kind_balance"] is True and bal.identity != room.identity
    from ssrloc.experiments.compress import compress_map

    _, s = compress_map(object_map=ObjectMap.load(paths[2]), codec=room, text_codec="raw")
    assert s.method == "ssr2" and s.file_bytes_per_object > 0
    capsys.readouterr()
    x = tmp_path / "x.ssrc"
    for bad, flag in ((argv(paths[:2], to=x), "two scene kinds"), (argv([paths[0], street], "--method", "ssr", to=x), "per-kind"),
                      (argv([paths[0], street], "--federated", "2", to=x), "per-kind"),
                      ([a for a in argv([paths[0], street], "--kind-balance", to=x) if a != "--per-kind"], "per-kind")):
        assert main(bad) == 2, bad
        err = capsys.readouterr().err
        assert flag in err, (bad, err)
    assert not list(tmp_path.glob("x*"))
