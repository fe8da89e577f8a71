"""Declared robots (issue 22, step A): the cost of deriving their terms, of loading them from
the cache, and of evaluating them, against the hand-written numpy models; and the same
derivation and evaluation with CasADi, which is why the generator uses sympy.

Run: python benchmarks/bench_declarations.py [--repeat R] [--states N] [--json FILE]

Rows, per robot (five-bar, five-bar + dyad, 3-RPR):

* ``derive`` — first use: sympy differentiation, CSE and printing of every term, the
  module written to a fresh cache directory and imported (median of R, each forced);
  ``sympy import`` is listed once (paid by the first derivation of a process);
* ``cached load`` — :func:`pkmcross.model.derive.derive` when the module is in the cache
  (key hash + import of the generated file), median of R;
* ``kinematics`` / ``dynamics`` — one call at a state, µs, median over N seeded random
  consistent states × R passes: the generated numpy, the hand-written numpy, and CasADi's
  Function of the same expressions called from Python (``casadi call``: numpy arrays in,
  numpy arrays out, as the generated functions; ``casadi DM``: the call alone, inputs
  already CasADi DMs and outputs left as DMs);
* ``casadi build`` — the same terms as CasADi SX expressions and Functions (median of R).

Every figure is measured in this run on this machine; the worst relative difference of the
generated terms from the hand-written ones over the N states is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time

import numpy as np

from pkmcross.model.declaration import Ops, evaluate
from pkmcross.model.derive import derive
from pkmcross.model.robots.declared import DECLARED
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr.model import ThreeRPR

ROBOTS = {
    "five_bar": FiveBar.ls2n(m12=0.03, m22=0.045, c12=0.04, c22=0.05, I12=2.5e-5, I22=3.5e-5),
    "five_bar_dyad": FiveBarDyad.lpjts_demo(),
    "three_rpr": ThreeRPR.ipc(I_leg=(1e-3, 2e-3, 3e-3), m_slider=(0.1, 0.2, 0.3)),
}


def params(name, r):
    """The declaration's parameter values of a hand-written robot."""
    if name == "three_rpr":
        p = dict(A1x=r.A1[0], A1y=r.A1[1], A2x=r.A2[0], A2y=r.A2[1], A3x=r.A3[0],
                 A3y=r.A3[1], b2x=r.b2[0], b2y=r.b2[1], b3x=r.b3[0], b3y=r.b3[1],
                 rho_min=r.rho_min, rho_max=r.rho_max, m=r.m, cx=r._cm[0], cy=r._cm[1],
                 Izz=r._Izz)
        for i in range(3):
            p.update({f"fs{i + 1}": r.fs[i], f"fv{i + 1}": r.fv[i],
                      f"I_leg{i + 1}": r.I_leg[i], f"m_slider{i + 1}": r.m_slider[i]})
        return p
    fb = r if name == "five_bar" else r.five_bar
    p = dict(A11x=fb.A11[0], A11y=fb.A11[1], A21x=fb.A21[0], A21y=fb.A21[1], l11=fb.l11,
             l12=fb.l12, l21=fb.l21, l22=fb.l22, zz11=fb.zz11, zz21=fb.zz21, m3=fb.m3,
             fs11=fb.fs[0], fs21=fb.fs[1], foff11=fb.foff[0], foff21=fb.foff[1],
             fv11=fb.fv[0], fv21=fb.fv[1])
    if name == "five_bar":
        p.update(m12=fb.m12, m22=fb.m22, c12=fb.c12, c22=fb.c22, I12=fb.I12, I22=fb.I22)
    else:
        p.update(Cx=r.C[0], Cy=r.C[1], l31=r.l31, l32=r.l32, m31=r.m31, m32=r.m32,
                 I31=r.I31, I32=r.I32)
    return p


def states(name, robot, n, seed):
    """n seeded random consistent states (x in the workspace, qa by the IGM, velocities by
    eqs. (1), (2))."""
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = robot.bounding_box(pad=0.0)
    out = []
    while len(out) < n:
        if name == "three_rpr":
            x = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)])
            if not robot.in_workspace(x, margin=0.005):
                continue
            qa = robot.igm(x, robot.working_mode_default)
            if abs(robot.type2_indicator(x, qa)) < 1e-3:
                continue
        else:
            x = rng.uniform([x0, y0], [x1, y1])
            if not robot.in_workspace(x, margin=2e-3):
                continue
            qa = robot.igm(x, robot.working_mode_default)
            if abs(robot.type2_indicator(x, qa)) < 0.02 or robot.type1_margin(x, qa) < 0.02:
                continue
        out.append(robot.state(x, qa, x_dot=rng.normal(0, 0.3, robot.n_dof)))
    return out


def median_call_us(fn, sts, repeat):
    """Median over states × passes of one call, µs (each timed over a batch of 20 calls)."""
    ts = []
    for _ in range(repeat):
        for s in sts:
            t0 = time.perf_counter()
            for _ in range(20):
                fn(s)
            ts.append((time.perf_counter() - t0) / 20 * 1e6)
    return statistics.median(ts)


# ---------------------------------------------------------------------- CasADi, the alternative
def casadi_build(robot_decl):
    """Kinematics and dynamics Functions of the same declaration in CasADi SX."""
    import casadi as ca

    r = robot_decl
    sym = lambda pre, names: [ca.SX.sym(f"{pre}_{n}") for n in names]  # noqa: E731
    p = {n: ca.SX.sym(f"p_{n}") for n in r.parameter_names}
    x, qa, qd = sym("x", r.x_names), sym("qa", r.qa_names), sym("qd", r.qd_names)
    dx, dqa, dqd = sym("dx", r.x_names), sym("dqa", r.qa_names), sym("dqd", r.qd_names)
    S = sym("S", r.qa_names)
    h, ha, bodies = evaluate(r, Ops(ca.sin, ca.cos, ca.sqrt), p, x, qa, qd)
    V = ca.vertcat
    X, QA, QD, DX, DQA, DQD = (V(*v) for v in (x, qa, qd, dx, dqa, dqd))
    P = V(*p.values())
    h, ha = V(*h), V(*ha)
    n = r.n_dof
    z1, dz1 = V(X, QA), V(DX, DQA)
    J1 = ca.jacobian(h, z1)
    b = ca.jacobian(J1 @ dz1, z1) @ dz1
    z2, dz2 = V(X, QA, QD), V(DX, DQA, DQD)
    J2 = ca.jacobian(ha, z2)
    d = ca.jacobian(J2 @ dz2, z2) @ dz2

    def lagrange(bs, q, dq):
        T = 0
        for bd in bs:
            v = ca.jacobian(V(*bd.com), q) @ dq
            om = ca.jacobian(V(bd.angle), q) @ dq
            T = T + 0.5 * bd.mass * ca.dot(v, v) + 0.5 * bd.inertia * ca.dot(om, om)
        T = ca.SX(T)
        mom = ca.gradient(T, dq)
        return ca.jacobian(mom, dq), ca.jacobian(mom, q) @ dq - ca.gradient(T, q)

    tree = [b_ for b_ in bodies if b_.part == "tree"]
    plat = [b_ for b_ in bodies if b_.part == "platform"]
    M, c = lagrange(tree, V(QA, QD), V(DQA, DQD))
    Mx, cx = lagrange(plat, X, DX)
    fr = {f.joint: f for f in r.friction}
    fric = []
    for j, nm in enumerate(r.qa_names):
        f, val = fr.get(nm), 0
        if f is not None:
            val = ((p[f.coulomb] * S[j] if f.coulomb else 0) + (p[f.viscous] * dqa[j]
                   if f.viscous else 0) + (p[f.offset] if f.offset else 0))
        fric.append(val)
    ins = [X, QA, QD, DX, DQA, DQD, P]
    kin = ca.Function("kin", ins, [ca.jacobian(h, X), ca.jacobian(h, QA), J2[:, :n],
                                   -J2[:, n:2 * n], -J2[:, 2 * n:], b, d])
    dyn = ca.Function("dyn", ins + [V(*S)], [M[:n, :], c[:n] + V(*fric), M[n:, :], c[n:],
                                             Mx, cx])
    return kin, dyn


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    a = ap.parse_args(argv)
    out = {"repeat": a.repeat, "states": a.states, "robots": {}}
    t0 = time.perf_counter()
    import sympy  # noqa: F401
    out["sympy_import_s"] = time.perf_counter() - t0
    try:
        import casadi  # noqa: F401
        have_casadi = True
    except ImportError:
        have_casadi = False
    print(f"sympy import {out['sympy_import_s']:.2f} s; repeat {a.repeat}, {a.states} states")
    tmp = tempfile.mkdtemp(prefix="bench-derived-")
    os.environ["PKMCROSS_DERIVED_DIR"] = tmp
    for name, robot in ROBOTS.items():
        decl = DECLARED[name]
        t_derive = [derive(decl, force=True).seconds for _ in range(a.repeat)]
        t_load = []
        for _ in range(a.repeat):
            t1 = time.perf_counter()
            d = derive(decl)
            t_load.append(time.perf_counter() - t1)
            assert d.seconds == 0.0
        gen = d.bind(params(name, robot))
        sts = states(name, robot, a.states, seed=1)
        worst = 0.0
        for s in sts:
            for g, hw in ((gen.kinematics(s), robot.kinematics(s)),
                          (gen.dynamics(s), robot.dynamics(s))):
                for f in g.__dataclass_fields__:
                    ga, ha = np.asarray(getattr(g, f)), np.asarray(getattr(hw, f))
                    den = max(np.linalg.norm(ha), np.linalg.norm(ga))
                    if den > 0:
                        worst = max(worst, float(np.max(np.abs(ga - ha)) / den))
        row = dict(
            derive_s=statistics.median(t_derive), cached_load_ms=statistics.median(t_load) * 1e3,
            generated_lines=sum(1 for _ in open(d.path)),
            kin_generated_us=median_call_us(gen.kinematics, sts, a.repeat),
            kin_hand_us=median_call_us(robot.kinematics, sts, a.repeat),
            dyn_generated_us=median_call_us(gen.dynamics, sts, a.repeat),
            dyn_hand_us=median_call_us(robot.dynamics, sts, a.repeat),
            worst_rel_diff=worst)
        if have_casadi:
            tb = []
            for _ in range(a.repeat):
                t1 = time.perf_counter()
                kin_f, dyn_f = casadi_build(decl)
                tb.append(time.perf_counter() - t1)
            row["casadi_build_s"] = statistics.median(tb)
            pv = gen.p

            def ca_kin(s):
                return [np.array(m) for m in kin_f(s.x, s.qa, s.qd, s.x_dot, s.qa_dot,
                                                   s.qd_dot, pv)]

            def ca_dyn(s):
                return [np.array(m) for m in dyn_f(s.x, s.qa, s.qd, s.x_dot, s.qa_dot,
                                                   s.qd_dot, pv, np.sign(s.qa_dot))]
            dm = {id(s): [casadi.DM(np.asarray(v, float)) for v in
                          (s.x, s.qa, s.qd, s.x_dot, s.qa_dot, s.qd_dot)] for s in sts}
            pdm, sdm = casadi.DM(pv), {id(s): casadi.DM(np.sign(s.qa_dot)) for s in sts}

            def ca_kin_raw(s):
                return kin_f(*dm[id(s)], pdm)

            def ca_dyn_raw(s):
                return dyn_f(*dm[id(s)], pdm, sdm[id(s)])
            s0 = sts[0]
            ck = ca_kin(s0)
            gk = gen.kinematics(s0)
            row["casadi_vs_generated"] = max(
                float(np.max(np.abs(np.ravel(c_) - np.ravel(getattr(gk, f)))))
                for c_, f in zip(ck, ("A", "B", "Jx", "Ja", "Jd", "b", "d")))
            row["kin_casadi_us"] = median_call_us(ca_kin, sts, a.repeat)
            row["dyn_casadi_us"] = median_call_us(ca_dyn, sts, a.repeat)
            row["kin_casadi_raw_us"] = median_call_us(ca_kin_raw, sts, a.repeat)
            row["dyn_casadi_raw_us"] = median_call_us(ca_dyn_raw, sts, a.repeat)
        out["robots"][name] = row
        print(f"\n{name}: derive {row['derive_s']:.2f} s (first use, {row['generated_lines']} "
              f"lines), cached load {row['cached_load_ms']:.1f} ms; worst relative "
              f"difference from the hand-written terms {worst:.1e}")
        print(f"  {'µs per call':<12}{'generated':>11}{'hand-written':>14}{'ratio':>8}"
              + (f"{'casadi call':>13}{'casadi DM':>11}" if have_casadi else ""))
        for k in ("kin", "dyn"):
            g, hw = row[f"{k}_generated_us"], row[f"{k}_hand_us"]
            line = f"  {('kinematics' if k == 'kin' else 'dynamics'):<12}{g:>11.1f}{hw:>14.1f}" \
                   f"{g / hw:>8.2f}"
            if have_casadi:
                line += f"{row[f'{k}_casadi_us']:>13.1f}{row[f'{k}_casadi_raw_us']:>11.1f}"
            print(line)
        if have_casadi:
            print(f"  casadi build {row['casadi_build_s'] * 1e3:.0f} ms (no Python source; "
                  f"max |casadi − generated| kinematics {row['casadi_vs_generated']:.1e})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
