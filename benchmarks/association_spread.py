"""The filter's association spread (τ = spread × the map's similarity std) per map method, on validation scenes:
global success and APE per spread, and how the association softmax treats the true object
(the calibration that explains a method wanting another spread) at every spread swept. Writes JSON lines to
stdout; `--seeds 0`: the calibration alone.

    python benchmarks/association_spread.py /tmp/wv/replica-{200..203} --spreads 0.3,0.6,1.0,1.6 \\
        --methods ssr2,pca-image+llmzip --dims 8,32 > sweep.jsonl

How ssr2's 1.0 was chosen (compression/methods.py `SSR2.association_spread`; the scenes:
`ssrloc scene --kind replica --seed S --sensor-strength 0.5`, S = 200..203; docs/ssr2/spread-validation/).
Each run sets `tau_spread` for every method alike (the filter's `codec_tau_spread` off), so the spreads compare.
"""
from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the CLI sets it


def calibration(dec, q: np.ndarray, qg: np.ndarray, map_gt: np.ndarray, spread: float) -> dict:
    """R@1 and, under the association softmax over all map objects at `spread` × std, the mean log-probability of
    the true object (floored at log 1e-4) and the share of observations whose top match is wrong yet takes p > 0.5."""
    from ssrloc.compression import retrieval_metrics
    from ssrloc.experiments.codecs import association_softmax, true_logp
    from ssrloc.mcl.filter import association_temperature

    tau = association_temperature(dec.match, 0.05, spread, similarity_std=getattr(dec, "similarity_std", None))
    p, true = association_softmax(q, qg, dec.match, map_gt, tau)
    top = p.argmax(1)
    wrong_sure = (~true[np.arange(len(top)), top]) & (p.max(1) > 0.5)
    return {"r1": retrieval_metrics(q, qg, dec.match, map_gt)["recall_at_1"], "tau": float(tau),
            "mean_logp_true": true_logp(p, true), "wrong_top_p_gt_half": float(wrong_sure.mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("datasets", nargs="+", type=Path, help="validation scenes (never the scenes a result is reported on)")
    ap.add_argument("--spreads", default="0.3,0.6,1.0,1.6")
    ap.add_argument("--methods", default="ssr2,pca-image+llmzip")
    ap.add_argument("--dims", default="8,32")
    ap.add_argument("--seeds", type=int, default=2, help="filter seeds per (scene, method, dims, spread)")
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--ssr2-tau", type=float, default=None, help="ssr2's training temperature (default: its config's)")
    a = ap.parse_args()

    from ssrloc.compression import from_bytes, load_text_embedder
    from ssrloc.compression.ssr2 import SSR2Config
    from ssrloc.experiments.compress import compress_map
    from ssrloc.experiments.localize import decode_map, open_query, perceive_query, query_frames, run_localization, shared_query
    from ssrloc.experiments.make_map import map_dataset

    spreads = [float(x) for x in a.spreads.split(",")]
    dims = [int(x) for x in a.dims.split(",")]
    for root in a.datasets:
        omap, _ = map_dataset(dataset=root, out=None)
        ds, seq, prof = open_query(root, None)
        perceived = perceive_query(ds, seq, prof, embedder=load_text_embedder())
        seen = [o for o in perceived.observations if len(o)]
        qf, qe = np.concatenate([o.features for o in seen]), np.concatenate([o.caption_emb for o in seen])
        qg = np.concatenate([o.gt_ids for o in seen])
        map_gt = np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects])
        for method in a.methods.split(","):
            s2 = None if a.ssr2_tau is None or method != "ssr2" else replace(SSR2Config(), tau=a.ssr2_tau)
            data, _ = compress_map(object_map=omap, method=method, dims=dims, bits=8, text_codec="raw",  # lossless
                                   ssr2_cfg=s2)
            cont = from_bytes(data)
            for c in dims:
                dec = decode_map(cont, c)
                row = {"scene": root.name, "method": method, "dims": c}
                q = shared_query(dec, qf, qe, None, "all")
                for spread in spreads:
                    print(json.dumps({**row, "calibration_spread": spread, **calibration(dec, q, qg, map_gt, spread)}),
                          flush=True)
                frames = query_frames(dec, perceived.observations)
                for spread in spreads:
                    f = replace(prof.filter, tau_spread=spread, codec_tau_spread=False)
                    p = replace(perceived, profile=replace(prof, filter=f))
                    for s in range(a.seeds):
                        m = run_localization(p, dec, particles=a.particles, seed=s, mode="global",
                                         frames=frames).metrics
                        print(json.dumps({**row, "spread": spread, "seed": s, "particles": a.particles, "success": m.success_rate,
                                          "ape": m.ape_rmse_m}), flush=True)


if __name__ == "__main__":
    main()
