"""The pages a new user reads stay true: every link resolves, the README is an entry (<= 250 lines), every study
folder says what made it, the commands of docs/real-data.md run on folders in the real layouts, and the example
method of docs/extending.md passes the method tests."""

from __future__ import annotations

import re
import shlex
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from ssrloc.cli.main import main
from ssrloc.compression import METHODS

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "docs" / "examples"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from helpers import check_method_contract  # noqa: E402
from random_projection import RandomProjection  # noqa: E402
from real_layouts import kitti_release, replica_release  # noqa: E402

PAGES = [ROOT / "README.md", ROOT / "docs" / "README.md", ROOT / "docs" / "real-data.md", ROOT / "docs" / "extending.md"]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code blocks hold commands, not links
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+://|mailto:|#", t)]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_resolves(page):
    links = _links(page)
    assert links or page.name != "README.md", f"{page}: no links found (the pattern is broken)"
    missing = [t for t in links if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(ROOT)}: links to nothing: {missing}"


def test_the_readme_is_an_entry():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 250, len(lines)
    text = "\n".join(lines)
    for needed in ("make demo", "make test", "## Findings", "docs/README.md"):
        assert needed in text, needed
    assert not re.search(r"\bstop \d+\b|\bthis wave\b", text), "the README speaks of the project's history"


def test_every_study_folder_says_what_made_it():
    """A folder of results under docs/ (a results.md, results.csv or *.png) lies in a study folder whose README.md
    gives its command and commit; the index lists every study."""
    index = (ROOT / "docs" / "README.md").read_text()
    bare = []
    for res in sorted((ROOT / "docs").rglob("results.*")):
        folder = res.parent
        study = next((p for p in [folder, *folder.parents] if (p / "README.md").is_file() and p != ROOT / "docs"), None)
        if study is None:
            bare.append(str(folder.relative_to(ROOT)))
            continue
        text = (study / "README.md").read_text()
        assert "Command" in text and "Commit" in text, study
        assert study.relative_to(ROOT / "docs").as_posix() in index, f"{study} is not in docs/README.md"
    assert not bare, f"results without a study README: {bare[:5]}"


def _commands(page: Path) -> list[list[str]]:
    """The `ssrloc ...` lines of the page's ```bash blocks, as argument lists."""
    blocks = re.findall(r"```bash\n(.*?)```", page.read_text(), flags=re.S)
    lines = [ln.strip() for b in blocks for ln in b.replace("\\\n", " ").splitlines()]
    return [shlex.split(ln.split(" #")[0])[1:] for ln in lines if ln.startswith("ssrloc ")]


def test_the_real_data_page_runs_on_folders_in_the_real_layouts(tmp_path, monkeypatch, capsys):
    from ssrloc.experiments.make_scene import make_dataset
    from ssrloc.scenes.generate import TUM_FR2_DESK

    gen = tmp_path / "generated"
    make_dataset(kind="replica", seed=5, out=gen / "room", objects=16, frames=8)
    make_dataset(kind="kitti", seed=5, out=gen / "street", length_m=25.0)
    data = tmp_path / "run" / "data"
    replica_release(gen / "room", data)  # data/room0
    kitti_release(gen / "street", data / "kitti")
    shutil.copy(TUM_FR2_DESK, data / "fr2_desk.txt")
    extra = [*data.rglob("scene.json"), *data.rglob("odometry.txt"), *data.rglob("instance*")]
    assert not extra, f"not in a release: {extra[:3]}"
    monkeypatch.chdir(tmp_path / "run")
    commands = _commands(ROOT / "docs" / "real-data.md")
    assert len(commands) >= 10 and {c[0] for c in commands} >= {"map", "compress", "localize", "eval", "scene"}
    for argv in commands:
        rc = main(argv + ["--quiet"])
        out = capsys.readouterr()
        assert rc == 0, f"ssrloc {' '.join(argv)}: exit {rc}: {out.err.strip()}"
        if argv[0] == "localize" and argv[1] == "data/room0":  # one traversal, no odometry: both said
            assert "one traversal" in out.out and "odometry was synthesized" in out.out
    assert (tmp_path / "run" / "runs" / "room0.est.tum").is_file()
    assert (tmp_path / "run" / "reports" / "room0" / "settings.json").is_file()
    # a caption method on a map without captions is refused, naming the method
    assert main(["compress", "maps/room0", "--method", "pca-image+llmzip", "--dims", "8", "--out", "x.ssrz"]) == 2
    assert "captions" in capsys.readouterr().err


def test_the_example_method_passes_the_method_tests(tmp_path, monkeypatch, capsys, embedder, small_replica):
    monkeypatch.setitem(METHODS, "rand-proj", RandomProjection())  # registered for this test only
    rng = np.random.default_rng(3)
    feats = rng.standard_normal((40, 16)).astype(np.float32)
    check_method_contract("rand-proj", feats / np.linalg.norm(feats, axis=1, keepdims=True), embedder)
    from ssrloc.compression import register_method
    with pytest.raises(Exception, match="registered already"):
        register_method(type("Other", (RandomProjection,), {})())  # a name that is taken is refused
    _, data = small_replica
    assert main(["map", str(data), "--out", str(tmp_path / "map"), "--quiet"]) == 0
    assert main(["compress", str(tmp_path / "map"), "--method", "rand-proj", "--dims", "4,8",
                 "--out", str(tmp_path / "r.ssrz"), "--quiet"]) == 0
    assert main(["inspect", str(tmp_path / "r.ssrz")]) == 0
    assert "method rand-proj" in capsys.readouterr().out
    assert main(["eval", str(data), "--methods", "full,rand-proj", "--dims", "8", "--seeds", "1", "--particles", "100",
                 "--mode", "tracking", "--out", str(tmp_path / "rep"), "--quiet"]) == 0
    md = (tmp_path / "rep" / "results.md").read_text()
    assert "| rand-proj | 8 |" in md and "odometry-only" in md
