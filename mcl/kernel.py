"""The observation likelihood, compiled (numba, parallel over particles).

For particle p and observation j (its position g_j in the gravity-aligned, yaw-free camera frame), the
observation lands at w_pj = x_p + Rz(ψ_p) g_j and scores

    ℓ_pj = log( Σ_{n ∈ C_pj} a_jn N(r_pjn; σ_nj² I) + ε_out ),    ℓ_p = Σ_j ℓ_pj
    r_pjn,a = max(|w_pj,a − m_n,a| − h_n,a, 0)   per axis a (the residual outside the box of half size h_n)

with a_jn the semantic association prior (a softmax of the match similarity over the candidates S_j of j),
σ_nj = σ_n + σ_range |o_j| and ε_out the outlier density. h_n = 0 is the point (centroid) model; h_n = a share
of the map object's half extent is the box model: an observation of a partly seen object has its centre
somewhere on or inside the object, not at the fused centre. Candidates C_pj:
- sparse observations (a clear semantic match: at most `top_k` objects within 1e-3 of the best prior):
  the top-k objects, for every particle (exact, no spatial truncation);
- dense observations (an ambiguous match: look-alikes, or geometry-only where every object is alike):
  the objects of S_j within one grid cell (the truncation radius) of w_pj, found through a uniform grid
  over the map, so the cost follows the local object density, not the map size.
One code path: both kinds of observation run in the same compiled loop. The outlier mixture is summed as
Σ_j max(ℓ'_pj, log ε_out) + log Π_j (1 + e^{−|ℓ'_pj − log ε_out|}): one log per particle instead of a log1p per
observation (the same value to a few ulps; the per-term form was the kernel's cost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

import ssrloc.core.parallel  # noqa: F401  (numba's work-queue threading layer, before any kernel compiles)
LOG_2PI = float(np.log(2 * np.pi))


@dataclass(frozen=True)
class SpatialGrid:
    """A uniform 2D grid over map objects (CSR): objects of cell c are items[start[c]:start[c + 1]]."""

    origin: np.ndarray  # (2,) lower corner
    cell: float  # cell size = truncation radius, metres
    shape: tuple[int, int]
    start: np.ndarray  # (gx * gy + 1,) int64
    items: np.ndarray  # (N,) int64 object indices
    obj_cell: np.ndarray  # (N, 2) int64: the cell (i, j) each object is binned in


def build_grid(centroids: np.ndarray, cell: float, max_cells: int = 4_000_000) -> SpatialGrid:
    """Bin (N, 3) centroids into square cells of `cell` metres (grown if the map would need more cells)."""
    xy = np.asarray(centroids, np.float64)[:, :2].reshape(-1, 2)
    if len(xy) == 0:
        return SpatialGrid(np.zeros(2), 1.0, (1, 1), np.zeros(2, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), np.int64))
    lo, hi = xy.min(0), xy.max(0)
    span = np.maximum(hi - lo, 1e-6)
    while np.prod(np.floor(span / cell) + 1) > max_cells:
        cell *= 2.0
    shape = tuple(int(v) for v in np.floor(span / cell) + 1)
    ij = np.minimum(np.floor((xy - lo) / cell).astype(np.int64), np.array(shape) - 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=shape[0] * shape[1])
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return SpatialGrid(lo, float(cell), shape, start, order.astype(np.int64), np.ascontiguousarray(ij))


def dense_candidates(grid: SpatialGrid, dense_la: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each dense observation's candidates (log prior not −inf: the cell walk's own test) in the grid's item order,
    as CSR: objects of row r are items[start[r]:start[r + 1]]. The kernel walks them instead of the grid cells where
    they are fewer than the objects of the cells it would visit; kept in the grid's order, the terms are summed in
    the same order either way (the same bits)."""
    cand = dense_la[:, grid.items] != -np.inf if dense_la.size else np.zeros((len(dense_la), 0), bool)
    rows, pos = np.nonzero(cand)  # row-major: by row, then by grid position
    start = np.zeros(len(dense_la) + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=len(dense_la)), out=start[1:])
    return start, np.ascontiguousarray(grid.items[pos])


@numba.njit(cache=True, fastmath=False, inline="always")
def _lse_add(m: float, s: float, x: float) -> tuple[float, float]:
    """Online log-sum-exp: (max, Σ exp(· − max)) after adding x. Terms too small to change the sum are not
    exponentiated: s ≥ 1 once it holds a term, and exp(−37) < 2^−53 (half an ulp of 1) leaves it unchanged; on a
    new maximum, s · exp(−50) < 2^−53 for s < 4e5. Bit for bit the result of always computing them."""
    if x <= m:
        d = x - m
        if d < -37.0:
            return m, s
        return m, s + np.exp(d)
    d = m - x
    if d < -50.0 and s < 4e5:
        return x, 1.0
    return x, s * np.exp(d) + 1.0


@numba.njit(cache=True, fastmath=False, inline="always")
def _box_r2(wx: float, wy: float, wz: float, mc, mh, n: int) -> float:
    """Squared distance from (wx, wy, wz) to the box of object n (centre mc[n], half sizes mh[n])."""
    dx = max(abs(wx - mc[n, 0]) - mh[n, 0], 0.0)
    dy = max(abs(wy - mc[n, 1]) - mh[n, 1], 0.0)
    dz = max(abs(wz - mc[n, 2]) - mh[n, 2], 0.0)
    return dx * dx + dy * dy + dz * dz


@numba.njit(parallel=True, cache=True, fastmath=False)
def loglik_kernel(px, py, pz, yaw, g, sp_n, sp_idx, sp_scale, sp_const, dense_row, dense_scale, dense_const, mc, mh,
                  grid_origin, grid_cell, gx, gy, grid_start, grid_items, obj_cell, cand_start, cand_items,
                  outlier):  # pragma: no cover (compiled)
    """(P,) log-likelihoods. px, py, pz, yaw : (P,); g : (J, 3); mh : (N, 3) half box sizes (0: point model);
    sp_n : (J,) sparse candidate count (0: dense); sp_idx, sp_scale, sp_const : (J, k);
    dense_row : (J,) row of the dense tables (−1: sparse); dense_scale, dense_const : (Jd, N) the Gaussian's
    −1/(2σ²) and log prior + normaliser (−inf: not a candidate); mc : (N, 3); grid: origin (2,), cell, shape,
    CSR start / items, each object's cell obj_cell (N, 2); cand_start, cand_items: each dense row's candidates in
    the grid's order (`dense_candidates`). Each term is r² · scale + const."""
    P = px.shape[0]
    J = g.shape[0]
    out = np.zeros(P)
    for p in numba.prange(P):
        c, s = np.cos(yaw[p]), np.sin(yaw[p])
        total = 0.0
        prod = 1.0  # Π_j (1 + e^{−|ℓ_j − ε|}): the outlier mixture's log1p terms, one log per particle
        for j in range(J):
            wx = px[p] + c * g[j, 0] - s * g[j, 1]
            wy = py[p] + s * g[j, 0] + c * g[j, 1]
            wz = pz[p] + g[j, 2]
            m, acc = -np.inf, 0.0
            if sp_n[j] > 0:
                for k in range(sp_n[j]):
                    n = sp_idx[j, k]
                    r2 = _box_r2(wx, wy, wz, mc, mh, n)
                    m, acc = _lse_add(m, acc, r2 * sp_scale[j, k] + sp_const[j, k])
            else:
                row = dense_row[j]
                ci = int(np.floor((wx - grid_origin[0]) / grid_cell))
                cj = int(np.floor((wy - grid_origin[1]) / grid_cell))
                a0, a1, b0, b1 = max(ci - 1, 0), min(ci + 2, gx), max(cj - 1, 0), min(cj + 2, gy)
                visit = 0  # objects in the cells around the landing point
                for a in range(a0, a1):
                    visit += grid_start[a * gy + b1] - grid_start[a * gy + b0] if b1 > b0 else 0
                if cand_start[row + 1] - cand_start[row] < visit:
                    # fewer candidates than objects around: walk the candidates (in the grid's order) that lie in
                    # those cells — the very terms the cell walk below sums, in its order
                    for t in range(cand_start[row], cand_start[row + 1]):
                        n = cand_items[t]
                        if obj_cell[n, 0] < a0 or obj_cell[n, 0] >= a1 or obj_cell[n, 1] < b0 or obj_cell[n, 1] >= b1:
                            continue
                        r2 = _box_r2(wx, wy, wz, mc, mh, n)
                        m, acc = _lse_add(m, acc, r2 * dense_scale[row, n] + dense_const[row, n])
                else:
                    for a in range(a0, a1):
                        for b in range(b0, b1):
                            cell = a * gy + b
                            for t in range(grid_start[cell], grid_start[cell + 1]):
                                n = grid_items[t]
                                const = dense_const[row, n]
                                if const == -np.inf:
                                    continue
                                r2 = _box_r2(wx, wy, wz, mc, mh, n)
                                m, acc = _lse_add(m, acc, r2 * dense_scale[row, n] + const)
            if m == -np.inf:
                total += outlier
            else:
                lm = m if acc == 1.0 else m + np.log(acc)  # (log 1 = 0 exactly)
                # log(e^lm + e^ε) = max + log1p(e^{−|lm − ε|}); the log1p terms are multiplied up and logged once
                # (each factor in [1, 2]); a factor below 1 + 2^−53 (|Δ| > 37) would not change the product
                if lm >= outlier:
                    total += lm
                    d = outlier - lm
                else:
                    total += outlier
                    d = lm - outlier
                if d > -37.0:
                    prod *= 1.0 + np.exp(d)
                    if prod > 1e300:
                        total += np.log(prod)
                        prod = 1.0
        out[p] = total + np.log(prod)
    return out


@dataclass(frozen=True)
class Association:
    """Per-frame semantic association of J observations to N map objects (see the module docstring)."""

    sp_n: np.ndarray  # (J,) int64
    sp_idx: np.ndarray  # (J, k) int64
    sp_logprior: np.ndarray  # (J, k) float64, log a_jn of the sparse candidates
    dense_row: np.ndarray  # (J,) int64
    dense_la: np.ndarray  # (Jd, N) float64


def associate(sim: np.ndarray, tau: float, top_k: int, rel_floor: float = 1e-3, prior: str = "relative") -> Association:
    """sim (J, N) match similarities -> the candidate sets S_j = {n : exp((sim_jn - max_n sim_jn) / τ) ≥ rel_floor}
    and their log priors. At most `top_k` members (or N <= top_k): sparse, over the top-k; more (ambiguous
    descriptors): dense, over S_j.

    prior "relative": a_jn = exp((sim_jn - r_j) / τ) with r_j = max(max_n sim_jn, median_k max_n sim_kn): the
    best match weighs 1 unless the observation matches the map much worse than the frame's typical
    observation does (a false detection: then its weights shrink towards the outlier term). With every
    descriptor alike (geometry-only) the likelihood is the sum of the Gaussians of the nearby objects, a
    likelihood field that does not fade as the map grows. prior "softmax": a_jn normalised to sum 1 over
    the candidates (the first wave's model; a uniform prior then shrinks as 1/N against the outlier term)."""
    if prior not in ("relative", "softmax"):
        raise ValueError(f"unknown association prior {prior!r}")
    J, N = sim.shape
    k = min(top_k, N)
    logits = sim.astype(np.float64) / tau
    best = logits.max(axis=1, keepdims=True) if N else np.zeros((J, 1))
    ref = np.maximum(best, np.median(best)) if J else best  # the relative prior's reference
    in_s = logits >= best + np.log(rel_floor)
    count = in_s.sum(axis=1)
    sparse = count <= k
    sp_n = np.where(sparse, k, 0).astype(np.int64)
    sp_idx = np.zeros((J, max(k, 1)), np.int64)
    sp_lp = np.full((J, max(k, 1)), -np.inf)
    if k and sparse.any():
        top = np.argpartition(-logits[sparse], k - 1, axis=1)[:, :k]
        lt = np.take_along_axis(logits[sparse], top, 1)
        lt_max = lt.max(axis=1, keepdims=True)
        sp_idx[sparse, :k] = top
        norm = lt_max + np.log(np.exp(lt - lt_max).sum(axis=1, keepdims=True)) if prior == "softmax" else ref[sparse]
        sp_lp[sparse, :k] = lt - norm
    dense = np.flatnonzero(~sparse)
    dense_row = np.full(J, -1, np.int64)
    dense_row[dense] = np.arange(len(dense))
    la = np.where(in_s[dense], logits[dense], -np.inf)
    if len(dense):
        mx = la.max(axis=1, keepdims=True)
        la = la - (mx + np.log(np.exp(la - mx).sum(axis=1, keepdims=True)) if prior == "softmax" else ref[dense])
    return Association(sp_n, sp_idx, sp_lp, dense_row, np.ascontiguousarray(la.reshape(len(dense), N)))
