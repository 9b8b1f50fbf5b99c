"""Place recognition on a KITTI-style street and an apartment with the three offline backbones
(efficientnet-lite0/1/2): one `ssrloc vpr` report per (scene, backbone), and an index with the
JPEG / JPEG 2000 vs SSR table of each.

    ssrloc scene --kind kitti --seed 0 --out data/kitti0
    ssrloc scene --kind apartment --seed 0 --out data/apartment0
    python benchmarks/vpr_study.py --scenes data/kitti0 data/apartment0 --out docs/vpr

Each report is what `ssrloc vpr SCENE --features BACKBONE --stride 4 --out DIR` writes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from tqdm import tqdm

from ssrloc.experiments.settings import DEFAULTS
from ssrloc.experiments.vpr import run_vpr

BACKBONES = ("efficientnet-lite0", "efficientnet-lite1", "efficientnet-lite2")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", required=True, help="dataset folders, each optionally :STRIDE")
    ap.add_argument("--out", required=True)
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--backbones", default=",".join(BACKBONES))
    ap.add_argument("--methods", default=",".join(DEFAULTS.vpr_methods + ("hyperprior",)),
                    help="methods of every report (default: vpr's and the learned image codec)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    index = ["# Place recognition with the map codecs (SSR paper, Fig. 3)", "",
             f"Command: `python benchmarks/vpr_study.py --scenes {' '.join(args.scenes)} --out docs/vpr` (each report: "
             "`ssrloc vpr SCENE --features BACKBONE --stride STRIDE --out DIR`).",
             "Database: the map traversal's images; queries: the query traversal's; payload = stored vector + LLMZip "
             "caption (caption methods) or the image file (jpeg, jp2, hyperprior: features re-extracted from the decoded "
             "pixels).", ""]
    scenes = [(Path(s.rsplit(":", 1)[0]), int(s.rsplit(":", 1)[1])) if ":" in s else (Path(s), args.stride)
              for s in args.scenes]
    runs = [(scene, stride, b) for scene, stride in scenes for b in args.backbones.split(",")]
    for scene, stride, backbone in tqdm(runs, desc="vpr"):
        t0 = time.perf_counter()
        name = f"{scene.name}-{backbone}"
        s = run_vpr(dataset=scene, out=out / name, features=backbone, stride=stride, overwrite=True,
                    methods=args.methods.split(","))
        md = (out / name / "results.md").read_text()
        kb = md[md.index("## KB per element"):] if "## KB per element" in md else ""
        index += [f"## {scene.name}, {backbone} ({s.database} database images, {s.queries} queries, stride {stride}, "
                  f"{time.perf_counter() - t0:.0f} s)", "",
                  f"[table]({name}/results.md) · ![mAP@10 vs KB]({name}/map_vs_kb.png) · [R@1 vs KB]({name}/r1_vs_kb.png)",
                  "", kb.replace("## KB per element", "KB per element").strip(), ""]
        (out / "README.md").write_text("\n".join(index) + "\n")
    print((out / "README.md").read_text())


if __name__ == "__main__":
    main()
