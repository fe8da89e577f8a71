"""Validate the formal threshold rule (issue 13) against measured sweeps.

For each case — the paper's round trip (paper-table2, LS2N five-bar, type 2), the LPJTS
case (lpjts-demo, both LPJTS forms) and the IPC 3-RPR (rpr-crossing, type 2) — sweep the
thresholds over a grid, running at every grid point the same N seeded trials: plant
parameters off by up to ±10 % (uniform, the case's identified parameters), the case's
trial encoders (noise, quantisation, velocity by differencing), 1 kHz, kp = 900, kd = 60,
and the torque budget applied as the actuator limit. Then compare with the rule's choice
(:func:`pkmcross.control.thresholds.choose_thresholds`, given the same model error, sensor,
rate, gains and budget): is it inside the set of grid points that achieve ≥ 99 % success,
and how far are its peak error and peak torque from the best of that set?

Trials are seeded exactly as :func:`pkmcross.experiments.cases.run_trials` seeds them (children of
``SeedSequence(seed).spawn(N)``, parameter errors drawn first, then the sensor noise), so
every grid point sees the same plants and noise; the script checks once that its runner
reproduces ``run_trials`` (which ties ε_sp to ε_p) bit for bit. It runs the controller with
ε_sp set on its own, which ``ExperimentConfig`` cannot express.

Usage::

    .venv/bin/python benchmarks/validate_thresholds.py --trials 100 --seed 0 \\
        --out benchmarks/validate_thresholds.json
    .venv/bin/python benchmarks/validate_thresholds.py --markdown benchmarks/validate_thresholds.json

Writes one JSON (seed, configuration, every grid point's counts and spreads, the rule's
choice and prediction, the comparison); ``--markdown`` prints the README table from it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pkmcross.control import SingularityCTC, ThresholdWarning
from pkmcross.control.thresholds import choose_thresholds
from pkmcross.core.io import write_json
from pkmcross.experiments.cases import (CASES, ExperimentConfig, case_model_and_reference,
                                        make_plant, perturbed_plant_params, plant_params,
                                        run_trials, trial_sensor)
from pkmcross.simulation import simulate
from pkmcross.simulation.loop import control_grid

REL = 0.1                      # ±10 % parameter errors
RATE = 1000.0
OMEGA, ZETA = 30.0, 1.0        # kp = ω², kd = 2ζω, as the cases
SUCCESS = 0.99

#: case → what is swept. "pair": which thresholds the grid spans ("type2": ε, ε_s;
#: "lpjts": ε_p, ε_sp); "fixed": the other pair; "forms": LPJTS forms run.
STUDIES = {
    "paper-table2": dict(budget=5.0, pair="type2", forms=("eq20",),
                         first=(0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.3),
                         second=(0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3),
                         fixed=dict(eps_p=0.1, eps_sp=0.05)),
    "rpr-crossing": dict(budget=30.0, pair="type2", forms=("eq20",),
                         first=(0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.15),
                         second=(0.005, 0.01, 0.02, 0.035, 0.05, 0.1),
                         fixed=dict(eps_p=0.1, eps_sp=0.05)),
    "lpjts-demo": dict(budget=2.0, pair="lpjts", forms=("eq20", "eq24"),
                       first=(0.005, 0.01, 0.02, 0.05, 0.1, 0.2),
                       second=(0.0025, 0.005, 0.01, 0.02, 0.05, 0.1),
                       fixed=dict(eps=0.1, eps_s=0.05)),
}


def specs_for(case, seed, n):
    """The N trials of a case: (plant parameters, generator, parameter errors), seeded as
    run_trials seeds them."""
    cfg = ExperimentConfig(case=case, seed=seed)
    model, _ = case_model_and_reference(cfg)
    names = CASES[case].trial_parameters
    out = []
    for ss in np.random.SeedSequence(seed).spawn(n):
        rng = np.random.default_rng(ss)
        perturbed, deltas = perturbed_plant_params(model, rng, REL, names)
        out.append((plant_params(model, cfg, base=perturbed), ss, deltas))
    return out


def run_cell(case, model, ref, table, trials, thresholds, form, budget, workers):
    """Run every trial at one grid point; returns the per-trial metrics rows."""
    cfg = ExperimentConfig(case=case, rate_hz=RATE, omega=OMEGA, zeta=ZETA,
                           torque_limit=budget)
    sensor = trial_sensor(case)
    kp, kd = OMEGA ** 2, 2 * ZETA * OMEGA

    def one(trial):
        params, ss, _ = trial
        rng = np.random.default_rng(ss)
        rng.uniform(-REL, REL, size=len(CASES[case].trial_parameters))  # as run_trials drew
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ThresholdWarning)
            ctrl = SingularityCTC(model, ref, kp, kd, lpjts_form=form, **thresholds)
        res = simulate(make_plant(params, cfg), ctrl, ref, rate_hz=RATE, sensor=sensor,
                       torque_limit=budget, rng=rng, table=table)
        m = res.metrics
        k = res.n_valid
        near = np.zeros(k, bool)
        for c in res.planned_crossings:
            near |= np.abs(res.t[:k] - c["t"]) <= 0.05
        return {"success": bool(m["all_crossings_succeeded"]), "status": m["status"],
                "peak_error": float(max(m["peak_error"])),
                "peak_error_near_crossing": float(np.abs(res.error[:k][near]).max())
                if near.any() else 0.0,
                "peak_torque": float(max(m["peak_abs_effort"])),
                "limit_hits": int(m["torque_limit_hits"]),
                "step_near_crossing": float(m["max_effort_step_near_crossing"])}

    if workers == 1:
        return [one(t) for t in trials]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, trials))


def summarise(rows):
    pe = np.array([r["peak_error"] for r in rows])
    pt = np.array([r["peak_torque"] for r in rows])
    pn = np.array([r["peak_error_near_crossing"] for r in rows])
    return {"n": len(rows), "successes": int(sum(r["success"] for r in rows)),
            "successes_within_budget": int(sum(r["success"] and r["limit_hits"] == 0
                                               for r in rows)),
            "peak_error_max": float(pe.max()), "peak_error_median": float(np.median(pe)),
            "peak_error_near_crossing_max": float(pn.max()),
            "peak_torque_max": float(pt.max()), "peak_torque_median": float(np.median(pt)),
            "trials_hitting_limit": int(sum(r["limit_hits"] > 0 for r in rows)),
            "statuses": sorted(set(r["status"] for r in rows))}


def check_runner(case, seed, workers):
    """This runner reproduces run_trials (ε_sp = ε_p, no limit) bit for bit on 3 trials."""
    cfg = ExperimentConfig(case=case, seed=seed, eps=0.1, eps_s=0.1, eps_p=0.05)
    ref_rows = run_trials(cfg, 3, rel=REL, workers=1)["trials"]
    model, ref = case_model_and_reference(cfg)
    table = ref.tabulate(control_grid(ref, RATE))
    mine = run_cell(case, model, ref, table, specs_for(case, seed, 3),
                    dict(eps=0.1, eps_s=0.1, eps_p=0.05, eps_sp=0.05), "eq20", None, workers)
    for a, b in zip(ref_rows, mine):
        if max(a["peak_error"]) != b["peak_error"] or \
                max(a["peak_abs_effort"]) != b["peak_torque"] or a["success"] != b["success"]:
            raise RuntimeError(f"{case}: this runner does not reproduce run_trials: {a} vs {b}")


def rule_choice(case, model, ref, budget, form):
    t0 = time.perf_counter()
    c = choose_thresholds(model, ref, model_error=REL, parameters=CASES[case].trial_parameters,
                          torque_budget=budget, rate_hz=RATE, sensor=trial_sensor(case),
                          kp=OMEGA ** 2, kd=2 * ZETA * OMEGA, lpjts_form=form)
    return c, time.perf_counter() - t0


def study(case, n, seed, workers, log):
    st = STUDIES[case]
    cfg = ExperimentConfig(case=case, seed=seed)
    model, ref = case_model_and_reference(cfg)
    table = ref.tabulate(control_grid(ref, RATE))
    trials = specs_for(case, seed, n)
    names = ("eps", "eps_s") if st["pair"] == "type2" else ("eps_p", "eps_sp")
    out = {"budget": st["budget"], "swept": list(names), "fixed": st["fixed"], "forms": {}}
    for form in st["forms"]:
        choice, t_rule = rule_choice(case, model, ref, st["budget"], form)
        rule = {k: getattr(choice, k) for k in ("eps", "eps_s", "eps_p", "eps_sp")}
        cells = []
        grid = [(a, b) for a in st["first"] for b in st["second"]]
        paper = (0.1, 0.1)                    # the paper's ε = ε_s (ε_p = ε_sp as the cases)
        extra = [(rule[names[0]], rule[names[1]]), paper]
        for a, b in grid + [e for e in extra if e not in grid]:
            thr = dict(st["fixed"], **{names[0]: a, names[1]: b})
            t0 = time.perf_counter()
            rows = run_cell(case, model, ref, table, trials, thr, form, st["budget"], workers)
            s = summarise(rows)
            s.update(thr, on_grid=(a, b) in grid, seconds=round(time.perf_counter() - t0, 2))
            cells.append(s)
            log(f"{case} {form} {names[0]}={a:g} {names[1]}={b:g}: {s['successes']}/{n} "
                f"err {s['peak_error_max']:.4g} torque {s['peak_torque_max']:.3g} "
                f"({s['seconds']:.1f} s)")
        ongrid = [c for c in cells if c["on_grid"]]
        good1 = [c for c in ongrid if c["successes"] >= SUCCESS * n]
        good2 = [c for c in ongrid if c["successes_within_budget"] >= SUCCESS * n]
        mine = next(c for c in cells if (c[names[0]], c[names[1]]) == (rule[names[0]], rule[names[1]]))
        paper_cell = next(c for c in cells if (c[names[0]], c[names[1]]) == paper)
        cmp = {"rule_successes": mine["successes"],
               "rule_successes_within_budget": mine["successes_within_budget"],
               "rule_meets_99": mine["successes"] >= SUCCESS * n,
               "rule_meets_99_within_budget": mine["successes_within_budget"] >= SUCCESS * n,
               "n_grid": len(grid), "n_grid_meeting_99": len(good1),
               "n_grid_meeting_99_within_budget": len(good2),
               "best_set": "within budget" if good2 else "crossing only"}
        good = good2 or good1
        if good:
            be = min(good, key=lambda c: c["peak_error_max"])
            bt = min(good, key=lambda c: c["peak_torque_max"])
            lo_a = min(c[names[0]] for c in good)
            cmp.update(best_error=be["peak_error_max"], best_error_at=[be[names[0]], be[names[1]]],
                       best_torque=bt["peak_torque_max"], best_torque_at=[bt[names[0]], bt[names[1]]],
                       rule_error_ratio=mine["peak_error_max"] / be["peak_error_max"],
                       rule_torque_ratio=mine["peak_torque_max"] / bt["peak_torque_max"],
                       # inside the set: the rule's pair lies within the hull of the good grid
                       # points along the swept first threshold, and itself meets 99 %
                       smallest_good_first=lo_a,
                       largest_good_first=max(c[names[0]] for c in good))
        out["forms"][form] = {"rule": rule, "rule_seconds": round(t_rule, 2),
                              "rule_feasible": choice.feasible, "rule_reason": choice.reason,
                              "rule_prediction": choice.prediction.summary(),
                              "rule_inputs": choice.inputs, "cells": cells, "comparison": cmp,
                              "paper_thresholds": paper_cell}
    return out


def markdown(path):
    data = json.loads(open(path).read())
    n = data["trials"]
    sym = {"eps": "ε", "eps_s": "ε_s", "eps_p": "ε_p", "eps_sp": "ε_sp"}
    lines = ["| case | budget | rule's choice | rule: crossed / crossed within budget | rule: peak "
             "error | rule: peak effort | grid points ≥ 99 % (crossed / within budget) | best "
             "peak error of that set (at) | best peak effort of that set (at) | ε = ε_s = 0.1 "
             "(ε_p = ε_sp = 0.1): crossed / within budget, error, effort |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for case, res in data["cases"].items():
        prism = case == "rpr-crossing"
        eu, ek, tu = ("mm", 1e3, "N") if prism else ("°", 180 / np.pi, "N·m")
        a, b = res["swept"]
        for form, f in res["forms"].items():
            r, c = f["rule"], f["comparison"]
            mine = next(x for x in f["cells"] if (x[a], x[b]) == (r[a], r[b]))
            pp = f["paper_thresholds"]
            label = case if len(res["forms"]) == 1 else f"{case} ({form})"

            def at(key):
                v = c.get(key)
                return "" if v is None else f" ({sym[a]} {v[0]:g}, {sym[b]} {v[1]:g})"
            be = f"{c['best_error'] * ek:.3g} {eu}{at('best_error_at')}" if "best_error" in c else "—"
            bt = f"{c['best_torque']:.3g} {tu}{at('best_torque_at')}" if "best_torque" in c else "—"
            lines.append(
                f"| {label} | {res['budget']:g} {tu} | {sym[a]} = {r[a]:.3g}, {sym[b]} = {r[b]:.3g} "
                f"| {mine['successes']} / {mine['successes_within_budget']} of {n} | "
                f"{mine['peak_error_max'] * ek:.3g} {eu} | {mine['peak_torque_max']:.3g} {tu} | "
                f"{c['n_grid_meeting_99']} / {c['n_grid_meeting_99_within_budget']} of "
                f"{c['n_grid']} | {be} | {bt} | {pp['successes']} / "
                f"{pp['successes_within_budget']}, {pp['peak_error_max'] * ek:.3g} {eu}, "
                f"{pp['peak_torque_max']:.3g} {tu} |")
    print("\n".join(lines))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cases", nargs="+", default=list(STUDIES), choices=list(STUDIES))
    p.add_argument("--workers", type=int, default=max(1, len(os.sched_getaffinity(0))))
    p.add_argument("--out", default="benchmarks/validate_thresholds.json")
    p.add_argument("--markdown", metavar="JSON", help="print the README table of a result file")
    a = p.parse_args(argv)
    if a.markdown:
        markdown(a.markdown)
        return 0
    if a.trials < 1 or a.seed < 0 or a.workers < 1:
        p.error("--trials and --workers must be >= 1, --seed >= 0")
    t0 = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)

    for case in a.cases:
        check_runner(case, a.seed, a.workers)
    log("runner reproduces run_trials")
    data = {"issue": 13, "seed": a.seed, "trials": a.trials, "success_threshold": SUCCESS,
            "command": " ".join(["benchmarks/validate_thresholds.py", *(argv or sys.argv[1:])]),
            "config": {"parameter_errors": f"uniform ±{REL:.0%} on each case's identified "
                       "parameters", "rate_hz": RATE, "kp": OMEGA ** 2, "kd": 2 * ZETA * OMEGA,
                       "estimator": "desired", "plant": "kkt (compiled)",
                       "sensor": {c: trial_sensor(c).__dict__ for c in a.cases},
                       "torque_limit": "the budget", "studies": STUDIES},
            "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
            "cases": {}}
    for case in a.cases:
        data["cases"][case] = study(case, a.trials, a.seed, a.workers, log)
        write_json(a.out, data)                    # a partial file after each case
    data["seconds"] = round(time.perf_counter() - t0, 1)
    write_json(a.out, data)
    log(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
