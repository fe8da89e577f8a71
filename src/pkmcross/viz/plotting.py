"""Figures. Reads results and maps from the math modules; nothing here computes a model.

Lengths are drawn in mm and angles in degrees (the report edge) — except the 3-RPR's
platform orientation φ, drawn in rad like the ``--phi`` it is given in; data stay SI.
Everything is generic in the mechanism: links come from ``Mechanism.link_polylines``, base
joints from ``Mechanism.fixed_points``, names and units of coordinates and joints from the
mechanism (or ``Result.config``), axis limits from what is drawn. The five-bar's figures
keep their look; the 3-RPR's pose space is 3-D, so its maps are the constant-orientation
slice at the crossing's φ and its paths the projection on (x, y) of the platform point B1.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from pkmcross import robots
from pkmcross.core.deprecation import renamed_kwargs

MM = 1e3
ASPECT_COLORS = {1: "#cfe3f7", -1: "#f9dcc4"}
JOINT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:brown", "tab:pink", "tab:cyan")

__all__ = ["draw_workspace", "workspace_figure", "draw_base", "draw_robot",
           "trajectory_path_figure", "trajectory_time_figure", "fig4_path", "fig5",
           "crossing_animation", "crossing_zoom_half", "observed_mode_strip"]


# --- names and units --------------------------------------------------------------------

_GREEK = {"phi": "φ", "rho": "ρ", "theta": "θ", "psi": "ψ"}


def _disp(name: str) -> str:
    """A coordinate or joint name for a figure: rho1 → ρ1, phi → φ, q11 → q11."""
    for k, v in _GREEK.items():
        if name.startswith(k):
            return v + name[len(k):]
    return name


def _suffix(name: str) -> str:
    """The index part of a joint name: q11 → 11, rho1 → 1."""
    i = len(name.rstrip("0123456789"))
    return name[i:] or name


def _effort(unit: str):
    """(symbol, unit, what) of the effort of a joint whose position is in ``unit``."""
    return ("f", "N", "force") if unit == "m" else ("τ", "N·m", "torque")


def _error_scale(unit: str):
    """(factor, unit) to draw a joint error given in ``unit``: mm for m, deg for rad."""
    return (MM, "mm") if unit == "m" else (180 / np.pi, "deg")


def _is_rpr(mechanism) -> bool:
    """Whether the platform pose has an orientation (x, y, φ): such robots are drawn as
    the projection of a platform point on (x, y) over a workspace slice at one φ."""
    return len(getattr(mechanism, "coordinate_names", ())) > 2


def _entry(robot_or_name):
    """The registry entry of a mechanism, its class or its class name (None: unregistered)."""
    for r in robots.entries():
        cls = r.mechanism_class
        if robot_or_name in (cls, cls.__name__) or isinstance(robot_or_name, cls):
            return r
    return None


def _pose_point(mechanism) -> str:
    """What the (x, y) of the pose is ("B1", "the platform centre"; registry ``pose_point``)."""
    r = _entry(mechanism)
    return r.pose_point if r is not None else "the end effector"


def _pose_mark(mechanism) -> str:
    """The short name of that point on animation frames."""
    r = _entry(mechanism)
    if r is None:
        return "x"
    return r.pose_mark or r.pose_point


def _closed(pts) -> bool:
    pts = np.asarray(pts, float)
    return len(pts) > 3 and np.allclose(pts[0], pts[-1])


def _platform(lines):
    """The platform's joints: the vertices of the last polyline of ``link_polylines`` when
    it is closed ((k, 2) m), else None (the mechanism draws no platform)."""
    if not lines or not _closed(lines[-1]):
        return None
    return np.asarray(lines[-1], float)[:-1]


def _legs(lines):
    """The polylines of ``link_polylines`` that are not the platform."""
    return list(lines[:-1]) if _platform(lines) is not None else list(lines)


def _mech_name(robot_or_name) -> str:
    r = _entry(robot_or_name)
    if r is not None:
        return r.label
    return robot_or_name if isinstance(robot_or_name, str) else type(robot_or_name).__name__


def _joints(res):
    """(names, units) of the actuated joints of a Result (five-bar defaults)."""
    n = res.qa.shape[1] if getattr(res, "qa", None) is not None else 2
    cfg = getattr(res, "config", {}) or {}
    names = cfg.get("joint_names") or (["q11", "q21"] if n == 2 else [f"q{j+1}" for j in range(n)])
    units = cfg.get("joint_units") or ["rad"] * n
    return list(names), list(units)


def _tight_layout(fig, rect=None):
    """``fig.tight_layout(rect=rect)``: the same subplot parameters, each Axes measured once.

    With a ``rect`` Matplotlib lays the figure out twice on the same, unmoved Axes (the
    second time inside the rect narrowed by the first's margins), measuring every tick
    label, legend and title of every Axes twice; the second measurement is the first one
    again, so each Axes' tight bounding box is kept from the first (for this call only)."""
    if rect is None:
        fig.tight_layout()
        return
    axes = list(fig.axes)
    for ax in axes:
        ax.get_tightbbox = _measured_once(ax.get_tightbbox)
    try:
        fig.tight_layout(rect=rect)
    finally:
        for ax in axes:
            del ax.get_tightbbox        # the class's method again


def _measured_once(get_tightbbox):
    memo = {}

    def once(renderer=None, **kw):
        if set(kw) - {"for_layout_only", "call_axes_locator"}:
            return get_tightbbox(renderer, **kw)
        key = (id(renderer), tuple(sorted(kw.items())))
        if key not in memo:
            memo[key] = (renderer, get_tightbbox(renderer, **kw))
        return memo[key][1]
    return once


def _save(fig, path, dpi, rect=None):
    """Lay ``fig`` out (tight, inside ``rect``), write it to ``path`` and close it.

    ``fig.tight_layout()`` leaves a placeholder layout engine on the figure, and with one
    ``savefig`` draws the whole figure once more, output disabled, before the real draw;
    the layout is done by then, so the engine is dropped and the figure drawn once. The
    pixels are those of ``tight_layout(rect=rect)`` then ``savefig`` (tests/test_viz_speed.py)."""
    _tight_layout(fig, rect)
    fig.set_layout_engine(None)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


# --- workspace ------------------------------------------------------------------------------

def draw_workspace(ax, wmap, label_points=True, legend=True):
    """Shade the two aspects, draw type 1 and type 2 curves and the named points.

    For a 3-RPR slice (``wmap.is_slice``) the type 1 curves are its stroke limits and the
    aspects the sign of det A at the slice's φ."""
    cmap = ListedColormap([ASPECT_COLORS[-1], "white", ASPECT_COLORS[1]])
    ext = (wmap.X[0, 0] * MM, wmap.X[0, -1] * MM, wmap.Y[0, 0] * MM, wmap.Y[-1, 0] * MM)
    ax.imshow(wmap.aspect, origin="lower", extent=ext, cmap=cmap, vmin=-1.5, vmax=1.5,
              interpolation="nearest", aspect="equal", zorder=0)
    sl = getattr(wmap, "is_slice", False)
    t1 = ("stroke limit (a leg at ρ_min or ρ_max): slice boundary" if sl
          else "type 1 singularity (workspace boundary)")
    for i, c in enumerate(wmap.type1):
        ax.plot(c[:, 0] * MM, c[:, 1] * MM, color="0.25", lw=1.0, label=t1 if i == 0 else None)
    t2 = f"type 2 singularity (slice φ = {wmap.phi:.3f} rad)" if sl else "type 2 singularity"
    for i, c in enumerate(wmap.type2):
        ax.plot(c[:, 0] * MM, c[:, 1] * MM, color="crimson", lw=2.0, label=t2 if i == 0 else None)
    # patches for the aspect legend
    from matplotlib.patches import Patch
    handles, labels = ax.get_legend_handles_labels()
    handles += [Patch(color=ASPECT_COLORS[1]), Patch(color=ASPECT_COLORS[-1])]
    labels += (["aspect det A > 0 (assembly-mode sign +1)", "aspect det A < 0 (sign −1)"] if sl
               else ["aspect, assembly mode +1", "aspect, assembly mode −1"])
    if label_points:
        style = {"A": ("o", "tab:green"), "B": ("s", "tab:blue"), "S": ("*", "black")}
        xy = {k: np.asarray(v["x"][:2], float) * MM for k, v in wmap.points.items()}
        for name, p in wmap.points.items():
            m, col = style.get(name, ("D", "tab:purple"))
            ax.plot(p["x"][0] * MM, p["x"][1] * MM, m, color=col, ms=10 if m == "*" else 7,
                    mec="k", zorder=5)
            # a label would cover a point just to its right: put it on the left
            left = any(0 < xy[o][0] - xy[name][0] < 45 and abs(xy[o][1] - xy[name][1]) < 12
                       for o in xy if o != name)
            ax.annotate(f"{name} ({p['x'][0]*MM:.0f}, {p['x'][1]*MM:.0f}) mm\nmode {p['assembly_mode']:+d}",
                        (p["x"][0] * MM, p["x"][1] * MM), textcoords="offset points",
                        xytext=(-8, 4) if left else (8, 4), ha="right" if left else "left",
                        fontsize=8, zorder=6,
                        bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.6", alpha=0.85))
    ax.set_aspect("equal")
    pp = _pose_point(wmap.mechanism)
    ax.set_xlabel(f"x of {pp} [mm]" if sl else "x [mm]")
    ax.set_ylabel(f"y of {pp} [mm]" if sl else "y [mm]")
    if legend:
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2,
                  fontsize=8, framealpha=0.9)
    return ax


def _base_names(mechanism, k):
    if _is_rpr(mechanism):
        return [f"A{i+1}" for i in range(k)]
    if k == 2:                                   # the five-bar's A11, A21
        return [f"A{i+1}1" for i in range(k)]
    return [f"A{i+1}" for i in range(k)]


@renamed_kwargs(robot="mechanism")
def draw_base(ax, mechanism):
    """The base joints (``mechanism.fixed_points()``) as triangles, named."""
    P = np.asarray(mechanism.fixed_points(), float)
    for name, b in zip(_base_names(mechanism, len(P)), P):
        ax.plot(b[0] * MM, b[1] * MM, "^", color="k", ms=8, zorder=5)
        ax.annotate(name, (b[0] * MM, b[1] * MM), textcoords="offset points",
                    xytext=(-6, -14), fontsize=8)


@renamed_kwargs(robot="mechanism")
def draw_robot(ax, mechanism, x, qa, qd=None, color="k", lw=2.0, alpha=1.0):
    """The links at configuration (x, qa[, qd]) (``mechanism.link_polylines``), to scale; a
    closed polyline (a platform) is also filled. Returns the line artists."""
    arts = []
    for pts in mechanism.link_polylines(x, qa, qd):
        pts = np.asarray(pts, float) * MM
        (ln,) = ax.plot(pts[:, 0], pts[:, 1], "-o", color=color, lw=lw, ms=4, alpha=alpha)
        arts.append(ln)
        if len(pts) > 3 and np.allclose(pts[0], pts[-1]):
            arts += ax.fill(pts[:, 0], pts[:, 1], color=color, alpha=0.12 * alpha, lw=0)
    return arts


def _central_pose(mechanism, wmap):
    """A pose of the slice for illustration (None if the slice is empty): for a robot with
    strokes the reachable grid point whose legs are nearest mid-stroke; otherwise the
    reachable grid point farthest from the slice's edge and its type 2 curves."""
    ok = wmap.aspect != 0
    if not ok.any():
        return None
    P = np.stack([wmap.X[ok], wmap.Y[ok], np.full(ok.sum(), wmap.phi)], -1)
    if hasattr(mechanism, "leg_lengths") and hasattr(mechanism, "rho_min"):
        rho = mechanism.leg_lengths(P)
        mid = 0.5 * (mechanism.rho_min + mechanism.rho_max)
        k = int(np.argmin(np.max(np.abs(rho - mid), axis=1)))
        return P[k]
    from scipy.ndimage import distance_transform_edt
    inner = ok.copy()                 # off the edge of the slice and of each aspect
    inner[:-1] &= wmap.aspect[:-1] == wmap.aspect[1:]
    inner[1:] &= wmap.aspect[1:] == wmap.aspect[:-1]
    inner[:, :-1] &= wmap.aspect[:, :-1] == wmap.aspect[:, 1:]
    inner[:, 1:] &= wmap.aspect[:, 1:] == wmap.aspect[:, :-1]
    d = distance_transform_edt(np.pad(inner, 1))[1:-1, 1:-1]
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return np.array([wmap.X[i, j], wmap.Y[i, j], wmap.phi])


def _platform_letter(mechanism) -> str:
    r = _entry(mechanism)
    return r.platform_joints if r is not None else "B"


def _label_platform(ax, mechanism, x, qa, qd=None):
    """Name the platform's joints (B1, B2, B3 on the 3-RPR; the registry's
    ``platform_joints`` letter) at pose x, outside the platform."""
    P = _platform(mechanism.link_polylines(x, qa, qd))
    if P is None:
        return
    P = P * MM
    letter = _platform_letter(mechanism)
    g = P.mean(0)
    for i, p in enumerate(P):
        d = p - g
        d = d / (np.linalg.norm(d) or 1.0)
        ax.annotate(f"{letter}{i+1}", tuple(p), textcoords="offset points", xytext=tuple(9 * d - [4, 3]),
                    fontsize=8, color="0.2")


@renamed_kwargs(robot="mechanism")
def workspace_figure(wmap, mechanism, path, title=None):
    """Write the workspace map to ``path`` (PNG)."""
    fig, ax = plt.subplots(figsize=(7.5, 7))
    if getattr(wmap, "is_slice", False):
        x = _central_pose(mechanism, wmap)
        name, pp = _mech_name(mechanism), _pose_point(mechanism)
        if x is not None:     # drawn first so that the legend of draw_workspace lists it
            qa = mechanism.igm(x, wmap.working_mode)
            arts = draw_robot(ax, mechanism, x, qa, color="0.35", lw=1.2, alpha=0.7)
            P = _platform(mechanism.link_polylines(x, qa))
            letter = _platform_letter(mechanism)
            plat = ("" if P is None else ", platform "
                    + " ".join(f"{letter}{i+1}" for i in range(len(P))))
            arts[0].set_label(f"the {name} at one pose of the slice (legs{plat})")
            _label_platform(ax, mechanism, x, qa)
        draw_workspace(ax, wmap)
        draw_base(ax, mechanism)
        phi = wmap.phi
        if hasattr(mechanism, "rho_min") and hasattr(mechanism, "rho_max"):
            where = (f"with every leg\nin its stroke [{mechanism.rho_min * MM:.0f}, "
                     f"{mechanism.rho_max * MM:.0f}] mm, ")
        else:
            wm = ", ".join(f"{int(v):+d}" for v in wmap.working_mode)
            where = f"reachable\nin working mode ({wm}), "
        ax.set_title(title or f"{name} workspace slice at φ = {phi:.3f} rad ({np.degrees(phi):.1f}°): "
                     f"positions of {pp} {where}"
                     "shaded by the sign of det A; red: type 2 curves of the slice",
                     fontsize=10)
    else:
        draw_workspace(ax, wmap)
        draw_base(ax, mechanism)
        for name in ("A", "B"):
            if name in wmap.points:
                p = wmap.points[name]
                draw_robot(ax, mechanism, p["x"], p["qa"], color="0.35", lw=1.2, alpha=0.7)
        ax.set_title(title or f"Five-bar workspace, working mode {wmap.working_mode}: "
                     "A and B lie in different aspects,\nseparated by the type 2 curve through S",
                     fontsize=10)
    _save(fig, path, dpi=130)
    return path


# --- references -----------------------------------------------------------------------------

def _mark_crossings(ax, crossings, label=True, what="type 2 crossing"):
    for i, c in enumerate(crossings):
        ax.axvline(c.t_s if hasattr(c, "t_s") else c["t"], color="crimson", ls="--", lw=0.9,
                   label=what if (i == 0 and label) else None)


def _crossed_curves(wmap, points, tol=0.005):
    """The type 2 curves of the map passing within ``tol`` m of a crossing point."""
    out = []
    for c in wmap.type2:
        if any(np.min(np.linalg.norm(c[:, :2] - np.asarray(p)[:2], axis=1)) < tol for p in points):
            out.append(c)
    return out


def _limits(points, margin=0.2):
    """Axes limits (mm) holding every finite row of ``points`` (k, 2) m, plus ``margin`` of
    the larger span on every side."""
    P = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in points]) * MM
    P = P[np.all(np.isfinite(P), axis=1)]
    lo, hi = P.min(0), P.max(0)
    m = margin * float(max(hi - lo))
    return (lo[0] - m, hi[0] + m), (lo[1] - m, hi[1] + m)


def _view_points(mechanism, reference, wmap, xy, show_links=False):
    """What a path figure must hold: the base joints, the path, the crossings, the type 2
    curve crossed and (``show_links``) the mechanism at the crossing pose."""
    pts = [np.asarray(mechanism.fixed_points(), float), xy]
    cps = [np.asarray(c.point, float) for c in reference.crossings]
    pts += [p[None, :2] for p in cps] + _crossed_curves(wmap, cps)
    if show_links:
        for c in reference.crossings[:1]:
            s = reference.state(c.t_s)
            pts += [np.asarray(p, float) for p in mechanism.link_polylines(s.x, s.qa, s.qd)]
    return pts


def _draw_crossing_pose(ax, mechanism, reference):
    """The mechanism (faint) at the first crossing pose of the reference."""
    c = reference.crossings[0]
    s = reference.state(c.t_s)
    arts = draw_robot(ax, mechanism, s.x, s.qa, s.qd, color="0.3", lw=1.0, alpha=0.6)
    arts[0].set_label("the mechanism at the crossing pose")
    if _is_rpr(mechanism):
        _label_platform(ax, mechanism, s.x, s.qa, s.qd)


def _slice_note(reference, phi):
    """What the slice of a 3-RPR path figure stands for, in a few lines."""
    t = np.linspace(reference.t_start, reference.t_end, 801)
    x, _, _ = reference.cartesian(t)
    j = list(reference.mechanism.coordinate_names).index("phi")
    ts = ", ".join(f"{c.t_s:.3f}" for c in reference.crossings)
    return (f"The {_mech_name(reference.mechanism)}'s pose is (x, y, φ). The map is the slice at φ = {phi:.3f} rad only:\n"
            f"along the path φ runs over [{x[:, j].min():.2f}, {x[:, j].max():.2f}] rad, so the "
            f"shading and\nthe red curve hold where the path has that φ — at the crossings "
            f"(t = {ts} s).")


def _phi_panel(ax, reference, results=None, phi_slice=None, n=1401):
    """Platform orientation φ(t): desired (and tracked), crossings marked, the slice's φ."""
    t = np.linspace(reference.t_start, reference.t_end, n)
    x, _, _ = reference.cartesian(t)
    j = list(reference.mechanism.coordinate_names).index("phi")
    ax.plot(t, x[:, j], color="k", lw=2.0, label="desired φ")
    for name, res in (results or {}).items():
        col, lab = _style(name, "type2")
        m = res.n_valid
        ax.plot(res.t[:m], res.x[:m, j], color=col, lw=1.2, ls="--", label=f"tracked ({name})")
    if phi_slice is not None:
        ax.axhline(phi_slice, color="crimson", ls=":", lw=1.2,
                   label=f"φ of the slice shown = {phi_slice:.3f} rad")
    _mark_crossings(ax, reference.crossings, label=True, what="crossing")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("φ [rad]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", framealpha=0.85)
    ax.set_title("platform orientation φ(t): the rotation that carries the crossing",
                 fontsize=9)


@renamed_kwargs(robot="mechanism")
def trajectory_path_figure(traj, wmap, mechanism, path, title=None):
    """The Cartesian path to scale over the workspace with the type 2 curve (cf. Fig. 4);
    for the 3-RPR: the projection on (x, y) over the slice at the crossing's φ, and φ(t)."""
    rpr = _is_rpr(mechanism)
    if rpr:
        fig = plt.figure(figsize=(12, 7))
        gs = fig.add_gridspec(2, 2, width_ratios=[1.35, 1], height_ratios=[1, 1])
        ax = fig.add_subplot(gs[:, 0])
        axp = fig.add_subplot(gs[0, 1])
    else:
        fig, ax = plt.subplots(figsize=(7.5, 7))
    draw_workspace(ax, wmap, legend=False)
    lpjts = getattr(traj, "kind", "type2") == "lpjts"
    if lpjts:
        draw_dyad_circle(ax, mechanism)
    base = getattr(mechanism, "five_bar", mechanism)
    draw_base(ax, base)
    t = np.linspace(traj.t_start, traj.t_end, 1401)
    x, _, _ = traj.cartesian(t)
    if rpr:
        _draw_crossing_pose(ax, mechanism, traj)
    ax.plot(x[:, 0] * MM, x[:, 1] * MM, color="k", lw=1.6,
            label=f"reference path of {_pose_point(mechanism)}, projected on (x, y)" if rpr
            else "reference path")
    for c in traj.crossings:
        ax.plot(c.point[0] * MM, c.point[1] * MM, "x", color="crimson", ms=10, mew=2.5,
                label="crossing" if c is traj.crossings[0] else None)
    # arrows showing the direction of travel on each segment
    for seg in traj.segments:
        a, b = getattr(seg, "t_si", 0.5 * (seg.t0 + seg.tf)), getattr(seg, "t_so", 0.5 * (seg.t0 + seg.tf))
        tm = np.array([0.5 * (seg.t0 + a), 0.5 * (b + seg.tf)])
        xm, vm, _ = traj.cartesian(tm)
        for p, v in zip(xm, vm):
            v = v[:2]
            if np.linalg.norm(v) > 0:
                d = v / np.linalg.norm(v) * 6
                ax.annotate("", xy=(p[0] * MM + d[0], p[1] * MM + d[1]), xytext=(p[0] * MM, p[1] * MM),
                            arrowprops=dict(arrowstyle="->", color="k", lw=1.5))
    (x0, x1), (y0, y1) = _limits(_view_points(mechanism, traj, wmap, x[:, :2], show_links=rpr))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    handles, labels = ax.get_legend_handles_labels()
    if rpr:
        _phi_panel(axp, traj, phi_slice=wmap.phi)
        axl = fig.add_subplot(gs[1, 1])
        axl.axis("off")
        axl.legend(handles, labels, loc="upper center", ncol=1, fontsize=8.5, framealpha=0.9)
        axl.text(0.5, 0.42, _slice_note(traj, wmap.phi), transform=axl.transAxes, ha="center",
                 va="top", fontsize=8.5, color="0.2", wrap=True)
        ax.set_title(title or f"Reference '{traj.name}' ({_mech_name(mechanism)}): path of "
                     f"{_pose_point(mechanism)} projected on (x, y), "
                     f"to scale,\nover the workspace slice at the crossing's φ = {wmap.phi:.3f} rad "
                     "(aspects shaded)", fontsize=10)
    else:
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, fontsize=8)
        ax.set_title(title or f"Reference '{traj.name}': path to scale over the workspace "
                     "(aspects shaded)", fontsize=10)
    _save(fig, path, dpi=130)
    return path


def _groups(names, units, kind):
    """Columns of the time figure: (indices, symbol, position unit) per group of
    coordinates (``kind`` "x") or joints ("q") sharing a unit."""
    out = []
    for u in dict.fromkeys(units):
        idx = [j for j, v in enumerate(units) if v == u]
        if kind == "x":
            sym = "x" if u == "m" else ("φ" if "phi" in [names[j] for j in idx] else "angle")
        else:
            sym = "qa" if u == "rad" else "ρ"
        out.append((idx, sym, u))
    return out


def _dots(sym):
    """(sym, its first and second time derivative), e.g. x, ẋ, ẍ; qa, q̇a, q̈a."""
    head, tail = sym[0], sym[1:]
    return sym, head + "\u0307" + tail, head + "\u0308" + tail


def trajectory_time_figure(traj, path, n=1401):
    """Coordinates, joints and their derivatives against time, crossing instants marked:
    one column per group of coordinates sharing a unit (x, y in mm; φ in rad), then the
    actuated joints (angles in deg, lengths in mm)."""
    t = np.linspace(traj.t_start, traj.t_end, n)
    cart = traj.cartesian(t)
    joint = traj.joint(t)
    m = traj.mechanism
    cn, cu = list(m.coordinate_names), list(m.coordinate_units)
    jn, ju = list(m.joint_names), list(m.joint_units)
    cols = ([("x", g) for g in _groups(cn, cu, "x")] + [("q", g) for g in _groups(jn, ju, "q")])
    fig, axes = plt.subplots(3, len(cols), figsize=(5.5 * len(cols), 8), sharex=True,
                             squeeze=False)
    lpjts = getattr(traj, "kind", "") == "lpjts"
    for col, (what, (idx, sym, u)) in enumerate(cols):
        data = cart if what == "x" else joint
        names = cn if what == "x" else jn
        if u == "m":
            scale, units = (MM, MM, 1.0), ("mm", "mm/s", "m/s²")
        elif what == "x":          # a platform orientation: rad, like --phi and Fig. 4
            scale, units = (1.0, 1.0, 1.0), ("rad", "rad/s", "rad/s²")
        else:
            scale, units = (180 / np.pi, 180 / np.pi, 1.0), ("deg", "deg/s", "rad/s²")
        for row in range(3):
            ax = axes[row, col]
            for k, j in enumerate(idx):
                ax.plot(t, data[row][:, j] * scale[row], color=JOINT_COLORS[k % 6] if
                        len(cols) > 2 else None, label=_disp(names[j]))
            _mark_crossings(ax, traj.crossings, label=(row == 0),
                            what="LPJTS contact" if lpjts else "type 2 crossing")
            ax.set_ylabel(f"{_dots(sym)[row]} [{units[row]}]")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.legend(fontsize=8, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if len(cols) == 2:
        axes[0, 0].set_title("Cartesian reference")
    else:
        for col, (what, (idx, sym, u)) in enumerate(cols):
            if what == "x":
                axes[0, col].set_title(f"Cartesian reference: position of {_pose_point(m)}"
                                       if u == "m"
                                       else "Cartesian reference: platform orientation")
    axes[0, -1].set_title("joint-space image (IGM; eqs. 1, 26 solved with B)")
    what = "LPJTS contacts (dyad elbow flips)" if lpjts else "type 2 crossings"
    fig.suptitle(f"Reference '{traj.name}' — dashed: {what}", fontsize=11)
    _save(fig, path, dpi=120)
    return path


# --- closed-loop results -------------------------------------------------------------------

CTRL_STYLE = {"singular": ("tab:green", "singularity-robust CTC (eqs. 18, 38, 52)"),
              "singular-eq24": ("tab:olive", "singularity-robust CTC, paper's LPJTS form (eqs. 24, 41, 46–48)"),
              "classic": ("tab:red", "classical CTC (eq. 12)"),
              "pd": ("tab:purple", "PD + friction compensation"),
              "lqr": ("tab:blue", "singularity-robust LQR (Bordalba et al. 2018)"),
              "crossing": ("tab:orange", "crossing CTC: press through S, offset measured there")}
LPJTS_STYLE = dict(CTRL_STYLE, singular=("tab:green", "singularity-robust CTC, eqs. 20–21 form (41, projection on τ_d)"))


def _style(name, kind):
    return (LPJTS_STYLE if kind == "lpjts" else CTRL_STYLE).get(name, ("tab:gray", name))


@renamed_kwargs(mech="mechanism")
def draw_dyad_circle(ax, mechanism):
    """The dyad's stretched circle |x − C| = l31 + l32 (LPJTS locus of the platform) and C."""
    phi = np.linspace(0, 2 * np.pi, 721)
    c = np.asarray(mechanism.C)
    ax.plot((c[0] + mechanism.L * np.cos(phi)) * MM, (c[1] + mechanism.L * np.sin(phi)) * MM,
            color="darkorange", lw=2.0, label="LPJTS: dyad stretched (|x − C| = l31 + l32)")
    ax.plot(c[0] * MM, c[1] * MM, "^", color="darkorange", ms=8, mec="k", zorder=5)
    ax.annotate("C", (c[0] * MM, c[1] * MM), textcoords="offset points", xytext=(6, 4), fontsize=8)


def crossing_zoom_half(reference, window=0.05, factor=1.5, lo=0.003, hi=0.03):
    """Half-width (m) of a zoom on the crossing: ``factor`` × the largest (x, y) distance
    from the crossing point that the path reaches within ±``window`` s of a crossing,
    within [lo, hi], rounded up to the mm."""
    S = np.asarray(reference.crossings[0].point, float)[:2]
    d = 0.0
    for c in reference.crossings:
        t = np.clip(np.linspace(c.t_s - window, c.t_s + window, 201), reference.t_start,
                    reference.t_end)
        x, _, _ = reference.cartesian(t)
        d = max(d, float(np.max(np.linalg.norm(x[:, :2] - S, axis=1))))
    return float(np.clip(np.ceil(factor * d * MM) / MM, lo, hi))


def _zoom_image(ax, zoom_map):
    ax.images[0].remove()
    cmap = ListedColormap([ASPECT_COLORS[-1], "white", ASPECT_COLORS[1]])
    ext = (zoom_map.X[0, 0] * MM, zoom_map.X[0, -1] * MM, zoom_map.Y[0, 0] * MM,
           zoom_map.Y[-1, 0] * MM)
    ax.imshow(zoom_map.aspect, origin="lower", extent=ext, cmap=cmap, vmin=-1.5,
              vmax=1.5, interpolation="nearest", aspect="equal", zorder=0)


@renamed_kwargs(robot="mechanism")
def fig4_path(results, reference, wmap, mechanism, path, zoom_map=None, zoom_half=None):
    """Desired and tracked paths to scale with the type 2 curve, A, B, S (cf. Fig. 4).

    For the 3-RPR: the projection on (x, y) of B1's paths over the workspace slice at the
    crossing's φ (``wmap``), a zoom on the crossing (half-width ``zoom_half`` m, default
    :func:`crossing_zoom_half`) and φ(t) desired vs tracked."""
    kind = getattr(reference, "kind", "type2")
    rpr = _is_rpr(mechanism)
    t = np.linspace(reference.t_start, reference.t_end, 1401)
    xd, _, _ = reference.cartesian(t)
    if rpr:
        fig = plt.figure(figsize=(13, 7.6))
        gs = fig.add_gridspec(2, 2, width_ratios=[1.15, 1], height_ratios=[1.5, 1])
        axes = [fig.add_subplot(gs[:, 0]), fig.add_subplot(gs[0, 1])]
        axphi = fig.add_subplot(gs[1, 1])
    else:
        fig, axes = plt.subplots(1, 2, figsize=(13, 6.4), gridspec_kw={"width_ratios": [1.1, 1]})
    for k, ax in enumerate(axes):
        draw_workspace(ax, wmap, legend=False, label_points=(k == 0 and kind == "type2" and not rpr))
        if kind == "lpjts":
            draw_dyad_circle(ax, mechanism)
        if rpr and k == 0:
            _draw_crossing_pose(ax, mechanism, reference)
        ax.plot(xd[:, 0] * MM, xd[:, 1] * MM, color="k", lw=2.2,
                label=f"desired path of {_pose_point(mechanism)} (x, y)" if rpr else "desired path")
        for name, res in results.items():
            col, lab = _style(name, kind)
            n = res.n_valid
            ax.plot(res.x[:n, 0] * MM, res.x[:n, 1] * MM, color=col, lw=1.2, ls="--",
                    label=f"tracked: {lab} [{res.status}]")
        for c in reference.crossings:
            ax.plot(c.point[0] * MM, c.point[1] * MM, "x", color="crimson", ms=10, mew=2)
    base = getattr(mechanism, "five_bar", mechanism)
    draw_base(axes[0], base)
    vis = _view_points(mechanism, reference, wmap, xd[:, :2], show_links=rpr)
    (x0, x1), (y0, y1) = _limits(vis)
    axes[0].set_xlim(x0, x1)
    axes[0].set_ylim(y0, y1)
    if rpr:
        axes[0].set_title(f"Projection on (x, y), to scale, over the workspace slice at the "
                          f"crossing's\nφ = {wmap.phi:.3f} rad (aspects = sign of det A there; "
                          "the path itself rotates, see φ(t))", fontsize=10)
    else:
        axes[0].set_title("Paths to scale over the workspace (aspects shaded)", fontsize=10)
    S = reference.crossings[0].point * MM
    if zoom_half is None:
        entry = _entry(mechanism)
        zoom_half = (entry.zoom_half if entry is not None and entry.zoom_half is not None
                     else crossing_zoom_half(reference))
    zh = zoom_half * MM
    if zoom_map is not None:   # a finer map for the zoom, so the aspect boundary is smooth
        _zoom_image(axes[1], zoom_map)
    axes[1].set_xlim(S[0] - zh, S[0] + zh)
    if rpr:
        axes[1].set_ylim(S[1] - zh, S[1] + zh)
    else:
        axes[1].set_ylim(S[1] - zh / 3, S[1] + zh * 5 / 3)
    axes[1].set_title(f"Zoom on the crossing point (±{zh:.0f} mm)"
                      + (f", same slice φ = {wmap.phi:.3f} rad" if rpr else ""), fontsize=10)
    h, lab = axes[0].get_legend_handles_labels()
    if rpr:
        _phi_panel(axphi, reference, results, phi_slice=wmap.phi)
        fig.legend(h, lab, loc="lower center", ncol=3, fontsize=8.5, frameon=True)
        fig.suptitle(f"Fig. 4 — '{reference.name}' ({_mech_name(mechanism)}): desired and "
                     f"tracked paths of {_pose_point(mechanism)} "
                     "projected on (x, y); red curve = type 2 singularity of the slice at the "
                     "crossing's φ, × = crossing", fontsize=11)
        rect = (0, 0.10, 1, 0.96)
    else:
        fig.legend(h, lab, loc="lower center", ncol=2, fontsize=8.5, frameon=True)
        what = ("red curve = type 2 singularity" if kind == "type2" else
                "orange circle = LPJTS singularity of the dyad, red = the five-bar's type 2")
        fig.suptitle(f"Fig. 4 — '{reference.name}': desired and tracked end-effector paths; "
                     f"{what}, × = crossing", fontsize=11)
        rect = (0, 0.14, 1, 0.95)
    _save(fig, path, dpi=120, rect=rect)
    return path


def fig5(res, path, title=None):
    """Actuator efforts; σ and σ_s; joint tracking errors — against time (cf. Fig. 5).

    Efforts in N·m for revolute joints (rad), N for prismatic ones (m); errors in deg or mm
    (from ``res.config["joint_units"]``)."""
    n = res.n_valid
    t = res.t[:n]
    kind = res.config.get("kind", "type2")
    col, lab = _style(res.controller, kind)
    names, units = _joints(res)
    nj = res.tau_cmd.shape[1]
    sym, eu, what = _effort(units[0])
    escale, eunit = _error_scale(units[0])
    prismatic = units[0] == "m"
    outside = True            # legends beside the axes: a corner legend hid torque peaks
    observed = res.observed_mode is not None      # a run with a ModeObserver: its strip
    fig, axes = plt.subplots(4 if observed else 3, 1,
                             figsize=(12.5 if outside else 10, 10.6 if observed else 9),
                             sharex=True, gridspec_kw={"height_ratios": [1.4, 0.8, 1.2, 0.5]
                                                       [: 4 if observed else 3]})
    ax = axes[0]
    peak = np.nanmax(np.abs(res.tau_cmd[:n])) if n else 0
    for j in range(nj):
        s = _suffix(names[j])
        ax.plot(t, res.tau_cmd[:n, j], color=JOINT_COLORS[j % 6], lw=1.2,
                label=(f"{sym}{s}, leg {s} (controller output)" if prismatic
                       else f"{sym}{s} (controller output)"))
    if res.config.get("torque_limit_nm"):
        lim = res.config["torque_limit_nm"][0]
        ax.axhline(lim, color="k", ls=":", lw=1)
        ax.axhline(-lim, color="k", ls=":", lw=1,
                   label=f"{'force' if prismatic else 'torque'} limit ±{lim:g} {eu}")
    if peak > 20:
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel(f"{what} [{eu}]\n(symlog: linear within ±1)")
        if peak > 1e6:      # many decades: fewer ticks, none crowding 0 (±10⁰ would)
            top = int(np.ceil(np.log10(peak)))
            ks = list(range(max(3, int(np.ceil(top / 6))), top + 1, max(3, int(np.ceil(top / 6)))))
            ax.set_yticks([-10.0**k for k in ks[::-1]] + [0.0] + [10.0**k for k in ks])
    else:
        ax.set_ylabel(f"{what} [{eu}]")
    peaks = ", ".join(f"{np.nanmax(np.abs(res.tau_cmd[:n, j])):.3g}" for j in range(nj))
    ax.set_title(f"peak |{sym}| = {peaks} {eu}; largest step within ±50 ms "
                 f"of a crossing {res.metrics['max_effort_step_near_crossing']:.3g} {eu}",
                 fontsize=9)
    ax = axes[1]
    if kind == "lpjts":
        ax.plot(t, res.sigma_p[:n], color="tab:green", lw=1.5, label="σ_p (eq. 42)")
        ax.plot(t, res.sigma_sp[:n], color="k", lw=1.0, ls="--", label="σ_sp (LPJTS projection)")
        ax.plot(t, res.inv_kappa_Jd[:n], color="0.5", lw=0.9, label="1/κ(J_d) (estimate)")
    else:
        ax.plot(t, res.sigma[:n], color="tab:green", lw=1.5, label="σ (eq. 39)")
        ax.plot(t, res.sigma_s[:n], color="k", lw=1.0, ls="--", label="σ_s (eq. 52)")
        ax.plot(t, res.inv_kappa_A[:n], color="0.5", lw=0.9, label="1/κ(A) (estimate)")
    ax.set_ylim(-0.05, 1.1)
    ax.set_ylabel("blend / proximity")
    if not res.controller.startswith("singular") and res.controller != "crossing":
        ax.text(0.01, 0.5, ("σ_p, σ_sp" if kind == "lpjts" else "σ, σ_s") +
                " not used by this controller", transform=ax.transAxes,
                fontsize=8, color="0.3")
    ax = axes[2]
    for j in range(nj):
        q = _disp(names[j]) if prismatic else "q"
        ax.plot(t, res.error[:n, j] * escale, color=JOINT_COLORS[j % 6], lw=1.2,
                label=f"e{_suffix(names[j])} = {q}_t − {q}")
    ax.set_ylabel(f"{'leg-length' if prismatic else 'joint'} tracking error [{eunit}]")
    if observed:
        observed_mode_strip(axes[3], res)
        w = res.metrics.get("observer", {}).get("confident_wrong_samples")
        what = "dyad elbow" if kind == "lpjts" else "assembly"
        axes[3].set_title(f"{what}-mode observer (encoders and drive torques only): "
                          f"{w} confident wrong samples", fontsize=9)
    axes[-1].set_xlabel("t [s]")
    for a in axes[:3]:
        for i, c in enumerate(res.planned_crossings):
            a.axvline(c["t"], color="crimson", ls="--", lw=0.9,
                      label=f"planned {'type 2' if kind == 'type2' else 'LPJTS'} crossing"
                      if i == 0 else None)
        for i, e in enumerate(res.crossings):
            a.axvline(e.t, color="crimson", ls="-", lw=2.5, alpha=0.25,
                      label="actual crossing (plant)" if i == 0 else None)
        if res.stop is not None:
            a.axvline(res.stop["t"], color="tab:red", lw=1.6,
                      label="stop: the observer saw the crossing fail; braking at rest")
        a.grid(alpha=0.3)
        if outside:
            a.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=1)
        else:
            a.legend(fontsize=8, loc="upper right", ncol=2)
    status = "all crossings succeeded" if res.metrics["all_crossings_succeeded"] else "crossing FAILED"
    if n and res.status == "plant_failure":
        status += f" (plant state non-finite after t = {t[-1]:.3f} s)"
    mech = res.config.get("mechanism")
    # the paper's robots go unnamed (its Fig. 5); others say which robot it is
    entry = _entry(mech)
    who = f"{_mech_name(mech)}, " if entry is not None and entry.has_orientation else ""
    fig.suptitle(title or f"Fig. 5 — {who}{lab}, {res.config['control_rate_hz']:g} Hz control: "
                 f"status {res.status}, {status}", fontsize=11)
    _save(fig, path, dpi=120)
    return path


MODE_COLORS = {1: "tab:blue", -1: "tab:orange", 0: "0.85"}


def observed_mode_strip(ax, result, label=True):
    """Draw the observer's strip of a run on ``ax``: the plant's mode (top band), the
    observer's confident mode (bottom band; grey = undecided), the σ < 1 zones as a black
    band between them and the planned crossings dashed; a stop is drawn as a red line.
    Needs a Result of a run with an observer."""
    from matplotlib.patches import Patch
    if result.observed_mode is None:
        raise ValueError("observed_mode_strip needs a Result of a run with an observer "
                         "(simulate(..., observer=ModeObserver(...)))")
    n = result.n_valid
    t = result.t[:n]
    dt = float(t[1] - t[0]) if n > 1 else 1.0
    edges = np.concatenate([t - dt / 2, [t[-1] + dt / 2]]) if n else np.zeros(1)
    for y, series in ((1.0, result.assembly_mode[:n]), (0.0, result.observed_mode[:n])):
        k = 0
        while k < n:
            j = k
            while j + 1 < n and series[j + 1] == series[k]:
                j += 1
            ax.fill_between([edges[k], edges[j + 1]], y - 0.4, y + 0.4,
                            color=MODE_COLORS.get(int(series[k]), "0.85"), lw=0)
            k = j + 1
    kind = result.config.get("kind", "type2")
    sig = (result.sigma_p if kind == "lpjts" else result.sigma)[:n]
    below = np.isfinite(sig) & (sig < 1)
    k = 0
    while k < n:
        if below[k]:
            j = k
            while j + 1 < n and below[j + 1]:
                j += 1
            ax.fill_between([edges[k], edges[j + 1]], 0.45, 0.55, color="k", lw=0)
            k = j + 1
        else:
            k += 1
    for c in result.planned_crossings:
        ax.axvline(c["t"], color="k", lw=0.8, ls="--")
    if result.stop is not None:
        ax.axvline(result.stop["t"], color="tab:red", lw=1.6)
    ax.set_yticks([0, 1])
    what = "elbow" if kind == "lpjts" else "assembly"
    ax.set_yticklabels(["observed", f"plant {what}"])
    ax.set_ylim(-0.6, 1.6)
    if label:
        handles = [Patch(color=MODE_COLORS[1], label="mode +1"),
                   Patch(color=MODE_COLORS[-1], label="mode −1"),
                   Patch(color=MODE_COLORS[0], label="undecided"),
                   Patch(color="k", label="σ < 1 zone (band)")]
        if result.stop is not None:
            from matplotlib.lines import Line2D
            handles.append(Line2D([], [], color="tab:red", lw=1.6, label="stop"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8,
                  frameon=False)
    return ax


def _square_limits(points, margin=0.08, pad=0.008, top=0.0, bottom=0.0):
    """Axes limits (m) holding every finite row of ``points`` (k, 2) m with a margin
    (``margin`` of the larger span plus ``pad`` m; ``top``/``bottom`` of the span more
    above/below, room for the frame's text), made square so equal aspect fills a square
    axes."""
    P = np.asarray(points, float).reshape(-1, 2)
    P = P[np.all(np.isfinite(P), axis=1)]
    lo, hi = P.min(0), P.max(0)
    span = float(max(hi - lo))
    m = margin * span + pad
    lo, hi = lo - m, hi + m
    hi[1] += top * span
    lo[1] -= bottom * span
    c, half = (lo + hi) / 2, float(max(hi - lo)) / 2
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


@renamed_kwargs(robot="mechanism")
def crossing_animation(res, mechanism, wmap, path, fps=20, t_window=None, progress=None):
    """GIF of the mechanism (links to scale) moving through the crossings, aspects shaded,
    the current assembly mode and σ written on each frame.

    The axes hold the whole mechanism (base joints, every link of
    ``mechanism.link_polylines`` and the platform point) over the whole run, with a margin, at
    equal aspect, so no frame clips a link. For the 3-RPR the background is the workspace
    slice at the crossing's φ (``wmap``; the title says so) and the leg lines are drawn
    through the frame (concurrent at a type 2 singularity). ``progress(fraction)`` is
    called as frames are rendered."""
    from PIL import Image

    n = res.n_valid
    if n < 1:
        raise ValueError("the result holds no sample to animate")
    t = res.t[:n]
    t0, t1 = (t[0], t[-1]) if t_window is None else t_window
    frames = np.flatnonzero((t >= t0) & (t <= t1))
    if frames.size == 0:
        frames = np.array([max(0, n - 1)])
    dur = t[frames[-1]] - t[frames[0]]
    target = dur * fps * 2.5                          # 2.5× slow motion
    step = max(1, int(round(len(frames) / target))) if target > 0 else 1
    frames = frames[::step]
    kind = res.config.get("kind", "type2")
    rpr = _is_rpr(mechanism)
    five = getattr(mechanism, "five_bar", mechanism)
    dyad_run = kind == "lpjts" and res.qd is not None
    # the passive joints the run recorded (the plant's), else solved from (x, qa) per frame:
    # a declared robot's are solved numerically, 281 times for the 3-RRR's extent at 200 Hz
    qd = res.qd

    def links(k):
        return mechanism.link_polylines(res.x[k], res.qa[k], None if qd is None else qd[k])

    n_main = len(five.link_polylines(res.x[0], res.qa[0])) if five is not mechanism else None
    extent = [np.asarray(mechanism.fixed_points(), float) if dyad_run else
              np.asarray(five.fixed_points(), float), res.x[:n, :2], res.x_des[:n, :2]]
    for k in range(n):
        extent += [np.asarray(p, float) for p in links(k)]
    # the frame's text goes above the mechanism (type 2) or below it (LPJTS: the dyad is on top)
    room = {"bottom": 0.14} if dyad_run else {"top": 0.14}
    (x0, x1), (y0, y1) = _square_limits(np.concatenate([e.reshape(-1, 2) for e in extent]),
                                        **room)
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_workspace(ax, wmap, legend=False, label_points=False)
    draw_base(ax, five)
    ax.plot(res.x_des[:n, 0] * MM, res.x_des[:n, 1] * MM, color="k", lw=0.8, alpha=0.6)
    poly0 = links(frames[0])
    colors = ["k" if (n_main is None or i < n_main) else "darkorange" for i in range(len(poly0))]
    lines = [ax.plot([], [], "-o", color=c, lw=2.5, ms=5)[0] for c in colors]
    platform = None
    legs = []
    plat0 = _platform(poly0) if rpr else None
    rpr = rpr and plat0 is not None          # an oriented robot drawn with its platform
    if rpr:
        from matplotlib.patches import Polygon
        platform = Polygon(np.zeros((len(plat0), 2)), closed=True, fc="0.5", alpha=0.35,
                           ec="none", zorder=3)
        ax.add_patch(platform)
        # the line of each leg's last link (the leg on the 3-RPR, the distal link on the
        # 3-RRR): concurrent at a type 2 singularity
        legs = [ax.plot([], [], ":", color="0.2", lw=0.9, zorder=2)[0] for _ in _legs(poly0)]
        b1 = ax.annotate(_pose_mark(mechanism), (0, 0), textcoords="offset points",
                         xytext=(6, -12), fontsize=8, color="tab:green", zorder=9)
    txt = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9,
                  bbox=dict(fc="white", ec="0.6", alpha=0.9), zorder=10)
    if dyad_run:
        draw_dyad_circle(ax, mechanism)
        txt.set_position((0.02, 0.03))
        txt.set_va("bottom")
    ax.set_xlim(x0 * MM, x1 * MM)
    ax.set_ylim(y0 * MM, y1 * MM)
    trail, = ax.plot([], [], color="tab:green", lw=1.5)
    _, units = _joints(res)
    escale, eunit = _error_scale(units[0])
    emax = "°" if eunit == "deg" else f" {eunit}"
    if kind == "lpjts":
        ax.set_title("Five-bar with a passive dyad (orange) crossing the dyad's LPJTS\n"
                     "singularity (stretched circle), to scale; the dyad elbow flips", fontsize=9)
    elif rpr:
        what = "leg" if all(len(p) == 2 for p in _legs(poly0)) else "distal link"
        ax.set_title(f"{_mech_name(mechanism)} crossing its type 2 singularity, to scale; "
                     f"dotted: the {what} lines,\n"
                     "concurrent (or parallel) at the singularity. Background: the slice at the\n"
                     f"crossing's φ = {wmap.phi:.3f} rad (aspects, red type 2 curve), not at "
                     "the current φ", fontsize=8.5)
    else:
        ax.set_title("Five-bar crossing its type 2 singularity (red curve), to scale\n"
                     "blue/orange: the two aspects (assembly modes)", fontsize=9)
    L = 4 * max(x1 - x0, y1 - y0) * MM
    jphi = (list(res.config.get("coordinate_names") or []).index("phi")
            if rpr and "phi" in (res.config.get("coordinate_names") or []) else 2)

    def draw(k):
        x = res.x[k]
        for ln, pts in zip(lines, links(k)):
            pts = np.asarray(pts, float) * MM
            ln.set_data(pts[:, 0], pts[:, 1])
        trail.set_data(res.x[:k + 1, 0] * MM, res.x[:k + 1, 1] * MM)
        e = np.max(np.abs(res.error[k])) * escale
        if dyad_run:
            txt.set_text(f"t = {t[k]:.3f} s   dyad elbow mode {res.assembly_mode[k]:+d}\n"
                         f"σ_p = {res.sigma_p[k]:.2f}   |e| = {e:.2f}{emax}")
        elif rpr:
            polys = links(k)
            platform.set_xy(_platform(polys) * MM)
            for ln, leg in zip(legs, _legs(polys)):
                a, b = np.asarray(leg[-2], float) * MM, np.asarray(leg[-1], float) * MM
                u = b - a
                u = u / (np.linalg.norm(u) or 1.0)
                ln.set_data([a[0] - L * u[0], a[0] + L * u[0]], [a[1] - L * u[1], a[1] + L * u[1]])
            b1.xy = (x[0] * MM, x[1] * MM)
            txt.set_text(f"t = {t[k]:.3f} s   assembly mode {res.assembly_mode[k]:+d} "
                         f"(sign of det A)\nφ = {x[jphi]:.3f} rad   σ = {res.sigma[k]:.2f}, "
                         f"σ_s = {res.sigma_s[k]:.2f}   |e| = {e:.2f}{emax}")
        else:
            txt.set_text(f"t = {t[k]:.3f} s   assembly mode {res.assembly_mode[k]:+d}\n"
                         f"σ = {res.sigma[k]:.2f}, σ_s = {res.sigma_s[k]:.2f}   "
                         f"|e| = {e:.2f}{emax}")
        return lines + legs + [trail, txt]

    # the still part (workspace, base, path, titles) is drawn once; each frame restores it and
    # draws only what moves, in z-order (blitting: the GIF took 4.9 s redrawing everything at
    # every frame); the same 480 × 480 frames at 80 dpi
    fig.set_dpi(80)
    moving = lines + legs + [trail, txt] + ([platform, b1] if rpr else [])
    for a in moving:
        a.set_animated(True)
    fig.canvas.draw()
    still = fig.canvas.copy_from_bbox(fig.bbox)
    moving.sort(key=lambda a: a.get_zorder())
    images = []
    for i, k in enumerate(frames):
        draw(k)
        fig.canvas.restore_region(still)
        for a in moving:
            ax.draw_artist(a)
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())).convert("RGB"))
        if progress is not None:
            progress((i + 1) / len(frames))
    plt.close(fig)
    # one palette for every frame, from the first, middle and last ones side by side (Pillow
    # otherwise builds a palette per frame: 2.2 s of the GIF's 4.6 s), each frame mapped to it
    # (octree: 0.3 s for the 71 frames, mean error 1.1 levels of 255)
    picks = [images[0], images[len(images) // 2], images[-1]]
    board = Image.new("RGB", (sum(im.width for im in picks), picks[0].height))
    for i, im in enumerate(picks):
        board.paste(im, (i * picks[0].width, 0))
    palette = board.quantize(colors=256, method=Image.Quantize.FASTOCTREE,
                             dither=Image.Dither.NONE)
    frames_p = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    frames_p[0].save(path, format="GIF", save_all=True, append_images=frames_p[1:],
                     duration=int(1000 / fps), loop=0)
    return path
