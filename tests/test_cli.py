"""Every command runs end to end with small arguments; --json puts one JSON object on the last line."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ssrloc.cli import main


def _json(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_cli_pipeline(tmp_path, capsys, small_replica):
    _, data = small_replica
    assert main(["map", str(data), "--out", str(tmp_path / "map"), "--json"]) == 0
    s = _json(capsys)
    assert s["objects"] > 0 and "recovered" in s and "frames_per_s" in s
    assert main(["compress", str(tmp_path / "map"), "--method", "pca-image", "--dims", "4,8", "--bits", "8",
                 "--fixed-length", "--out", str(tmp_path / "m.ssrz"), "--json"]) == 0
    c = _json(capsys)
    assert c["method"] == "pca-image" and c["bytes_per_object"] == {"4": 4.0, "8": 8.0}
    assert main(["compress", str(tmp_path / "map"), "--method", "pca-image", "--dims", "4,8", "--bits", "8",
                 "--out", str(tmp_path / "e.ssrz"), "--json"]) == 0
    e = _json(capsys)  # entropy-coded by default: never more than the fixed-length code
    assert e["bytes_per_object"]["4"] <= 4.0 and e["bytes_per_object"]["8"] <= 8.0
    assert c["file_bytes"] == (tmp_path / "m.ssrz").stat().st_size
    assert c["file_bytes_per_object"] == pytest.approx(c["file_bytes"] / s["objects"], abs=1e-3)
    assert main(["inspect", str(tmp_path / "m.ssrz"), "--json"]) == 0
    i = _json(capsys)
    assert i["ok"] and i["objects"] == s["objects"] and i["dims"] == 8
    assert main(["localize", str(data), "--map", str(tmp_path / "m.ssrz"), "--dims", "4", "--particles", "200",
                 "--mode", "tracking", "--traj-out", str(tmp_path / "t"), "--rrd", str(tmp_path / "r.rrd"), "--json"]) == 0
    loc = _json(capsys)
    assert loc["frames"] == 8 and loc["dims"] == 4 and loc["tilt_source"] == "gravity"
    assert loc["motion_source"].endswith("the odometry's stated accuracy")
    assert 0 <= loc["ape_rmse_m"] < 1.0 and loc["mode"] == "tracking"  # an 8-frame track starting at the true pose
    assert 0.0 <= loc["unmapped"] <= 1.0  # the share the unmapped gate left out
    assert (tmp_path / "t.est.tum").is_file() and (tmp_path / "t.gt.kitti").is_file() and (tmp_path / "r.rrd").is_file()


def test_cli_eval_small(tmp_path, capsys, small_replica):
    import csv

    _, data = small_replica
    assert main(["eval", str(data), "--methods", "full,pca-image,ae-image,pca-text", "--dims", "4", "--seeds", "1",
                 "--particles", "200", "--mode", "tracking,global", "--out", str(tmp_path / "rep"), "--json"]) == 0
    s = _json(capsys)
    rep = tmp_path / "rep"
    assert s["report_dir"] == str(rep) and "tracking/full" in s["methods"] and s["cells"] == 2 * 6
    for name in ("ape_vs_bytes_global.png", "ape_vs_bytes_global.svg", "r1_vs_bytes.png", "success_vs_bytes_global.png"):
        assert (rep / name).stat().st_size > 1000, name
    rows = list(csv.DictReader(open(rep / "results.csv")))
    for col in ["method", "dims", "bits", "bytes_per_object", "ape_rmse_m", "ape_std_m", "success_rate", "recall_at_1",
                "map_at_k", "seeds", "mode", "scene_seed", "ape_ci95_m", "file_bytes_per_object", "codec", "discriminated"]:
        assert col in rows[0], col
    for mode in ("tracking", "global"):  # the controls are always listed, per mode, per scene and aggregated
        for control in ("odometry-only", "geometry-only", "full"):
            assert {r["scene_seed"] for r in rows if r["mode"] == mode and r["method"] == control} == {"3", "all"}
    # the numbers are the runs': one scene, so the aggregate row repeats it; the json reports the same APE
    agg = {(r["mode"], r["method"], r["dims"]): r for r in rows if r["scene_seed"] == "all"}
    one = {(r["mode"], r["method"], r["dims"]): r for r in rows if r["scene_seed"] == "3"}
    assert agg.keys() == one.keys()
    for k, r in agg.items():
        assert float(r["ape_rmse_m"]) == float(one[k]["ape_rmse_m"]) and 0 <= float(r["success_rate"]) <= 1
    assert float(agg[("tracking", "full", "512")]["ape_rmse_m"]) == s["methods"]["tracking/full"]["best_ape_m"]
    full = agg[("tracking", "full", "512")]
    assert float(full["bytes_per_object"]) == 2048.0 and full["bits"] == "32"  # 512 float32 per object, no caption
    assert float(agg[("tracking", "pca-image", "4")]["bytes_per_object"]) <= 4.0  # 4 dims at 8 bits, entropy-coded
    for control in ("odometry-only", "geometry-only"):  # controls store nothing and retrieve nothing
        assert float(agg[("tracking", control, "-")]["bytes_per_object"]) == 0.0
        assert agg[("tracking", control, "-")]["recall_at_1"] == "nan"
    # paired comparisons: every method row against both controls and the full map, per mode and metric
    pairs = {(p["mode"], p["a"], p["b"], p["metric"]) for p in s["paired"]}
    for mode in ("tracking", "global"):
        for b in ("odometry-only", "geometry-only", "full"):
            assert (mode, "pca-image@4", b, "ape_rmse_m") in pairs
        assert (mode, "pca-image@4", "full", "recall_at_1") in pairs
        for peer in ("ae-image@4", "pca-text@4"):  # every other method at equal payload (4 B), not only the best
            assert (mode, "pca-image@4", peer, "ape_rmse_m") in pairs
    p = next(p for p in s["paired"] if p["b"] == "full" and p["metric"] == "recall_at_1")
    assert p["ci95_low"] <= p["delta"] <= p["ci95_high"] and p["n"] >= 5 and p["ci_over"] == "units"
    assert (rep / "paired.csv").is_file() and "Paired comparisons" in (rep / "results.md").read_text()
    # the relocalization columns (DESIGN §10): shares of starts fixed within 1 / 5 / 20 frames grow with k and never pass
    # the converged share; frames to fix (a never-converged run counts its whole length) are paired outside tracking only
    for r in rows:
        f1, f5, f20 = (float(r[f"fixed_within_{k}"]) for k in (1, 5, 20))
        assert 0 <= f1 <= f5 <= f20 <= float(r["converged_rate"]) + 1e-9, r
        assert float(r["frames_to_fix"]) >= max(float(r["frames_to_converge"]), 0) - 1e-9
        if r["mode"] == "tracking":  # a tracking run starts at the true pose
            assert float(r["frames_to_fix"]) <= 8 and float(r["fixed_within_20"]) == float(r["converged_rate"])
            assert r["method"] != "full" or r["lost_switches"] == "0"  # no false kidnap alarm on the full map
            assert r["method"] != "full" or r["reseeds"] == r["false_reseeds"] == "0"  # nor a re-seed
        assert 0 <= int(r["false_reseeds"]) <= int(r["reseeds"])
    assert {p["mode"] for p in s["paired"] if p["metric"] == "frames_to_fix"} == {"global"}
    front = {f["mode"]: f for f in s["frontier"] if f["method"] == "pca-image"}
    assert front["tracking"]["fix_at_dims"] == "-" and front["global"]["full_frames_to_fix"] >= 0
    assert (rep / "fixed_vs_bytes_global.png").stat().st_size > 1000 and not (rep / "fixed_vs_bytes_tracking.png").exists()


def test_relocalization_metrics_count_never_as_the_whole_run_and_metres_along_the_true_path():
    """frames_to_fix censors a run that never converged at its remaining length; fixed_within_k counts runs converged
    within k frames; metres_to_converge is the true path from the start (or kidnapping) to the convergence frame."""
    import numpy as np

    from ssrloc.experiments.cells import metres_to_converge
    from ssrloc.experiments.evaluate import fix_columns

    cells = [{"frames_to_converge": 0, "frames_left": 50, "metres_to_converge": 0.0},
             {"frames_to_converge": 4, "frames_left": 50, "metres_to_converge": 0.4},
             {"frames_to_converge": 12, "frames_left": 50, "metres_to_converge": 1.2},
             {"frames_to_converge": -1, "frames_left": 50, "metres_to_converge": float("nan")}]
    c = fix_columns(cells)
    assert c["frames_to_fix"] == (0 + 4 + 12 + 50) / 4 and c["metres_to_converge"] == pytest.approx(1.6 / 3, abs=1e-3)
    assert (c["fixed_within_1"], c["fixed_within_5"], c["fixed_within_20"]) == (0.25, 0.5, 0.75)
    gt = np.tile(np.eye(4), (10, 1, 1))
    gt[:, 0, 3] = np.arange(10) * 0.5  # 0.5 m a frame along x
    gt[6:, 1, 3] = 1.0  # then a 1 m side step at frame 6
    assert metres_to_converge(gt, 2, 7) == pytest.approx(4 * 0.5 + np.hypot(0.5, 1.0))
    assert metres_to_converge(gt, 3, 3) == 0.0 and np.isnan(metres_to_converge(gt, 0, -1))


def test_cli_eval_oracle_control(tmp_path, capsys, small_replica):
    """`eval --oracle`: the ideal descriptor's rows beside the controls (no bytes, no R@1, not on the frontier),
    every method paired against it; a dataset without ground-truth instance ids is refused before any work."""
    import csv
    import shutil

    _, data = small_replica
    rep = tmp_path / "rep"
    assert main(["eval", str(data), "--methods", "pca-image", "--dims", "4", "--seeds", "1", "--particles", "200",
                 "--oracle", "--out", str(rep), "--quiet", "--json"]) == 0
    s = _json(capsys)
    assert s["cells"] == 4  # pca-image, odometry-only, geometry-only, oracle
    rows = {(r["scene_seed"], r["method"]): r for r in csv.DictReader(open(rep / "results.csv"))}
    o = rows[("all", "oracle")]
    assert float(o["bytes_per_object"]) == 0.0 and o["recall_at_1"] == "nan" and o["discriminated"] == "-"
    assert 0.0 <= float(o["success_rate"]) <= 1.0 and ("3", "oracle") in rows
    assert {(p["a"], p["b"]) for p in s["paired"] if p["metric"] == "success_rate"} >= {("pca-image@4", "oracle")}
    assert not any(p["a"] == "oracle" for p in s["paired"]) and all(f["method"] != "oracle" for f in s["frontier"])
    assert "oracle: every detection associated with its own ground-truth object" in (rep / "results.md").read_text()
    bare = tmp_path / "bare"  # the layout of a real Replica download: no scene.json, no instance masks
    shutil.copytree(data, bare, ignore=shutil.ignore_patterns("scene.json", "instances", "topdown.png"))
    assert main(["eval", str(bare), "--methods", "pca-image", "--dims", "4", "--oracle", "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err
    assert str(bare) in err and "oracle" in err and not (tmp_path / "r2").exists()


def test_compress_full_with_the_default_dims(tmp_path, capsys, small_replica):
    """The reference method stores every feature dimension at 32 bits whatever --dims / --bits say (it used to
    refuse the default four sizes)."""
    _, data = small_replica
    assert main(["map", str(data), "--out", str(tmp_path / "map"), "--quiet"]) == 0
    assert main(["compress", str(tmp_path / "map"), "--method", "full", "--out", str(tmp_path / "f.ssrz"), "--json"]) == 0
    c = _json(capsys)
    d = json.loads((tmp_path / "map" / "objects.json").read_text())["feature_dim"]
    assert c["method"] == "full" and c["dims"] == [d] and c["bits"] == 32 and c["bytes_per_object"] == {str(d): 4.0 * d}


def test_demo_quick_runs(tmp_path, capsys):
    """`ssrloc demo --quick` end to end (a smaller room than its default, for the suite)."""
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--objects", "16", "--frames", "24", "--out", str(out), "--quiet", "--json"]) == 0
    s = _json(capsys)
    rows = (out / "report" / "results.csv").read_text()
    assert s["report_dir"] == str(out / "report") and "global/full" in s["methods"] and "global/pca-image" in s["methods"]
    assert (out / "dataset" / "scene.json").is_file() and "odometry-only" in rows and "geometry-only" in rows
    assert s["rrd"] and (out / "report" / Path(s["rrd"]).name).stat().st_size > 1000


def test_corpus_of_two_scenes(tmp_path, capsys):
    out = tmp_path / "corpus"
    assert main(["corpus", "--kind", "replica", "--seeds", "300,301", "--objects", "12", "--frames", "12",
                 "--out", str(out), "--quiet", "--json"]) == 0
    s = _json(capsys)
    meta = json.loads((out / "corpus.json").read_text())
    assert s["seeds"] == [300, 301] and meta["maps"] == ["replica-300/map", "replica-301/map"] and s["objects"] > 4
    for seed in (300, 301):  # each map is a real map of its own scene
        objs = json.loads((out / f"replica-{seed}" / "map" / "objects.json").read_text())
        assert objs["scene"]["kind"] == "replica" and objs["scene"]["seed"] == seed and len(objs["objects"]) >= 2


@pytest.mark.parametrize("argv,needle", [
    (["inspect", "/nonexistent.ssrz"], "file not found"),
    (["compress", "/nonexistent_map", "--method", "pca-image", "--dims", "4", "--out", "/tmp/x.ssrz"], "objects.json: missing"),
    (["localize", "/nonexistent_ds", "--map", "/nonexistent.ssrz"], "not found"),
    (["eval", "/nonexistent_ds", "--out", "/tmp/ssrloc-test-never"], "not found"),
])
def test_cli_errors_are_one_line(argv, needle, capsys):
    assert main(argv + ["--json"]) == 1
    cap = capsys.readouterr()
    assert needle in cap.err and len(cap.err.strip().splitlines()) == 1
    assert cap.out.strip() == ""


def test_cli_bad_dims_and_corrupt_container(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["compress", str(tmp_path), "--method", "pca-image", "--dims", "a,b", "--out", str(tmp_path / "x")])
    assert e.value.code == 2 and "--dims" in capsys.readouterr().err
    (tmp_path / "bad.ssrz").write_bytes(b"SSRZ\x02\x00garbage")
    assert main(["inspect", str(tmp_path / "bad.ssrz")]) == 1
    assert "bad.ssrz" in capsys.readouterr().err


def test_every_option_of_every_command_has_help_and_one_default():
    import argparse

    from ssrloc.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == {"scene", "map", "compress", "inspect", "localize", "eval", "demo", "corpus", "train-codec",
                                "vpr", "regime", "settings", "recode"}
    for name, sp in sub.choices.items():
        fmt = sp.formatter_class(prog=name)
        for a in sp._actions:
            if a.help is argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
                continue
            assert a.help, f"{name} {a.option_strings or a.dest}: no help line"
            text = fmt._get_help_string(a)
            shown = (text % {"default": a.default}) if "%(default)" in text else text
            if a.required or a.default is None:  # nothing to show: never "(default: None)"
                assert "(default: None)" not in shown and "%(default)" not in text, f"{name} {a.option_strings}: {text!r}"
            elif a.option_strings and not isinstance(a, (argparse._StoreTrueAction, argparse._VersionAction)):
                assert "default" in text, f"{name} {a.option_strings}: default not shown"
            assert text.replace("%(default)s", "").count("default") <= 1, f"{name} {a.option_strings}: {text!r}"


def test_eval_workers_and_ray_give_the_serial_results_cell_by_cell(tmp_path, capsys, small_replica):
    """The same cells of two scenes run serially, on 2 worker processes and (where Ray is installed) as local Ray
    tasks — the first scene's cells in flight while the second is prepared — : results.csv byte-identical (a
    wall-time ratio is a benchmark figure, never asserted)."""
    from ssrloc.scenes import SceneConfig, make_scene, write_scene

    _, data = small_replica
    other = tmp_path / "replica_other"
    write_scene(make_scene("replica", 4, SceneConfig(objects=24, frames=10)), other)
    base = ["eval", str(data), str(other), "--methods", "full,pca-image", "--dims", "4", "--seeds", "2", "--particles", "200",
            "--mode", "tracking", "--quiet"]
    runs = {"serial": [], "workers": ["--workers", "2"]}
    try:
        import ray  # noqa: F401

        runs["ray"] = ["--ray", "auto"]
    except ImportError:
        pass
    csvs = {}
    try:
        for name, extra in runs.items():
            assert main(base + extra + ["--out", str(tmp_path / name)]) == 0
            csvs[name] = (tmp_path / name / "results.csv").read_bytes()
    finally:
        if "ray" in runs:
            import ray

            ray.shutdown()
    capsys.readouterr()
    assert all(v == csvs["serial"] for v in csvs.values()), [k for k, v in csvs.items() if v != csvs["serial"]]
    seeds = [r.split(",")[1] for r in csvs["serial"].decode().splitlines()[1:]]
    assert {"3", "4", "all"} <= set(seeds)  # both scenes and their aggregate


def test_regime_sweep_measures_the_knobs_it_turns(tmp_path, capsys):
    """`ssrloc regime` on one small room: a stronger sim sensor gives the full feature a higher R@1, a more
    detailed caption gives the caption a higher R@1, every cell names a winner and the focus method's bytes
    ratio (ssr2 here, fitted on the cell's views), and a focus outside the methods is refused."""
    import csv

    out = tmp_path / "regime"
    args = ["regime", "--kind", "replica", "--strength", "0.5,4", "--detail", "class,relations", "--bits", "8",
            "--scenes", "1", "--scene-seed", "5", "--objects", "16", "--frames", "24", "--methods",
            "ssr2,pca-image,pca-image+llmzip", "--dims", "4,16", "--out", str(out), "--quiet"]
    assert main(args + ["--focus", "ssr-fl"]) == 2 and "focus" in capsys.readouterr().err  # not among the methods
    assert main(args + ["--focus", "ssr2", "--json"]) == 0
    rows = list(csv.DictReader(open(out / "regime.csv")))
    assert len(rows) == 2 * 2 * 3 and (out / "regime.png").stat().st_size > 10_000
    assert {r["focus"] for r in rows} == {"ssr2"}
    import json as _json

    rec = _json.loads((out / "settings.json").read_text())  # what made it: the room profile's ssr2 tau
    assert rec["settings"]["replica"]["ssr2"]["tau"] == 0.5 and rec["command"][:2] == ["ssrloc", "regime"]
    cell = {(r["sensor_strength"], r["caption_detail"]): r for r in rows if r["method"] == "ssr2"}
    assert float(cell[("4.0", "class")]["teacher_r1"]) > float(cell[("0.5", "class")]["teacher_r1"])
    assert float(cell[("0.5", "relations")]["caption_r1"]) > float(cell[("0.5", "class")]["caption_r1"])
    assert {r["winner"] for r in rows} <= {"ssr2", "pca-image", "pca-image+llmzip", "none"}
    # curves.csv: every swept point; each cell's bytes_to_90pct is the fewest payload bytes among its points at 90 %
    pts = list(csv.DictReader(open(out / "curves.csv")))
    assert len(pts) == 2 * 2 * 3 * 2 and (out / "curves.png").stat().st_size > 10_000
    assert "| pca-image+llmzip | 16 |" in (out / "curves.md").read_text()
    for r in rows:
        mine = [p for p in pts if (p["sensor_strength"], p["caption_detail"], p["method"]) ==
                (r["sensor_strength"], r["caption_detail"], r["method"])]
        ok = [float(p["payload_bytes"]) for p in mine if float(p["r1"]) >= 0.9 * float(r["teacher_r1"]) - 1e-4]
        assert (min(ok) if ok else float("nan")) == pytest.approx(float(r["bytes_to_90pct"]), abs=0.02, nan_ok=True)
    cap = {p["method"]: float(p["payload_bytes"]) for p in pts if p["dims"] == "4" and p["caption_detail"] == "class"}
    assert cap["pca-image+llmzip"] > cap["pca-image"] + 2  # the caption's LLMZip bytes count in the payload
    from ssrloc.experiments.regime import replot_regime

    (out / "regime.png").unlink()
    assert [p.name for p in replot_regime(out)] == ["regime.png", "curves.png"] and (out / "regime.png").stat().st_size > 10_000


def test_cli_budget_compress_inspect_localize_eval(tmp_path, capsys, small_replica):
    """`compress --budget` as a user runs it: the budget holds, inspect shows the allocation, the container
    localizes as it is, and `eval --budget` adds a paired budget row."""
    import csv

    _, data = small_replica
    assert main(["map", str(data), "--out", str(tmp_path / "map"), "--quiet"]) == 0
    assert main(["compress", str(tmp_path / "map"), "--method", "pca-image", "--dims", "2,4,8", "--budget", "4",
                 "--out", str(tmp_path / "b.ssrz"), "--json"]) == 0
    c = _json(capsys)
    assert c["payload_bytes_per_object"] <= 4.0 and c["budget_bytes_per_object"] == 4.0
    assert sum(c["allocation"].values()) == c["objects"] and set(c["allocation"]) <= {"2", "4", "8"}
    assert main(["inspect", str(tmp_path / "b.ssrz"), "--json"]) == 0
    i = _json(capsys)
    assert i["allocation"] == c["allocation"] and i["payload_bytes_per_object"] == c["payload_bytes_per_object"]
    assert main(["localize", str(data), "--map", str(tmp_path / "b.ssrz"), "--particles", "200", "--mode", "tracking",
                 "--json"]) == 0
    loc = _json(capsys)
    assert loc["frames"] == 8 and np.isfinite(loc["ape_rmse_m"]) and loc["method"] == "pca-image"
    # a budgeted container has no single size to cut to: a usage error naming --dims
    assert main(["localize", str(data), "--map", str(tmp_path / "b.ssrz"), "--dims", "2", "--particles", "200"]) == 2
    err = capsys.readouterr().err
    assert "budget" in err and "--dims" in err
    assert main(["eval", str(data), "--methods", "full,pca-image", "--dims", "2,4,8", "--budget", "4", "--seeds", "1",
                 "--particles", "200", "--mode", "tracking", "--out", str(tmp_path / "rep"), "--json"]) == 0
    s = _json(capsys)
    rows = [r for r in csv.DictReader(open(tmp_path / "rep" / "results.csv")) if r["scene_seed"] == "all"]
    b = next(r for r in rows if r["dims"] == "b4")
    assert b["method"] == "pca-image" and b["codec"] == "budget" and float(b["bytes_per_object"]) <= 4.0
    # paired against the method's best uniform row that spends no more bytes (2 or 4 dims, never 8)
    against = {p["b"] for p in s["paired"] if p["a"] == "pca-image@b4"}
    assert against & {"pca-image@2", "pca-image@4"} and "pca-image@8" not in against
    assert json.loads((tmp_path / "rep" / "summary.json").read_text())["budget_proxy"] == "auto:logp"
    # the proxy is named as OBSERVE:VALUE; anything else is refused before any work, naming the option
    with pytest.raises(SystemExit) as e:
        main(["compress", str(tmp_path / "map"), "--method", "pca-image", "--dims", "2,4,8", "--budget", "4",
              "--budget-proxy", "views", "--out", str(tmp_path / "c.ssrz")])
    assert e.value.code == 2 and "--budget-proxy" in capsys.readouterr().err and not (tmp_path / "c.ssrz").exists()


def test_a_killed_eval_resumes_from_its_cache_with_the_uninterrupted_results(tmp_path, capsys, small_replica, monkeypatch):
    """Issue 53: an eval killed (-9) mid-sweep keeps every run that finished in OUT.cache, the same command then
    runs only the rest and writes the results.csv of an uninterrupted run; a torn cache file and a stray temporary
    are run again, not read; a full disk costs the cache, never the results. What preparing the scene made — its
    map, its perceived query, each codec's container — is kept too: the resumed run maps nothing (but the torn map
    artifact), and a method added afterwards fits only itself and runs only its rows."""
    import errno
    import os
    import signal
    import subprocess
    import sys
    import time

    _, data = small_replica
    base = ["eval", str(data), "--methods", "full,pca-image", "--dims", "4", "--seeds", "2", "--particles", "300",
            "--mode", "tracking,global", "--quiet"]
    # the uninterrupted reference: a run on a full disk (no run can be cached, none is lost, nothing half-written left)
    real_replace = os.replace

    def full(src, dst):
        if "ref.cache" in str(dst) and "scenes" not in Path(dst).parts:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full)
    assert main(base + ["--out", str(tmp_path / "ref")]) == 0
    monkeypatch.setattr(os, "replace", real_replace)
    ref = (tmp_path / "ref" / "results.csv").read_bytes()
    assert not [p for p in (tmp_path / "ref.cache").rglob("*") if p.is_file() and "scenes" not in p.parts]
    out, runs = tmp_path / "b", tmp_path / "b.cache" / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "ssrloc.cli", *base, "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    # no deadline short of a hang: a kill before the child's first run leaves nothing to resume, and on a loaded
    # machine its imports and mapping may take minutes
    while proc.poll() is None and len(list(runs.rglob("*.json"))) < 3 and time.monotonic() - t0 < 1800:
        time.sleep(0.05)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(runs.rglob("*.json"))
    assert done and not out.exists() or proc.returncode == 0, (len(done), proc.returncode)
    done[0].write_text(done[0].read_text()[:10])  # a torn file (a disk that lost the rename's data)
    (done[0].parent / f".{done[0].name}.stray").write_text("{")  # a temporary a kill left
    kept = tmp_path / "b.cache" / "artifacts"
    assert {p.parts[-3] for p in kept.rglob("*.pkl")} == {"map", "perception", "container"}  # written before the runs
    (m,) = (kept / "map").rglob("*.pkl")
    m.write_bytes(m.read_bytes()[:-100])  # a torn map artifact: made again, never unpickled
    (m.parent / f".{m.name}.k9").write_bytes(b"half")  # the temporary of a write a kill interrupted: never read
    assert main(base + ["--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    total = 16  # 4 rows (full, pca-image@4, the two controls) x 2 modes x 2 filter seeds
    assert s["cells"] == total and s["runs_reused"] == len(done) - 1, (s["runs_reused"], len(done))
    assert s["artifacts"] == {"container": {"made": 0, "reused": 2}, "map": {"made": 1, "reused": 0},
                              "perception": {"made": 0, "reused": 1}}
    assert (out / "results.csv").read_bytes() == ref
    # a method added to the finished eval: only its container is fitted and only its 4 rows' runs (x 2 x 2) run
    wider = [x if x != "full,pca-image" else "full,pca-image,pca-text" for x in base]
    assert main(wider + ["--out", str(tmp_path / "wider"), "--cache", str(tmp_path / "b.cache"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["artifacts"] == {"container": {"made": 1, "reused": 2}, "map": {"made": 0, "reused": 1},
                              "perception": {"made": 0, "reused": 1}}
    assert (s["cells"], s["runs_reused"]) == (total + 4, total)
    old_rows = [r for r in ref.decode().splitlines() if r.split(",")[1] != "all"]
    assert set(old_rows) <= set((tmp_path / "wider" / "results.csv").read_text().splitlines())
    assert json.loads(done[0].read_text())["ape"] > 0  # the torn run ran again and was rewritten whole
    rec = json.loads((out / "summary.json").read_text())["cache"]
    assert rec["runs_reused"] + rec["runs_executed"] == total
    assert json.loads((out / "settings.json").read_text())["cache"] == str(tmp_path / "b.cache")
    # --plan runs nothing and knows what is cached: all of it; a third filter seed: 8 more runs; a new size: unprepared
    assert main(base + ["--out", str(out), "--plan", "--json"]) == 0
    p = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (p["cached"], p["to_run"], p["unknown_scenes"]) == (total, 0, 0)
    assert main([x if x != "2" else "3" for x in base] + ["--out", str(out), "--plan", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["to_run"] == 8
    assert main([x if x != "4" else "4,8" for x in base] + ["--out", str(out), "--plan"]) == 0
    assert "not prepared yet (every run to run): pca-image@8" in capsys.readouterr().out
    # a disjoint draw of filters (--first-seed 1): the second filter seed of the 2-seed eval, every run read from the
    # cache; each scene row's APE and success are the mean of the two one-seed rows'
    one = [x if x != "2" else "1" for x in base]
    assert main(one + ["--first-seed", "1", "--out", str(out), "--plan", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["to_run"] == 0
    rows = {}
    for first in (0, 1):
        got = tmp_path / f"seed{first}"
        assert main(one + ["--first-seed", str(first), "--out", str(got), "--cache", str(tmp_path / "b.cache"), "--json"]) == 0
        assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["runs_reused"] == total // 2
        assert json.loads((got / "settings.json").read_text())["filter_seeds"] == [first]
        rows[first] = {(r["mode"], r["method"], r["dims"]): r for r in csv.DictReader(open(got / "results.csv"))}
    both = {(r["mode"], r["method"], r["dims"]): r for r in csv.DictReader(ref.decode().splitlines())}
    for k, r in both.items():
        for col in ("ape_rmse_m", "success_rate"):
            assert float(r[col]) == pytest.approx((float(rows[0][k][col]) + float(rows[1][k][col])) / 2, abs=2e-4), (k, col)
    assert any(rows[0][k]["ape_rmse_m"] != rows[1][k]["ape_rmse_m"] for k in both)  # two draws, not one twice
    assert main(base + ["--out", str(tmp_path / "x"), "--cache", str(tmp_path / "c"), "--no-cache"]) == 2
    assert "--no-cache" in capsys.readouterr().err and not (tmp_path / "x").exists()
