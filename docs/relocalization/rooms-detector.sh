#!/bin/bash
# issue 55: kidnap detection on 10 unseen default rooms, the detector on (the rooms' profile) and off
# (kidnap_hypotheses = 0: the code before); tracking APE and false re-seeds beside kidnapped and global.
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/r56; mkdir -p $W; cd $W
ARGS="--kind replica --scenes 10 --scene-seed 0 --methods full,pca-image+llmzip --dims 8 --seeds 2 --mode tracking,global,kidnapped --workers 2 --quiet --json --cache $W/cache"
t0=$(date +%s); $S eval $ARGS --out on --overwrite > on.json; echo "on: $(( $(date +%s) - t0 )) s"
printf '[replica.filter]\nkidnap_hypotheses = 0\n' > off.toml
t0=$(date +%s); $S eval $ARGS --profile off.toml --out off --overwrite > off.json; echo "off: $(( $(date +%s) - t0 )) s"
echo done
