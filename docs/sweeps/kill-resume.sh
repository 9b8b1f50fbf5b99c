#!/bin/bash
# issue 53 must-show: kill -9 at ~60 % of the runs, resume, compare with an uninterrupted run; then add ssr2
S=/work/main/.venv/bin/ssrloc
ARGS="--kind replica --scenes 3 --scene-seed 3 --methods full,pca-image --dims 8 --seeds 2 --mode tracking,global --quiet --json"
cd /tmp/k53 && rm -rf A* B*
t0=$(date +%s.%N); $S eval $ARGS --out A --no-cache > A.json; t1=$(date +%s.%N)
echo "uninterrupted, no cache: $(echo "$t1 - $t0" | bc) s"
$S eval $ARGS --out B > B1.json 2>B1.err & pid=$!
# total runs: 3 scenes x 4 rows (full, pca-image@8, odometry-only, geometry-only) x 2 modes x 2 seeds = 48
while sleep 0.5; do n=$(find B.cache/runs -name '*.json' 2>/dev/null | wc -l); if [ "$n" -ge 29 ]; then break; fi; done
kill -9 $pid; wait $pid 2>/dev/null
echo "killed at $(find B.cache/runs -name '*.json' | wc -l) of 48 runs; B exists: $(test -e B && echo yes || echo no)"
t0=$(date +%s.%N); $S eval $ARGS --out B > B2.json; t1=$(date +%s.%N)
echo "resumed: $(echo "$t1 - $t0" | bc) s; $(python3 -c "import json;d=json.loads(open('B2.json').read().splitlines()[-1]);print('runs', d['cells'], 'reused', d['runs_reused'])")"
cmp A/results.csv B/results.csv && echo "results.csv identical to the uninterrupted run"
cmp A/paired.csv B/paired.csv && echo "paired.csv identical"
t0=$(date +%s.%N); $S eval ${ARGS/full,pca-image/full,pca-image,ssr2} --out C --cache B.cache > C.json; t1=$(date +%s.%N)
echo "adding ssr2: $(echo "$t1 - $t0" | bc) s; $(python3 -c "import json;d=json.loads(open('C.json').read().splitlines()[-1]);print('runs', d['cells'], 'reused', d['runs_reused'])")"
t0=$(date +%s.%N); $S eval ${ARGS/full,pca-image/full,pca-image,ssr2} --out D --no-cache > D.json; t1=$(date +%s.%N)
echo "the same with no cache: $(echo "$t1 - $t0" | bc) s"
python3 - <<'PY'
import csv
c = [r for r in csv.DictReader(open('C/results.csv')) if r['method'] != 'ssr2']
a = list(csv.DictReader(open('A/results.csv')))
key = lambda r: (r['scene_seed'], r['mode'], r['method'], r['dims'])
am = {key(r): r for r in a}
same = sum(1 for r in c if r['scene_seed'] != 'all' and key(r) in am and am[key(r)]['ape_rmse_m'] == r['ape_rmse_m'])
print('C rows of the old methods equal to A:', same, 'of', sum(1 for r in c if r['scene_seed'] != 'all'))
PY
cmp C/results.csv D/results.csv && echo "C (cached) and D (no cache) results.csv identical"
