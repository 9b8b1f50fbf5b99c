#!/bin/bash
# issue 55: kidnapped recovery against a cold start on 10 unseen default rooms, the estimate's lost-mode switch on
# (the rooms' profile) and off (switch_lost = 0, the code before); tracking APE and false alarms beside them.
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/r55; mkdir -p $W; cd $W
ARGS="--kind replica --scenes 10 --scene-seed 0 --methods full,pca-image+llmzip --dims 8 --seeds 2 --mode tracking,global,kidnapped --workers 2 --quiet --json --cache $W/cache"
t0=$(date +%s); $S eval $ARGS --out on --overwrite > on.json; echo "on: $(( $(date +%s) - t0 )) s"
printf '[replica.filter]\nswitch_lost = 0.0\n' > off.toml
t0=$(date +%s); $S eval $ARGS --profile off.toml --out off --overwrite > off.json; echo "off: $(( $(date +%s) - t0 )) s"
