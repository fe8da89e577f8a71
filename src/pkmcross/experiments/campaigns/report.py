"""The report of a campaign directory: ``summary.md`` and PNG figures, written into DIR.

* success rate (all planned crossings made, status ok or saturated) per cell and per value
  of each gridded factor, with Wilson 95 % score intervals;
* ``success_heatmap.png``, ``peak_tau_heatmap.png`` and ``peak_error_heatmap.png``: success
  rate, median peak |τ| and median peak joint error over two factors (default: the first two
  gridded ones; one panel per value of the other gridded factors when there are at most six,
  else pooled); a factor that is not gridded is binned into six bins of equal width; with a
  single gridded factor, ``success_by_factor.png`` instead;
* ``hist_peak_tau.png`` and ``hist_peak_error.png``: per joint, successes and failures;
* what the failures have in common: for every factor and drawn error that varies, the
  area under the ROC curve of the value (and of its magnitude) separating failed from
  successful trials (0.5: no association), with ``failure_factors.png`` for the strongest;
* the worst trials (failed first, then the largest peak errors) with the exact ``pkmcross
  campaign replay DIR TRIAL_ID`` command of each.

``summary.md`` is written anew every time. The figures are drawn again only when what they
are drawn from changed: ``report.json`` records the fingerprint of their inputs (the bytes of
every stored chunk file, the configuration, the heatmap factors, this module's source, the
pkmcross and matplotlib versions) and the SHA-256 of each figure written; a report whose
fingerprint and figures match it keeps them. ``report.json`` is removed before any figure is
touched and written after the last one, so it never vouches for a half-drawn set.
"""

from __future__ import annotations

import hashlib
import json
import math
import shlex
from pathlib import Path

import numpy as np

from pkmcross.core.io import atomic_path, write_json, write_text
from pkmcross.experiments.campaigns.config import CampaignConfig
from pkmcross.experiments.campaigns.run import reconcile_runs
from pkmcross.experiments.campaigns.store import CampaignStore, StoreError
from pkmcross.experiments.campaigns.trial import context_for, metric_units

__all__ = ["wilson", "write_report", "load", "check_heatmap", "failure_association",
           "error_association", "FIGURES", "REPORT_STATE"]

Z95 = 1.959963984540054
#: the figures a report may write, in its output directory
FIGURES = ("success_heatmap.png", "peak_tau_heatmap.png", "peak_error_heatmap.png",
           "success_by_factor.png",
           "hist_peak_tau.png", "hist_peak_error.png", "failure_factors.png")
#: what the figures of DIR were drawn from (see the module docstring)
REPORT_STATE = "report.json"
#: raised when the figures change for a reason the fingerprint does not see
_FIGURES_FORMAT = 1


def wilson(k: int, n: int, z: float = Z95) -> tuple:
    """Wilson score interval (lo, hi) of a proportion k/n (95 % for the default z);
    (0, 1) when n = 0.

    >>> [round(v, 4) for v in wilson(20, 20)]
    [0.8389, 1.0]
    """
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z / d * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, c - h), min(1.0, c + h)


# --------------------------------------------------------------------------- data

class Data:
    """The stored rows as columns (numpy arrays), sorted by (cell, trial), one per id."""

    def __init__(self, table):
        cols = {}
        for name in table.column_names:
            col = table[name]
            if str(col.type).startswith("list"):
                cols[name] = np.array(col.to_pylist(), dtype=object)
            else:
                cols[name] = col.to_numpy(zero_copy_only=False)
        order = np.lexsort((cols["trial"], cols["cell"]))
        cols = {k: v[order] for k, v in cols.items()}
        _, first = np.unique(cols["trial_id"], return_index=True)
        keep = np.sort(first)
        self.n_duplicates = len(cols["trial_id"]) - len(keep)
        self.cols = {k: v[keep] for k, v in cols.items()}
        self.n = len(keep)

    def __getitem__(self, k):
        return self.cols[k]

    def __contains__(self, k):
        return k in self.cols


def load(path, warnings=None, digest=None):
    """(config, description, Data or None, store) of the campaign directory ``path``.

    Chunks that cannot be read are left out, each named in ``warnings`` (a list, appended
    to) with what to do; ``digest`` (hashlib) is updated with the chunk files read (see
    :meth:`~pkmcross.experiments.campaigns.store.CampaignStore.read`); runs that ``campaign.json`` says are running while no process
    holds the directory's lock (killed) are recorded as interrupted, with the stored count
    (see :func:`pkmcross.experiments.campaigns.run.reconcile_runs`)."""
    store = CampaignStore(path)
    meta = store.meta() if store.path.is_dir() else None
    if meta is None:
        raise StoreError(f"{path} is not a campaign directory (no campaign.json)")
    cfg = CampaignConfig.from_dict(meta["config"])
    warnings = [] if warnings is None else warnings
    table, bad = store.read(skip_unreadable=True, digest=digest)
    data = None if table is None else Data(table)
    if store.legacy_chunks:
        warnings.append(f"{len(store.legacy_chunks)} chunk(s) were written by an earlier "
                        "pkmcross with units in their metric column names "
                        "(peak_abs_tau_nm.*, peak_error_rad.*, final_position_error_m, …): "
                        "read under today's names (peak_abs_effort.*, peak_error.*, "
                        "final_position_error, …)")
    if bad:
        warnings.append(f"{len(bad)} chunk(s) are unreadable and left out of this report: "
                        f"{', '.join(str(f) for f in bad)}; delete each and run the same "
                        "`pkmcross campaign run` again (or with --resume): the trials they "
                        "held are run again")
    n = 0 if data is None else data.n
    running = [r for r in meta.get("runs", []) if r.get("status") == "running"]
    if running:
        if store.try_lock():                      # no live run: the run was killed
            try:
                reconcile_runs(store, meta, n)
            finally:
                store.unlock()
            r = running[-1]
            warnings.append(f"the run started {r.get('started')} was interrupted: it ended "
                            f"without recording its end (killed?); {n}/{cfg.n_trials} trials "
                            "stored (run the same command again to continue)")
        else:
            warnings.append(f"a run is in progress in {store.path} (it holds the lock): this "
                            f"report shows the {n}/{cfg.n_trials} trials stored so far")
    return cfg, meta, data, store


def _units(cfg: CampaignConfig):
    """(J 'rad' | 'm', E 'nm' | 'n'): the joint and effort units of the campaign's mechanism
    (the metric columns carry none in their names)."""
    ju = context_for(cfg).model.joint_units[0]
    return ("m", "n") if ju == "m" else ("rad", "nm")


def _joints(names, base):
    return [n.split(".", 1)[1] for n in names if n.startswith(base + ".")]


def check_heatmap(names, cfg: CampaignConfig, pair):
    """Refuse heatmap factors that are not numeric or text columns of the rows
    (ValueError naming them and the choices)."""
    allowed = [n for n in names if n.split(".")[0] in
               ("plant", "controller", "loop", "sensor", "plant_error_fraction",
                "geometry_error_m", "drawn", "effective")]
    for x in pair:
        if x not in allowed:
            import difflib
            near = difflib.get_close_matches(x, allowed, n=1)
            raise ValueError(f"--heatmap: {x!r} is not a factor of the campaign; expected one "
                             f"of its factor columns (e.g. {', '.join(allowed[:4])}, …)"
                             + (f"; did you mean {near[0]}?" if near else ""))
    if pair[0] == pair[1]:
        raise ValueError(f"--heatmap needs two different factors, got {pair[0]} twice")


def _levels(data: Data, cfg: CampaignConfig, key, max_levels=8):
    """(index per row, labels) of a factor for grouping: the grid values of a gridded
    factor, the distinct values of one with few, else six bins of equal width."""
    v = data[key]
    f = cfg.factor(key)
    if f is not None and f.mode in ("grid", "choice", "value"):
        vals = list(f.values)
        idx = np.array([_find(vals, x) for x in v])
        return idx, [_label(x) for x in vals]
    uniq = _unique(v)
    if len(uniq) <= max_levels or v.dtype.kind not in "fi":
        idx = np.array([_find(uniq, x) for x in v])
        return idx, [_label(x) for x in uniq]
    fin = v[np.isfinite(v)]
    edges = np.linspace(fin.min(), fin.max(), 7)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, len(edges) - 2)
    labels = [f"[{edges[i]:.3g}, {edges[i + 1]:.3g}" + ("]" if i == len(edges) - 2 else ")")
              for i in range(len(edges) - 1)]
    return idx, labels


def _unique(v):
    out = []
    for x in v:
        if not any(_eq(x, y) for y in out):
            out.append(x)
    try:
        return sorted(out)
    except TypeError:
        return out


def _eq(a, b):
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _find(vals, x):
    for i, y in enumerate(vals):
        if _eq(_py(x), _py(y)):
            return i
    return -1


def _py(x):
    return x.item() if isinstance(x, np.generic) else x


def _label(x) -> str:
    x = _py(x)
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "none"
    if isinstance(x, float):
        return str(int(x)) if x.is_integer() and abs(x) < 1e7 else f"{x:.4g}"
    return str(x)


def _short(key: str) -> str:
    return key.replace("plant_error_fraction.", "plant err ").replace(
        "geometry_error_m.", "geom err [m] ").replace("drawn.", "").replace("controller.", "") \
        .replace("loop.", "").replace("sensor.", "")


# --------------------------------------------------------------------------- statistics

def _ok(data):
    return data["crossings_ok"].astype(bool)


def _group_stats(data, mask, E, J):
    ok = _ok(data)[mask]
    n, k = int(mask.sum()), int(ok.sum())
    lo, hi = wilson(k, n)
    tau = data["peak_abs_effort_max"][mask]
    err = data["peak_error_max"][mask]
    return {"n": n, "k": k, "rate": k / n if n else float("nan"), "lo": lo, "hi": hi,
            "tau": float(np.nanmedian(tau)) if n and np.isfinite(tau).any() else float("nan"),
            "err": float(np.nanmedian(err)) if n and np.isfinite(err).any() else float("nan")}


def _rank(x):
    """Ranks 1..n of x with ties averaged."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    xs = x[order]
    i = 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1
        i = j + 1
    return ranks


def _auc(x, fail, strata):
    """P(x_fail > x_ok) + ½ P(tie) over the (failed, successful) pairs of the same
    stratum (cell), NaNs dropped: a gridded factor that drives the failure rate does not
    make every other factor look associated with it."""
    good = np.isfinite(x)
    x, fail, strata = x[good], fail[good], strata[good]
    u_sum, pairs = 0.0, 0
    for c in np.unique(strata):
        m = strata == c
        nf, ns = int(fail[m].sum()), int((~fail[m]).sum())
        if nf == 0 or ns == 0:
            continue
        u_sum += _rank(x[m])[fail[m]].sum() - nf * (nf + 1) / 2
        pairs += nf * ns
    return float(u_sum / pairs) if pairs else float("nan")


def _spearman(x, y, strata):
    """Rank correlation of x and y within strata (cells), pooled."""
    good = np.isfinite(x) & np.isfinite(y)
    x, y, strata = x[good], y[good], strata[good]
    sxy = sxx = syy = 0.0
    for c in np.unique(strata):
        m = strata == c
        if m.sum() < 3:
            continue
        rx, ry = _rank(x[m]), _rank(y[m])
        rx, ry = rx - rx.mean(), ry - ry.mean()
        sxy += float((rx * ry).sum())
        sxx += float((rx**2).sum())
        syy += float((ry**2).sum())
    d = math.sqrt(sxx * syy)
    return sxy / d if d > 0 else float("nan")


_FACTOR_PREFIXES = ("plant", "controller", "loop", "sensor", "plant_error_fraction",
                    "geometry_error_m", "drawn", "effective")


def _inert_parameters(cfg: CampaignConfig) -> list:
    """Dynamic parameters that are zero in the plant before its relative error (so the
    error changes nothing): zero in the model, unless given a distal mass."""
    model = context_for(cfg).model
    zero = [nm for nm in model.dynamic_parameter_names if _param_value(model, nm) == 0.0]
    dm = cfg.factor("plant.distal_mass_kg")
    if dm is not None and any(v for v in dm.values):
        zero = [z for z in zero if z not in ("m12", "m22", "I12", "I22")]
    return zero


def _factor_columns(data: Data, cfg: CampaignConfig):
    """(name, float values) of every numeric factor or drawn column that varies (drawn
    errors of parameters that are zero in the plant left out: they change nothing)."""
    skip = {f"drawn.plant_error_fraction.{n}" for n in _inert_parameters(cfg)}
    skip |= {f.key for f in cfg.grid_factors}         # constant within a cell
    out = []
    for name, v in data.cols.items():
        if name.split(".")[0] not in _FACTOR_PREFIXES or name in skip:
            continue
        if v.dtype.kind == "b":
            v = v.astype(float)
        if v.dtype.kind not in "fi":
            continue
        v = v.astype(float)
        fin = v[np.isfinite(v)]
        if fin.size < 2 or np.all(fin == fin[0]):
            continue
        if name.startswith("effective.") and "quantum" not in name and cfg.factor(
                name.replace("effective.", "controller.")) is not None:
            continue                  # the same information as its factor column
        out.append((name, v))
    return out


def error_association(data: Data, cfg: CampaignConfig, J: str):
    """Spearman rank correlation of every varying factor (and of its magnitude) with the
    peak joint error; strongest first."""
    y = data["peak_error_max"].astype(float)
    cells = data["cell"]
    out = []
    for name, v in _factor_columns(data, cfg):
        a, b = _spearman(v, y, cells), _spearman(np.abs(v), y, cells)
        if math.isnan(a):
            continue
        out.append({"factor": name, "rho": a, "rho_abs": b,
                    "strength": max(abs(a), abs(b) if not math.isnan(b) else 0.0)})
    out.sort(key=lambda r: -r["strength"])
    return out


def failure_association(data: Data, cfg: CampaignConfig):
    """For every numeric factor or drawn column that varies: AUC of the value and of its
    magnitude for failure, medians in failed and successful trials; strongest first."""
    fail = ~_ok(data)
    cells = data["cell"]
    mixed = np.isin(cells, [c for c in np.unique(cells)
                            if fail[cells == c].any() and (~fail[cells == c]).any()])
    out = []
    for name, v in _factor_columns(data, cfg):
        a, b = _auc(v, fail, cells), _auc(np.abs(v), fail, cells)
        if math.isnan(a):
            continue
        strength = max(abs(a - 0.5), abs(b - 0.5))
        f, o = v[mixed & fail], v[mixed & ~fail]
        out.append({"factor": name, "auc": a, "auc_abs": b, "strength": strength,
                    "median_fail": float(np.nanmedian(f)), "median_ok": float(np.nanmedian(o)),
                    "median_abs_fail": float(np.nanmedian(np.abs(f))),
                    "median_abs_ok": float(np.nanmedian(np.abs(o)))})
    out.sort(key=lambda r: -r["strength"])
    # duplicates of the same information (effective.* of a factor) are dropped
    seen, res = set(), []
    for r in out:
        key = (round(r["auc"], 12), round(r["auc_abs"], 12), r["median_fail"], r["median_ok"])
        if key in seen:
            continue
        seen.add(key)
        res.append(r)
    return res


# --------------------------------------------------------------------------- figures

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    plt = _plt()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _heatmaps(data, cfg, xk, yk, E, J, out, title):
    """Two figures: success rate and median peak |τ| over (xk, yk)."""
    plt = _plt()
    xi, xl = _levels(data, cfg, xk)
    yi, yl = _levels(data, cfg, yk)
    rest = [f for f in cfg.grid_factors if f.key not in (xk, yk)]
    combos = [{}]
    if rest:
        import itertools
        combos = [dict(zip([f.key for f in rest], c))
                  for c in itertools.product(*[f.values for f in rest])]
        if len(combos) > 6:
            combos = [{}]
    written = []
    for what, fname in (("success", "success_heatmap.png"), ("tau", "peak_tau_heatmap.png"),
                        ("err", "peak_error_heatmap.png")):
        n_p = len(combos)
        cols = min(n_p, 3)
        rows = math.ceil(n_p / cols)
        cw = max(4.2, 0.75 * len(xl) + 2.2)
        chh = max(3.2, 0.55 * len(yl) + 1.8)
        fig, axes = plt.subplots(rows, cols, figsize=(cw * cols + 1.2, chh * rows + 0.6),
                                 squeeze=False, constrained_layout=True)
        escale, eunit = _err_scale(J)
        vmax = None
        if what != "success":         # the colour range of the cell medians
            meds = []
            for combo in combos:
                sel = np.ones(data.n, bool)
                for k, v in combo.items():
                    sel &= np.array([_eq(_py(a), v) for a in data[k]])
                for iy in range(len(yl)):
                    for ix in range(len(xl)):
                        m = sel & (xi == ix) & (yi == iy)
                        if m.any():
                            st = _group_stats(data, m, E, J)
                            meds.append(st["tau"] if what == "tau" else st["err"] * escale)
            meds = [x for x in meds if np.isfinite(x)]
            vmax = max(meds) if meds else 1.0
        im = None
        for p, combo in enumerate(combos):
            ax = axes[p // cols][p % cols]
            sel = np.ones(data.n, bool)
            for k, v in combo.items():
                sel &= np.array([_eq(_py(a), v) for a in data[k]])
            M = np.full((len(yl), len(xl)), np.nan)
            txt = [["" for _ in xl] for _ in yl]
            for iy in range(len(yl)):
                for ix in range(len(xl)):
                    m = sel & (xi == ix) & (yi == iy)
                    if not m.any():
                        continue
                    s = _group_stats(data, m, E, J)
                    if what == "success":
                        M[iy, ix] = s["rate"]
                        txt[iy][ix] = f"{100 * s['rate']:.0f}%\n{s['k']}/{s['n']}"
                    else:
                        M[iy, ix] = s["tau"] if what == "tau" else s["err"] * escale
                        txt[iy][ix] = f"{M[iy, ix]:.3g}"
            if what == "success":
                im = ax.imshow(M, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
            else:
                im = ax.imshow(M, origin="lower", cmap="viridis" if what == "tau" else "magma",
                               vmin=0, vmax=vmax, aspect="auto")
            for iy in range(len(yl)):
                for ix in range(len(xl)):
                    if txt[iy][ix]:
                        val = M[iy, ix]
                        dark = (val < 0.2 or val > 0.8) if what == "success" else \
                            (val < 0.6 * vmax)
                        ax.text(ix, iy, txt[iy][ix], ha="center", va="center", fontsize=9,
                                color="white" if dark else "black")
            ax.set_xticks(range(len(xl)), xl, rotation=30 if max(map(len, xl)) > 5 else 0,
                          ha="right" if max(map(len, xl)) > 5 else "center")
            ax.set_yticks(range(len(yl)), yl)
            ax.set_xlabel(_short(xk))
            ax.set_ylabel(_short(yk))
            sub = ", ".join(f"{_short(k)} = {_label(v)}" for k, v in combo.items())
            if not combo and rest:
                sub = "other gridded factors pooled"
            ax.set_title(sub, fontsize=10)
        for p in range(len(combos), rows * cols):
            axes[p // cols][p % cols].axis("off")
        cb = fig.colorbar(im, ax=axes, shrink=0.9)
        label = {"success": "success rate (all crossings made)",
                 "tau": f"median peak |{_sym(E)}| over joints [{_eunit(E)}]",
                 "err": f"median peak joint error [{eunit}]"}[what]
        cb.set_label(label)
        fig.suptitle(f"{title}: " + {"success": "success rate (k/n per cell)",
                                     "tau": f"median peak |{_sym(E)}| [{_eunit(E)}]",
                                     "err": f"median peak joint error [{eunit}]"}[what],
                     fontsize=12)
        _save(fig, out / fname)
        written.append(fname)
    return written


def _eunit(E):
    return "N·m" if E == "nm" else "N"


def _sym(E):
    """The effort's symbol: τ, a torque (revolute joints), or f, a force (prismatic)."""
    return "τ" if E == "nm" else "f"


def _err_scale(J):
    return (180 / math.pi, "deg") if J == "rad" else (1e3, "mm")


def _by_factor_figure(data, cfg, key, E, J, out, title):
    plt = _plt()
    idx, labels = _levels(data, cfg, key)
    st = [_group_stats(data, idx == i, E, J) for i in range(len(labels))]
    x = np.arange(len(labels))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(max(9, 1.1 * len(labels) + 5), 4),
                                 constrained_layout=True)
    r = np.array([s["rate"] for s in st]) * 100
    lo = np.array([s["lo"] for s in st]) * 100
    hi = np.array([s["hi"] for s in st]) * 100
    a1.errorbar(x, r, yerr=[np.maximum(r - lo, 0), np.maximum(hi - r, 0)], fmt="o-", capsize=4,
                color="tab:green")
    for xi, s in zip(x, st):
        a1.annotate(f"{s['k']}/{s['n']}", (xi, s["rate"] * 100), textcoords="offset points",
                    xytext=(0, 8), ha="center", fontsize=8)
    a1.set_ylim(-3, 108)
    a1.set_ylabel("success rate [%] (Wilson 95 %)")
    a2.plot(x, [s["tau"] for s in st], "s-", color="tab:blue")
    a2.set_ylabel(f"median peak |{_sym(E)}| [{_eunit(E)}]", color="tab:blue")
    k, u = _err_scale(J)
    a3 = a2.twinx()
    a3.plot(x, [s["err"] * k for s in st], "^--", color="tab:red")
    a3.set_ylabel(f"median peak joint error [{u}]", color="tab:red")
    for a in (a1, a2):
        a.set_xticks(x, labels)
        a.set_xlabel(_short(key))
        a.grid(alpha=0.3)
    fig.suptitle(title)
    _save(fig, out / "success_by_factor.png")
    return ["success_by_factor.png"]


def _hist(data, base, scale, unit, what, out, fname, title):
    plt = _plt()
    joints = _joints(data.cols, base)
    ok = _ok(data)
    fig, axes = plt.subplots(1, len(joints), figsize=(4.6 * len(joints), 3.6),
                             constrained_layout=True, squeeze=False)
    for ax, j in zip(axes[0], joints):
        v = data[f"{base}.{j}"] * scale
        fin = np.isfinite(v)
        v_ok, v_bad = v[fin & ok], v[fin & ~ok]
        allv = v[fin]
        if allv.size == 0:
            ax.set_title(f"{what} {j}: no data")
            continue
        lo, hi = float(allv.min()), float(allv.max())
        logx = lo > 0 and hi / lo > 50
        bins = np.geomspace(lo, hi, 31) if logx else np.linspace(lo, hi if hi > lo else lo + 1,
                                                                   31)
        ax.hist([v_ok, v_bad], bins=bins, stacked=True, color=["tab:blue", "tab:red"],
                label=[f"crossed ({v_ok.size})", f"failed ({v_bad.size})"])
        if logx:
            ax.set_xscale("log")
        ax.set_xlabel(f"{what} {j} [{unit}]")
        ax.set_ylabel("trials")
        from matplotlib.ticker import MaxNLocator
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    _save(fig, out / fname)
    return [fname]


def _failure_figure(data, assoc, out, title, top=4):
    plt = _plt()
    rows = assoc[:top]
    if not rows:
        return []
    ok = _ok(data)
    cells = data["cell"]
    mixed = np.isin(cells, [c for c in np.unique(cells)
                            if ok[cells == c].any() and (~ok[cells == c]).any()])
    fig, axes = plt.subplots(1, len(rows), figsize=(3.8 * len(rows), 3.4),
                             constrained_layout=True, squeeze=False)
    rng = np.random.default_rng(0)          # jitter only
    for ax, r in zip(axes[0], rows):
        v = data[r["factor"]].astype(float)
        use_abs = abs(r["auc_abs"] - 0.5) > abs(r["auc"] - 0.5)
        if use_abs:
            v = np.abs(v)
        for m, c, y in ((mixed & ok, "tab:blue", 0), (mixed & ~ok, "tab:red", 1)):
            ax.scatter(v[m], y + rng.uniform(-0.25, 0.25, m.sum()), s=6, alpha=0.5, color=c)
        ax.set_yticks([0, 1], [f"crossed\n({int((mixed & ok).sum())})",
                               f"failed\n({int((mixed & ~ok).sum())})"])
        ax.set_ylim(-0.6, 1.6)
        auc = r["auc_abs"] if use_abs else r["auc"]
        ax.set_xlabel(("|" + _short(r["factor"]) + "|") if use_abs else _short(r["factor"]),
                      fontsize=9)
        ax.set_title(f"AUC {auc:.2f}", fontsize=10)
        ax.grid(alpha=0.3, axis="x")
    n_mixed = len(np.unique(cells[mixed]))
    fig.suptitle(f"{title}: factors that separate failed from successful trials (the "
                 f"{n_mixed} cell(s) holding both)")
    _save(fig, out / "failure_factors.png")
    return ["failure_factors.png"]


# --------------------------------------------------------------------------- summary

def _setting(f) -> str:
    if f.mode == "value":
        return _label(f.values[0])
    if f.mode == "grid":
        return "grid " + ", ".join(_label(v) for v in f.values)
    if f.mode == "choice":
        return "choice of " + ", ".join(_label(v) for v in f.values)
    if f.mode == "uniform":
        return f"uniform [{_label(f.values[0])}, {_label(f.values[1])}] per trial"
    clip = f", clipped to [{_label(f.clip[0])}, {_label(f.clip[1])}]" if f.clip else ""
    return f"normal (mean {_label(f.values[0])}, std {_label(f.values[1])}){clip} per trial"


def _pct(x):
    return f"{100 * x:.1f} %"


def write_report(path, heatmap=None, command_dir=None) -> dict:
    """Write ``summary.md`` and the figures into the campaign directory ``path``.

    ``heatmap``: two column names (default: the first two gridded factors);
    ``command_dir``: how the replay commands name the directory (default ``path``).
    Returns {"summary": path of summary.md, "figures": [...], "headline": one line}."""
    warnings = []
    digest = hashlib.sha256()
    cfg, meta, data, store = load(path, warnings, digest)
    out = store.path
    cdir = str(command_dir if command_dir is not None else path)
    title = cfg.name
    lines = [f"# Campaign `{cfg.name}` — `{cfg.campaign_id}`", ""]
    if cfg.description:
        lines += [cfg.description.strip(), ""]
    runs = meta.get("runs", [])
    wall = sum(r.get("wall_s") or 0 for r in runs)
    lines += [f"Case `{cfg.case}`; {cfg.n_cells} cell(s) × {cfg.trials_per_cell} trial(s) = "
              f"{cfg.n_trials} planned; seed {cfg.seed}; configuration hash "
              f"`{cfg.config_hash[:16]}…` (in `campaign.json`); "
              f"{len(runs)} run(s), {wall:.1f} s of wall time in total.", ""]
    lines += [f"**Warning:** {w}." for w in warnings] + ([""] if warnings else [])
    if data is None or data.n == 0:
        (out / REPORT_STATE).unlink(missing_ok=True)
        lines += ["No trial is stored yet."]
        summ = write_text(out / "summary.md", "\n".join(lines) + "\n")
        return {"summary": summ, "figures": [], "warnings": warnings,
                "headline": f"{cfg.campaign_id}: no trial stored yet"}
    check_heatmap(list(data.cols), cfg, heatmap) if heatmap else None
    J, E = _units(cfg)
    escale, eunit = _err_scale(J)
    ok = _ok(data)
    k, n = int(ok.sum()), data.n
    lo, hi = wilson(k, n)
    headline = (f"{cfg.campaign_id}: {k}/{n} trials crossed every planned singularity "
                f"({_pct(k / n)}, Wilson 95 % [{_pct(lo)}, {_pct(hi)}])"
                + (f"; {cfg.n_trials - n} of {cfg.n_trials} not run yet" if n < cfg.n_trials
                   else ""))
    lines += ["## Result", "", f"**{k}/{n} trials crossed every planned singularity: "
              f"{_pct(k / n)}** (Wilson 95 % interval [{_pct(lo)}, {_pct(hi)}])."
              + (f" {cfg.n_trials - n} planned trial(s) are not stored yet." if n < cfg.n_trials
                 else ""), ""]
    status, counts = np.unique(data["status"].astype(str), return_counts=True)
    lines.append("Status: " + ", ".join(f"{s} {c}" for s, c in zip(status, counts))
                 + f"; ThresholdWarning (ε_s > ε) in {int(data['threshold_warning'].sum())} "
                 "trial(s)." + (f" {data.n_duplicates} duplicate row(s) ignored."
                                if data.n_duplicates else ""))
    ncross = int(data["crossings_planned"].max()) if n else 0
    per = [f"crossing {j}: {int(data[f'crossing{j}.ok'].sum())}/{n}"
           for j in range(1, ncross + 1) if f"crossing{j}.ok" in data]
    if per:
        lines.append("Per planned crossing: " + ", ".join(per) + ".")
    tau = data["peak_abs_effort_max"]
    err = data["peak_error_max"] * escale
    if np.isfinite(tau).any():
        lines.append(f"Peak |{_sym(E)}| over joints: median {np.nanmedian(tau):.3g}, max "
                     f"{np.nanmax(tau):.3g} {_eunit(E)}; peak joint error: median "
                     f"{np.nanmedian(err):.3g}, max {np.nanmax(err):.3g} {eunit}.")
    errs = [str(e) for e in data["error"] if e]
    if errs:
        uniq, cnt = np.unique(errs, return_counts=True)
        lines.append("Trials that raised: " + "; ".join(f"{c}× {u}" for u, c in
                                                        zip(uniq[:3], cnt[:3])) + ".")
    lines.append("")
    # ---- factors
    lines += ["## Factors", "", "| factor | setting |", "|---|---|"]
    for f in cfg.factors:
        if f.key in cfg.given or f.mode != "value":
            lines.append(f"| `{f.key}` | {_setting(f)} |")
    lines.append("")
    zero = _inert_parameters(cfg)
    if zero and any(f.key.startswith("plant_error_fraction") for f in cfg.factors
                    if f.values != (0.0,)):
        lines += [f"Relative errors leave the parameters that are zero in the plant unchanged "
                  f"(their draws are stored but not analysed): {', '.join(zero)}.", ""]
    # ---- figures
    grids = [f.key for f in cfg.grid_factors]
    pair = list(heatmap) if heatmap else (grids[:2] if len(grids) >= 2 else None)
    assoc = failure_association(data, cfg) if 0 < k < n else []
    key = _fingerprint(digest, cfg, pair, zero)
    figs = _drawn_figures(out, key)
    redrawn = figs is None
    if redrawn:
        (out / REPORT_STATE).unlink(missing_ok=True)   # vouches for nothing while drawing
        for old in FIGURES:        # figures of an earlier report that this one does not redo
            (out / old).unlink(missing_ok=True)
        figs = []
        if pair:
            figs += _heatmaps(data, cfg, pair[0], pair[1], E, J, out, title)
        elif len(grids) == 1:
            figs += _by_factor_figure(data, cfg, grids[0], E, J, out, title)
        figs += _hist(data, "peak_abs_effort", 1.0, _eunit(E), f"peak |{_sym(E)}|", out,
                      "hist_peak_tau.png", f"{title}: peak |{_sym(E)}| per joint")
        figs += _hist(data, "peak_error", escale, eunit, "peak error", out,
                      "hist_peak_error.png", f"{title}: peak joint tracking error")
        figs += _failure_figure(data, assoc, out, title)
        write_json(out / REPORT_STATE, {"fingerprint": key,
                                        "figures": [[f, _sha256(out / f)] for f in figs]})
    # ---- per factor and per cell
    if grids:
        lines += ["## Success by gridded factor", "",
                  "Pooled over the other factors.", ""]
        for g in grids:
            idx, labels = _levels(data, cfg, g)
            lines += [f"| `{g}` | trials | crossed | rate | Wilson 95 % | median peak \\|{_sym(E)}\\| "
                      f"[{_eunit(E)}] | median peak error [{eunit}] |",
                      "|---|---|---|---|---|---|---|"]
            for i, lab in enumerate(labels):
                s = _group_stats(data, idx == i, E, J)
                if s["n"]:
                    lines.append(f"| {lab} | {s['n']} | {s['k']} | {_pct(s['rate'])} | "
                                 f"[{_pct(s['lo'])}, {_pct(s['hi'])}] | {s['tau']:.3g} | "
                                 f"{s['err'] * escale:.3g} |")
            lines.append("")
    if cfg.n_cells > 1:
        lines += ["## Success per cell", ""]
        head = " | ".join(f"`{_short(g)}`" for g in grids)
        lines += [f"| cell | {head} | trials | crossed | rate | Wilson 95 % | median peak \\|{_sym(E)}\\| "
                  f"[{_eunit(E)}] | median peak error [{eunit}] |",
                  "|---" * (len(grids) + 7) + "|"]
        cells = data["cell"]
        for c, vals in enumerate(cfg.cells()):
            m = cells == c
            if not m.any():
                continue
            s = _group_stats(data, m, E, J)
            lines.append(f"| {c} | " + " | ".join(_label(vals[g]) for g in grids)
                         + f" | {s['n']} | {s['k']} | {_pct(s['rate'])} | [{_pct(s['lo'])}, "
                         f"{_pct(s['hi'])}] | {s['tau']:.3g} | {s['err'] * escale:.3g} |")
        lines.append("")
    lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    # ---- failures
    lines += ["## What the failures have in common", ""]
    if k == n:
        lines += ["No trial failed.", ""]
    elif k == 0:
        lines += ["Every trial failed.", ""]
    else:
        lines += ["AUC: probability that a failed trial has a larger value than a successful "
                  "one of the same cell (0.5: no association; near 0 or 1: the factor "
                  "separates them); also for the magnitude |value|. Strongest first. The "
                  "gridded factors act through the cells: see the success rates above. Medians "
                  "over the cells that hold both failed and successful trials.", "",
                  "| factor | AUC value | AUC \\|value\\| | median failed | median crossed | "
                  "median \\|·\\| failed | median \\|·\\| crossed |",
                  "|---|---|---|---|---|---|---|"]
        for r in assoc[:12]:
            lines.append(f"| `{r['factor']}` | {r['auc']:.2f} | {r['auc_abs']:.2f} | "
                         f"{r['median_fail']:.3g} | {r['median_ok']:.3g} | "
                         f"{r['median_abs_fail']:.3g} | {r['median_abs_ok']:.3g} |")
        lines.append("")
    # ---- what drives the error
    if n >= 10:
        ea = [r for r in error_association(data, cfg, J) if r["strength"] >= 0.1][:10]
        lines += ["## What drives the peak joint error", ""]
        if ea:
            lines += ["Spearman rank correlation with the peak joint error (max over joints) "
                      "within each cell, pooled, of the value and of its magnitude; |ρ| ≥ 0.1, "
                      "strongest first.", "",
                      "| factor | ρ value | ρ \\|value\\| |", "|---|---|---|"]
            lines += [f"| `{r['factor']}` | {r['rho']:+.2f} | {r['rho_abs']:+.2f} |" for r in ea]
        else:
            lines += ["No factor correlates with it (|ρ| < 0.1)."]
        lines.append("")
    # ---- worst trials
    lines += ["## Worst trials", "", "Failed trials first (largest peak error first), then "
              "the largest peak errors. Each replays exactly with the command shown.", ""]
    if cfg.n_cells > 1:
        cs = [(c, _group_stats(data, data["cell"] == c, E, J)) for c in range(cfg.n_cells)
              if (data["cell"] == c).any()]
        low = sorted([x for x in cs if x[1]["rate"] < 1], key=lambda x: x[1]["rate"])[:5]
        if low:
            cells_v = cfg.cells()
            lines.append("Lowest success: " + "; ".join(
                f"cell {c} ("
                + ", ".join(f"{_short(g)} = {_label(cells_v[c][g])}" for g in grids)
                + f") {s['k']}/{s['n']}" for c, s in low) + ".")
            lines.append("")
    err_all = np.where(np.isfinite(err), err, np.inf)
    order = sorted(range(n), key=lambda i: (bool(ok[i]), -err_all[i]))[:10]
    lines += [f"| trial | status | crossings | peak error [{eunit}] | peak \\|{_sym(E)}\\| [{_eunit(E)}] "
              "| replay |", "|---|---|---|---|---|---|"]
    for i in order:
        tid = data["trial_id"][i]
        cmd = f"pkmcross campaign replay {shlex.quote(cdir)} {tid}"
        lines.append(f"| {tid} | {data['status'][i]} | {int(data['crossings_ok_count'][i])}/"
                     f"{int(data['crossings_planned'][i])} | {err[i]:.3g} | {tau[i]:.3g} | "
                     f"`{cmd}` |")
    lines += ["", "## Columns of the rows", "",
              "`trials/*.parquet`, one row per trial: `campaign_id`, `trial_id` "
              "(`c<cell>-t<trial>`), `cell`, `trial`, `seed`, `spawn_key` = (cell, trial) of "
              "`numpy.random.SeedSequence(seed, spawn_key=...)`; every factor under its key "
              "(its value in the trial; NaN/null = none); `effective.*` (gains, ε_s, encoder "
              "quantum); `drawn.*` (per-trial errors: relative plant errors δ, geometry errors "
              f"in m, encoder offsets in {J}); `status`, `error`, `threshold_warning`, "
              "`warnings`; `crossings_ok` (all planned crossings made), `crossings_ok_count`, "
              "`crossing<j>.ok/mode_after/planned_mode_after/t`; per joint "
              "`peak_abs_effort.*`, `peak_abs_applied_effort.*`, `peak_error.*`, "
              "`rms_error.*`; `peak_abs_effort_max`, `peak_error_max`, `max_effort_step`, "
              "`max_effort_step_near_crossing` (±50 ms), `final_position_error`, "
              "`max_loop_drift`, `torque_limit_hits`, `time_sigma_below_1`, "
              "`time_sigma_p_below_1`, `flags.*` (controller flags: samples held, estimate "
              "projected, torque clipped).", ""]
    units = metric_units(context_for(cfg))
    lines += ["## Units of the metric columns", "",
              "SI values; the names carry no unit (the same column holds N·m and rad on a "
              "revolute joint, N and m on a prismatic one). Also in each chunk's Parquet "
              "metadata (`metric_units`).", "", "| column | unit |", "|---|---|"]
    lines += [f"| `{c}` | {u} |" for c, u in units.items()] + [""]
    summ = write_text(out / "summary.md", "\n".join(lines) + "\n")
    return {"summary": summ, "figures": [out / f for f in figs], "headline": headline,
            "warnings": warnings, "figures_redrawn": redrawn}


def _sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _fingerprint(digest, cfg: CampaignConfig, pair, inert) -> str:
    """What the figures are drawn from, as one SHA-256: the stored chunks (``digest``, see
    :func:`load`), the configuration, the heatmap factors, the parameters left out of the
    analysis, the code drawing them and the library versions."""
    from importlib import metadata
    versions = {}
    for dist in ("pkmcross", "matplotlib"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    parts = {"format": _FIGURES_FORMAT, "chunks": digest.hexdigest(), "config": cfg.to_dict(),
             "pair": pair, "inert": list(inert), "versions": versions,
             "code": _sha256(__file__)}
    text = json.dumps(parts, sort_keys=True, default=repr, ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _drawn_figures(out, key) -> list | None:
    """The figures of ``out`` (names, in order) when ``report.json`` says they were drawn
    from fingerprint ``key`` and each is still the file written then; else None (draw)."""
    try:
        state = json.loads((out / REPORT_STATE).read_text())
        if state.get("fingerprint") != key:
            return None
        figs = [str(name) for name, _ in state["figures"]]
        if any(name not in FIGURES or _sha256(out / name) != sha
               for name, sha in state["figures"]):
            return None
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    for old in FIGURES:            # none should be there; never left beside the set
        if old not in figs:
            (out / old).unlink(missing_ok=True)
    return figs


def _param_value(mechanism, name):
    """Nominal value of a dynamic parameter (for the note on zero parameters)."""
    try:
        return 0.0 if mechanism.scaled({name: 2.0}) == mechanism else 1.0
    except Exception:
        return None
