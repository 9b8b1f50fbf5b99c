"""Redraw an `ssrloc eval` report folder (results.md and every figure) from its results.csv / summary.json.

    python tools/replot.py REPORT_DIR [REPORT_DIR ...]
"""
import sys
from pathlib import Path

from ssrloc.experiments.report import replot

for folder in sys.argv[1:]:
    for p in replot(Path(folder)):
        print(p)
