"""A filter setting on (the kind's profile) against off on the same scenes, seeds and runs — the lost-mode switch
(switch_lost = 0 off), the kidnap detector (kidnap_hypotheses / kidnap_scout = 0 off): per mode and method, mean over
scenes, and in tracking the largest per-scene APE change. Prints markdown; rows of the "on" run that the "off" run
lacks (a mode it did not run) are left out.

    python docs/relocalization/compare.py /tmp/r55/on/results.csv /tmp/r55/off/results.csv
"""
import csv
import sys


def rows(path):
    return [r for r in csv.DictReader(open(path))]


on, off = rows(sys.argv[1]), rows(sys.argv[2])
key = lambda r: (r["scene_seed"], r["mode"], r["method"], r["dims"])  # noqa: E731
offk = {key(r): r for r in off}
print("| mode | method | frames to fix: off → on | fixed ≤ 5 / ≤ 20: off → on | APE [m]: off → on | success: off → on "
      "| lost switches on | re-seeds on (false) |")
print("|---|---|---|---|---|---|---:|---:|")
for r in on:
    if r["scene_seed"] != "all" or r["method"] in ("odometry-only",):
        continue
    o = offk.get(key(r))
    if o is None:
        continue
    print(f"| {r['mode']} | {r['method']}{'@' + r['dims'] if r['dims'] not in ('-', '512') else ''} "
          f"| {float(o['frames_to_fix']):.2f} → {float(r['frames_to_fix']):.2f} "
          f"| {o['fixed_within_5']} / {o['fixed_within_20']} → {r['fixed_within_5']} / {r['fixed_within_20']} "
          f"| {o['ape_rmse_m']} → {r['ape_rmse_m']} | {o['success_rate']} → {r['success_rate']} | {r['lost_switches']} | {r.get('reseeds', '-')} ({r.get('false_reseeds', '-')}) |")
for method in ("full", "pca-image+llmzip"):
    d = [abs(float(r["ape_rmse_m"]) - float(offk[key(r)]["ape_rmse_m"])) for r in on
         if r["scene_seed"] != "all" and r["mode"] == "tracking" and r["method"] == method and key(r) in offk]
    if d:
        print(f"\ntracking, {method}: largest per-scene APE change {1000 * max(d):.1f} mm over {len(d)} scenes")
