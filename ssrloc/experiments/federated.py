"""`train-codec --federated`: SSR-FL over torch.distributed (gloo), for `ssr` and `ssr2`.

Local: N worker processes on this machine (torch.multiprocessing, forks of a fork server), each loading only its own
shard of the training maps (maps round-robin over the ranks); rank 0 hands the averaged codec to the
parent, which writes the `.ssrc` file only when every worker finished. A worker that dies (killed,
crashed) stops the job with a `FederatedError` naming it; the output is never written.

Across machines: each node runs `train-codec --init-method tcp://HOST:PORT --rank R --world-size N` with
its own maps; rank 0 writes the codec.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
from datetime import timedelta
from pathlib import Path

import numpy as np

from ssrloc.compression import (DEFAULT_VECTOR_CODE, SSRConfig, codec_from_bytes, codec_to_bytes, load_text_embedder)
from ssrloc.compression.federated import Channel, fit_ssr2_federated, fit_ssr_federated
from ssrloc.core.errors import ContainerError, FederatedError, UsageError
from ssrloc.core.io import check_output, write_bytes_atomic
from ssrloc.core.types import Progress

from .profile import Settings
from .codecs import (TrainCodecSummary, check_codec_method, corpus_views, expand_maps, load_training_maps, training_profile,
                     scene_seeds)
from .settings import DEFAULTS


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


CONNECT_S = 8.0  # a node that cannot reach rank 0's rendezvous in this long (or its peer timeout) gives up


def _check_rendezvous(init_method: str, rank: int, within_s: float = CONNECT_S) -> None:
    """A node other than rank 0 first checks that something listens at a tcp:// rendezvous (rank 0 opens it):
    an unreachable one is one named error after `within_s` seconds, not torch's retries until `timeout`."""
    if rank == 0 or not init_method.startswith("tcp://"):
        return
    host, _, port = init_method[len("tcp://"):].rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise UsageError(f"{init_method!r} is not tcp://HOST:PORT", param="init_method") from None
    deadline = time.monotonic() + within_s
    while True:
        try:
            with socket.create_connection((host.strip("[]") or "127.0.0.1", port_n), timeout=1.0):
                return
        except OSError as e:
            if time.monotonic() >= deadline:
                raise FederatedError(f"rank {rank}: no rank 0 answers at {init_method} after {within_s:g} s "
                                     f"({e.strerror or e})") from None
            time.sleep(0.25)


def check_timeout(timeout_s) -> float:
    """Seconds to wait for a peer: finite, positive, at most a day."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not (0 < timeout_s <= 86_400):
        raise UsageError(f"must be a number of seconds in (0, 86400], got {timeout_s!r}", param="timeout")
    return float(timeout_s)


def run_node(rank: int, world_size: int, init_method: str, maps: list[str], dims: list[int], bits: int, seed: int,
             text_model: str, cfg, local_epochs: int, timeout_s: float, result: str | None,
             log_dir: str | None = None, progress_q=None, vector_code: str = DEFAULT_VECTOR_CODE,
             method: str = DEFAULTS.method) -> None:
    """One node: join the group, load its own maps, train `method` with `cfg` (SSRConfig or SSR2Config), and
    (rank 0) write the codec bytes to `result`. `log_dir`: each rank writes what it sent (Channel.log) to
    log_dir/rank<R>.json."""
    import torch
    import torch.distributed as dist

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // world_size))
    _check_rendezvous(init_method, rank, min(CONNECT_S, timeout_s))  # a peer timeout below 8 s bounds this wait too
    try:
        dist.init_process_group("gloo", init_method=init_method, rank=rank, world_size=world_size,
                                timeout=timedelta(seconds=timeout_s))
    except (RuntimeError, ValueError) as e:
        raise FederatedError(f"rank {rank}: cannot join the process group at {init_method} ({e})") from None
    try:
        omaps = load_training_maps([Path(m) for m in maps])
        features = np.concatenate([o.features for o in omaps])
        embedder = load_text_embedder(text_model)
        text_emb = embedder.embed([c for o in omaps for c in o.captions])
        ch = Channel(rank, world_size)
        report = (lambda i, n: progress_q.put(("rounds", i, n))) if progress_q is not None and rank == 0 else None
        t0 = time.perf_counter()
        views = None
        if method == "ssr2":  # each view against its own map's objects: the node's own maps only
            views = corpus_views(omaps, embedder)
            codec, info = fit_ssr2_federated(features, text_emb, views, dims, bits, ch, cfg, local_epochs, seed,
                                             vector_code, report)
        else:
            codec, info = fit_ssr_federated(features, text_emb, dims, bits, ch, cfg, local_epochs, seed, vector_code,
                                            report)
        train_s = time.perf_counter() - t0
        mine = {"maps": list(maps), "objects": int(len(features)), "views": 0 if views is None else int(len(views)),
                "scene_seeds": scene_seeds(omaps),
                "feature_backend": omaps[0].feature_backend, "identity": codec.weights_hash}
        nodes = ch.all_gather_object("provenance", mine)
        if len({n["identity"] for n in nodes}) != 1 or len({n["feature_backend"] for n in nodes}) != 1:
            raise FederatedError("the nodes ended with different codecs or feature backends: "
                                 + ", ".join(f"rank {i}: {n['feature_backend']} {n['identity'][:12]}" for i, n in enumerate(nodes)))
        if log_dir is not None:
            Path(log_dir, f"rank{rank}.json").write_text(json.dumps({"sent": ch.log, "param_count": int(sum(
                v.size for k, v in codec.params.items() if k.startswith(("g.", "s2.")))), "objects": int(len(features))}))
        if rank == 0:
            seeds: dict[str, list[int]] = {}
            for n in nodes:
                for k, v in n["scene_seeds"].items():
                    seeds.setdefault(k, []).extend(v)
            provenance = {"maps": [m for n in nodes for m in n["maps"]], "objects": info["objects"],
                          "scene_seeds": seeds, "seed": int(seed), "train_s": round(train_s, 3),
                          "training": f"federated ({world_size} nodes, FedAvg every {local_epochs} epoch(s), "
                                      f"{info['rounds']} rounds)",
                          "node_objects": [n["objects"] for n in nodes], "hyperparameters": codec.method.hyperparameters(cfg)}
            if views is not None:
                provenance.update(views=info["views"], node_views=[n["views"] for n in nodes], epoch=info["epoch"],
                              held_r1_start=info.get("held_r1_start"), held_r1=info.get("held_r1"))
            data = codec_to_bytes(codec, feature_backend=omaps[0].feature_backend, text_model=embedder.fingerprint,
                                  provenance=provenance)
            write_bytes_atomic(Path(result), data, overwrite=True)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


def _worker(rank: int, world_size: int, init_method: str, shards: list[list[str]], kw: dict) -> None:
    run_node(rank, world_size, init_method, shards[rank], **kw)


def train_codec_federated(*, maps: list[Path], world_size: int, method: str = DEFAULTS.method,
                          dims: list[int] = list(DEFAULTS.dims),
                          bits: int = DEFAULTS.bits, out: Path, seed: int = DEFAULTS.seed,
                          text_model: str = DEFAULTS.text_model, ssr_cfg: SSRConfig | None = None, ssr2_cfg=None,
                          profile: "Settings | Path | None" = None,
                          local_epochs: int = 1, init_method: str | None = None, rank: int | None = None,
                          vector_code: str = DEFAULT_VECTOR_CODE,
                          timeout_s: float = 300.0, overwrite: bool = False, log_dir: Path | None = None,
                          progress: Progress = None) -> TrainCodecSummary:
    """SSR-FL: `world_size` nodes, each with a disjoint shard of `maps`. Without `init_method`, all of them are
    local processes (maps split round-robin); with it, this process is node `rank` holding all of `maps`. It trains
    with the settings a centralized fit takes (codecs.training_profile: the maps' kind's profile, `profile` over it;
    ssr_cfg, ssr2_cfg over those)."""
    m = check_codec_method(method, dims)
    if not m.federated:
        raise UsageError(f"{method} has no federated trainer (SSR-FL trains ssr and ssr2)", param="method")
    if world_size < 1:
        raise UsageError(f"need >= 1 node, got {world_size}", param="federated")
    if local_epochs < 1:
        raise UsageError(f"need >= 1, got {local_epochs}", param="local_epochs")
    timeout_s = check_timeout(timeout_s)
    paths = expand_maps(maps)
    out = Path(out)
    check_output(out, what="out", overwrite=overwrite, inputs=paths)
    prof = training_profile(paths, profile)
    cfg = (ssr2_cfg or prof.ssr2) if m.uses_views else (ssr_cfg or prof.ssr)
    kw = dict(dims=list(dims), bits=bits, seed=seed, text_model=text_model, cfg=cfg, local_epochs=local_epochs,
              vector_code=vector_code, method=m.name,
              timeout_s=timeout_s, log_dir=None if log_dir is None else str(log_dir))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ssrloc-fl-") as tmp:
        result = Path(tmp) / "codec.ssrc"
        if init_method is not None:  # one node of a multi-machine job
            if rank is None or not 0 <= rank < world_size:
                raise UsageError(f"need 0 <= rank < `world_size` {world_size}, got {rank}", param="rank")
            run_node(rank, world_size, init_method, [str(p) for p in paths], result=str(result), **kw)
            if rank != 0:
                return TrainCodecSummary("", m.name, list(dims), bits, len(paths), 0, "", {}, 0,
                                         round(time.perf_counter() - t0, 3))
        else:
            if len(paths) < world_size:
                raise UsageError(f"{world_size}: only {len(paths)} maps; each node needs at least one", param="federated")
            shards = [[str(p) for p in paths[r::world_size]] for r in range(world_size)]
            _spawn(world_size, f"tcp://127.0.0.1:{_free_port()}", shards, dict(kw, result=str(result)), progress)
        if not result.is_file():
            raise FederatedError("rank 0 finished without writing the codec")
        data = result.read_bytes()
    try:
        shared = codec_from_bytes(data, str(out))
    except ContainerError as e:
        raise FederatedError(f"the federated codec does not validate: {e}") from None
    write_bytes_atomic(out, data, overwrite=overwrite, inputs=paths)
    c, prov = shared.codec, shared.header["provenance"]
    return TrainCodecSummary(str(out), c.name, list(c.dims), c.bits, len(paths), int(prov["objects"]), shared.identity,
                             shared.training_seeds, len(data), round(time.perf_counter() - t0, 3))


# What the local workers' fork server imports once, before any thread starts, so that each worker is a fork of it
# instead of a fresh interpreter importing torch, the trainers and transformers' model code (~5 s of CPU a worker
# here); weights are loaded in the workers, never in the server (a fork after OpenMP's pool is up can hang). The fork
# server is multiprocessing's one per process: a host program's own forkserver processes get this preload too.
FORKSERVER_PRELOAD = ["torch", "torch.distributed", "ssrloc.experiments.federated", "transformers.modeling_utils"]


def _spawn(world_size: int, init_method: str, shards: list[list[str]], kw: dict, progress: Progress) -> None:
    """Start the local workers (forks of a fork server, FORKSERVER_PRELOAD imported) and wait; a worker that dies
    or raises becomes a FederatedError."""
    import torch.multiprocessing as mp

    method = "forkserver"
    context = mp.get_context(method)
    context.set_forkserver_preload(FORKSERVER_PRELOAD)
    q = context.SimpleQueue()
    kw = dict(kw, progress_q=q)
    ctx = mp.start_processes(_worker, args=(world_size, init_method, shards, kw), nprocs=world_size, join=False,
                             start_method=method)
    try:
        while True:
            try:
                done = ctx.join(timeout=0.5)
            except mp.ProcessExitedException as e:
                how = f"killed by signal {e.signal_name}" if e.signal_name else f"exited with code {e.exit_code}"
                raise FederatedError(f"worker rank {e.error_index} (pid {e.error_pid}) {how}; the job stopped and "
                                     f"no codec was written") from None
            except mp.ProcessRaisedException as e:
                last = [ln for ln in str(e).strip().splitlines() if ln.strip()][-1]
                raise FederatedError(f"worker rank {e.error_index} failed: {last}; no codec was written") from None
            while progress and not q.empty():  # only rank 0 reports, so an item seen is an item to get
                label, i, n = q.get()
                progress(f"federated {label}", i, n)
            if done:
                return
    finally:
        for p in ctx.processes:
            if p.is_alive():
                p.kill()
        for p in ctx.processes:
            p.join(5)
