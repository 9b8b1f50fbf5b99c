"""What made a result: the resolved settings, the command line, the package version and commit, the datasets'
fingerprints. Written as `settings.json` into every report folder (and, in short, into every container's
header), so a number can be traced to the run that produced it.

Deterministic by design: the same command on the same data gives the same bytes (no clock, no host name), so
two runs can be compared with `cmp`.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from functools import lru_cache
from pathlib import Path

from ssrloc import __version__
from ssrloc.core.types import SceneKind

from .profile import KindProfile, Settings, profile_changes, profile_dict

PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the checkout (or site-packages) that holds ssrloc/
_TEXT_SUFFIXES = {".txt", ".json", ".yaml", ".yml", ".csv", ".toml"}
_TEXT_LIMIT = 4 << 20  # text files up to 4 MiB are hashed by content; the rest (images) by name and size


@lru_cache(maxsize=1)
def code_commit() -> str:
    """The git commit of the checkout ssrloc runs from ('+dirty' when its tracked files differ from it), or
    'not a checkout' (an installed wheel, or git not at hand)."""
    if not (PACKAGE_ROOT / ".git").exists():
        return "not a checkout"
    try:
        head = subprocess.run(["git", "-C", str(PACKAGE_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(PACKAGE_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "not a checkout"
    return head + ("+dirty" if dirty else "")


def dataset_fingerprint(root: Path) -> str:
    """sha256 (first 16 hex) over a dataset folder: every file's relative path and size, and the content of its
    text files (poses, odometry, intrinsics, scene.json, times) up to 4 MiB each. Images count by name and size:
    cheap on a real sequence, and a re-rendered or re-downloaded folder with other poses or other frames reads
    differently."""
    root = Path(root)
    h = hashlib.sha256()
    files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
    for p in files:
        rel = p.relative_to(root).as_posix() if root.is_dir() else p.name
        size = p.stat().st_size
        h.update(f"{rel}\0{size}\0".encode())
        if p.suffix.lower() in _TEXT_SUFFIXES and size <= _TEXT_LIMIT:
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def run_record(settings: Settings, kinds: list[SceneKind | str | None], datasets: dict[str, str] | None = None) -> dict:
    """The provenance of one run: command line, version, commit, the resolved settings of each scene kind it ran
    on, and `datasets` (label -> fingerprint)."""
    kinds = list(dict.fromkeys(None if k is None else SceneKind(k).value for k in kinds)) or [None]
    return {"command": list(settings.command), "ssrloc": __version__, "commit": code_commit(),
            "profile_file": None if settings.profile_file is None else str(settings.profile_file),
            "command_line_settings": {s: dict(v) for s, v in settings.overrides.items()},
            "settings": {str(k): settings.record(k)["resolved"] for k in kinds},
            "datasets": dict(datasets or {})}


def container_record(prof: KindProfile) -> dict:
    """What a container's header says of how it was made: small, since a robot receives these bytes — the version,
    the commit, the kind, the resolved settings that differ from the kind's built-in profile, and a digest of every
    resolved field (two containers made with the same settings carry the same digest)."""
    full = json.dumps(profile_dict(prof), sort_keys=True, default=str)
    commit = code_commit()
    short = commit if commit == "not a checkout" else commit[:12] + ("+dirty" if commit.endswith("+dirty") else "")
    return {"ssrloc": __version__, "commit": short, "kind": None if prof.kind is None else prof.kind.value,
            "changed": profile_changes(prof), "settings_sha": hashlib.sha256(full.encode()).hexdigest()[:16]}


def write_settings_json(folder: Path, record: dict) -> Path:
    path = Path(folder) / "settings.json"
    path.write_text(json.dumps(record, indent=1, sort_keys=True, default=str) + "\n")
    return path


def settings_header(record: dict) -> list[str]:
    """The lines a results.md opens with: command, version and commit, and where the full settings are."""
    cmd = " ".join(record["command"]) or "(called as a library function)"
    changed = record["command_line_settings"]
    return [f"Command: `{cmd}`  ", f"ssrloc {record['ssrloc']}, commit {record['commit']}  ",
            "Settings: " + ", ".join(f"{k}" for k in record["settings"]) + " profile"
            + (f" + {record['profile_file']}" if record["profile_file"] else "")
            + (f" + command line {json.dumps(changed, sort_keys=True)}" if changed else "")
            + " (every resolved field: `settings.json`)  ",
            "Datasets: " + (", ".join(f"{k} ({v})" for k, v in record["datasets"].items()) or "-"), ""]
