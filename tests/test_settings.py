"""One resolution of a run's settings (kind profile <- --profile TOML <- flags), the same in every command, and the
provenance every report and container carries (DESIGN §10, Settings)."""

from __future__ import annotations

import json
import tomllib

import pytest

from ssrloc.cli.main import main
from ssrloc.experiments import codecs as codecs_mod
from ssrloc.experiments import compress as compress_mod
from ssrloc.experiments import regime as regime_mod
from ssrloc.experiments import vpr as vpr_mod
from ssrloc.experiments.profile import DEFAULT_PROFILES, Settings
from ssrloc.core.types import SceneKind


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _toml(tmp_path, text: str):
    p = tmp_path / "p.toml"
    p.write_text(text)
    return p


class _Stop(Exception):
    """Raised by the spy once it has seen what a command trains with: the command stops there (exit 1)."""


@pytest.fixture
def trained_with(monkeypatch):
    """What the next fit of any command trains with: the real `fit` is replaced in every module that calls it by a
    spy that records its training configs and stops the command (the fit itself is tested elsewhere)."""
    seen = []

    def spy(method, *a, ssr_cfg=None, ssr2_cfg=None, **kw):
        seen.append((method, ssr_cfg, ssr2_cfg))
        raise _Stop

    for mod in (compress_mod, codecs_mod, regime_mod, vpr_mod):
        monkeypatch.setattr(mod, "fit", spy)
    return seen


@pytest.fixture(scope="module")
def small_map(tmp_path_factory, small_replica):
    _, data = small_replica
    out = tmp_path_factory.mktemp("settings") / "map"
    assert main(["map", str(data), "--out", str(out), "--quiet"]) == 0
    return data, out


def _commands(data, mp, tmp, method: str) -> dict[str, list[str]]:
    """The commands that train a codec on a replica scene, training `method` (vpr: test_vpr_trains_with_the_flags)."""
    return {
        "compress": ["compress", str(mp), "--method", method, "--dims", "4", "--out", str(tmp / "c.ssrz")],
        "eval": ["eval", str(data), "--methods", method, "--dims", "4", "--seeds", "1", "--out", str(tmp / "rep")],
        "train-codec": ["train-codec", "--maps", str(mp), "--method", method, "--dims", "4", "--out", str(tmp / "c.ssrc")],
        "regime": ["regime", "--kind", "replica", "--scenes", "1", "--objects", "12", "--frames", "6", "--strength", "1",
                   "--detail", "class", "--bits", "8", "--methods", method, "--focus", method, "--dims", "4",
                   "--out", str(tmp / "reg")],
    }


def _trained(argv, trained_with, capsys):
    trained_with.clear()
    assert main(argv + ["--quiet"]) == 1  # stopped by the spy at its first fit
    capsys.readouterr()
    assert trained_with, f"{argv[0]} fitted nothing"
    return trained_with[0]


def test_every_command_trains_ssr2_with_the_kind_profile_the_toml_and_the_flag(tmp_path, small_map, trained_with,
                                                                                capsys):
    """ssr2's τ: the room profile's 0.5 in all five commands (train-codec, regime and vpr used SSR2Config's 0.1),
    a TOML `[replica.ssr2] tau` and `--tau` give the same config in all of them (compress and eval ignored --tau for
    ssr2)."""
    data, mp = small_map
    room_tau = DEFAULT_PROFILES[SceneKind.REPLICA].ssr2.tau
    assert room_tau != 0.3
    toml = _toml(tmp_path, "[replica.ssr2]\ntau = 0.3\n")
    for name, argv in _commands(data, mp, tmp_path, "ssr2").items():
        default = _trained(argv, trained_with, capsys)[2]
        by_toml = _trained(argv + ["--profile", str(toml)], trained_with, capsys)[2]
        by_flag = _trained(argv + ["--tau", "0.3"], trained_with, capsys)[2]
        assert default.tau == room_tau, name
        assert by_toml == by_flag and by_flag.tau == 0.3, name


def test_every_command_trains_ssr_with_the_toml_and_the_flag(tmp_path, small_map, trained_with, capsys):
    """SSR's text weight: a TOML `[replica.ssr] text_weight` reached eval but not compress; now the TOML and the flag
    give the same SSRConfig in every command."""
    data, mp = small_map
    toml = _toml(tmp_path, "[replica.ssr]\ntext_weight = 0.2\ntau_teacher = 0.3\ntau_student = 0.3\n")
    for name, argv in _commands(data, mp, tmp_path, "ssr").items():
        default = _trained(argv, trained_with, capsys)[1]
        by_toml = _trained(argv + ["--profile", str(toml)], trained_with, capsys)[1]
        by_flag = _trained(argv + ["--text-weight", "0.2", "--tau", "0.3"], trained_with, capsys)[1]
        assert default.text_weight != 0.2, name
        assert by_toml == by_flag and by_flag.text_weight == 0.2 and by_flag.tau_teacher == 0.3, name


def test_vpr_trains_with_the_flags_and_the_stage_defaults_on_a_kindless_benchmark(tmp_path, trained_with, capsys):
    """vpr fitted SSR and ssr2 at their dataclass defaults whatever the flags said of ssr2; on a place-recognition
    benchmark (no scene kind) it takes the stages' defaults and the flags."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
    from vpr_fixtures import make_pitts
    from ssrloc.compression.ssr2 import SSR2Config

    root = make_pitts(tmp_path / "pitts")
    argv = ["vpr", str(root), "--captions", "none", "--methods", "ssr", "--dims", "2", "--text-codec", "zlib",
            "--out", str(tmp_path / "r")]
    assert _trained(argv, trained_with, capsys)[2] == SSR2Config()
    assert _trained(argv + ["--tau", "0.3"], trained_with, capsys)[1].tau_teacher == 0.3
    argv2 = [a if a != "ssr" else "ssr2" for a in argv]
    assert _trained(argv2 + ["--tau", "0.3"], trained_with, capsys)[2] == SSR2Config(tau=0.3)


@pytest.mark.parametrize("argv, flag, method", [
    (["compress", "MAP", "--method", "pca-image", "--tau", "0.3", "--out", "OUT/c.ssrz"], "--tau", "pca-image"),
    (["compress", "MAP", "--method", "ssr2", "--kl", "reverse", "--out", "OUT/c.ssrz"], "--kl", "ssr2"),
    (["eval", "DATA", "--methods", "full,pca-image", "--text-weight", "0.3", "--out", "OUT/r"], "--text-weight",
     "full, pca-image"),
    (["train-codec", "--maps", "MAP", "--method", "pca-image", "--epochs", "3", "--out", "OUT/c.ssrc"], "--epochs",
     "pca-image"),
])
def test_a_flag_no_method_of_the_run_takes_is_a_usage_error(argv, flag, method, tmp_path, small_map, capsys):
    data, mp = small_map
    argv = [a.replace("MAP", str(mp)).replace("DATA", str(data)).replace("OUT", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and method in err and "no such setting" in err
    assert not any(tmp_path.iterdir())  # refused before any output


def test_toml_particles_is_the_flag(tmp_path, small_map, capsys):
    """`[replica.filter] particles` was overwritten by the CLI's --particles default: the TOML run gave the default
    run's figures. Now the TOML and the flag make the same run, and a bad TOML value is refused naming the file."""
    data, mp = small_map
    assert main(["compress", str(mp), "--method", "full", "--dims", "512", "--out", str(tmp_path / "f.ssrz"),
                 "--quiet"]) == 0
    base = ["localize", str(data), "--map", str(tmp_path / "f.ssrz"), "--mode", "global", "--json", "--quiet"]
    runs = {}
    for name, extra in {"default": [], "flag": ["--particles", "40"],
                        "toml": ["--profile", str(_toml(tmp_path, "[replica.filter]\nparticles = 40\n"))]}.items():
        assert main(base + extra) == 0
        runs[name] = _json(capsys)
    assert runs["toml"]["ape_rmse_m"] == runs["flag"]["ape_rmse_m"]
    assert runs["toml"]["p95_error_m"] == runs["flag"]["p95_error_m"]
    assert runs["toml"]["ape_rmse_m"] != runs["default"]["ape_rmse_m"]  # 40 particles are not 2000
    assert main(base + ["--profile", str(_toml(tmp_path, "[replica.filter]\nparticles = 0\n"))]) == 2
    err = capsys.readouterr().err
    assert "p.toml" in err and "particles" in err


def test_the_budget_temperature_is_the_kind_filters(tmp_path, small_map, monkeypatch, capsys):
    """The budget allocator's association temperature came from a bare MCLConfig(); now from the kind's filter, so
    a TOML `[replica.filter] tau_spread` reaches it."""
    _, mp = small_map
    seen = []
    real = compress_mod.build_budget_container

    def spy(*a, tau, **kw):
        seen.append(tau)
        return real(*a, tau=tau, **kw)

    monkeypatch.setattr(compress_mod, "build_budget_container", spy)
    argv = ["compress", str(mp), "--method", "pca-image", "--dims", "2,4", "--budget", "3", "--quiet"]
    assert main(argv + ["--out", str(tmp_path / "a.ssrz")]) == 0
    toml = _toml(tmp_path, "[replica.filter]\ntau_spread = 0.3\n")
    assert main(argv + ["--out", str(tmp_path / "b.ssrz"), "--profile", str(toml)]) == 0
    assert len(seen) == 2 and seen[1] == pytest.approx(seen[0] * 0.3 / DEFAULT_PROFILES[SceneKind.REPLICA].filter.tau_spread)


def test_settings_command_prints_toml_that_resolves_to_itself(tmp_path, capsys):
    toml = _toml(tmp_path, "[kitti.filter]\nparticles = 300\n[kitti.ssr]\ntext_weight = 0.25\n")
    assert main(["settings", "--kind", "kitti", "--profile", str(toml)]) == 0
    text = capsys.readouterr().out
    again = tmp_path / "again.toml"
    again.write_text(text)
    parsed = tomllib.loads(text)["kitti"]
    assert parsed["filter"]["particles"] == 300 and parsed["ssr"]["text_weight"] == 0.25
    assert Settings(again).resolve("kitti") == Settings(toml).resolve("kitti")  # printed = resolved, field for field
    assert main(["settings", "--kind", "kitti", "--json"]) == 0
    assert _json(capsys)["resolved"]["filter"]["particles"] == DEFAULT_PROFILES[SceneKind.KITTI].filter.particles


def test_eval_writes_the_same_settings_json_twice_and_inspect_shows_a_containers(tmp_path, small_map, capsys):
    data, mp = small_map
    argv = ["eval", str(data), "--methods", "full,pca-image", "--dims", "4", "--seeds", "1", "--particles", "60",
            "--mode", "tracking", "--out", str(tmp_path / "rep"), "--overwrite", "--quiet"]
    assert main(argv) == 0
    first = (tmp_path / "rep" / "settings.json").read_bytes()
    assert main(argv) == 0
    assert (tmp_path / "rep" / "settings.json").read_bytes() == first
    rec = json.loads(first)
    assert rec["command"] == ["ssrloc", *argv] and rec["commit"] and rec["ssrloc"]
    assert rec["command_line_settings"] == {"filter": {"particles": 60}}
    assert rec["settings"]["replica"]["filter"]["particles"] == 60 and len(rec["datasets"]) == 1
    md = (tmp_path / "rep" / "results.md").read_text()
    assert "Command: `ssrloc eval" in md and "settings.json" in md
    toml = _toml(tmp_path, "[replica.ssr]\ntext_weight = 0.2\n")
    assert main(["compress", str(mp), "--method", "ssr", "--dims", "4", "--epochs", "2", "--profile", str(toml),
                 "--out", str(tmp_path / "s.ssrz"), "--quiet"]) == 0
    assert main(["inspect", str(tmp_path / "s.ssrz"), "--no-captions"]) == 0
    out = capsys.readouterr().out
    assert "ssr.text_weight = 0.2" in out and "ssr.epochs = 2" in out and "replica kind profile" in out
