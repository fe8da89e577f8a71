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


def _mark_crossings(ax, crossings, label=True):
    for i, c in enumerate(crossings):
        ax.axvline(c.t_s if hasattr(c, "t_s") else c["t"], color="crimson", ls="--", lw=0.9,
                   label="type 2 crossing" if (i == 0 and label) else None)


def trajectory_path_figure(traj, wmap, robot, path, title=None):
    """The Cartesian path to scale over the workspace with the type 2 curve (cf. Fig. 4)."""
    fig, ax = plt.subplots(figsize=(7.5, 7))
    draw_workspace(ax, wmap, legend=False)
    draw_base(ax, robot)
    t = np.linspace(traj.t_start, traj.t_end, 1401)
    x, _, _ = traj.cartesian(t)
    ax.plot(x[:, 0] * MM, x[:, 1] * MM, color="k", lw=1.6, label="reference path")
    for c in traj.crossings:
        ax.plot(c.point[0] * MM, c.point[1] * MM, "x", color="crimson", ms=10, mew=2.5,
                label="crossing" if c is traj.crossings[0] else None)
    # arrows showing the direction of travel on each segment
    for seg in traj.segments:
        tm = np.array([0.5 * (seg.t0 + seg.t_si), 0.5 * (seg.t_so + seg.tf)])
        xm, vm, _ = seg.evaluate(tm)
        for p, v in zip(xm, vm):
            if np.linalg.norm(v) > 0:
                d = v / np.linalg.norm(v) * 6
                ax.annotate("", xy=(p[0] * MM + d[0], p[1] * MM + d[1]), xytext=(p[0] * MM, p[1] * MM),
                            arrowprops=dict(arrowstyle="->", color="k", lw=1.5))
    ax.set_xlim(-110, 110)
    ax.set_ylim(-40, 180)
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=8)
    ax.set_title(title or f"Reference '{traj.name}': path to scale over the workspace "
                 "(aspects shaded)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def trajectory_time_figure(traj, path, n=1401):
    """x, ẋ, ẍ and qa, q̇a, q̈a against time, crossing instants marked."""
    t = np.linspace(traj.t_start, traj.t_end, n)
    cart = traj.cartesian(t)
    joint = traj.joint(t)
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    cl = [("x [mm]", "ẋ [mm/s]", "ẍ [m/s²]"), ("qa [deg]", "q̇a [deg/s]", "q̈a [rad/s²]")]
    scale = [(MM, MM, 1.0), (180 / np.pi, 180 / np.pi, 1.0)]
    names = [("x", "y"), ("q11", "q21")]
    for col, data in enumerate((cart, joint)):
        for row in range(3):
            ax = axes[row, col]
            for j in range(2):
                ax.plot(t, data[row][:, j] * scale[col][row], label=names[col][j])
            _mark_crossings(ax, traj.crossings, label=(row == 0))
            ax.set_ylabel(cl[col][row])
            ax.grid(alpha=0.3)
            if row == 0:
                ax.legend(fontsize=8, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].set_title("Cartesian reference")
    axes[0, 1].set_title("joint-space image (IGM; eqs. 1, 26 solved with B)")
    fig.suptitle(f"Reference '{traj.name}' — dashed: type 2 crossings", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
