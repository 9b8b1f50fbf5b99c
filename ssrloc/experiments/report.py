"""Tables and figures of an evaluation: results.md and the APE-vs-bytes plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def results_markdown(rows: list[dict], map_summary, global_init: bool) -> str:
    head = ("| method | dims | bits | bytes/object | file bytes/object | APE RMSE [m] | success | R@1 | mAP@5 | sim. corr |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    body = "".join(
        f"| {r['method']} | {r['dims']} | {r['bits']} | {r['bytes_per_object']:.1f} | {r['file_bytes_per_object']:.1f} "
        f"| {r['ape_rmse_m']:.3f} ± {r['ape_std_m']:.3f} | {r['success_rate']:.2f} | {r['recall_at_1']:.3f} "
        f"| {r['map_at_k']:.3f} | {r['similarity_corr']:.3f} |\n" for r in rows)
    note = (f"\nMap: {map_summary.objects} objects from {map_summary.frames} frames "
            f"({map_summary.features} features, {map_summary.captions} captions). "
            f"Mode: {'global' if global_init else 'tracking'}. bytes/object = vector + LLMZip caption bytes; "
            "file bytes/object = the whole container (header, codec weights, per-record overhead) over the objects.\n")
    return head + body + note


def plot_ape_vs_bytes(rows: list[dict], path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = sorted((r for r in rows if r["method"] == method), key=lambda r: r["bytes_per_object"])
        kb = np.array([r["bytes_per_object"] for r in rs]) / 1024
        ape = np.array([r["ape_rmse_m"] for r in rs])
        std = np.array([r["ape_std_m"] for r in rs])
        line = ax.errorbar(kb, ape, yerr=std, marker="o", capsize=3, label=method)
        if method == "full":  # the uncompressed reference, as a level to reach
            ax.axhline(ape[0], ls="--", lw=1, color=line[0].get_color(), alpha=0.7)
    ax.set_xscale("log")
    ax.set_xlabel("memory per object [KiB] (vector + caption)")
    ax.set_ylabel("APE RMSE [m]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
