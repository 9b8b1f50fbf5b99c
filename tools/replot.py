"""Redraw an `ssrloc eval` report folder (results.md and every figure) from its results.csv / summary.json, or an
`ssrloc regime` folder (regime.png, curves.png) from its CSVs.

    python tools/replot.py REPORT_DIR [REPORT_DIR ...]
"""
import sys
from pathlib import Path

from ssrloc.experiments.regime import replot_regime
from ssrloc.experiments.report import replot

for folder in sys.argv[1:]:
    for p in (replot_regime if (Path(folder) / "regime.csv").exists() else replot)(Path(folder)):
        print(p)
