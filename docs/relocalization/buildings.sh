#!/bin/bash
# issue 55: 10 unseen buildings (6 near-identical rooms, 300 objects, 400-frame map walks), global starts: every
# compressed method at 8 and 32 dims, the controls and the oracle, frames to a fix and success, paired.
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/r58; mkdir -p $W; cd $W
t0=$(date +%s)
$S eval --kind building --scenes 10 --scene-seed 0 --frames 400 --methods full,pca-image,pca-image+llmzip,ssr,ssr2 \
  --dims 8,32 --seeds 1 --mode global --oracle --workers 2 --quiet --json --cache $W/cache --out buildings --overwrite > buildings.json
echo "buildings: $(( $(date +%s) - t0 )) s"
# the same buildings with the kidnap detector off (kidnap_hypotheses = 0): what its re-seeds do here
printf '[building.filter]\nkidnap_hypotheses = 0\n' > $W/off.toml
t0=$(date +%s)
$S eval --kind building --scenes 10 --scene-seed 0 --frames 400 --methods full,pca-image,pca-image+llmzip,ssr,ssr2 \
  --dims 8,32 --seeds 1 --mode global --oracle --workers 2 --quiet --json --cache $W/cache --profile $W/off.toml \
  --out buildings-off --overwrite > buildings-off.json
echo "buildings, detector off: $(( $(date +%s) - t0 )) s"
echo done
