"""Write a generated dataset as a downloaded one looks: only the files the real Replica and KITTI releases have
(no scene.json, no instance masks, no odometry.txt, no gravity.txt), so the readers, `map`, `localize` and
`eval` can be run on exactly what a user brings (docs/real-data.md; tests/test_docs.py runs that page's commands
on these folders).

    python tools/real_layouts.py replica GENERATED OUT   # OUT/room0/{results/frame*.jpg,depth*.png, traj.txt, cam_params.json}
    python tools/real_layouts.py kitti GENERATED OUT     # OUT/{sequences/00,01/{image_2,depth_2,calib.txt,times.txt}, poses/}

A Replica release has one traversal per scene (its map is localized on its own frames: `localize` says so); a
KITTI root has a sequence per traversal (00 maps, 01 is the query). KITTI ships no depth: `depth_2/` (16-bit PNG,
metres x 256) is what the user provides (docs/real-data.md says how).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path


def replica_release(generated: Path, out: Path, traversal: str = "map") -> Path:
    """`generated`'s `traversal` as a Replica scene folder `out/room0` (NICE-SLAM / ConceptGraphs layout)."""
    src, dst = Path(generated) / traversal, Path(out) / "room0"
    (dst / "results").mkdir(parents=True)
    for p in sorted((src / "results").iterdir()):
        if p.name.startswith(("frame", "depth")):
            shutil.copy2(p, dst / "results" / p.name)
    for name in ("traj.txt", "cam_params.json"):
        shutil.copy2(src / name, dst / name)
    return dst


def kitti_release(generated: Path, out: Path) -> Path:
    """`generated`'s sequences as a KITTI odometry root `out` (image_2, calib.txt, times.txt, poses/XX.txt) plus
    the depth_2/ a user adds."""
    src, out = Path(generated), Path(out)
    for seq in sorted((src / "sequences").iterdir()):
        dst = out / "sequences" / seq.name
        for sub in ("image_2", "depth_2"):
            shutil.copytree(seq / sub, dst / sub)
        for name in ("calib.txt", "times.txt"):
            shutil.copy2(seq / name, dst / name)
        (out / "poses").mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / "poses" / f"{seq.name}.txt", out / "poses" / f"{seq.name}.txt")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("layout", choices=["replica", "kitti"])
    p.add_argument("generated", type=Path, help="a dataset written by `ssrloc scene` of that kind")
    p.add_argument("out", type=Path, help="folder to write (must not exist)")
    a = p.parse_args(argv)
    if a.out.exists():
        print(f"{a.out}: exists; choose a new folder", file=sys.stderr)
        return 2
    root = replica_release(a.generated, a.out) if a.layout == "replica" else kitti_release(a.generated, a.out)
    print(root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
