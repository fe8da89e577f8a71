"""Validation of the identification (issue 24, item 5) against a truth it is not given.

Run: python benchmarks/study_identify.py [--robot NAME] [--seeds N] [--duration S] [--out DIR]
     python benchmarks/study_identify.py --replot DIR/study_identify.json

For each seed s = 0 … N−1 (``--robot``: the LS2N five-bar by default; ``3rpr`` with
``--min-inv-kappa 0.1``, its designs reaching 1/κ ≈ 0.19):

1. the plant's truth: every non-zero dynamic parameter of the model times 1 + U(−0.3, 0.3)
   (:func:`pkmcross.identification.simulate.perturbed_parameters`, seed s);
2. the recording: one excitation (designed once, seed 0, ``--duration`` s, 5 harmonics) run
   at 1 kHz by the computed torque of eq. (18) on the nominal model, on the Pinocchio plant
   with that truth, read by the trial encoders (17 bits, 2e-5 rad noise, seed s);
3. ``identify`` with its defaults: the identified values, their Gautier σ and whether the
   95 % interval ±1.96 σ covers the truth;
4. (the five-bar only: the case is its own) the Table 2 round trip (paper_table2) on the same Pinocchio plant with the trial
   encoders, driven by the singularity-robust CTC (eq. 18) with (a) the true model, (b) the
   identified model, (c) the nominal (default) model: peak joint error and whether both
   crossings succeed.

Writes DIR/study_identify.json (every number, per seed, with the settings) and the figures
DIR/identify_errors.png (``_3rpr`` appended to each name for another robot) (relative error per parameter and seed, with the 2 % / 5 % targets)
and DIR/identify_roundtrip.png (peak error of the round trip, identified vs true model).
Targets (issue 24): inertial parameters within 2 %, friction within 5 %, coverage ≥ 90 %,
identified-model peak error within 10 % of the true model's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pkmcross import robots
from pkmcross.control.controllers import SingularityCTC
from pkmcross.identification.estimate import identify
from pkmcross.identification.excitation import design_excitation
from pkmcross.identification.params import with_values
from pkmcross.identification.recording import Recording
from pkmcross.identification.simulate import simulate_recording
from pkmcross.reference.presets import paper_table2
from pkmcross.simulation import simulate

INERTIAL = ("kg", "kg·m²")


def round_trip(entry, model, truth_mech, ref, seed):
    """(peak error (rad), both crossings ok) of Table 2 driven by ``model``."""
    plant = entry.plant("pinocchio", truth_mech, dt=1e-4)
    ctrl = SingularityCTC(model, ref, 30.0**2, 2 * 30.0, eps=entry.eps, eps_s=entry.eps)
    res = simulate(plant, ctrl, ref, rate_hz=1000.0, sensor=entry.trial_sensor,
                   rng=np.random.default_rng(np.random.SeedSequence([seed, 7])))
    m = res.metrics
    pe = m["peak_error"]
    return float(max(pe)) if pe else float("nan"), bool(m["all_crossings_succeeded"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="five-bar", help="a robot of the registry")
    ap.add_argument("--min-inv-kappa", type=float, default=0.2,
                    help="the excitation's margin to singularities (excite's flag)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--out", default="docs/images/identify")
    ap.add_argument("--replot", metavar="JSON", help="only redraw the figures of a finished "
                    "study (its study_identify.json)")
    a = ap.parse_args(argv)
    if a.replot:
        return replot(a.replot)
    entry = robots.get(a.robot)
    mech = entry.build()
    five_bar = entry.name == "five-bar"
    tag = "" if five_bar else "_" + entry.name.replace("-", "")
    t0 = time.perf_counter()
    design = design_excitation(mech, a.duration, seed=0, min_inv_kappa=a.min_inv_kappa)
    ref_x = design.reference
    ref_t2 = paper_table2(mech) if five_bar else None
    rows = []
    for s in range(a.seeds):
        ts = time.perf_counter()
        t, qm, tau, truth, _ = simulate_recording(entry, mech, ref_x, plant="pinocchio",
                                                  plant_error_fraction=0.3, seed=s)
        idn = identify(Recording(t=t, qa=qm, tau=tau, lines=np.arange(len(t)) + 2), mech)
        true_mech = with_values(mech, truth)
        id_mech = with_values(mech, idn.parameters)
        row = {"seed": s, "truth": truth, "identified": idn.parameters, "std": idn.std,
               "condition_number": idn.condition_number, "residual_rms": idn.residual_rms,
               "samples_used": idn.samples_used, "error": {}, "covered": {}}
        for k in idn.names:
            tv = truth.get(k, 0.0)
            err = idn.parameters[k] - tv
            row["error"][k] = err / abs(tv) if tv else err          # relative, or N·m at 0
            row["covered"][k] = bool(abs(err) <= 1.96 * idn.std[k])
        for label, model in ((("true", true_mech), ("identified", id_mech), ("nominal", mech))
                             if five_bar else ()):
            pe, ok = round_trip(entry, model, true_mech, ref_t2, s)
            row[f"peak_error_{label}"] = pe
            row[f"crossings_ok_{label}"] = ok
        row["seconds"] = time.perf_counter() - ts
        rows.append(row)
        print(f"seed {s}: max |rel err| inertial "
              f"{max(abs(row['error'][k]) for k in idn.names if idn.units[k] in INERTIAL):.3%}"
              f", friction {max(abs(row['error'][k]) for k in idn.names if idn.units[k] not in INERTIAL and truth.get(k, 0)):.3%}"
              f", covered {sum(row['covered'].values())}/{len(idn.names)}"
              f" ({row['seconds']:.0f} s)", flush=True)
        if not five_bar:
            continue
        print(f"  peak error "
              f"true {np.degrees(row['peak_error_true']):.3f}° identified "
              f"{np.degrees(row['peak_error_identified']):.3f}° nominal "
              f"{np.degrees(row['peak_error_nominal']):.3f}°, crossings "
              f"{row['crossings_ok_true']}/{row['crossings_ok_identified']}/"
              f"{row['crossings_ok_nominal']} ({row['seconds']:.0f} s)", flush=True)
    names = list(rows[0]["identified"])
    summary = {"seeds": a.seeds, "duration_s": a.duration,
               "excitation_condition_number": design.condition_number,
               "seconds": time.perf_counter() - t0, "per_parameter": {}}
    from pkmcross.identification.regressor import Regressor
    unit = Regressor(mech).units
    for k in names:
        e = np.array([r["error"][k] for r in rows])
        summary["per_parameter"][k] = {
            "unit": unit[k], "relative": bool(rows[0]["truth"].get(k, 0.0)),
            "max_abs_error": float(np.max(np.abs(e))), "median_abs_error": float(np.median(np.abs(e))),
            "coverage": float(np.mean([r["covered"][k] for r in rows]))}
    cov_all = float(np.mean([v for r in rows for v in r["covered"].values()]))
    summary.update(robot=entry.name, coverage_all=cov_all)
    if five_bar:
        ratio = np.array([r["peak_error_identified"] / r["peak_error_true"] for r in rows])
        summary.update(peak_ratio_max=float(ratio.max()),
                       peak_ratio_median=float(np.median(ratio)),
                       crossings_ok={lab: int(sum(r[f"crossings_ok_{lab}"] for r in rows))
                                     for lab in ("true", "identified", "nominal")})
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"study_identify{tag}.json").write_text(json.dumps({"summary": summary, "rows": rows,
                                                         "excitation": design.config},
                                                        indent=1))
    figures(rows, names, unit, out, entry, a.duration, tag)
    print(json.dumps(summary, indent=1))


def figures(rows, names, unit, out, entry, duration, tag=""):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rel = [k for k in names if rows[0]["truth"].get(k, 0.0)]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={"width_ratios": [1, 2]})
    for ax, zoom in zip(axes, (False, True)):
        for i, k in enumerate(rel):
            e = np.array([r["error"][k] for r in rows]) * 100
            ax.plot(np.full(e.size, i) + np.linspace(-0.25, 0.25, e.size), e, "o", ms=3.5,
                    color="C0" if unit[k] in INERTIAL else "C1")
        ax.set_xticks(range(len(rel)))
        ax.set_xticklabels([f"{k}\n({unit[k]})" for k in rel], fontsize=8)
        ax.grid(alpha=0.3)
        ax.axhline(0, color="0.5", lw=0.8)
        if not zoom:
            ax.axhspan(-2, 2, color="C0", alpha=0.10, label="±2 % (inertial target)")
            ax.axhline(5, color="C1", ls="--", lw=0.8, label="±5 % (friction target)")
            ax.axhline(-5, color="C1", ls="--", lw=0.8)
            ax.set_ylim(-6, 6)
            ax.set_ylabel("identified − true (% of true)")
            ax.legend(fontsize=7, loc="lower left")
            ax.set_title("against the targets", fontsize=9)
        else:
            ax.set_title("zoomed on the errors (blue: inertial, orange: friction)", fontsize=9)
            ax.set_ylabel("identified − true (% of true)")
    sensor = ("17-bit encoders" if entry.trial_sensor.counts_per_rev
              else f"{entry.trial_sensor.noise_std * 1e6:g} µm scales")
    fig.suptitle(f"{entry.title}: identification error over {len(rows)} seeds (Pinocchio "
                 f"plant, every parameter off by up to ±30 %, {sensor}, {duration:g} s at "
                 "1 kHz)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / f"identify_errors{tag}.png", dpi=120)
    plt.close(fig)
    if "peak_error_true" not in rows[0]:
        return
    pt = np.degrees([r["peak_error_true"] for r in rows])
    pi = np.degrees([r["peak_error_identified"] for r in rows])
    pn = np.degrees([r["peak_error_nominal"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, y, what, mk, col in ((axes[0], pi, "identified model", "o", "C0"),
                                 (axes[1], pn, "nominal (default) model", "x", "C3")):
        lo, hi = 0.95 * pt.min(), 1.05 * pt.max()
        ax.plot(pt, y, mk, color=col, label=what)
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8, label="= true model")
        ax.plot([lo, hi], [1.1 * lo, 1.1 * hi], "k--", lw=0.8, label="+10 %")
        ax.set_xlim(lo, hi)
        ax.set_xlabel("peak joint error with the true model (deg)")
        ax.set_ylabel("peak joint error (deg)")
        ax.set_title(f"controller on the {what}", fontsize=9)
        if y is pn:                             # room above the points for the legend
            ax.set_ylim(0, 1.3 * y.max())
        ax.legend(fontsize=8, loc="upper left" if y is pi else "upper center",
                  ncol=1 if y is pi else 3)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Table 2 round trip on the Pinocchio plant (the truth), {len(rows)} seeds",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "identify_roundtrip.png", dpi=120)
    plt.close(fig)


def replot(path):
    """Redraw the figures from a study_identify.json."""
    from pkmcross.identification.regressor import Regressor
    d = json.loads(Path(path).read_text())
    rows = d["rows"]
    entry = robots.get(d["summary"].get("robot", "five-bar"))
    unit = Regressor(entry.build()).units
    tag = "" if entry.name == "five-bar" else "_" + entry.name.replace("-", "")
    figures(rows, list(rows[0]["identified"]), unit, Path(path).parent, entry,
            d["summary"]["duration_s"], tag)


if __name__ == "__main__":
    main()
