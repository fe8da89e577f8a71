"""Figure of the threshold trade-off (issue 13): what a :class:`~pkmcross.control.thresholds.
ThresholdChoice` predicts, drawn against 1/κ along the path and against the threshold.

Reads the choice only; nothing here computes a model. Errors are drawn in degrees for
revolute joints and mm for prismatic ones, efforts in N·m or N.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pkmcross.viz.plotting import _save

__all__ = ["trade_off_figure", "envelope"]

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")


def envelope(x, y, bins: int = 60, lo: float = 1e-4):
    """Upper envelope of samples (x, y) over log-spaced bins of x: the largest y the path
    shows at each distance to the singularity. Returns (centres, maxima) of the non-empty
    bins."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = np.maximum(x[ok], lo), y[ok]
    if x.size == 0:
        return np.zeros(0), np.zeros(0)
    edges = np.geomspace(max(lo, x.min()), max(x.max(), lo * 1.0001), bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    c, m = [], []
    for i in range(bins):
        sel = idx == i
        if np.any(sel):
            c.append(np.sqrt(edges[i] * edges[i + 1]))
            m.append(y[sel].max())
    return np.asarray(c), np.asarray(m)


def _units(choice):
    ju = choice.units["joint"][0]
    eff = choice.units["effort"][0]
    err_k, err_u = (1e3, "mm") if ju == "m" else (180 / np.pi, "deg")
    acc_u = "m/s²" if ju == "m" else "rad/s²"
    return eff, err_k, err_u, acc_u


def _pick_alternatives(choice):
    """The chosen candidate and a few others to compare: about ε/2.5, 2.5ε and 0.1."""
    eps = choice.trade_off["eps_p" if choice.kind == "lpjts" else "eps"]
    k0 = int(np.argmin(np.abs(eps - (choice.eps_p if choice.kind == "lpjts" else choice.eps))))
    want = [eps[k0] / 2.5, eps[k0] * 2.5, 0.1]
    ks = [k0]
    for w in want:
        k = int(np.argmin(np.abs(np.log(eps) - np.log(w))))
        if k not in ks:
            ks.append(k)
    return ks, k0


def trade_off_figure(choice, path, title: str | None = None):
    """Write the three-panel trade-off figure of ``choice`` to ``path`` (format from the
    extension):

    (a) predicted peak effort |τ_ref| + torque excess against 1/κ (upper envelope over
        the path), for the chosen thresholds and alternatives, with the budget;
    (b) predicted model error (acceleration the model fails to produce) against 1/κ;
    (c) over every candidate ε: the predicted peak effort and the tracking error the
        thresholds cause, the admissible candidates marked, the choice highlighted.
    """
    eff, err_k, err_u, acc_u = _units(choice)
    lp = choice.kind == "lpjts"
    sym, sym_s = ("ε_p", "ε_sp") if lp else ("ε", "ε_s")
    kname = "1/κ(J_d)" if lp else "1/κ(A)"
    budget = choice.inputs.get("torque_budget")
    ks, k0 = _pick_alternatives(choice)
    fig, axes = plt.subplots(1, 3, figsize=(17.0, 6.0))
    ax_t, ax_d, ax_c = axes
    dmax = 0.0
    for i, k in enumerate(ks):
        p = choice.candidates[k]
        x = p.inv_kappa_Jd if lp else p.inv_kappa_A
        e1 = p.eps_p if lp else p.eps
        e2 = p.eps_sp if lp else p.eps_s
        lab = f"{sym} = {e1:.3g}, {sym_s} = {e2:.3g}" + ("  (chosen)" if k == k0 else "")
        lw, col = (2.6, "black") if k == k0 else (1.4, _COLORS[i % len(_COLORS)])
        cx, ty = envelope(x, (np.abs(p.tau_ref) + p.torque_excess).max(axis=1))
        ax_t.plot(cx, ty, color=col, lw=lw, label=lab)
        cx, dy = envelope(x, p.model_error.max(axis=1))
        dmax = max(dmax, float(dy.max()) if dy.size else 0.0)
        ax_d.plot(cx, dy, color=col, lw=lw)
    cx, ry = envelope(choice.inv_kappa, np.abs(choice.prediction.tau_ref).max(axis=1))
    ax_t.plot(cx, ry, color="0.45", lw=1.3, ls=":", label="the reference's own |τ_ref|")
    e1 = choice.eps_p if lp else choice.eps
    e2 = choice.eps_sp if lp else choice.eps_s
    for ax in (ax_t, ax_d):
        marks = {}
        for v, ls, name in ((e1, "--", sym), (2 * e1, "--", f"2{sym}"), (e2, ":", sym_s),
                            (2 * e2, ":", f"2{sym_s}")):
            key = round(float(np.log(v)), 6)
            ls0, names = marks.get(key, (ls, []))
            marks[key] = (ls0, names + [name])
        for key, (ls, names) in marks.items():
            v = float(np.exp(key))
            ax.axvline(v, color="0.35", ls=ls, lw=0.9)
            ax.text(v, 0.02, " " + " = ".join(names) + " ", transform=ax.get_xaxis_transform(),
                    rotation=90, va="bottom", ha="right", fontsize=8, color="0.25")
        ax.set_xscale("log")
        ax.set_xlabel(f"{kname} at the reference state (0 = singular)")
        ax.grid(True, which="both", alpha=0.25)
    if budget is not None:
        ax_t.axhline(max(budget), color="tab:red", lw=1.4,
                     label=f"torque budget {max(budget):g} {eff}")
    ax_t.set_yscale("log")
    ax_t.set_ylabel(f"predicted bound on |commanded effort| [{eff}]")
    ax_t.set_title("(a) peak effort |τ_ref| + torque excess, worst joint,\n"
                   "worst sample of the path at each 1/κ", fontsize=10)
    ax_d.set_yscale("symlog", linthresh=max(dmax, 1e-9) * 1e-3)
    ax_d.set_ylim(0, max(dmax, 1e-9) * 2)
    ax_d.set_ylabel(f"predicted model error |q̈a − u| [{acc_u}]")
    ax_d.set_title("(b) acceleration the model fails to produce (0 on the classical\n"
                   f"model, 1/κ > 2{sym}), worst joint and sample at each 1/κ", fontsize=10)
    fig.legend(*ax_t.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=9,
               bbox_to_anchor=(0.34, 0.0), frameon=False)

    tr = choice.trade_off
    eps = tr["eps_p" if lp else "eps"]
    pk = tr["peak_torque"].max(axis=1)
    te = tr["peak_threshold_error"].max(axis=1) * err_k
    adm = tr["admissible"]
    ax_c.plot(eps, pk, "-", color="tab:blue", lw=1.5, label="peak |effort| bound")
    ax_c.plot(eps[adm], pk[adm], "o", color="tab:blue", ms=5, label="admissible (rule)")
    ax_c.plot(eps[~adm], pk[~adm], "x", color="tab:blue", ms=6, label="refused by the rule")
    if budget is not None:
        ax_c.axhline(max(budget), color="tab:red", lw=1.4, label=f"budget {max(budget):g} {eff}")
    ax_c.set_xscale("log")
    ax_c.set_yscale("log")
    ax_c.set_xlabel(f"candidate {sym} (with {sym_s} = {sym}/2)")
    ax_c.set_ylabel(f"predicted peak |effort| [{eff}]", color="tab:blue")
    ax_c.grid(True, which="both", alpha=0.25)
    ax2 = ax_c.twinx()
    ax2.plot(eps, te, "-s", color="tab:green", ms=3, lw=1.2,
             label=f"tracking error the thresholds cause [{err_u}]")
    ax2.set_yscale("symlog", linthresh=max(float(te.max()), 1e-9) * 1e-3)
    ax2.set_ylim(0, max(float(te.max()), 1e-9) * 2)
    ax2.set_ylabel(f"peak tracking error the thresholds cause [{err_u}]", color="tab:green")
    ax_c.axvline(e1, color="black", lw=2.0, label=f"chosen {sym} = {e1:.3g}")
    h1, l1 = ax_c.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax_c.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13),
                ncol=2, frameon=False)
    ax_c.set_title("(c) the trade-off over the candidates", fontsize=10)
    status = "feasible" if choice.feasible else f"NOT feasible: {choice.reason}"
    inp = choice.inputs
    sub = (f"model error ±{inp['model_error']:.0%}, {inp['rate_hz']:g} Hz, "
           f"kp = {inp['kp'][0]:g}, kd = {inp['kd'][0]:g}, sensor noise "
           f"{inp['position_noise_std']:.2g} (joint units), safety {inp['safety']:g}")
    fig.suptitle((title or f"Threshold choice: {sym} = {e1:.3g}, {sym_s} = {e2:.3g} ({status})")
                 + "\n" + sub, fontsize=11)
    _save(fig, path, dpi=110, rect=(0, 0.07, 1, 1))     # laid out tight, measured once
    return path
