#!/bin/bash
# 10 unseen buildings in the corridor layout (the default since this study): the query starts inside a room drawn per
# building. Scenes first (`ssrloc scene`, VARIANTS objects per room tell the copies apart), then one eval over them
# from a cold start (global) and after a kidnapping, with the controls and the oracle.
#   docs/relocalization/buildings-corridor.sh OUT VARIANTS METHODS DIMS WORKERS
# (the study: OUT 8 full,pca-image,pca-image+llmzip,ssr,ssr2 8,32 1  and  OUT 2 full,pca-image+llmzip,ssr2 8 1)
set -euo pipefail
out=${1:?OUT folder}; variants=${2:?VARIANTS}; methods=${3:?METHODS}; dims=${4:?DIMS}; workers=${5:-2}
mkdir -p "$out"
scenes=()
for s in 0 1 2 3 4 5 6 7 8 9; do
  d="$out/building-$s-v$variants"
  [ -f "$d/scene.json" ] || ssrloc scene --quiet --kind building --seed $s --variants "$variants" --frames 600 --out "$d"
  scenes+=("$d")
done
ssrloc eval "${scenes[@]}" --methods "$methods" --dims "$dims" --seeds 1 --mode global,kidnapped --oracle \
  --workers "$workers" --out "$out/v$variants" --cache "$out/cache-v$variants" --overwrite
