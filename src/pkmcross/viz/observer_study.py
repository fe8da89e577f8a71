"""The observer study's figure (:mod:`pkmcross.experiments.observer_study` returns the
data)."""

from __future__ import annotations

import numpy as np

from pkmcross.simulation.metrics import OBSERVER_DEADLINE_S
from pkmcross.viz.plotting import observed_mode_strip

__all__ = ["study_figure"]


def study_figure(summary, path, example=None):
    """The study's figure: verdicts per family, decision delays, confusion matrix, stop
    outcomes, and (``example``, a Result) one run's observed-mode strip."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = summary["trials"]
    cr = [dict(c, family=r["family"]) for r in rows for c in r["crossings"]]
    fams = list(summary["counts"]["by_family"])
    ex = example is not None
    fig = plt.figure(figsize=(14, 11 if ex else 8.5))
    gs = fig.add_gridspec(3 if ex else 2, 3, height_ratios=[1.2, 1.0, 0.6][: 3 if ex else 2],
                          hspace=0.62, wspace=0.35)
    # (a) verdicts per family, succeeded and failed crossings side by side
    ax = fig.add_subplot(gs[0, :2])
    cats = [("mode named correctly within the deadline", "tab:green"),
            ("'still singular' at the deadline (true)", "tab:olive"),
            ("undecided or late", "0.72"), ("wrong", "tab:red")]
    top = 1
    for i, f in enumerate(fams):
        for j, ok in enumerate((True, False)):
            fc = [c for c in cr if c["family"] == f and c["success"] == ok]
            wrong = [c for c in fc if c["observed_mode_after"] != 0
                     and c["observed_mode_after"] != c["true_mode_after"]]
            good = sum(c["correct"] for c in fc)
            still = sum(c.get("verdict") == "still singular" and bool(c.get("verdict_correct"))
                        for c in fc)
            vals = [good, still, len(fc) - good - still - len(wrong), len(wrong)]
            x = i * 3 + j
            bottom = 0
            for (name, col), v in zip(cats, vals):
                ax.bar(x, v, bottom=bottom, color=col, width=0.85,
                       label=name if (i == 0 and j == 0) else None,
                       hatch=None if ok else "//", edgecolor="k", lw=0.4)
                bottom += v
            ax.text(x, bottom, f"{len(fc)}", ha="center", va="bottom", fontsize=7)
            top = max(top, bottom)
    ax.set_ylim(0, top * 1.32)
    ax.set_xticks([i * 3 + j for i in range(len(fams)) for j in (0, 1)])
    ax.set_xticklabels(["ok", "failed"] * len(fams), fontsize=7)
    for i, f in enumerate(fams):
        ax.text(i * 3 + 0.5, -0.13, f.replace("-", "-\n", 1), ha="center", va="top",
                fontsize=8, transform=ax.get_xaxis_transform())
    ax.set_ylabel("crossings")
    a = summary["accuracy"]
    ar = a["after_robot_zone"]
    kinds = "; ".join(f"{k} {v['correct']}/{v['of']}" for k, v in a.get("by_kind", {}).items())
    tv = summary.get("three_verdicts", {})
    three = "; ".join(f"{k} {v['correct']}/{v['of']}" for k, v in tv.items()
                      if k not in ("note", "all") and v["of"])
    ax.set_title(f"(a) verdict per crossing (hatched: failed), {OBSERVER_DEADLINE_S * 1e3:.0f} ms "
                 f"after the planned σ < 1 zone: a mode named correctly {a['correct']}/{a['of']} "
                 f"({kinds});\nwith 'still singular', {three}; a mode named correctly "
                 f"from the robot's own exit from σ < 1: {ar['correct']}/{ar['of']}",
                 fontsize=10)
    ax.legend(fontsize=8, loc="upper left", ncol=2, framealpha=0.9)
    # (b) confusion matrix
    ax = fig.add_subplot(gs[0, 2])
    cm = np.asarray(summary["confusion_matrix"]["counts"], float)
    ax.imshow(cm, cmap="Blues", vmin=0, vmax=max(1.0, cm.max()))
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(j, i, f"{int(cm[i, j])}", ha="center", va="center", fontsize=12,
                    color="w" if cm[i, j] > 0.6 * cm.max() else "k")
    ax.set_xticks(range(3))
    ax.set_xticklabels(["crossed", "not\ncrossed", "undecided"], fontsize=8)
    ax.set_yticks(range(2))
    ax.set_yticklabels(["crossed", "not\ncrossed"], fontsize=8)
    ax.set_xlabel("observer (first confident decision after the zone)", fontsize=8)
    ax.set_ylabel("plant", fontsize=8)
    ax.set_title("(b) confusion matrix (crossings)", fontsize=10)
    # (c) decision delays: distribution function
    ax = fig.add_subplot(gs[1, :2])
    n = len(cr)
    never = sum(c["decision_delay"] is None for c in cr)
    curves = (("decision_delay", "tab:blue", "after the planned σ < 1 zone (the reference's)"),
              ("decision_delay_after_robot_zone", "tab:purple",
               "after the robot's own σ < 1 zone (σ at the plant's pose)"))
    hi = 2 * OBSERVER_DEADLINE_S * 1e3
    for key, color, label in curves:
        d = np.sort([c[key] for c in cr if c.get(key) is not None]) * 1e3
        if not d.size:
            continue
        hi = max(hi, float(d.max()) * 1.05)
        xs = np.concatenate([[0.0], d, [hi]])
        ys = np.concatenate([[0.0], np.arange(1, d.size + 1), [d.size]]) / max(n, 1) * 100
        ax.step(xs, ys, where="post", color=color, lw=1.8, label=f"decided, counted {label}")
    ax.set_xlim(-1, hi)
    ax.axvline(OBSERVER_DEADLINE_S * 1e3, color="tab:red", ls="--", lw=1.2,
               label=f"target {OBSERVER_DEADLINE_S * 1e3:.0f} ms")
    ax.axhline(100.0, color="0.5", lw=0.8, ls=":")
    ax.set_ylim(0, 104)
    ax.set_xlabel("decision delay after the σ < 1 zone ends [ms] (0: decided by then)")
    ax.set_ylabel("crossings decided [%]")
    dd = summary["decision_delays"]
    med = "–" if dd["median"] is None else f"{dd['median'] * 1e3:.1f}"
    p95 = "–" if dd["p95"] is None else f"{dd['p95'] * 1e3:.1f}"
    ax.set_title(f"(c) decision delays: median {med} ms, 95th percentile {p95} ms; "
                 f"{dd['over_deadline_or_never']} of {n} over the target ({never} never "
                 "decided before the next zone)", fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    # (d) stop outcomes
    ax = fig.add_subplot(gs[1, 2])
    st = summary["stop"]
    names = ["runs left in\nanother mode", "stopped", "at rest", "in observed\nmode",
             "within torque\nlimit"]
    vals = [st["runs_left_in_another_mode"], st["stopped"], st["at_rest"],
            st["in_observed_mode"], st["within_torque_limit"]]
    ax.barh(range(len(vals))[::-1], vals, color=["0.6", "tab:blue", "tab:green", "tab:green",
                                                 "tab:green"])
    for i, v in enumerate(vals):
        ax.text(v, len(vals) - 1 - i, f" {v}", va="center", fontsize=9)
    ax.set_yticks(range(len(vals))[::-1])
    ax.set_yticklabels(names, fontsize=8)
    ax.set_xlim(0, max(vals + [1]) * 1.25)
    ax.set_xlabel("runs", fontsize=8)
    ax.set_title(f'(d) on_failed_crossing="stop" ({st["runs_failed_by_timing_only"]} more '
                 "runs failed\nby timing only, ended in the planned mode)", fontsize=9)
    cw = summary["confident_wrong_decisions"]
    fig.text(0.01, 0.005,
             f"confident wrong decisions: {cw['at_decision']} at a crossing's decision, "
             f"{cw['wrong_samples']} samples in {cw['runs_with_any_wrong_sample']} runs.  "
             f"{summary['counts']['succeeded']} crossings succeeded, "
             f"{summary['counts']['failed']} failed ({summary['counts']['trials']} runs, seed "
             f"{summary['seed']}).", fontsize=9)
    if ex:
        ax = fig.add_subplot(gs[2, :2])
        observed_mode_strip(ax, example)
        ax.set_xlabel("t [s]")
        tr = example.config.get("trial", {})
        st_ = ", ".join(f"{k} {v:g}" for k, v in tr.get("settings", {}).items())
        m = example.metrics
        what = ("every crossing succeeded" if m.get("all_crossings_succeeded") else
                "a crossing failed")
        if example.stop is not None:
            s = example.stop
            what += (f"; the observer saw mode {s['observed_mode']:+d} where {s['planned_mode']:+d}"
                     f" was planned: stopped at t = {s['t']:.2f} s (red), "
                     f"{'at rest' if s.get('at_rest') else 'NOT at rest'}")
        ax.set_title(f"(e) one run: {tr.get('family', '')} ({st_}) — {what}\nplant and "
                     "observed mode, planned crossings dashed", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
