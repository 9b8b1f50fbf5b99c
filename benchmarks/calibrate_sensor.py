"""Calibrate the `sim` feature sensor of one scene kind against efficientnet-lite0 on the same rendered scenes, and
write docs/sensor_calibration/<kind>.md.

Both backends see exactly the same detections (the `sim` detector over the same frames). Per object, the map
feature is the mean of its map-traversal views (association by ground truth, so the mapper's own errors stay out of
it); queries are single views of the query traversal. Reported side by side, per scene:
- the PCA spectrum of the map features (explained variance of the top components),
- cosine of a query view to: its own object, a look-alike (same group), the same class, another class,
- R@1 of query views against the map: full features and PCA to 4, 8, 16 dims.

`--search` fits the kind's sim weights (SimFeatureConfig: the profile's `sensor` section) on the calibration seeds
only (never a reported seed), by coordinate descent in log space on the summed absolute difference of those
statistics, starting from the kind's current profile; the result goes into ssrloc/experiments/profile.py by hand.
Without it, the table is measured on the calibration seeds and on unseen report seeds, with three columns: the
kind's sim sensor, the sensor every kind used before issue 50 (`SimFeatureConfig()`, "sim before #50"), and
efficientnet-lite0.
`--backbones` also measures efficientnet-lite1 / lite2 and states the sensor strength (`scene --sensor-strength`) at
which sim's full-feature R@1 equals each backbone's on the calibration seeds (log-linear between grid points), and
how far each sits from lite0 by the same checks on the calibration and the unseen seeds (a yardstick: two real CNNs
of one family).
On the unseen seeds each checked Δ (sim − lite0) gets its sampling SE from `--noise` random halves of the scene's
objects, both sensors on the same half (a paired delete-half jackknife): a miss is *measured* when Δ ± 1.96 SE lies
wholly outside the tolerance band, *noise* when it reaches in. Across the unseen seeds the page pools Δ (its mean
and a t interval from its spread over the seeds, which needs no model of the noise).

    python benchmarks/calibrate_sensor.py --kind kitti --search
    python benchmarks/calibrate_sensor.py --kind kitti --backbones lite1,lite2
"""

from __future__ import annotations

import argparse
import math
import shlex
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.stats import norm, t as student_t

from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.profile import DEFAULT_PROFILES, load_profile
from ssrloc.core.types import SceneKind
from ssrloc.mapping import make_segmenter
from ssrloc.experiments.cache import feature_cache_dir
from ssrloc.mapping.features import SimFeatureConfig, SimFeatures, make_feature_backend, mask_visibility
from ssrloc.mapping.perception import PerceptionConfig, detection_points
from ssrloc.mcl import MCLConfig
from ssrloc.scenes import load_dataset

ROOT = Path(__file__).resolve().parent.parent
# scene size per kind for calibration (streets: a 200 m window, as the street 43)
SIZES = {"replica": {}, "apartment": {}, "kitti": {"length_m": 200.0}}
SEARCHED = ("w_common", "w_class", "w_colour", "w_material", "w_instance", "w_view", "w_view_look", "w_shape",
            "w_scale", "w_occlusion", "w_context", "noise", "nuisance_dims", "context_dims")
# what the least-squares fit moves (the subspaces' dimensions stay: integers)
FITTED = tuple(n for n in SEARCHED if not n.endswith("_dims"))
# how each kind's profile sensor was fitted (the flags after `--kind K`)
FITTED_WITH = {"kitti": "--fit --rounds 8 --calib-seeds 100,101,102,103 --start docs/real-sensor/streets-sensor-v2.toml "
                        "--set w_occlusion=5 --target margin_p10=0.03 margin_median=0.02 frame_margin_p10=0.03 "
                        "frame_margin_sd=0.01",
               "replica": "--fit --rounds 8 --hold w_instance --start docs/sensor_calibration/apartment-sensor-frame-on-"
                          "rooms.toml --target margin_p10=0.03 margin_median=0.02 frame_margin_p10=0.03 frame_margin_sd=0.01 "
                          "map_sim_std=0.005 margin_tau_p90=0.1",
               "apartment": "--fit --rounds 8 --hold w_instance --start docs/sensor_calibration/apartment-sensor-margin-"
                            "candidate.toml --target margin_p10=0.03 margin_median=0.02 frame_margin_p10=0.03 "
                            "frame_margin_sd=0.01"}
TAU_SPREAD = MCLConfig().tau_spread  # the filter's association temperature over the map similarities' std
STRENGTHS = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0)


@dataclass
class Views:
    """Detections of one traversal (every `stride`-th frame) with what each backend needs."""

    frames: list  # Frame per detection (shared objects)
    dets: list
    gt: np.ndarray
    group: np.ndarray
    cls: list


def collect(root: Path, traversal: str, stride: int, cfg: PerceptionConfig) -> Views:
    ds = load_dataset(root)
    seq = ds.traversals[traversal]
    seg = make_segmenter("sim", ds.truth, traversal)
    frames, dets = [], []
    for i in range(0, len(seq), stride):
        f = seq[i]
        for d in seg(f):
            if d.spurious or d.gt_id is None or detection_points(f, d, cfg) is None:
                continue
            frames.append(f)
            dets.append(d)
    gt = np.array([d.gt_id for d in dets])
    return Views(frames, dets, gt, np.array([ds.truth.object(g).group or -g for g in gt]),
                 [ds.truth.object(g).cls for g in gt])


def extract(backend, v: Views, rng) -> np.ndarray:
    """Every view's feature: the CNN once per frame (all its views in one batch, through the feature cache where
    one is set), the sim sensor view by view."""
    if isinstance(backend, SimFeatures):
        return np.concatenate([backend.extract(f, [d], rng) for f, d in zip(v.frames, v.dets)])
    out, k = [], 0
    while k < len(v.dets):
        j = k
        while j < len(v.dets) and v.frames[j] is v.frames[k]:
            j += 1
        out.append(backend.extract(v.frames[k], v.dets[k:j], rng))
        k = j
    return np.concatenate(out)


def pca_project(mapf: np.ndarray, x: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    mean = mapf.mean(0)
    _, _, vt = np.linalg.svd(mapf - mean, full_matrices=False)
    return (mapf - mean) @ vt[:c].T, (x - mean) @ vt[:c].T


def recall_at_1(mapf, ids, q, qid) -> float:
    m = mapf / np.linalg.norm(mapf, axis=1, keepdims=True)
    qq = q / np.linalg.norm(q, axis=1, keepdims=True)
    return float((ids[np.argmax(qq @ m.T, axis=1)] == qid).mean())


def stats(map_v: Views, map_f: np.ndarray, q_v: Views, q_f: np.ndarray) -> dict:
    chk = Checked(map_v, map_f, q_v, q_f)  # the map entries, the query views' cosines and their pair masks
    ids, mapf, q, cos, same = chk.ids, chk.mapf, chk.q, chk.cos, chk.same
    keep, qid = chk.keep, ids[chk.qpos]
    look, same_cls, other = (chk.masks[k] for k in ("cos_lookalike", "cos_same_class", "cos_other"))
    _, sv, _ = np.linalg.svd(mapf - mapf.mean(0), full_matrices=False)
    ev = sv**2 / (sv**2).sum()
    out = {"objects": len(ids), "queries": int(len(q)),
           "cos_same": float(cos[same].mean()), "cos_lookalike": float(cos[look].mean()) if look.any() else float("nan"),
           "cos_same_class": float(cos[same_cls].mean()) if same_cls.any() else float("nan"),
           "cos_other": float(cos[other].mean()),
           "ev_top4": float(ev[:4].sum()), "ev_top8": float(ev[:8].sum()), "ev_top16": float(ev[:16].sum()),
           "ev_curve": ev[:32].tolist(), "r1_full": recall_at_1(mapf, ids, q, qid)}
    for c in (4, 8, 16):
        mp, qp = pca_project(mapf, q, c)
        out[f"r1_pca{c}"] = recall_at_1(mp, ids, qp, qid)
    # what the filter weighs beyond the means (not fitted): each view's margin, its own map entry's cosine over the
    # best other's; and retrieval on partly seen views (cut by the border or filling under half their box) and the rest
    margin = cos[same] - np.where(same, -np.inf, cos).max(1)
    vis = [mask_visibility(d) for d, k in zip(q_v.dets, keep) if k]
    occl = np.array([cut + 1.0 - fill for fill, cut in vis]) >= 0.5
    hit = ids[np.argmax(cos, axis=1)] == qid
    rank = (cos > cos[same][:, None]).sum(1)  # map entries above the view's own: the filter weighs its top 5 (top_k)
    # per frame (the filter multiplies a frame's views): the mean margin of each frame with two or more views
    fid = np.array([id(f) for f, k in zip(q_v.frames, keep) if k])
    _, inv, cnt = np.unique(fid, return_inverse=True, return_counts=True)
    fmean = (np.bincount(inv, weights=margin) / cnt)[cnt >= 2]
    # and in the filter's own units: its association temperature is TAU_SPREAD x the std of the map's pairwise
    # similarities, so a sensor whose map similarities spread wider is read less sharply at the same margin
    pair = mapf @ mapf.T
    sim_std = float(pair[np.triu_indices(len(pair), 1)].std())
    m10, m90 = (float(q) for q in np.quantile(margin, [0.1, 0.9]))
    out.update({"margin_p10": m10, "margin_median": float(np.median(margin)), "margin_p90": m90,
                "map_sim_std": sim_std, "margin_tau_p10": m10 / (TAU_SPREAD * sim_std),
                "margin_tau_p90": m90 / (TAU_SPREAD * sim_std),
                "r5_full": float((rank < 5).mean()),
                "frame_margin_p10": float(np.quantile(fmean, 0.1)), "frame_margin_sd": float(fmean.std()),
                "wrong_by_0.05": float((margin < -0.05).mean()), "occluded_share": float(occl.mean()),
                "r1_occluded": float(hit[occl].mean()) if occl.any() else float("nan"),
                "r1_clear": float(hit[~occl].mean()) if (~occl).any() else float("nan")})
    return out


KEYS = ("cos_same", "cos_lookalike", "cos_same_class", "cos_other", "ev_top4", "ev_top8", "ev_top16",
        "r1_full", "r1_pca4", "r1_pca8", "r1_pca16")
# per-view evidence, reported beside KEYS and not fitted (issue 50: a sensor fitted on KEYS matched lite0's means on
# apartments and localized unlike it)
EVIDENCE = ("margin_p10", "margin_median", "margin_p90", "map_sim_std", "margin_tau_p10", "margin_tau_p90", "r5_full",
            "frame_margin_p10", "frame_margin_sd", "wrong_by_0.05", "occluded_share", "r1_clear", "r1_occluded")
# the must-hold tolerances (issue 50): R@1 of the full feature and of PCA-8, each mean cosine, top-8 explained variance
TOLERANCE = {"r1_full": 0.03, "r1_pca8": 0.03, "cos_same": 0.03, "cos_lookalike": 0.03, "cos_same_class": 0.03,
             "cos_other": 0.03, "ev_top8": 0.05}


class Checked:
    """The must-hold statistics (TOLERANCE's) of one sensor on one scene as functions of per-object weights, so a
    redraw of the scene's objects re-measures them without re-extracting: weights of 1 give `stats`' figures.
    An object drawn k times weighs k in every mean (its query views and its map entry) and in the PCA; R@1 ranks the
    drawn objects' map entries."""

    def __init__(self, map_v: Views, map_f: np.ndarray, q_v: Views, q_f: np.ndarray):
        self.ids = ids = np.unique(map_v.gt)
        mapf = np.stack([map_f[map_v.gt == i].mean(0) for i in ids])
        self.mapf = mapf / np.linalg.norm(mapf, axis=1, keepdims=True)
        self.keep = keep = np.isin(q_v.gt, ids)  # query views of mapped objects
        self.q = q_f[keep]
        self.qpos = np.searchsorted(ids, q_v.gt[keep])  # each query view's object, as an index into ids
        grp = {i: g for i, g in zip(map_v.gt, map_v.group)}
        cls = {i: c for i, c in zip(map_v.gt, map_v.cls)}
        mgroup, mcls = np.array([grp[i] for i in ids]), np.array([cls[i] for i in ids])
        self.cos = (self.q / np.linalg.norm(self.q, axis=1, keepdims=True)) @ self.mapf.T
        self.same = same = np.arange(len(ids))[None, :] == self.qpos[:, None]
        look = (mgroup[None, :] == mgroup[self.qpos][:, None]) & ~same
        self.masks = {"cos_lookalike": look, "cos_same_class": (mcls[None, :] == mcls[self.qpos][:, None]) & ~same & ~look,
                      "cos_other": mcls[None, :] != mcls[self.qpos][:, None]}
        self.cos_own = self.cos[np.arange(len(self.q)), self.qpos]

    def __call__(self, w: np.ndarray) -> dict:
        wq = w[self.qpos].astype(float)
        out = {"cos_same": float(wq @ self.cos_own / wq.sum())}
        for k, m in self.masks.items():
            ww = wq[:, None] * w[None, :] * m
            out[k] = float((ww * self.cos).sum() / ww.sum()) if ww.sum() > 0 else float("nan")
        drawn = w > 0
        mean = w @ self.mapf / w.sum()
        _, sv, vt = np.linalg.svd(np.sqrt(w)[:, None] * (self.mapf - mean), full_matrices=False)
        ev = sv**2 / (sv**2).sum()
        out["ev_top8"] = float(ev[:8].sum())

        def r1(m, q):
            m = m / np.linalg.norm(m, axis=1, keepdims=True)
            c = (q / np.linalg.norm(q, axis=1, keepdims=True)) @ m[drawn].T
            return float(wq @ (np.flatnonzero(drawn)[np.argmax(c, axis=1)] == self.qpos) / wq.sum())

        out["r1_full"] = r1(self.mapf, self.q)
        out["r1_pca8"] = r1((self.mapf - mean) @ vt[:8].T, (self.q - mean) @ vt[:8].T)
        return out


def paired_halves(a: Checked, b: Checked, draws: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Per must-hold statistic, a − b on `draws` random halves of the scene's objects (both sensors on the same half),
    centred on their mean: the delete-d jackknife with d = n/2, whose variance estimate is the plain mean square of
    these deviations (Shao & Wu 1989; a bootstrap with replacement would shrink R@1's gallery to its distinct draws
    and shift R@1). Read as the scene's own sampling noise in a − b. On streets it matches the spread of a − b from
    one unseen street to the next; on rooms and apartments it overstates R@1's (a half gallery swings R@1 with the
    distractors it keeps), so the page sets it beside that spread (stop 68)."""
    n = len(a.ids)
    out: dict[str, list] = {k: [] for k in TOLERANCE}
    for _ in range(draws):
        w = np.zeros(n, dtype=int)
        w[rng.permutation(n)[: n // 2]] = 1
        ra, rb = a(w), b(w)
        for k in TOLERANCE:
            out[k].append(ra[k] - rb[k])
    return {k: np.array(v) - np.mean(v) for k, v in out.items()}


def loss(sim: dict, ref: dict) -> float:
    """Summed absolute differences, each over its tolerance where one is stated (a nan statistic counts 0)."""
    return float(sum(0.0 if math.isnan(sim[k] - ref[k]) else abs(sim[k] - ref[k]) / TOLERANCE.get(k, 0.06)
                     for k in KEYS))


class Scene:
    """A calibration or report scene: its views, lite0's statistics and whatever else was measured on it."""

    def __init__(self, kind: str, seed: int, root: Path, stride: int):
        make_dataset(kind=kind, seed=seed, out=root, **SIZES[kind])
        self.seed, self.root = seed, root
        prof = DEFAULT_PROFILES[SceneKind(kind)]
        self.truth = load_dataset(root).truth
        self.mv, self.qv = collect(root, "map", stride, prof.perception), collect(root, "query", stride, prof.perception)
        self.ref: dict[str, dict] = {}
        self.feat: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # per CNN: its map views' and query views' features

    def measure_cnn(self, backend) -> dict:
        t = time.perf_counter()
        self.feat[backend.name] = f = (extract(backend, self.mv, None), extract(backend, self.qv, None))
        self.ref[backend.name] = r = stats(self.mv, f[0], self.qv, f[1])
        print(f"  seed {self.seed}: {backend.name} in {time.perf_counter() - t:.0f} s: "
              + ", ".join(f"{k} {r[k]:.3f}" for k in KEYS), flush=True)
        return r

    def sim_features(self, cfg: SimFeatureConfig, strength: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        truth = self.truth if strength is None else replace(self.truth, sensor_strength=float(strength))
        sim = SimFeatures(truth, cfg)
        return extract(sim, self.mv, np.random.default_rng(0)), extract(sim, self.qv, np.random.default_rng(1))

    def sim(self, cfg: SimFeatureConfig, strength: float | None = None) -> dict:
        mf, qf = self.sim_features(cfg, strength)
        return stats(self.mv, mf, self.qv, qf)


def search(scenes: list[Scene], start: SimFeatureConfig, rounds: int) -> SimFeatureConfig:
    """Coordinate descent over SEARCHED in log space (multiplicative steps, halved when no step helps)."""
    def total(cfg):
        return sum(loss(s.sim(cfg), s.ref["efficientnet-lite0"]) for s in scenes)

    best, best_loss, step = start, total(start), 1.6
    print(f"start: loss {best_loss:.2f}", flush=True)
    for r in range(rounds):
        improved = False
        for name in SEARCHED:
            for factor in (step, 1 / step):
                now = getattr(best, name)
                if isinstance(now, int):  # a subspace's dimension: at least one step of 1
                    value = max(2, round(now * factor) if round(now * factor) != now else now + (1 if factor > 1 else -1))
                else:
                    value = round(float(now * factor if now > 0 else 0.05), 4)
                cand = replace(best, **{name: value})
                cand_loss = total(cand)
                if cand_loss < best_loss - 1e-9:
                    best, best_loss, improved = cand, cand_loss, True
                    print(f"  round {r + 1}: {name} = {getattr(best, name):g}: loss {best_loss:.2f}", flush=True)
                    break
        if not improved:
            step = math.sqrt(step)
            if step < 1.02:
                break
    print(f"best: loss {best_loss:.2f} with {asdict(best)}")
    return best


def residuals(scenes: list[Scene], cfg: SimFeatureConfig, targets: dict[str, float] | None = None) -> np.ndarray:
    """Per scene and statistic, (sim − lite0) over its tolerance (0.06 where none is stated; nan counts 0); `targets`:
    further statistics (per-view evidence) fitted too, each with its tolerance."""
    tol = {**{k: TOLERANCE.get(k, 0.06) for k in KEYS}, **(targets or {})}
    out = []
    for s in scenes:
        sim, ref = s.sim(cfg), s.ref["efficientnet-lite0"]
        out += [0.0 if math.isnan(sim[k] - ref[k]) else (sim[k] - ref[k]) / t for k, t in tol.items()]
    return np.array(out)


def fit(scenes: list[Scene], start: SimFeatureConfig, rounds: int, log, hold: tuple[str, ...] = (),
        targets: dict[str, float] | None = None) -> SimFeatureConfig:
    """Levenberg–Marquardt on `residuals` in the log of every FITTED weight (a weight at 0 starts at 0.1): all
    weights move together, which coordinate steps cannot do where two statistics pull against each other. The
    Jacobian is a forward difference of 0.1 in log space; a rejected step raises the damping tenfold. `hold`: weights
    kept at their start; `targets`: evidence statistics fitted beside KEYS (name: tolerance)."""
    names = [n for n in FITTED if n not in hold]
    theta = np.log([max(getattr(start, n), 0.1) for n in names])

    def cfg_of(t):
        return replace(start, **{n: round(float(np.exp(v)), 4) for n, v in zip(names, t)})

    targets = targets or {}

    def res(t):
        return residuals(scenes, cfg_of(t), targets)

    order = list({**dict.fromkeys(KEYS), **targets})  # residuals' columns: KEYS, then the evidence targets

    def shown(r):  # the targets' mean sim − lite0 over the scenes
        per = r.reshape(len(scenes), -1)
        return "".join(f"; {k} Δ {per[:, order.index(k)].mean() * t:+.3f}" for k, t in targets.items())

    r = res(theta)
    lam, h = 1.0, 0.1
    log(f"start: squared {r @ r:.2f}, summed {np.abs(r).sum() / len(scenes):.2f} per scene{shown(r)}")
    for it in range(rounds):
        jac = np.stack([(res(theta + h * np.eye(len(names))[j]) - r) / h
                        for j in range(len(names))], axis=1)
        g, a = jac.T @ r, jac.T @ jac
        for _ in range(6):
            step = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-9), g)
            cand = np.clip(theta + np.clip(step, -1.0, 1.0), np.log(1e-3), np.log(50.0))
            rc = res(cand)
            if rc @ rc < r @ r:
                theta, r, lam = cand, rc, max(lam / 3, 1e-4)
                break
            lam *= 10
        else:
            log(f"  iteration {it + 1}: no step lowers the loss; stop")
            break
        log(f"  iteration {it + 1}: squared {r @ r:.2f}, summed {np.abs(r).sum() / len(scenes):.2f} per scene"
            f"{shown(r)}; " + ", ".join(f"{n} {np.exp(v):.3g}" for n, v in zip(names, theta)))
    best = cfg_of(theta)
    log(f"best: {asdict(best)}")
    return best


def strength_for(scenes: list[Scene], cfg: SimFeatureConfig, target: float) -> tuple[float, list]:
    """The strength at which sim's mean full R@1 over `scenes` equals `target` (log-linear interpolation between
    STRENGTHS; the grid's end when out of range) and the grid's curve."""
    curve = [(s, float(np.mean([sc.sim(cfg, s)["r1_full"] for sc in scenes]))) for s in STRENGTHS]
    for (s0, r0), (s1, r1) in zip(curve, curve[1:]):
        if r0 <= target <= r1 and r1 > r0:
            return float(math.exp(math.log(s0) + (target - r0) / (r1 - r0) * (math.log(s1) - math.log(s0)))), curve
    return (curve[0][0] if target < curve[0][1] else curve[-1][0]), curve


def verdict(d: float, tol: float, se: float | None) -> str:
    """A check's mark: within its tolerance; outside it but within the scene's sampling noise (Δ ± 1.96 SE reaches
    into the band); or a measured miss (the whole interval lies outside the band)."""
    if abs(d) <= tol:
        return "✓"
    if se is None:
        return "✗"
    return "✗ (noise)" if abs(d) - 1.96 * se <= tol else "✗ measured"


def table(rows: dict[str, dict], keys=KEYS, se: dict[str, float] | None = None) -> list[str]:
    """`se`: the sampling SE of each checked Δ (paired_halves), shown in its own column and used by the marks."""
    names = list(rows)
    ref = rows["efficientnet-lite0"]
    out = ["| statistic | " + " | ".join(names) + " | Δ (sim − lite0) | " + ("Δ's sampling SE | " if se else "")
           + "tolerance |", "|---|" + "---:|" * (len(names) + 2 + bool(se))]
    for k in keys:
        d = rows["sim"][k] - ref[k]
        tol = TOLERANCE.get(k)
        mark = "" if tol is None else f"{tol:.2f} {verdict(d, tol, se and se.get(k))}"
        out.append(f"| {k} | " + " | ".join(f"{rows[n][k]:.3f}" for n in names) + f" | {d:+.3f} | "
                   + (f"{se[k]:.3f} | " if se and k in se else "| " if se else "") + f"{mark} |")
    return out


def within_tolerance(row: dict, ref: dict) -> list[bool]:
    """Per must-hold check (TOLERANCE's order): is `row` within its tolerance of `ref`?"""
    return [abs(row[k] - ref[k]) <= tol for k, tol in TOLERANCE.items()]


def yardstick(scenes: list[Scene], sim_rows: list[dict], siblings: list[str], sim_name: str) -> list[str]:
    """The checks of `sim_rows` and of each sibling CNN against lite0 on `scenes`: per check the range of Δ, its SD
    over the seeds and the seeds within; then the checks within and the seeds with every check within, per column."""
    cols = [(sim_name, sim_rows)] + [(b, [sc.ref[b] for sc in scenes]) for b in siblings]
    ok = {name: np.array([within_tolerance(g, sc.ref["efficientnet-lite0"]) for g, sc in zip(got, scenes)])
          for name, got in cols}
    lines = ["| check | tolerance | " + " | ".join(name for name, _ in cols) + " |",
             "|---|---:|" + "---|" * len(cols)]
    for j, (k, tol) in enumerate(TOLERANCE.items()):
        cells = []
        for name, got in cols:
            d = [g[k] - sc.ref["efficientnet-lite0"][k] for g, sc in zip(got, scenes)]
            sd = f", SD {np.std(d, ddof=1):.3f}" if len(d) > 1 else ""
            cells.append(f"{min(d):+.3f} … {max(d):+.3f}{sd} ({int(ok[name][:, j].sum())} of {len(d)})")
        lines.append(f"| {k} | {tol:.2f} | " + " | ".join(cells) + " |")
    lines.append("| checks within | | " + " | ".join(f"{int(ok[n].sum())} of {ok[n].size}" for n, _ in cols) + " |")
    lines.append("| seeds with every check within | | "
                 + " | ".join(f"{int(ok[n].all(axis=1).sum())} of {len(scenes)}" for n, _ in cols) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kind", default="replica", choices=[k.value for k in SceneKind])
    ap.add_argument("--search", action="store_true", help="fit the kind's sim weights on the calibration seeds "
                    "(coordinate descent, one weight at a time)")
    ap.add_argument("--fit", action="store_true", help="fit the kind's sim weights on the calibration seeds "
                    "(Levenberg–Marquardt, every weight at once)")
    ap.add_argument("--hold", nargs="*", default=[], metavar="FIELD", help="weights --fit keeps at their start")
    ap.add_argument("--target", nargs="*", default=[], metavar="STAT=TOL",
                    help=f"--fit also fits these per-view evidence statistics ({', '.join(EVIDENCE)}), each over TOL; "
                    "a fitted statistic named here is fitted over TOL instead of its tolerance")
    ap.add_argument("--rounds", type=int, default=8, help="coordinate-descent rounds of --search")
    ap.add_argument("--start", default=None, metavar="TOML",
                    help="start from the sensor of this profile TOML's [<kind>.sensor] instead of the kind's profile")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="start the search (or report) from the kind's sensor with these fields changed")
    ap.add_argument("--calib-seeds", default="100,101")
    ap.add_argument("--report-seeds", default="0,1,2", help="unseen seeds the table is also measured on")
    ap.add_argument("--backbones", default="", help="also anchor these EfficientNet variants' strengths, e.g. "
                    "lite1,lite2, and measure them against lite0 by the same checks (the yardstick)")
    ap.add_argument("--column", nargs="*", default=[], metavar="NAME=TOML",
                    help="a further column: the sensor of a profile TOML's [<kind>.sensor] (e.g. an earlier fit)")
    ap.add_argument("--noise", type=int, default=200, metavar="N",
                    help="on the unseen seeds, the sampling noise of each checked Δ from N random halves of the "
                         "objects (0: none)")
    ap.add_argument("--stride", type=int, default=3, help="every n-th frame")
    ap.add_argument("--out", default=None, help="default docs/sensor_calibration/<kind>.md")
    ap.add_argument("--cache", default=None, help="CNN feature cache (default $SSRLOC_CACHE/features, else none)")
    args = ap.parse_args()
    kind = args.kind
    if args.noise < 0 or args.noise == 1:
        ap.error(f"--noise {args.noise}: want 0 (none) or at least 2 halves")
    if bad := [h for h in args.hold if h not in FITTED]:
        ap.error(f"--hold {' '.join(bad)}: not a fitted weight ({', '.join(FITTED)})")
    targets = {}
    for item in args.target:
        name, _, tol = item.partition("=")
        try:
            targets[name] = float(tol)
        except ValueError:
            ap.error(f"--target {item}: want STAT=TOL with a number TOL")
        if name not in EVIDENCE + KEYS or targets[name] <= 0:
            ap.error(f"--target {item}: want a statistic ({', '.join(KEYS + EVIDENCE)}) and a tolerance > 0")
    cfg = (load_profile(SceneKind(kind), Path(args.start)) if args.start else DEFAULT_PROFILES[SceneKind(kind)]).sensor
    for item in args.set:
        name, _, value = item.partition("=")
        if name not in SEARCHED:
            ap.error(f"--set {item}: not a sensor field ({', '.join(SEARCHED)})")
        cfg = replace(cfg, **{name: type(getattr(cfg, name))(float(value))})
    columns = {}
    for item in args.column:
        name, _, path = item.partition("=")
        if not name or not path:
            ap.error(f"--column {item}: want NAME=TOML")
        columns[name] = load_profile(SceneKind(kind), Path(path)).sensor
    cache = feature_cache_dir(args.cache)
    lite0 = make_feature_backend("efficientnet-lite0", cache=cache)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        def scenes_of(seeds: str) -> list[Scene]:
            out = []
            for s in (int(x) for x in seeds.split(",") if x):
                sc = Scene(kind, s, Path(tmp) / f"{kind}{s}", args.stride)
                sc.measure_cnn(lite0)
                out.append(sc)
            return out

        calib = scenes_of(args.calib_seeds)
        if args.search:
            search(calib, cfg, args.rounds)
            return
        if args.fit:
            fit(calib, cfg, args.rounds, lambda m: print(m, flush=True), hold=tuple(args.hold), targets=targets)
            return
        report = scenes_of(args.report_seeds)
        anchors = {"efficientnet-lite0": (1.0, None)}
        for v in (b.strip() for b in args.backbones.split(",") if b.strip()):
            fb = make_feature_backend(f"efficientnet-{v}", cache=cache)
            target = float(np.mean([sc.measure_cnn(fb)["r1_full"] for sc in calib]))
            anchors[fb.name] = (*strength_for(calib, cfg, target)[:1], target)
            for sc in report:  # the yardstick on the unseen seeds too (its strength is anchored on calibration only)
                sc.measure_cnn(fb)
        lite0_r1 = float(np.mean([sc.ref["efficientnet-lite0"]["r1_full"] for sc in calib]))
        lite0_strength, curve = strength_for(calib, cfg, lite0_r1)
        anchors["efficientnet-lite0"] = (lite0_strength, lite0_r1)
        out = Path(args.out) if args.out else ROOT / "docs" / "sensor_calibration" / f"{kind}.md"
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = (f"python benchmarks/calibrate_sensor.py --kind {kind} --calib-seeds {args.calib_seeds} "
               f"--report-seeds {args.report_seeds}" + (f" --backbones {args.backbones}" if args.backbones else "")
               + (f" --column {' '.join(shlex.quote(c) for c in args.column)}" if args.column else "")
               + (f" --start {args.start}" if args.start else "") + (f" --out {args.out}" if args.out else ""))
        fitted = (f"The sensor is the one of `{args.start}` (not the profile's)" if args.start else
                  f"Fitted with `python benchmarks/calibrate_sensor.py --kind {kind} {FITTED_WITH[kind]}` on "
                  "calibration seeds only")
        lines = [f"# The `sim` feature sensor of `{kind}` scenes against efficientnet-lite0", "",
                 f"Regenerate: `{cmd}` ({time.perf_counter() - t0:.0f} s on this machine). {fitted}; "
                 f"seeds {args.report_seeds} are unseen.", "",
                 "Both backends see the same detections (the `sim` detector on the same rendered frames, every "
                 f"{args.stride}rd frame). Map feature per object: the mean of its map-traversal views (association "
                 "by ground truth). Queries: single views of the query traversal. *look-alike*: another object of "
                 "the same look-alike group; *same class*: same class, not a look-alike; *other*: another class. "
                 "ev_topK: share of the map features' variance in the top K principal components. R@1: the query's "
                 "nearest map object is its own. Columns: `sim` — "
                 + ("the sensor measured here; " if args.start else "this kind's sensor (the profile's `sensor` section); ")
                 + "`sim before #50` — the sensor every kind used before issue 50 (calibrated on two rooms); "
                 + "".join(f"`{n}` — the sensor of {p}; " for n, p in (c.partition("=")[::2] for c in args.column)) +
                 "`efficientnet-lite0` — the real CNN. Tolerances: the issue's (R@1 full and PCA-8, each mean cosine "
                 "0.03; top-8 explained variance 0.05).", "",
                 (f"The sensor measured here (`{args.start}`)" if args.start else
                  f"This kind's sensor (`[{kind}.sensor]` in a profile TOML overrides any field)") + f": `{asdict(cfg)}`", ""]
        fails = []
        within: dict[str, int] = {}  # per column: checks within the tolerance on the unseen seeds
        deltas, ses, joint = [], [], []  # per unseen seed: sim − lite0 and its sampling SE per check; P(all within)
        noise_rng = np.random.default_rng(0)
        sim_rows: dict[str, list[dict]] = {"calibration": [], "unseen": []}  # sim's statistics per seed, for the yardstick
        for label, group in (("calibration", calib), ("unseen", report)):
            for sc in group:
                mf, qf = sc.sim_features(cfg)
                sim_rows[label].append(stats(sc.mv, mf, sc.qv, qf))
                rows = {"sim": sim_rows[label][-1], "sim before #50": sc.sim(SimFeatureConfig()),
                        **{name: sc.sim(c) for name, c in columns.items()},
                        "efficientnet-lite0": sc.ref["efficientnet-lite0"]}
                se = None
                if label == "unseen" and args.noise:
                    chk = Checked(sc.mv, mf, sc.qv, qf)
                    unit = chk(np.ones(len(chk.ids), dtype=int))  # weights of 1: stats' own figures, or a defect here
                    if bad := [k for k in TOLERANCE if not abs(unit[k] - rows["sim"][k]) <= 1e-5]:  # float32 features
                        raise RuntimeError(f"seed {sc.seed}: Checked disagrees with stats on {', '.join(bad)}")
                    dev = paired_halves(chk, Checked(sc.mv, sc.feat["efficientnet-lite0"][0], sc.qv,
                                                     sc.feat["efficientnet-lite0"][1]), args.noise, noise_rng)
                    se = {k: float(np.sqrt(np.mean(v**2))) for k, v in dev.items()}
                    ses.append(se)
                    joint.append(float(np.mean(np.all([np.abs(dev[k]) <= t for k, t in TOLERANCE.items()], axis=0))))
                    deltas.append({k: rows["sim"][k] - rows["efficientnet-lite0"][k] for k in TOLERANCE})
                lines += [f"## {label} seed {sc.seed} ({rows['sim']['objects']} objects, {rows['sim']['queries']} "
                          "query views)", ""] + table(rows, se=se) + ["", "Per-view evidence (not fitted; margin: a view's cosine "
                          "to its own map entry minus its best other's; occluded: cut by the border or filling under "
                          "half its box):", ""] + table(rows, EVIDENCE)
                ev = rows["efficientnet-lite0"]["ev_curve"]
                lines += ["", "PCA spectrum (explained variance of components 1..8): sim "
                          + " ".join(f"{v:.3f}" for v in rows["sim"]["ev_curve"][:8]) + "; lite0 "
                          + " ".join(f"{v:.3f}" for v in ev[:8]), ""]
                if label == "unseen":
                    ref = rows["efficientnet-lite0"]
                    outside = {name: [k for k, ok in zip(TOLERANCE, within_tolerance(row, ref)) if not ok]
                               for name, row in rows.items()}
                    for name, keys in outside.items():
                        within[name] = within.get(name, 0) + len(TOLERANCE) - len(keys)
                    fails += [f"seed {sc.seed} {k} {rows['sim'][k] - ref[k]:+.3f}"
                              + (f" ({verdict(rows['sim'][k] - ref[k], TOLERANCE[k], se[k])[2:].strip('()')})" if se else "")
                              for k in outside["sim"]]
        lines += ["## Verdict on the unseen seeds", "",
                  ("Every statistic within its tolerance." if not fails else
                   f"Outside the tolerance: {'; '.join(fails)}."), "",
                  f"Checks within the tolerance on the {len(report)} unseen seeds, per column (of "
                  f"{len(report) * len(TOLERANCE)}): " + ", ".join(f"{n} {c}" for n, c in within.items()
                                                               if n != "efficientnet-lite0") + ".", ""]
        if len(ses) >= 2:  # a spread over the seeds needs two
            n = len(ses)
            sd = {k: float(np.std([x[k] for x in deltas], ddof=1)) for k in TOLERANCE}
            rms = {k: float(np.sqrt(np.mean([x[k] ** 2 for x in ses]))) for k in TOLERANCE}
            # a sensor centred on lite0 whose Δ spreads over scenes as this one's does (its spread holds any mismatch
            # too, so the chance is a floor): normal, the checks independent
            floor = float(np.prod([2 * norm.cdf(t / max(sd[k], 1e-12)) - 1 for k, t in TOLERANCE.items()]))
            tq = float(student_t.ppf(0.975, n - 1))
            lines += ["### Against the scenes' own sampling noise", "",
                      f"Each unseen seed's Δ was redrawn on {args.noise} random halves of its objects, both sensors on the "
                      "same half (`paired_halves`: a paired delete-half jackknife); the per-seed tables show its SE. A "
                      "miss is marked *measured* when Δ ± 1.96 SE lies wholly outside the band, and *noise* when it "
                      "reaches in.", "",
                      f"Across the {n} unseen seeds, with no model of the noise: the mean Δ, its spread from seed to seed "
                      f"(SD), the mean's 95 % interval (± t · SD / √{n}) and the mark against the tolerance (*shown*: "
                      "the whole interval inside the band). Where the jackknife's SE (RMS over the seeds) exceeds the "
                      "seeds' spread, it overstates the noise: the spread holds the noise and any mismatch.", "",
                      "| check | mean Δ | SD of Δ over the seeds | 95 % interval of the mean | jackknife SE (RMS) | "
                      "tolerance |", "|---|---:|---:|---:|---:|---:|"]
            for k, tol in TOLERANCE.items():
                d = float(np.mean([x[k] for x in deltas]))
                e = tq * sd[k] / math.sqrt(n)
                mark = "✓ shown" if abs(d) + e <= tol else "✓" if abs(d) <= tol else "✗"
                lines.append(f"| {k} | {d:+.3f} | {sd[k]:.3f} | [{d - e:+.3f}, {d + e:+.3f}] | {rms[k]:.3f} | "
                             f"{tol:.2f} {mark} |")
            lines += ["", f"A sensor centred on lite0 whose Δ spread from seed to seed as this one's does would clear all "
                      f"{len(TOLERANCE)} checks on one seed with probability at least {floor:.2f} (normal, the checks "
                      f"independent), so on 3 seeds {floor ** 3:.2f} and on all {n} {floor ** n:.2f}; by the "
                      "jackknife's SEs instead, per seed " + " / ".join(f"{j:.2f}" for j in joint) + ".", ""]
        siblings = [name for name in anchors if name != "efficientnet-lite0"]
        if siblings:
            lines += ["### A yardstick: the sibling CNNs against lite0", "",
                      "The same checks for the real backbones measured beside lite0: how far two real CNNs of one "
                      "family sit from each other by this tolerance. Per check, the range of Δ over the seeds, its spread "
                      "(SD) and how many seeds are within.", "",
                      f"On the {len(calib)} calibration seeds (sim's column for scale only: it was fitted on these "
                      "seeds):", ""] + yardstick(calib, sim_rows["calibration"], siblings, "sim (fitted here)")
            if report:
                lines += ["", f"On the {len(report)} unseen seeds, the same seeds as sim's tables above:", ""]
                lines += yardstick(report, sim_rows["unseen"], siblings, "sim")
            lines.append("")
        lines += ["## The strength knob on this kind", "",
                  "`scene --sensor-strength S` scales the sensor's instance and shape parts. Sim's full-feature R@1 on the "
                  "calibration seeds by strength: " + ", ".join(f"{s:g}: {r:.3f}" for s, r in curve) + ".", "",
                  "| backbone | its full R@1 (calibration seeds) | sim strength with that R@1 |", "|---|---:|---:|"]
        lines += [f"| {name} | {r1:.3f} | {s:.2f} |" for name, (s, r1) in anchors.items()]
        out.write_text("\n".join(lines) + "\n")
        print(f"wrote {out}" + ("" if not fails else f"; outside tolerance: {'; '.join(fails)}"))


if __name__ == "__main__":
    main()
