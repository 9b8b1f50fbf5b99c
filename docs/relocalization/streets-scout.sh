#!/bin/bash
# issue 55: kidnap detection on 5 unseen 200 m streets, the scout on (the street profile) and off (kidnap_scout = 0:
# the code before); tracking APE and false re-seeds beside kidnapped and global.
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/r57; mkdir -p $W; cd $W
ARGS="--kind kitti --scenes 5 --scene-seed 0 --length-m 200 --methods full,pca-image+llmzip --dims 8 --seeds 2 --workers 2 --quiet --json --cache $W/cache"
t0=$(date +%s); $S eval $ARGS --mode tracking,global,kidnapped --out on --overwrite > on.json; echo "on: $(( $(date +%s) - t0 )) s"
printf '[kitti.filter]\nkidnap_scout = 0\n' > off.toml
t0=$(date +%s); $S eval $ARGS --mode kidnapped --profile off.toml --out off --overwrite > off.json; echo "off: $(( $(date +%s) - t0 )) s"
echo done
