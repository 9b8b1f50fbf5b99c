#!/bin/bash
# issue 55: kidnapped recovery against a cold start on 5 unseen 200 m streets (the street filter: no estimate hysteresis)
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/s55; mkdir -p $W; cd $W
t0=$(date +%s); $S eval --kind kitti --scenes 5 --scene-seed 0 --length-m 200 --methods full,pca-image+llmzip --dims 8 --seeds 2 --mode global,kidnapped --workers 2 --quiet --json --cache $W/cache --out out --overwrite > out.json; echo "streets: $(( $(date +%s) - t0 )) s"
