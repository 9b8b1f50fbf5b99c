#!/bin/bash
# issue 50: the 10-room and 10-street paired tables, each once with the kind's sim sensor and once with
# efficientnet-lite0 (the same generated scenes; SSRLOC_CACHE shared, so scenes render once and a second eval reads
# the CNN features). Usage: tables10.sh sim|lite0|rooms-sim|apartment-fit|rooms-candidate|apartment-margin|apartment-frame|rooms-apartment|streets-frame|rooms-units [rooms|streets|apartments5]
# (apartments5: 5 unseen apartments, global only, 8 and 32 dims, one worker: what fits a stop beside the others;
# FIRST=K: filter seed K instead of 0, into <kind>-<sensor>-seedK: a second draw of filters on the same maps;
# SEEDS=N: N filter seeds from FIRST, into <kind>-<sensor>-seedsK-L; the run cache gives the runs made before)
set -u
S=/work/main/.venv/bin/ssrloc
W=${W:-/tmp/t50}; mkdir -p $W; cd $W
export SSRLOC_CACHE=${SSRLOC_CACHE:-/tmp/b50/ev/cache}
FEAT=$1; KINDS=${2:-rooms streets}
RUN="--methods full,pca-image,pca-image+llmzip,ssr,ssr2 --dims 8,32 --seeds ${SEEDS:-1} --oracle --quiet --json"
for k in $KINDS; do
  case $k in
    rooms) KA="--kind replica --scenes 10 --scene-seed 0" ;;
    streets) KA="--kind kitti --scenes 10 --scene-seed 0 --length-m 200" ;;
    apartments5) KA="--kind apartment --scenes 5 --scene-seed 0" ;;
  esac
  case $FEAT in
    sim) FA="--features sim" ;;
    lite0) FA="--features efficientnet-lite0" ;;
    rooms-sim) FA="--features sim --profile /work/main/docs/real-sensor/rooms-sensor.toml" ;;
    apartment-fit) FA="--features sim --profile /work/main/docs/sensor_calibration/apartment-sensor-fit-candidate.toml" ;;
    apartment-frame) FA="--features sim --profile /work/main/docs/sensor_calibration/apartment-sensor-frame-candidate.toml" ;;
    apartment-margin) FA="--features sim --profile /work/main/docs/sensor_calibration/apartment-sensor-margin-candidate.toml" ;;
    rooms-apartment) FA="--features sim --profile /work/main/docs/sensor_calibration/apartment-sensor-frame-on-rooms.toml" ;;
    streets-frame) FA="--features sim --profile /work/main/docs/sensor_calibration/street-sensor-frame-candidate.toml" ;;
    rooms-candidate) FA="--features sim --profile /work/main/docs/sensor_calibration/rooms-sensor-v2-candidate.toml" ;;
    rooms-units) FA="--features sim --profile /work/main/docs/sensor_calibration/rooms-sensor-units-candidate.toml" ;;
  esac
  C="$RUN --mode global,tracking --workers ${WORKERS:-2}"
  [ $k = apartments5 ] && C="$RUN --mode global --workers ${WORKERS:-1}"
  N=${SEEDS:-1}; F=${FIRST:-0}
  if [ "$N" -gt 1 ]; then O=$k-$FEAT-seeds$F-$((F + N - 1)); elif [ "$F" -gt 0 ]; then O=$k-$FEAT-seed$F; else O=$k-$FEAT; fi
  t0=$(date +%s)
  $S eval $KA $C $FA --first-seed ${FIRST:-0} --out $O --overwrite > $O.json
  echo "$O: rc $? $(( $(date +%s) - t0 )) s (commit $(git -C "$(dirname "$0")" rev-parse --short HEAD))"
done
