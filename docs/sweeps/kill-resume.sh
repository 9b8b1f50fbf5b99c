#!/bin/bash
# issue 53 must-shows: kill -9 at ~60 % of the runs, resume, compare with an uninterrupted run; then add ssr2 to the
# finished eval with its preparation kept (C) and, as the code before kept it, with only its runs, scenes and captions
# kept (C0: a copy of the cache without artifacts/); C and C0 must agree byte for byte.
set -u
S=${SSRLOC:-/work/main/.venv/bin/ssrloc}
W=${WORK:-/tmp/k53}
ARGS="--kind replica --scenes 3 --scene-seed 3 --methods full,pca-image --dims 8 --seeds 2 --mode tracking,global --quiet --json"
mkdir -p $W && cd $W && rm -rf A* B* C*
last() { python3 -c "import json,sys;d=json.loads(open(sys.argv[1]).read().splitlines()[-1]);print('runs', d['cells'], 'reused', d['runs_reused'], 'prepared:', d.get('artifacts'))" $1; }
t0=$(date +%s.%N); $S eval $ARGS --out A --no-cache > A.json; t1=$(date +%s.%N)
echo "uninterrupted, no cache: $(echo "$t1 - $t0" | bc) s"
$S eval $ARGS --out B > B1.json 2>B1.err & pid=$!
# total runs: 3 scenes x 4 rows (full, pca-image@8, odometry-only, geometry-only) x 2 modes x 2 seeds = 48
while sleep 0.5; do n=$(find B.cache/runs -name '*.json' 2>/dev/null | wc -l); if [ "$n" -ge 29 ]; then break; fi; done
kill -9 $pid; wait $pid 2>/dev/null
echo "killed at $(find B.cache/runs -name '*.json' | wc -l) of 48 runs; B exists: $(test -e B && echo yes || echo no); artifacts kept: $(find B.cache/artifacts -name '*.pkl' | wc -l)"
t0=$(date +%s.%N); $S eval $ARGS --out B > B2.json; t1=$(date +%s.%N)
echo "resumed: $(echo "$t1 - $t0" | bc) s; $(last B2.json)"
cmp A/results.csv B/results.csv && echo "results.csv identical to the uninterrupted run"
cmp A/paired.csv B/paired.csv && echo "paired.csv identical"
cp -r B.cache C0.cache && rm -rf C0.cache/artifacts
t0=$(date +%s.%N); $S eval ${ARGS/full,pca-image/full,pca-image,ssr2} --out C --cache B.cache > C.json; t1=$(date +%s.%N)
echo "adding ssr2, preparation kept: $(echo "$t1 - $t0" | bc) s; $(last C.json)"
t0=$(date +%s.%N); $S eval ${ARGS/full,pca-image/full,pca-image,ssr2} --out C0 --cache C0.cache > C0.json; t1=$(date +%s.%N)
echo "adding ssr2, only runs, scenes and captions kept (the code before): $(echo "$t1 - $t0" | bc) s; $(last C0.json)"
python3 - <<'PY'
import csv
c = [r for r in csv.DictReader(open('C/results.csv')) if r['method'] != 'ssr2']
a = list(csv.DictReader(open('A/results.csv')))
key = lambda r: (r['scene_seed'], r['mode'], r['method'], r['dims'])
am = {key(r): r for r in a}
same = sum(1 for r in c if r['scene_seed'] != 'all' and key(r) in am and am[key(r)] == r)
print('C scene rows of the old methods equal to A:', same, 'of', sum(1 for r in c if r['scene_seed'] != 'all'))
PY
cmp C/results.csv C0/results.csv && echo "C (preparation kept) and C0 (prepared again) results.csv identical"
cmp C/paired.csv C0/paired.csv && echo "paired.csv identical"
