#!/bin/bash
# issue 53: adding ssr2 to a finished 3-room eval, with the preparation kept (E.cache) and as the code before kept it
# (F.cache: a copy without artifacts/: its runs, scenes, captions only). Clean tree.
set -u
S=/work/main/.venv/bin/ssrloc
W=/tmp/ext53; mkdir -p $W && cd $W && rm -rf E* F* G* H*
ARGS="--kind replica --scenes 3 --scene-seed 3 --dims 8 --seeds 2 --mode tracking,global --quiet --json"
last() { python3 -c "import json,sys;d=json.loads(open(sys.argv[1]).read().splitlines()[-1]);print('runs', d['cells'], 'reused', d['runs_reused'], 'prepared:', d.get('artifacts'))" $1; }
t0=$(date +%s.%N); $S eval $ARGS --methods full,pca-image --out E --cache E.cache > E.json; t1=$(date +%s.%N)
echo "full,pca-image, first: $(echo "$t1 - $t0" | bc) s; $(last E.json)"
cp -r E.cache F.cache && rm -rf F.cache/artifacts
t0=$(date +%s.%N); $S eval $ARGS --methods full,pca-image,ssr2 --out G --cache E.cache > G.json; t1=$(date +%s.%N)
echo "+ ssr2, preparation kept: $(echo "$t1 - $t0" | bc) s; $(last G.json)"
t0=$(date +%s.%N); $S eval $ARGS --methods full,pca-image,ssr2 --out H --cache F.cache > H.json; t1=$(date +%s.%N)
echo "+ ssr2, only runs, scenes and captions kept (as the code before): $(echo "$t1 - $t0" | bc) s; $(last H.json)"
cmp G/results.csv H/results.csv && echo "results.csv identical"
cmp G/paired.csv H/paired.csv && echo "paired.csv identical"
