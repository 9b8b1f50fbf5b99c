#!/bin/bash
# issue 55: how much headroom each kind has in frames to a fix: the oracle beside the full map, pca-image@8 and
# pca-image+llmzip@8 on 10 unseen rooms and 5 unseen streets, global and kidnapped (buildings: buildings.sh).
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/r59; mkdir -p $W; cd $W
COMMON="--methods full,pca-image,pca-image+llmzip --dims 8 --seeds 1 --mode global,kidnapped --oracle --workers 2 --quiet --json --cache $W/cache"
t0=$(date +%s); $S eval --kind replica --scenes 10 --scene-seed 0 $COMMON --out rooms --overwrite > rooms.json; echo "rooms: $(( $(date +%s) - t0 )) s"
t0=$(date +%s); $S eval --kind kitti --scenes 5 --scene-seed 0 --length-m 200 $COMMON --out streets --overwrite > streets.json; echo "streets: $(( $(date +%s) - t0 )) s"
echo done
