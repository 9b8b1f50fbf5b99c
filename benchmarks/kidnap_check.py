"""Kidnap detection on one validation scene, run by run: frames to a fix, the re-seeds (and when, after the
kidnapping), false re-seeds, APE and the update's cost, per mode and filter seed, for MCLConfig fields over the kind's
profile. The scenes are built as `tune_filter.py` builds them (KIND:MOTION:SEED[:FRAMES], kept under --work).

    python benchmarks/kidnap_check.py kitti:walk:100:200 --modes kidnapped,tracking --set kidnap_scout=1000 kidnap_llr=25
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tune_filter import load_scene, parse_set  # noqa: E402

from ssrloc.experiments.localize import filter_map, query_frames  # noqa: E402
from ssrloc.experiments.profile import with_particles  # noqa: E402
from ssrloc.mcl import localize  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", help="KIND:MOTION:SEED[:FRAMES], a validation scene")
    ap.add_argument("--modes", default="kidnapped,tracking")
    ap.add_argument("--set", nargs="*", default=[], help="FIELD=V ... over the kind's filter profile")
    ap.add_argument("--filter-seeds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--work", default="/tmp/tune55", help="where the validation scenes are kept")
    args = ap.parse_args()
    spec, per, full = load_scene(args.scene, Path(args.work))
    cfg = replace(with_particles(per.profile, args.particles), **parse_set(",".join(args.set) or "-"))
    frames, fmap = query_frames(full, per.observations), filter_map(full)
    for mode in args.modes.split(","):
        for seed in range(args.filter_seeds):
            r = localize(per.sequence, frames, fmap, cfg, np.random.default_rng(seed), mode=mode,
                         success_threshold_m=per.profile.eval.success_threshold_m)
            m = r.metrics
            fix = m.frames_to_converge if m.converged else f"never ({m.frames - m.from_frame})"
            print(f"{spec} {mode} seed {seed}: fix {fix}, re-seeds {r.reseeds} at "
                  f"{(np.flatnonzero(r.reseeded)[:5] - m.from_frame).tolist()} (false {r.false_reseeds}), "
                  f"APE {m.ape_rmse_m:.2f} m, {r.ms_per_update:.1f} ms per frame", flush=True)


if __name__ == "__main__":
    main()
