"""Bad input at the CLI: every case of tools/fuzz_cli.py that needs no language model (≈290: malformed
datasets, forged containers, odd arguments, outputs that collide with inputs) ends in a one-line named
error or a correct result, never a traceback, a silent success, a hang or a changed input. Then the
faults: a disk that fills up (RLIMIT_FSIZE) and SIGKILL at random points leave the output absent or
complete and no temporary beside it."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import fuzz_cli  # noqa: E402


@pytest.fixture(scope="module")
def fuzz_fixtures(tmp_path_factory):
    work = tmp_path_factory.mktemp("fuzz")
    return work, fuzz_cli.build_fixtures(work / "fixtures", with_ssr=False)


def test_every_fuzz_case_is_a_named_error_or_a_correct_result(fuzz_fixtures):
    work, f = fuzz_fixtures
    cases = fuzz_cli.cases(f, work / "cases")
    (work / "cases").mkdir(exist_ok=True)
    assert len(cases) >= 280
    bad = [o for o in map(fuzz_cli.run_case, cases) if o.kind not in ("named", "ok")]
    assert not bad, "\n".join(f"{o.kind}: {o.name}: {o.message}" for o in bad)


def _cli(args: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_WAIT_POLICY="PASSIVE")
    return subprocess.Popen([sys.executable, "-m", "ssrloc.cli", *args, "--quiet"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _leftovers(parent: Path, name: str) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}.tmp"))


def _commands(f: dict[str, Path], out: Path) -> dict[str, list[str]]:
    return {"scene": ["scene", "--kind", "replica", "--objects", "20", "--frames", "16", "--out", str(out)],
            "map": ["map", str(f["ds"]), "--out", str(out)],
            "compress": ["compress", str(f["map"]), "--method", "pca-image", "--dims", "8", "--out", str(out)],
            "localize": ["localize", str(f["ds"]), "--map", str(f["pca"]), "--particles", "300", "--rrd", str(out)],
            "eval": ["eval", str(f["ds"]), "--methods", "pca-image", "--dims", "4", "--seeds", "1", "--particles", "100",
                     "--mode", "tracking", "--out", str(out)]}


@pytest.mark.parametrize("command", ["scene", "map", "compress", "localize", "eval"])
def test_a_full_disk_leaves_no_partial_output(fuzz_fixtures, command):
    """RLIMIT_FSIZE makes every write past the limit fail with EFBIG (SIGXFSZ is ignored by Python), as a
    full disk does: the command fails with one line and leaves neither the output nor a temporary."""
    work, f = fuzz_fixtures
    before = fuzz_cli._digest([f["ds"], f["map"], f["pca"]])
    for limit in (0, 8_000):  # per file: every output here has a file larger than 8 kB
        out = work / f"full-{command}-{limit}"
        p = _cli(_commands(f, out)[command], preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
        _, err = p.communicate(timeout=300)
        assert p.returncode == 1, (command, limit, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in err, err
        assert not out.exists() and not _leftovers(work, out.name), (command, limit, list(work.iterdir()))
    assert fuzz_cli._digest([f["ds"], f["map"], f["pca"]]) == before


def test_a_killed_append_leaves_the_old_container_intact(fuzz_fixtures):
    """`compress --append` replaces its container atomically: killed at any point, the container is the old one or
    the grown one, whole, never partial."""
    work, f = fuzz_fixtures
    target = work / "grow.ssrz"
    rng = np.random.default_rng(11)
    for k in range(3):
        target.write_bytes(f["shared"].read_bytes())
        old = target.read_bytes()
        p = _cli(["compress", "--append", str(f["map"]), "--to", str(target), "--codec", str(f["codec"]),
                  "--match-radius", "0"])
        time.sleep(float(rng.uniform(1.5, 4.0)))
        p.send_signal(signal.SIGKILL)
        p.communicate()
        now = target.read_bytes()
        if now != old:  # completed before the kill: it holds the old records and the appended ones
            _, err = _cli(["inspect", str(target), "--codec", str(f["codec"])]).communicate()
            assert "error" not in err, err
            assert now.count(b"SSRZ") >= 1 and len(now) > len(old)


@pytest.mark.parametrize("command", ["scene", "map"])
def test_killed_at_random_points_output_absent_or_complete(fuzz_fixtures, command):
    """SIGKILL cannot be cleaned up after: the output is absent (only a dot-temporary may stay, swept by the
    next run into that folder) or complete, never partial; the inputs are unchanged."""
    work, f = fuzz_fixtures
    rng = np.random.default_rng(7)
    before = fuzz_cli._digest([f["ds"]])
    for k in range(2):
        out = work / f"kill-{command}-{k}"
        p = _cli(_commands(f, out)[command])
        time.sleep(float(rng.uniform(2.5, 6.0)))  # after the imports, while it writes
        p.send_signal(signal.SIGKILL)
        p.communicate()
        if out.exists():  # completed before the kill: it must be whole
            _, err = _cli(["map" if command == "scene" else "compress", str(out), "--out", str(work / f"check-{command}-{k}"),
                           *(["--method", "pca-image", "--dims", "4"] if command == "map" else [])]).communicate()
            assert "error" not in err, err
    # the next run into the last one's folder sweeps what the kill left and succeeds
    p = _cli(_commands(f, out)[command] + ["--overwrite"])
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert not _leftovers(work, out.name)
    assert fuzz_cli._digest([f["ds"]]) == before


def test_two_evals_racing_for_one_report_leave_one_complete_report_and_one_named_error(fuzz_fixtures):
    """Two `eval` runs with the same --out (--dims 4 and --dims 8) both exited 0 and the folder ended holding only
    the later one's report. Now the second stops at once naming the first (the output's lock), the first completes,
    and the report is the first one's, whole."""
    work, f = fuzz_fixtures
    out = work / "race-rep"
    base = ["eval", str(f["ds"]), "--methods", "pca-image", "--seeds", "1", "--particles", "100", "--mode", "tracking",
            "--out", str(out)]
    first = _cli(base + ["--dims", "4"])
    deadline = time.time() + 120
    while not (work / ".race-rep.lock").exists() and first.poll() is None and time.time() < deadline:
        time.sleep(0.05)  # until the first holds the output
    second = _cli(base + ["--dims", "8"])
    _, err2 = second.communicate(timeout=300)
    _, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, err1
    assert second.returncode == 1 and "being written by another ssrloc process" in err2 and str(out) in err2, err2
    assert len(err2.strip().splitlines()) == 1
    import csv

    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {r["dims"] for r in rows if r["method"] == "pca-image"} == {"4"}  # the first run's, complete
    assert (out / "settings.json").is_file() and not (work / ".race-rep.lock").exists()
