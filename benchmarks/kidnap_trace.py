"""Why a kidnapped run recovers when it does: per observation update around the jump, on one validation scene, the
kidnap detector's statistic beside what the frame itself can tell — the true pose's log-likelihood and the best a pose
fitted near the carried-off cloud reaches, each against the cloud's best particle (the detector's "here").

    python benchmarks/kidnap_trace.py replica:walk:102

Columns: frame after the jump, observations, `far − here` (the best fitted pose far from the cloud's mode against the
cloud's explanation: what the CUSUM adds, less its drift), the CUSUM after the update, `truth − best` (the true pose
against the cloud's best particle: the evidence the frame holds at all), `near − truth` (the best fitted pose near the
cloud against the true pose: > 0, the frame is explained as well near the old place), the estimate's error [m].
The trace reads the filter's state through a wrapper of its detector step and draws nothing from its generators: the
runs are the runs of `kidnap_check.py`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.special import logsumexp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tune_filter import load_scene, parse_set  # noqa: E402

import ssrloc.mcl.filter as mcl_filter  # noqa: E402
from ssrloc.core.geometry import split_yaw_tilt  # noqa: E402
from ssrloc.experiments.localize import filter_map, query_frames  # noqa: E402
from ssrloc.experiments.profile import with_particles  # noqa: E402
from ssrloc.mcl import localize  # noqa: E402
from ssrloc.mcl.localize import kidnap_plan  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", help="KIND:MOTION:SEED[:FRAMES], a validation scene")
    ap.add_argument("--set", nargs="*", default=[], help="FIELD=V ... over the kind's filter profile")
    ap.add_argument("--filter-seeds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--after", type=int, default=25, help="frames after the jump to show")
    ap.add_argument("--work", default="/tmp/tune55", help="where the validation scenes are kept")
    args = ap.parse_args()
    spec, per, full = load_scene(args.scene, Path(args.work))
    cfg = replace(with_particles(per.profile, args.particles), **parse_set(",".join(args.set) or "-"))
    if not cfg.kidnap_hypotheses:
        raise SystemExit(f"{spec}: the profile's filter has no fitted-pose detector (kidnap_hypotheses = 0)")
    frames, fmap = query_frames(full, per.observations), filter_map(full)
    kept, _ = kidnap_plan(len(per.sequence))
    true_pos, true_yaw, _ = split_yaw_tilt(per.sequence.world_from_cam[kept])
    step = mcl_filter.ParticleFilter._kidnapped
    frame, rows = [0], []

    def traced(pf, ll):
        c, (g, assoc) = pf.cfg, pf._last
        state = pf._detect_rng.bit_generator.state
        xyz, yaw = pf._from_pairs(c.kidnap_hypotheses, g, assoc, pf._detect_rng)  # the poses the step will draw
        pf._detect_rng.bit_generator.state = state
        fitted = pf._score(xyz, yaw)
        w = np.exp(pf.logw - logsumexp(pf.logw))
        centre, _, _ = mcl_filter.heaviest_mode(pf.xyz, pf.yaw, w, c.estimate_radius_m)
        far = np.linalg.norm(xyz[:, :2] - centre[:2], axis=1) > 2 * c.estimate_radius_m
        best = float(ll.max())
        here = max(best, float(fitted[~far].max(initial=-np.inf)))
        i = frame[0]
        truth = float(pf._score(true_pos[i][None], np.array([true_yaw[i]]))[0])
        fired = step(pf, ll)
        rows.append((i, len(g), float(fitted[far].max(initial=-np.inf)) - here, pf.cusum, fired, truth - best,
                     float(fitted[~far].max(initial=-np.inf)) - truth))
        return fired

    mcl_filter.ParticleFilter._kidnapped = traced
    try:
        for seed in range(args.filter_seeds):
            rows.clear()
            frame[0] = 0
            r = localize(per.sequence, frames, fmap, cfg, np.random.default_rng(seed), mode="kidnapped",
                         success_threshold_m=per.profile.eval.success_threshold_m,
                         progress=lambda a, b: frame.__setitem__(0, a))
            m = r.metrics
            err = np.linalg.norm(r.estimate[:, :2, 3] - r.ground_truth[:, :2, 3], axis=1)
            fix = m.frames_to_converge if m.converged else "never"
            print(f"{spec} kidnapped seed {seed}: fix {fix}, re-seeds at "
                  f"{(np.flatnonzero(r.reseeded) - m.from_frame).tolist()}")
            print("  frame  obs  far-here  cusum  fired  truth-best  near-truth  error[m]")
            for i, n_obs, llr, cusum, fired, evidence, near in rows:
                if m.from_frame - 2 <= i <= m.from_frame + args.after:
                    print(f"  {i - m.from_frame:+5d} {n_obs:4d} {llr:+9.1f} {cusum:6.1f} {str(fired):>6s} {evidence:+11.1f}"
                          f" {near:+11.1f} {err[i]:9.2f}")
    finally:
        mcl_filter.ParticleFilter._kidnapped = step


if __name__ == "__main__":
    main()
