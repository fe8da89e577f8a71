"""Figures. Reads results and maps from the math modules; nothing here computes a model.

Lengths are drawn in mm and angles in degrees (the report edge); data stay SI.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

MM = 1e3
ASPECT_COLORS = {1: "#cfe3f7", -1: "#f9dcc4"}

__all__ = ["draw_workspace", "workspace_figure"]


def draw_workspace(ax, wmap, label_points=True, legend=True):
    """Shade the two aspects, draw type 1 and type 2 curves and the named points."""
    cmap = ListedColormap([ASPECT_COLORS[-1], "white", ASPECT_COLORS[1]])
    ax.pcolormesh(wmap.X * MM, wmap.Y * MM, wmap.aspect, cmap=cmap, vmin=-1.5, vmax=1.5,
                  shading="auto", rasterized=True)
    for i, c in enumerate(wmap.type1):
        ax.plot(c[:, 0] * MM, c[:, 1] * MM, color="0.25", lw=1.0,
                label="type 1 singularity (workspace boundary)" if i == 0 else None)
    for i, c in enumerate(wmap.type2):
        ax.plot(c[:, 0] * MM, c[:, 1] * MM, color="crimson", lw=2.0,
                label="type 2 singularity" if i == 0 else None)
    # patches for the aspect legend
    from matplotlib.patches import Patch
    handles, labels = ax.get_legend_handles_labels()
    handles += [Patch(color=ASPECT_COLORS[1]), Patch(color=ASPECT_COLORS[-1])]
    labels += ["aspect, assembly mode +1", "aspect, assembly mode −1"]
    if label_points:
        style = {"A": ("o", "tab:green"), "B": ("s", "tab:blue"), "S": ("*", "black")}
        for name, p in wmap.points.items():
            m, col = style.get(name, ("D", "tab:purple"))
            ax.plot(p["x"][0] * MM, p["x"][1] * MM, m, color=col, ms=10 if m == "*" else 7,
                    mec="k", zorder=5)
            ax.annotate(f"{name} ({p['x'][0]*MM:.0f}, {p['x'][1]*MM:.0f}) mm\nmode {p['assembly_mode']:+d}",
                        (p["x"][0] * MM, p["x"][1] * MM), textcoords="offset points",
                        xytext=(8, 4), fontsize=8, zorder=6,
                        bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.6", alpha=0.85))
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    if legend:
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2,
                  fontsize=8, framealpha=0.9)
    return ax


def draw_base(ax, robot):
    """Base joints A11, A21 as triangles."""
    for i, b in enumerate(robot._base):
        ax.plot(b[0] * MM, b[1] * MM, "^", color="k", ms=8, zorder=5)
        ax.annotate(f"A{i+1}1", (b[0] * MM, b[1] * MM), textcoords="offset points",
                    xytext=(-6, -14), fontsize=8)


def draw_robot(ax, robot, x, qa, color="k", lw=2.0, alpha=1.0):
    """The five-bar's links at configuration (x, qa); returns the line artists."""
    P = robot.elbows(qa)
    arts = []
    for i in range(2):
        pts = np.array([robot._base[i], P[i], x]) * MM
        (ln,) = ax.plot(pts[:, 0], pts[:, 1], "-o", color=color, lw=lw, ms=4, alpha=alpha)
        arts.append(ln)
    return arts


def workspace_figure(wmap, robot, path, title=None):
    """Write the workspace map to ``path`` (PNG)."""
    fig, ax = plt.subplots(figsize=(7.5, 7))
    draw_workspace(ax, wmap)
    draw_base(ax, robot)
    for name in ("A", "B"):
        if name in wmap.points:
            p = wmap.points[name]
            draw_robot(ax, robot, p["x"], p["qa"], color="0.35", lw=1.2, alpha=0.7)
    ax.set_title(title or f"Five-bar workspace, working mode {wmap.working_mode}: "
                 "A and B lie in different aspects,\nseparated by the type 2 curve through S",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
