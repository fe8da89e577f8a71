"""The singularity-robust LQR (Bordalba et al. 2018) against the paper's controller
(SingularityCTC, eqs. 18/38/52, ω = 30 rad/s, ζ = 1) and the classical CTC (eq. 12).

Run: python benchmarks/bench_lqr.py [--trials N] [--seed S] [--case five-bar|rpr|all]
     [--json FILE]

Scenarios, per case (1 kHz control, estimator from the reference for every controller):

* ``nominal`` — plant = the controller's model (the KKT plant, compiled);
* ``mismatch`` — Pinocchio plant with m3 × 1.2, proximal inertias × 0.8 and 20 g distal links
  (five-bar; ``pkmcross.experiments.cases.true_params``), platform mass × 1.2 and inertia × 0.8 (3-RPR);
* ``trials`` — N trials with the case's identified parameters off by U(±10 %) and the
  case's trial sensor (``pkmcross.experiments.cases.trial_sensor``: 17-bit encoders with 2e-5 rad noise
  on the five-bar, a 1 µm linear scale with 1 µm noise on the 3-RPR; velocity by
  differencing), seeds from ``SeedSequence(seed).spawn(N)``, the same draws for every
  controller.

Columns: crossings that succeeded; peak |τ|; largest torque step within ±50 ms of a planned
crossing; peak and RMS joint errors (rad for the five-bar, m for the 3-RPR); final platform
position error; RMS torque increment per period (noise in the command); trials give the
median and [min, max]. Step time: median over the 1,401 (1,601) grid samples of one call
with perturbed readings, the real-time case (LQR: the numpy lean path; CTCs: the C step
with the reference tabulated on the grid). Offline: the LQR's table build.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from pkmcross import FiveBar
from pkmcross.experiments.cases import (CASES, ExperimentConfig, perturbed_plant_params,
                                        plant_params)

try:                                      # the case's trial sensor (linear scale on the 3-RPR)
    from pkmcross.experiments.cases import trial_sensor
except ImportError:                       # pragma: no cover - before per-case trial sensors
    from pkmcross.experiments.cases import TRIAL_SENSOR

    def trial_sensor(case):
        return TRIAL_SENSOR
from pkmcross.control import ClassicalCTC, SingularityCTC
from pkmcross.control.lqr import SingularityLQR
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.plants import KKTFiveBar, KKTPlant, PinocchioFiveBar, PinocchioThreeRPR
from pkmcross.reference import paper_table2, rpr_crossing
from pkmcross.simulation import simulate
from pkmcross.simulation.loop import control_grid

RATE = 1000.0
OMEGA = 30.0


def _case(name):
    if name == "five-bar":
        m = FiveBar.ls2n()
        return m, paper_table2(m), 0.1, "paper-table2"
    m = ThreeRPR.ipc()
    return m, rpr_crossing(m), 0.05, "rpr-crossing"


def _plant(params, pinocchio=False):
    if isinstance(params, ThreeRPR):
        return PinocchioThreeRPR(params, dt=2.5e-4) if pinocchio else KKTPlant(params)
    if pinocchio:
        return PinocchioFiveBar(params, dt=2.5e-4)
    if params.m12 or params.m22 or params.I12 or params.I22:
        return KKTPlant(params)
    return KKTFiveBar(params)


def _controllers(model, ref, eps, table):
    t0 = time.perf_counter()
    lqr = SingularityLQR(model, ref, rate_hz=RATE, omega=OMEGA, eps=eps, table=table)
    build = time.perf_counter() - t0
    kp, kd = OMEGA**2, 2 * OMEGA
    main = {"lqr": lqr,
            "singular": SingularityCTC(model, ref, kp, kd, eps=eps, eps_s=eps),
            "classic": ClassicalCTC(model, ref, kp, kd)}
    # ablations, single runs only: u* as SingularityCTC gives it (no ZOH correction), and
    # both laws with the encoder-only DGM estimator
    extra = {"lqr, u* uncorrected": SingularityLQR(model, ref, rate_hz=RATE, omega=OMEGA,
                                                   eps=eps, table=table, feedforward="ctc"),
             "lqr, dgm": SingularityLQR(model, ref, rate_hz=RATE, omega=OMEGA, eps=eps,
                                        table=table, estimator="dgm"),
             "singular, dgm": SingularityCTC(model, ref, kp, kd, eps=eps, eps_s=eps,
                                             estimator="dgm")}
    return main, extra, build


def _row(res):
    m = res.metrics
    n = res.n_valid
    dtau = np.diff(res.tau_cmd[:n], axis=0)
    ok = sum(c["success"] for c in m["crossings"]) if res.status in ("ok", "saturated") else 0
    return {"status": res.status, "crossings": int(ok), "planned": len(m["crossings"]),
            "peak_tau": float(np.max(m["peak_abs_effort"])),
            "step_near": m["max_effort_step_near_crossing"],
            "peak_err": float(np.max(m["peak_error"])),
            "rms_err": float(np.max(m["rms_error"])),
            "final_pos": m["final_position_error"],
            "dtau_rms": float(np.sqrt(np.mean(dtau**2))) if dtau.size else 0.0}


def step_time_us(ctrl, table, rng):
    """Median µs of one step on the grid with readings 1e-3 rad / 1e-2 rad/s off."""
    if ctrl._fast is not None:
        ctrl._fast.tabulate(table, RATE)
    ctrl.reset()
    qa = table.qa + rng.normal(size=table.qa.shape) * 1e-3
    qad = table.qa_dot + rng.normal(size=table.qa.shape) * 1e-2
    ts = []
    for k in range(len(table)):
        a, b, t = np.ascontiguousarray(qa[k]), np.ascontiguousarray(qad[k]), float(table.t[k])
        t0 = time.perf_counter()
        ctrl.step(t, a, b)
        ts.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(ts)


def run_case(name, trials, seed):
    model, ref, eps, case = _case(name)
    names, sensor = CASES[case].trial_parameters, trial_sensor(case)
    table = ref.tabulate(control_grid(ref, RATE))
    ctrls, extra, build = _controllers(model, ref, eps, table)
    allc = {**ctrls, **extra}
    builds = [build]
    for _ in range(2):          # the build's median (the reference table is shared)
        t0 = time.perf_counter()
        SingularityLQR(model, ref, rate_hz=RATE, omega=OMEGA, eps=eps, table=table)
        builds.append(time.perf_counter() - t0)
    out = {"case": name, "offline": {**ctrls["lqr"].offline, "build_median_s":
                                     statistics.median(builds)}, "scenarios": {}}
    rng = np.random.default_rng(seed)
    out["step_us"] = {k: step_time_us(c, table, rng) for k, c in allc.items()}
    near = np.zeros(len(table) - 1, bool)
    for c in ref.crossings:
        near |= np.abs(table.t[1:] - c.t_s) <= 0.05
    uff = ctrls["lqr"].u_ff
    out["offline"]["feedforward_step_near_crossing"] = float(np.abs(np.diff(uff, axis=0))[near].max())
    out["offline"]["feedforward_peak"] = float(np.abs(uff).max())
    if isinstance(model, FiveBar):
        cfg = ExperimentConfig(true_m3_scale=1.2, true_zz_scale=0.8, true_distal_mass=0.02)
    else:
        cfg = ExperimentConfig(case="rpr-crossing", true_m3_scale=1.2, true_zz_scale=0.8)
    mis = plant_params(model, cfg)
    for scen, params, pin in (("nominal", model, False), ("mismatch", mis, True)):
        out["scenarios"][scen] = {k: _row(simulate(_plant(params, pin), c, ref, rate_hz=RATE,
                                                   table=table))
                                  for k, c in allc.items()}
    kids = np.random.SeedSequence(seed).spawn(trials)
    rows = {k: [] for k in ctrls}
    for ss in kids:
        for k, c in ctrls.items():
            rng = np.random.default_rng(ss)          # the same draws for every controller
            params, _ = perturbed_plant_params(model, rng, 0.1, names)
            rows[k].append(_row(simulate(_plant(params), c, ref, rate_hz=RATE, table=table,
                                         sensor=sensor, rng=rng)))
    out["scenarios"]["trials"] = rows
    out["trial_sensor"] = repr(sensor)
    return out


def table_md(res):
    name = res["case"]
    eu = "rad" if name == "five-bar" else "m"
    tu = "N·m" if name == "five-bar" else "N"
    lines = [f"### {name}", "",
             f"| scenario | controller | crossings | peak abs torque [{tu}] | largest torque step "
             f"±50 ms of a crossing [{tu}] | peak joint error [{eu}] | RMS joint error [{eu}] | "
             f"final position error [m] | RMS torque increment [{tu}] | step [µs] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for scen, by in res["scenarios"].items():
        for k, r in by.items():
            st = f"{res['step_us'][k]:.1f}"
            if isinstance(r, list):
                ok = sum(x["crossings"] == x["planned"] and x["status"] in ("ok", "saturated")
                         for x in r)

                def s(key):
                    v = np.array([x[key] for x in r], float)
                    return f"{np.median(v):.3g} [{v.min():.3g}, {v.max():.3g}]"
                lines.append(f"| trials ({len(r)}) | {k} | {ok}/{len(r)} trials both | "
                             f"{s('peak_tau')} | {s('step_near')} | {s('peak_err')} | "
                             f"{s('rms_err')} | {s('final_pos')} | {s('dtau_rms')} | {st} |")
            else:
                cr = f"{r['crossings']}/{r['planned']}" + ("" if r["status"] == "ok"
                                                            else f" ({r['status']})")
                lines.append(f"| {scen} | {k} | {cr} | {r['peak_tau']:.3g} | {r['step_near']:.3g} | "
                             f"{r['peak_err']:.3g} | {r['rms_err']:.3g} | {r['final_pos']:.3g} | "
                             f"{r['dtau_rms']:.3g} | {st} |")
    o = res["offline"]
    lines += ["", f"LQR offline ({o['samples']} samples): {o['build_median_s']:.2f} s median "
              f"(feedforward {o['feedforward_s']:.2f} s, bases {o['bases_s']:.2f} s, "
              f"linearisation {o['linearisation_s']:.2f} s, Riccati {o['riccati_s']:.2f} s); "
              f"online table {o['table_bytes'] / 1e6:.2f} MB, all arrays "
              f"{o['all_arrays_bytes'] / 1e6:.2f} MB. The feedforward u* itself: peak "
              f"{o['feedforward_peak']:.3g}, largest step ±50 ms of a crossing "
              f"{o['feedforward_step_near_crossing']:.3g}.", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--case", choices=("five-bar", "rpr", "all"), default="all")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    names = ("five-bar", "rpr") if args.case == "all" else (args.case,)
    results = []
    for nm in names:
        r = run_case(nm, args.trials, args.seed)
        results.append(r)
        print(table_md(r), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
