"""The layering holds: every import arrow points down and no project module is imported inside a function
(tools/import_graph.py), and the library is clean under ruff's unused-import / undefined-name rules."""

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _tool():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "tools" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_arrow_points_down_and_no_function_local_project_imports():
    graph, problems = _tool().check(ROOT)
    assert problems == []
    assert graph["ssrloc.cli"] >= {"ssrloc.experiments"}
    for stage in ("ssrloc.scenes", "ssrloc.mapping", "ssrloc.compression", "ssrloc.mcl"):
        assert graph.get(stage, set()) <= {"ssrloc.core"}, (stage, graph.get(stage))
    assert "ssrloc.core" not in graph  # the core imports nothing else of ssrloc


def test_the_checker_catches_an_upward_and_a_local_import(tmp_path):
    """The checker is not vacuous: an upward arrow and a function-local import in a copy of the tree fail."""
    for folder in ("ssrloc", "scenes", "mapping", "compression", "mcl"):
        shutil.copytree(ROOT / folder, tmp_path / folder, ignore=shutil.ignore_patterns("__pycache__"))
    bad = tmp_path / "mcl" / "filter.py"
    bad.write_text(bad.read_text() + "\nfrom ssrloc.mapping import perceive\n\n\ndef f():\n    from ssrloc.core import io\n")
    _, problems = _tool().check(tmp_path)
    assert any("arrows must point down" in p and "ssrloc.mapping" in p for p in problems)
    assert any("inside a function" in p for p in problems)


@pytest.mark.skipif(shutil.which("ruff") is None and not (Path(sys.executable).parent / "ruff").exists(),
                    reason="ruff is installed by the dev extra")
def test_ruff_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    r = subprocess.run([ruff, "check", str(ROOT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
