"""The indoor filter tests' scenes under another feature sensor: would the tests' claims hold with it?

A `sim` sensor adopted for a kind must keep what the filter's tests assert of the default room, or the claim was a
property of the old sensor; the real CNN (`--features efficientnet-lite0`) says which. Per sensor (`--column
NAME=SPEC`, SPEC `-` for the profile, a settings TOML, or `features:BACKEND`), on the tests' own scenes:

- the default room (replica seed 0), tracking at filter seed 0: the full map, odometry only, the map's descriptors
  shuffled among its objects (tests/test_mcl.py::test_tracking_beats_dead_reckoning_and_needs_the_descriptors);
- kidnapped at filter seeds 0 / 1: re-seeds, false re-seeds, updates from the jump to the first re-seed, frames to
  a fix (test_a_kidnapped_robot_is_re_seeded_with_no_false_alarm); tracking's re-seeds;
- global at seeds 0 / 1: the full map's fix frame and success against geometry only's success
  (test_global_converges_with_descriptors_and_fails_without);
- the TUM fr2_desk path around room 3, tracking at seed 0: dead reckoning and the full map
  (tests/test_paths.py::test_the_desk_sweep_keeps_its_odometry_where_the_map_is_worse_than_it).

`--set FIELD=V,...` runs the filter with other MCLConfig values over every column's profile.

    python benchmarks/sensor_filter_checks.py --work W --column "rooms=-" \
        "apartments=docs/sensor_calibration/apartment-sensor-frame-on-rooms.toml" "lite0=features:efficientnet-lite0"
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from ssrloc.experiments.controls import geometry_only, shuffled
from ssrloc.experiments.localize import run_localization
from ssrloc.experiments.make_scene import make_dataset

from tune_filter import parse_set, sensed

TUM = Path(__file__).resolve().parent.parent / "scenes" / "data" / "tum_fr2_desk_orb.txt"


def perceived_and_map(dataset: Path, spec: str, over: dict):
    """`sensed` under the column's SPEC, the filter's fields `over` set on the profile."""
    profile = None if spec == "-" or spec.startswith("features:") else Path(spec)
    per, full = sensed(dataset, profile, spec.split(":", 1)[1] if spec.startswith("features:") else "sim")
    return replace(per, profile=replace(per.profile, filter=replace(per.profile.filter, **over))), full


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--column", nargs="+", default=["rooms=-"], help="NAME=SPEC (- | settings TOML | features:NAME)")
    ap.add_argument("--set", default="-", help="MCLConfig values over every column's filter (FIELD=V,...)")
    ap.add_argument("--work", default=None, help="keep the two scenes here (reused when present)")
    args = ap.parse_args()
    over = parse_set(args.set)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work or tmp)
        room, desk = work / "replica0", work / "replica3-tum-desk"
        if not (room / "scene.json").is_file():
            make_dataset(kind="replica", seed=0, out=room, overwrite=True)
        if not (desk / "scene.json").is_file():
            make_dataset(kind="replica", seed=3, path=TUM, out=desk, overwrite=True)
        for col in args.column:
            name, spec = col.split("=", 1)
            per, full = perceived_and_map(room, spec, over)
            run = lambda m, s, mode, **kw: run_localization(per, m, particles=2000, seed=s, mode=mode, **kw)  # noqa: E731
            t, odo = run(full, 0, "tracking"), run(full, 0, "tracking", observe=False).metrics
            shuf = run(shuffled(full, np.random.default_rng(0)), 0, "tracking").metrics
            print(f"{name}: default room, {len(full.centroids)} map objects. Tracking APE full {t.metrics.ape_rmse_m:.4f} m "
                  f"(success {t.metrics.success_rate:.3f}, re-seeds {t.reseeds}), odometry only {odo.ape_rmse_m:.4f} m, "
                  f"shuffled {shuf.ape_rmse_m:.4f} m ({shuf.ape_rmse_m / t.metrics.ape_rmse_m:.2f} x full)", flush=True)
            more = [(run(full, s, "tracking").metrics.ape_rmse_m,
                     run(shuffled(full, np.random.default_rng(s)), s, "tracking").metrics.ape_rmse_m) for s in (1, 2, 3)]
            print("  tracking at filter seeds 1 / 2 / 3 (shuffled by the same seed): full "
                  + " / ".join(f"{a:.4f}" for a, _ in more) + " m, shuffled " + " / ".join(f"{b:.4f}" for _, b in more)
                  + " m", flush=True)
            for s in (0, 1):
                k = run(full, s, "kidnapped")
                jump, first = k.metrics.from_frame, np.flatnonzero(k.reseeded)
                upd = int(k.updated[jump:first[0] + 1].sum()) if len(first) and first[0] >= jump else None
                print(f"  kidnapped seed {s}: re-seeds {k.reseeds} (false {k.false_reseeds}), updates to the first after "
                      f"the jump {upd}, converged {k.metrics.converged}, frames to a fix {k.metrics.frames_to_converge}, "
                      f"success {k.metrics.success_rate:.3f}", flush=True)
            g = [run(full, s, "global").metrics for s in (0, 1)]
            geo = [run(geometry_only(full), s, "global").metrics for s in (0, 1)]
            print(f"  global: fix frames {[m.convergence_frame for m in g]}, success full "
                  f"{np.mean([m.success_rate for m in g]):.3f}, geometry only {np.mean([m.success_rate for m in geo]):.3f}",
                  flush=True)
            per, full = perceived_and_map(desk, spec, over)
            dr = run_localization(per, full, seed=0, mode="tracking", observe=False).metrics.ape_rmse_m
            m = run_localization(per, full, seed=0, mode="tracking").metrics
            print(f"  TUM desk around room 3: dead reckoning {dr:.4f} m, full map {m.ape_rmse_m:.4f} m (+{m.ape_rmse_m - dr:.4f}), "
                  f"coverage {m.coverage:.2f}", flush=True)


if __name__ == "__main__":
    main()
