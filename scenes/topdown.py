"""Top-down PNG of a scene: object footprints (fill = the object's colour, edge = its class), their ids
(rooms; streets hold too many to read), map and query camera paths with heading arrows."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_topdown(scene, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    xy = np.vstack([np.asarray(o.mesh.vertices)[:, :2] for o in scene.objects]
                   + [t.world_from_cam[:, :2, 3] for t in scene.traversals])
    span = np.ptp(xy, axis=0) + 1.0
    fig, ax = plt.subplots(figsize=(10, float(np.clip(8.0 * span[1] / span[0], 3.0, 8.0))), dpi=100)  # a long floor: wide
    classes = sorted({o.cls for o in scene.objects})
    cmap = plt.get_cmap("tab20")
    for o in scene.objects:
        v = np.asarray(o.mesh.vertices)[:, :2]
        try:
            from scipy.spatial import ConvexHull

            hull = v[ConvexHull(v).vertices]
        except Exception:  # degenerate footprint
            hull = v
        ax.add_patch(Polygon(hull, closed=True, fc=np.asarray(o.rgb) / 255, ec=cmap(classes.index(o.cls) % 20), lw=2, alpha=0.8))
        if len(scene.objects) <= 150:
            ax.text(*v.mean(0), f"{o.id}", fontsize=5, ha="center", va="center",
                    bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.6))
    styles = {"map": ("tab:blue", "-"), "query": ("tab:red", "--")}
    for t in scene.traversals:
        p = t.world_from_cam[:, :3, 3]
        colour, ls = styles.get(t.name, ("k", ":"))
        ax.plot(p[:, 0], p[:, 1], ls, color=colour, lw=1.5, label=f"{t.name} ({len(p)} frames)")
        fwd = t.world_from_cam[::max(1, len(p) // 20), :3, 2]
        q = p[::max(1, len(p) // 20)]
        ax.quiver(q[:, 0], q[:, 1], fwd[:, 0], fwd[:, 1], color=colour, scale=25, width=0.003)
    ax.plot([], [], " ", label="fill: object colour; edge: class" + ("; number: object id" if len(scene.objects) <= 150 else ""))
    for c in classes:
        ax.plot([], [], "s", mfc="none", mec=cmap(classes.index(c) % 20), mew=2, label=c)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]")
    rooms = scene.layout.split("+")
    layout = f"{len(rooms)} x {rooms[0]}" if len(rooms) > 2 and len(set(rooms)) == 1 else scene.layout
    ax.set_title(f"{scene.kind.value} scene, seed {scene.seed} ({layout}, {len(scene.objects)} objects)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(out, metadata={"Software": None}, bbox_inches="tight")  # the legend outside the axes kept whole
    plt.close(fig)
