"""Retrieval metrics of query observations against a decompressed map (the same object = relevant)."""

from __future__ import annotations

import numpy as np


def retrieval_metrics(query: np.ndarray, query_gt: np.ndarray, mapm: np.ndarray, map_gt: np.ndarray,
                      k: int = 5) -> dict:
    """query (K, M), mapm (N, M) unit match vectors; *_gt ground-truth ids (-1: no ground-truth object: a false
    detection, a spurious map object) -> recall@1, recall@k, mAP@k, and `hits` (K,): 1 / 0 per query at rank 1,
    NaN where skipped. Queries whose object is not in the map are skipped, false detections among them (a false
    detection matched to a spurious map object is no hit)."""
    keep = np.isin(query_gt, map_gt) & (np.asarray(query_gt) >= 0)
    hits = np.full(len(query_gt), np.nan)
    if not keep.any() or len(mapm) == 0:
        return {"recall_at_1": float("nan"), f"recall_at_{k}": float("nan"), f"map_at_{k}": float("nan"), "queries": 0,
                "hits": hits}
    q, qg = query[keep], query_gt[keep]
    sim = q @ mapm.T  # (K, N)
    order = np.argsort(-sim, axis=1, kind="stable")[:, :k]
    rel = map_gt[order] == qg[:, None]  # (K, k)
    n_rel = np.minimum((map_gt[None, :] == qg[:, None]).sum(1), k)
    prec = np.cumsum(rel, 1) / np.arange(1, rel.shape[1] + 1)
    ap = (prec * rel).sum(1) / np.maximum(n_rel, 1)
    hits[keep] = rel[:, 0]
    return {"recall_at_1": float(rel[:, 0].mean()), f"recall_at_{k}": float(rel.any(1).mean()),
            f"map_at_{k}": float(ap.mean()), "queries": int(keep.sum()), "hits": hits}


def similarity_replication(features: np.ndarray, match: np.ndarray) -> float:
    """Pearson correlation of the off-diagonal teacher cosine similarities and the decoded ones."""
    f = features / np.linalg.norm(features, axis=1, keepdims=True)
    t, s = f @ f.T, match @ match.T
    iu = np.triu_indices(len(f), 1)
    if len(iu[0]) < 2:
        return float("nan")
    return float(np.corrcoef(t[iu], s[iu])[0, 1])


def ranking_metrics(sim: np.ndarray, positives: np.ndarray, ks: tuple[int, ...] = (1, 5, 10)) -> dict[str, float]:
    """Image retrieval / place recognition metrics. sim (K, N) query-database similarities, positives (K, N)
    bool. For each k: recall@k (a positive among the top k) and mAP@k = mean over queries of
    (1 / min(#positives, k)) Σ_{i ≤ k} precision@i · rel_i. Ties keep database order. Queries without any
    positive are skipped (counted in "queries_without_positive")."""
    sim, positives = np.asarray(sim), np.asarray(positives, bool)
    if sim.shape != positives.shape:
        raise ValueError(f"sim {sim.shape} and positives {positives.shape} differ")
    keep = positives.any(1)
    out: dict[str, float] = {"queries": int(keep.sum()), "queries_without_positive": int((~keep).sum())}
    if not keep.any():
        return out | {f"{m}@{k}": float("nan") for k in ks for m in ("recall", "map")}
    s, p = sim[keep], positives[keep]
    kmax = min(max(ks), s.shape[1])
    order = np.argsort(-s, axis=1, kind="stable")[:, :kmax]
    rel = np.take_along_axis(p, order, 1)
    prec = np.cumsum(rel, 1) / np.arange(1, kmax + 1)
    n_pos = p.sum(1)
    for k in ks:
        kk = min(k, kmax)
        out[f"recall@{k}"] = float(rel[:, :kk].any(1).mean())
        out[f"map@{k}"] = float(((prec[:, :kk] * rel[:, :kk]).sum(1) / np.minimum(n_pos, k)).mean())
    return out
