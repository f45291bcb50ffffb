"""The paper's grasp histograms (Fig. 9-10): where on each object the fingers closed, from a run's log.

In simulation each held object's grasp is logged in the object's own frame (``truth.grasp_in_object``: the
TCP, the fingertip midpoint, at the grasp; ``tossingbot.cell.sim_io``). Projected onto the object's x-y plane
(the plane it lies flat in), these make three 2-D histograms per object: every successful grasp, the grasps
whose throw landed in the target box, and those whose throw missed; with the object's silhouette outlined
in black and its centre of mass as a green dot, as in the paper.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches
import matplotlib.pyplot as plt
import numpy as np

from drivers.pybullet.objects import SHAPES

COLUMNS = ("successful grasps", "grasps -> successful throws", "grasps -> failed throws")
BIN = 0.005  # m, histogram bin (the heightmap's pixel)
MARGIN = 0.02  # m around the silhouette


def grasps_by_object(records: list[dict]) -> dict[str, np.ndarray]:
    """Object name -> ``(N, 3)``: grasp x, y (m, object frame) and throw success (0/1), for every step whose
    log has the grasp in the object's frame (simulated runs)."""
    out: dict[str, list] = {}
    for r in records:
        t = r.get("truth") or {}
        g = t.get("grasp_in_object")
        if r.get("grasp_success") and g is not None and t.get("object"):
            out.setdefault(t["object"], []).append((g[0], g[1], float(bool(r.get("throw_success")))))
    return {k: np.array(v, dtype=float) for k, v in sorted(out.items())}


def silhouette(name: str) -> list[mpatches.Patch]:
    """Outline patches of a named object's footprint in its x-y plane (lying as created)."""
    patches = []
    for pt in SHAPES[name].parts:
        x, y = pt.offset[0], pt.offset[1]
        if pt.kind == "sphere" or (pt.kind == "cylinder" and pt.rpy == (0.0, 0.0, 0.0)):
            patches.append(mpatches.Circle((x, y), pt.dims[0]))
        elif pt.kind == "box":
            hx, hy = pt.dims[0], pt.dims[1]
            patches.append(mpatches.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy))
        else:  # a cylinder lying along x (rpy about y) or along y (rpy about x)
            r, half = pt.dims[0], pt.dims[1] / 2
            hx, hy = (half, r) if pt.rpy[1] != 0.0 else (r, half)
            patches.append(mpatches.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy))
    for patch in patches:
        patch.set(fill=False, edgecolor="black", linewidth=1.2)
    return patches


def _extent(name: str) -> tuple[float, float, float, float]:
    xs, ys = [], []
    for patch in silhouette(name):
        bb = patch.get_path().get_extents(patch.get_patch_transform())
        xs += [bb.x0, bb.x1]
        ys += [bb.y0, bb.y1]
    return min(xs) - MARGIN, max(xs) + MARGIN, min(ys) - MARGIN, max(ys) + MARGIN


def plot_grasp_histograms(records: list[dict], path: str | Path, title: str = "") -> dict[str, dict]:
    """Write the Fig. 9-10 histograms of a run's log to ``path`` (PNG); returns the counts per object."""
    data = {k: v for k, v in grasps_by_object(records).items() if k in SHAPES}
    if not data:
        raise ValueError("no logged grasp carries its position on the object (truth.grasp_in_object): "
                         "the histograms need a simulated run logged by this version")
    fig, axes = plt.subplots(len(data), 3, figsize=(9, 2.6 * len(data)), dpi=110, squeeze=False)
    counts = {}
    for row, (name, g) in enumerate(data.items()):
        x0, x1, y0, y1 = _extent(name)
        bins = (np.arange(x0, x1 + BIN, BIN), np.arange(y0, y1 + BIN, BIN))
        sets = (g, g[g[:, 2] == 1], g[g[:, 2] == 0])
        counts[name] = {c: len(s) for c, s in zip(COLUMNS, sets, strict=True)}
        for col, (ax, s) in enumerate(zip(axes[row], sets, strict=True)):
            h, _, _ = np.histogram2d(s[:, 0], s[:, 1], bins=bins)
            ax.imshow(h.T, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys", interpolation="nearest")
            for patch in silhouette(name):
                ax.add_patch(patch)
            com = SHAPES[name].center_of_mass
            ax.plot(com[0], com[1], "o", color="limegreen", markersize=5)
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}: {COLUMNS[col]} ({len(s)})", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return counts
