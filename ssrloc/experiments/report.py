"""Tables and figures of an evaluation: results.md, frontier.md and the plots a paper would show.

Plots are written as PNG (200 dpi) and SVG: APE against bytes per object (log-log; payload bytes and whole-
file bytes side by side), R@1 against bytes, and success rate against bytes. Each point is labelled with
its dims (or image quality); the full map and the controls are horizontal reference lines in the legend;
shaded bands are the 95 % CI across scenes (or filter seeds, for one scene). Bytes are bytes (KiB = 1024 B
where the axis says so).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ssrloc.compression import REFERENCE
from ssrloc.core.errors import ResultError

from .controls import CONTROLS, ORACLE

# the reference lines of every plot: the controls (the oracle where run) and the uncompressed reference map
CONTROL_STYLE = {CONTROLS[0]: ("grey", ":"), CONTROLS[1]: ("black", "--"), ORACLE: ("tab:green", (0, (1, 1))),
                 REFERENCE: ("tab:blue", "-.")}
ROW_ORDER = {name: i for i, name in enumerate(CONTROL_STYLE)}  # controls first, then the reference, then methods


def row_label(r: dict) -> str:
    return r["method"] + (f"@{r['dims']}" if r["dims"] not in ("-", None) and not str(r["method"]) == "full" else "")


def _fmt(x, nd=3) -> str:
    if isinstance(x, str):
        return x
    return "—" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def results_markdown(rows: list[dict], front: list[dict], maps, modes: list[str]) -> str:
    agg = [r for r in rows if r["scene_seed"] == "all"]
    n_scenes = max((r["scenes"] for r in agg), default=1)
    lines = []
    for mode in modes:
        rs = [r for r in agg if r["mode"] == mode]
        rs.sort(key=lambda r: (ROW_ORDER.get(r["method"], len(ROW_ORDER)), r["method"], r["bytes_per_object"]))
        lines += [f"## {mode} ({n_scenes} scene{'s' if n_scenes > 1 else ''}, {rs[0]['seeds'] if rs else 0} filter seeds each)", "",
                  "| method | dims | B/object (payload) | B/object (file) | APE [m] | ±95% CI | p95 [m] | success | converged | "
                  "frames to converge | frames to fix | m to fix | fixed ≤ 1 / 5 / 20 frames | jumps > 2 m | coverage | R@1 "
                  "| discriminated |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|"]
        for r in rs:
            size = r["dims"] if r["dims"] != "-" else (f"q{r['quality']}" if r["quality"] != "-" else "-")
            lines.append(f"| {r['method']} | {size} | {_fmt(r['bytes_per_object'], 1)} | {_fmt(r['file_bytes_per_object'], 1)} "
                         f"| {_fmt(r['ape_rmse_m'])} | {_fmt(r['ape_ci95_m'])} | {_fmt(r['p95_error_m'])} "
                         f"| {_fmt(r['success_rate'], 2)} | {_fmt(r['converged_rate'], 2)} "
                         f"| {_fmt(r['frames_to_converge'], 1) if r['frames_to_converge'] != -1 else 'never'} "
                         f"| {_fmt(r.get('frames_to_fix', float('nan')), 1)} | {_fmt(r.get('metres_to_converge', float('nan')), 2)} "
                         f"| {' / '.join(_fmt(r.get(f'fixed_within_{k}', float('nan')), 2) for k in (1, 5, 20))} "
                         f"| {r['jumps']} | {_fmt(r['coverage'], 2)} | {_fmt(r['recall_at_1'])} | {r['discriminated']} |")
        lines.append("")
    if front:
        lines += ["## Frontier: fewest bytes per object within 10 % of the full map's APE", "",
                  "(then: the fewest payload bytes per object whose success rate stays ≥ 90 % of the full map's; and, "
                  "outside tracking, whose frames to a correct fix stay within 1.1× the full map's)",
                  "",
                  "| mode | method | full APE [m] | payload B/object | at | file B/object | at | success ≥ 90 %: B/object | at "
                  "| fix ≤ 1.1× full's: B/object | at |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for f in front:
            lines.append(f"| {f['mode']} | {f['method']} | {_fmt(f['full_ape_m'])} | {_fmt(f['payload_bytes_per_object'], 1)} "
                         f"| {f['at_dims']} | {_fmt(f['file_bytes_per_object'], 1)} | {f['file_at_dims']} "
                         f"| {_fmt(f.get('success90_payload_bytes_per_object', float('nan')), 1)} "
                         f"| {f.get('success90_at_dims', '-')} "
                         f"| {_fmt(f.get('fix_payload_bytes_per_object', float('nan')), 1)} | {f.get('fix_at_dims', '-')} |")
        lines.append("")
    if maps:
        m = maps[0]
        lines.append(f"Maps: {', '.join(str(x.objects) for x in maps)} objects ({m.features} features, {m.captions} "
                     f"captions); recovered {', '.join(_fmt(x.recovered, 2) for x in maps)}, spurious "
                     f"{', '.join(_fmt(x.spurious, 2) for x in maps)} of the observable ground-truth objects.")
    lines += ["", "B/object (payload): vector + LLMZip caption bytes, the paper's memory per element. B/object (file): the "
              "whole container (header, codec weights or PCA basis, per-record id/centroid/extent/lengths/CRC) over the "
              "objects. `discriminated = no`: the APE lies within the 95 % CI of geometry-only (association by position "
              "alone), so this benchmark cannot tell the descriptor from none.", ""]
    noted = [r for r in agg if r.get("note", "-") != "-"]
    lines += ["How each row used its map (means over runs): `updated` share of frames with an observation update, "
              "`unmapped` share of observations the tracking gate left out, `unexplained` share of observations landing "
              "far from every map object under the run's estimate (a map of another scene, or a run that never found "
              "its place, leaves most of them unexplained).", ""]
    if noted:
        lines += ["**Notes** (rows whose runs hardly used the map, or whose map does not explain the observations):", ""]
        lines += [f"- {r['mode']} {row_label(r)}: {r['note']}" for r in noted] + [""]
    if any(r["method"] == ORACLE for r in agg):
        lines += ["oracle: every detection associated with its own ground-truth object (the ideal descriptor; no bytes): "
                  "the most any descriptor could give this filter. A method's gap to it is the headroom a better codec "
                  "has; a success or APE a codec cannot separate from the oracle's, no codec could improve.", ""]
    return "\n".join(lines)


def _series(r: dict) -> str:
    return f"{r['method']} (budget)" if r.get("codec") == "budget" else r["method"]


def _band(rows: list[dict], r: dict, ycol: str) -> tuple[float, float]:
    """The shaded band of an aggregate row: the range over scenes (several scenes), else mean ± 95 % CI over
    filter seeds with the lower edge kept positive for a log axis."""
    same = [x[ycol] for x in rows if x["scene_seed"] != "all" and x["mode"] == r["mode"] and x["method"] == r["method"]
            and x["dims"] == r["dims"] and x["quality"] == r["quality"] and np.isfinite(x[ycol])]
    if len(same) > 1:
        return float(min(same)), float(max(same))
    ci = r["ape_ci95_m"] if ycol == "ape_rmse_m" and np.isfinite(r["ape_ci95_m"]) else 0.0
    return max(r[ycol] - ci, r[ycol] / 10), r[ycol] + ci


def _plot(rows: list[dict], mode: str | None, ycol: str, ylabel: str, path: Path, logy: bool,
          xcols=("bytes_per_object",)) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = mode or rows[0]["mode"]  # R@1 does not depend on the mode: any mode's rows carry it
    agg = [r for r in rows if r["scene_seed"] == "all" and r["mode"] == shown]
    fig, axes = plt.subplots(1, len(xcols), figsize=(6.4 * len(xcols), 4.6), squeeze=False)
    for ax, xcol in zip(axes[0], xcols):
        for method in dict.fromkeys(_series(r) for r in agg):  # a method's budget rows are a series of their own
            rs = sorted((r for r in agg if _series(r) == method), key=lambda r: r[xcol])
            y = np.array([r[ycol] for r in rs], float)
            if method in CONTROL_STYLE:
                if not np.isfinite(y[0]):
                    continue
                colour, ls = CONTROL_STYLE[method]
                ax.axhline(y[0], color=colour, ls=ls, lw=1.2, label=f"{method} ({y[0]:.3g})")
                if ycol == "ape_rmse_m":
                    ax.axhspan(*_band(rows, rs[0], ycol), color=colour, alpha=0.08)
                continue
            x = np.array([max(r[xcol], 1e-3) for r in rs], float)
            line, = ax.plot(x, y, marker="o", ms=4, label=method)
            if ycol in ("ape_rmse_m", "success_rate"):
                lo, hi = np.array([_band(rows, r, ycol) for r in rs]).T
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.12, lw=0)
            for r, xi, yi in zip(rs, x, y):
                size = r["dims"] if r["dims"] != "-" else f"q{r['quality']}"
                ax.annotate(str(size), (xi, yi), textcoords="offset points", xytext=(3, 4), fontsize=6, color=line.get_color())
        ax.set_xscale("log")
        if logy:
            ax.set_yscale("log")
        ax.set_xlabel("bytes per object, payload (vector + caption) [B]" if xcol == "bytes_per_object"
                      else "bytes per object, whole container / objects [B]")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="best", title="band: range over scenes" if ycol != "recall_at_1" else None,
                       title_fontsize=7)
    kind = agg[0]["kind"] if agg else ""
    fig.suptitle(f"{kind}{', ' + mode if mode else ''}: {ylabel.split(' (')[0]} vs bytes per object", fontsize=10)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(path.with_suffix(f".{ext}"), dpi=200, metadata={"Software": None} if ext == "png" else None)
    plt.close(fig)


def _plot_frontier(front: list[dict], path: Path) -> None:
    """Per method and mode: the fewest payload and file bytes per object within 10 % of the full map's APE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = list(dict.fromkeys(f["mode"] for f in front))
    fig, axes = plt.subplots(1, len(modes), figsize=(6.4 * len(modes), 4.2), squeeze=False)
    for ax, mode in zip(axes[0], modes):
        fs = [f for f in front if f["mode"] == mode]
        x = np.arange(len(fs))
        for off, col, label in ((-0.2, "payload_bytes_per_object", "payload (vector + caption)"),
                                (0.2, "file_bytes_per_object", "whole file / objects")):
            v = np.array([f[col] if np.isfinite(f[col]) else np.nan for f in fs], float)
            ax.bar(x + off, np.nan_to_num(v, nan=0.0), width=0.38, label=label)
            for xi, vi, f in zip(x + off, v, fs):
                ax.annotate("not reached" if not np.isfinite(vi) else f"{vi:.0f}", (xi, max(np.nan_to_num(vi), 1)),
                            ha="center", va="bottom", fontsize=6, rotation=90)
        ax.set_xticks(x, [f["method"] for f in fs], rotation=30, ha="right", fontsize=8)
        if any(np.isfinite(f["payload_bytes_per_object"]) for f in fs):
            ax.set_yscale("log")
        ax.set_ylabel("bytes per object [B]")
        ax.set_title(f"{mode}: fewest bytes within 10 % of full APE ({fs[0]['full_ape_m']:.3g} m)" if fs else mode, fontsize=9)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(path.with_suffix(f".{ext}"), dpi=200, metadata={"Software": None} if ext == "png" else None)
    plt.close(fig)


def paired_markdown(paired) -> str:
    """The paired comparisons as a table: A − B with its 95 % CI, and whether the CI separates them."""
    if not paired:
        return ""
    lines = ["## Paired comparisons (A − B over the same scenes, filter seeds and queries; 95 % CI by bootstrap "
             "over scenes, over units for one scene)", "",
             "| mode | A | B | metric | A − B | 95 % CI | n | verdict |", "|---|---|---|---|---:|---|---:|---|"]
    for p in paired:
        lines.append(f"| {p.mode} | {p.a} | {p.b} | {p.metric} | {p.delta:+.4f} | [{p.ci95_low:+.4f}, {p.ci95_high:+.4f}] "
                     f"| {p.n} | {p.verdict} |")
    return "\n".join(lines) + "\n"


def write_report(folder: Path, rows: list[dict], front: list[dict], maps, modes: list[str], paired=(),
                 header: list[str] = ()) -> list[Path]:
    """results.md (opening with `header`: provenance.settings_header) and the figures, into `folder`. Returns the
    figure paths (PNG)."""
    folder = Path(folder)
    body = results_markdown(rows, front, maps, modes) + "\n" + paired_markdown(paired)
    if header:
        body = "# ssrloc eval\n\n" + "\n".join(header) + "\n" + body
    (folder / "results.md").write_text(body)
    figs = []
    for mode in modes:
        p = folder / f"ape_vs_bytes_{mode}.png"
        _plot(rows, mode, "ape_rmse_m", "APE RMSE [m]", p, True, ("bytes_per_object", "file_bytes_per_object"))
        figs.append(p)
        p = folder / f"success_vs_bytes_{mode}.png"
        _plot(rows, mode, "success_rate", "success rate (frames localized)", p, False)
        figs.append(p)
        if mode != "tracking" and all("fixed_within_20" in r for r in rows):  # (a report of before the column: none)
            p = folder / f"fixed_vs_bytes_{mode}.png"
            _plot(rows, mode, "fixed_within_20", "starts localized within 20 frames", p, False)
            figs.append(p)
    p = folder / "r1_vs_bytes.png"
    _plot(rows, None, "recall_at_1", "R@1 (query views → map objects)", p, False)
    figs.append(p)
    if front:
        p = folder / "frontier.png"
        _plot_frontier(front, p)
        figs.append(p)
    return figs


_TEXT_COLUMNS = {"kind", "scene_seed", "mode", "method", "codec", "discriminated"}


def _cell(key: str, v: str):
    if key in _TEXT_COLUMNS or v == "-":
        return v
    try:
        f = float(v)
    except ValueError:
        return v
    return int(f) if key in ("dims", "quality", "seeds", "scenes", "objects") and f.is_integer() else f


def replot(folder: Path) -> list[Path]:
    """Redraw results.md and every figure of a report folder from its results.csv and summary.json (after a
    change of plotting, or to restyle, without rerunning the sweep). Writes in place."""
    folder = Path(folder)
    for name in ("results.csv", "summary.json"):
        if not (folder / name).is_file():
            raise ResultError(f"{folder}: no {name} (not an `ssrloc eval` report folder)")
    with open(folder / "results.csv", newline="") as f:
        rows = [{k: _cell(k, v) for k, v in r.items()} for r in csv.DictReader(f)]
    summary = json.loads((folder / "summary.json").read_text())
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    maps = [SimpleNamespace(**m) for m in summary.get("maps", [])]
    return write_report(folder, rows, summary.get("frontier", []), maps, modes)
