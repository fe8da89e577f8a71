"""The model terms of a robot declaration, emitted as C99 source (issue 22 item 2c, issue 23).

The same symbolic terms as the numpy module of :mod:`pkmcross.model.derive`
(:func:`~pkmcross.model.derive.symbolic_terms`: eqs. 1–5, 9–11, 26–27, friction of eq. 58),
through sympy's common-subexpression elimination and its C99 printer. Per robot ``NAME``
the source defines four pure functions of flat ``double`` arrays — no allocation, no global
state, only ``<math.h>``:

* ``pkm_NAME_closures(x, qa, qd, p, h, h_a)``;
* ``pkm_NAME_h``, ``pkm_NAME_h_A``, ``pkm_NAME_h_a``, ``pkm_NAME_h_a_Jd`` ``(x, qa, qd, p, ...)``:
  h alone, h with A, h_a alone, h_a with Jd — what a Newton solve of the DGM rule needs at an
  iterate, without the other terms' arithmetic and trigonometry (a third of the C step's
  time was sincos in the full closures and kinematics);
* ``pkm_NAME_kinematics(x, qa, qd, x_dot, qa_dot, qd_dot, p, pkm_kin *k)``;
* ``pkm_NAME_dynamics(x, qa, qd, x_dot, qa_dot, qd_dot, p, coulomb_velocity, pkm_dyn *d)``;
* ``pkm_NAME_working_modes(x, qa, p, out)`` (the declared labels' expressions; their signs
  are the working mode, as :meth:`DeclaredMechanism.working_mode`);

and a constant descriptor ``const pkm_model pkm_model_NAME`` (name, sizes, parameter names,
the four functions). Matrices are row-major with the term's own shape (``A[i*n + j]``);
``pkm_kin``/``pkm_dyn`` and ``pkm_model`` are declared in ``pkm_model.h`` (:data:`MODEL_H`,
the C library's internal header, written by :mod:`pkmcross.deploy`).

:func:`c_source` derives (seconds: the 3-RRR's sympy derivation is the slow part) and
caches the text on disk next to the numpy modules, keyed like them by
:func:`~pkmcross.model.derive.cache_key` plus this file's source: generated on demand,
never committed; ``python -m pkmcross.model.robots.declared --c DIR [NAME ...]`` writes
it (:func:`write_c`).
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

from pkmcross.core.errors import InputError
from pkmcross.model.declaration import Named, Ops, Robot
from pkmcross.model.derive import (CACHE_ENV, DYN_TERMS, KIN_TERMS, cache_key, cse_terms,
                                   symbolic_terms)
__all__ = ["c_source", "generate_c", "MODEL_H", "MAX_N", "MAX_ND", "c_key", "write_c"]

#: the largest n_dof and n_d the C library's fixed-size work arrays hold
#: the largest n_dof the C library's fixed-size arrays hold (its ``N_``)
MAX_N = 3
#: the largest n_d they hold (its ``ND_``)
MAX_ND = 4

#: the internal header every generated model and the control laws include
MODEL_H = f"""/* pkm_model.h: the model interface of the pkmcross C library (generated terms).
   Internal header; the public interface is pkmcross.h. */
#ifndef PKM_MODEL_H
#define PKM_MODEL_H

#define PKM_MAX_N {MAX_N}
#define PKM_MAX_ND {MAX_ND}
#define PKM_MAX_Q (PKM_MAX_N + PKM_MAX_ND)

/* kinematic terms of eqs. (1), (2), (26), (27); row-major, each with its own shape:
   A, B (n, n), Jx, Ja (nd, n), Jd (nd, nd), b (n), d (nd) */
typedef struct {{
    double A[PKM_MAX_N * PKM_MAX_N], B[PKM_MAX_N * PKM_MAX_N];
    double Jx[PKM_MAX_ND * PKM_MAX_N], Ja[PKM_MAX_ND * PKM_MAX_N], Jd[PKM_MAX_ND * PKM_MAX_ND];
    double b[PKM_MAX_N], d[PKM_MAX_ND];
}} pkm_kin;

/* dynamic terms of eqs. (9)-(11): Ma (n, n+nd), ca (n), Md (nd, n+nd), cd (nd), Mx (n, n),
   cx (n) */
typedef struct {{
    double Ma[PKM_MAX_N * PKM_MAX_Q], ca[PKM_MAX_N];
    double Md[PKM_MAX_ND * PKM_MAX_Q], cd[PKM_MAX_ND];
    double Mx[PKM_MAX_N * PKM_MAX_N], cx[PKM_MAX_N];
}} pkm_dyn;

typedef struct pkm_model {{
    const char *name, *key;  /* key: pkmcross.model.derive_c.c_key of the declaration */
    int n_dof, n_d, n_p, n_labels;
    const char *const *parameter_names;
    void (*closures)(const double *x, const double *qa, const double *qd, const double *p,
                     double *h, double *h_a);
    void (*kinematics)(const double *x, const double *qa, const double *qd,
                       const double *x_dot, const double *qa_dot, const double *qd_dot,
                       const double *p, pkm_kin *k);
    void (*dynamics)(const double *x, const double *qa, const double *qd,
                     const double *x_dot, const double *qa_dot, const double *qd_dot,
                     const double *p, double coulomb_velocity, pkm_dyn *d);
    void (*working_modes)(const double *x, const double *qa, const double *p, double *out);
    /* h; h and A; h_a; h_a and Jd (the DGM rule's Newton iterates) */
    void (*h)(const double *x, const double *qa, const double *qd, const double *p, double *h);
    void (*h_A)(const double *x, const double *qa, const double *qd, const double *p,
                double *h, double *A);
    void (*h_a)(const double *x, const double *qa, const double *qd, const double *p,
                double *h_a);
    void (*h_a_Jd)(const double *x, const double *qa, const double *qd, const double *p,
                   double *h_a, double *Jd);
}} pkm_model;

#endif
"""


def _printer():
    from sympy.printing.c import C99CodePrinter
    return C99CodePrinter()


def _body(outputs, unpack, pre=()):
    """Lines of a function body: unpack the inputs used, CSE temporaries, store outputs
    (C lvalue prefix, sympy Matrix)."""
    pr = _printer()
    repl, red, used = cse_terms([mat for _, mat in outputs])
    lines = []
    for src, syms in unpack:
        for i, s in enumerate(syms):
            if s in used:
                lines.append(f"const double {s.name} = {src}[{i}];")
    lines.extend(pre)
    for s, e in repl:
        lines.append(f"const double {s} = {pr.doprint(e)};")
    k = 0
    for dst, mat in outputs:
        for i, e in enumerate(red[k:k + len(mat)]):
            lines.append(f"{dst}[{i}] = {pr.doprint(e)};")
        k += len(mat)
    return lines


def _function(signature, lines):
    return signature + " {\n" + "".join(f"    {ln}\n" for ln in lines) + "}\n"


def _ident(name: str) -> str:
    if not name.isidentifier() or not name.isascii():
        raise InputError(f"robot name {name!r} is not a C identifier")
    return name


def generate_c(robot: Robot, key: str = "") -> str:
    """The C99 source of one declaration's terms (see the module docstring)."""
    import sympy as sp
    if not isinstance(robot, Robot):
        raise InputError(f"expected a Robot declaration, got {type(robot).__name__}")
    if robot.n_dof > MAX_N or robot.n_d > MAX_ND:
        raise InputError(f"robot {robot.name!r} has n_dof={robot.n_dof}, n_d={robot.n_d}; the C "
                         f"library holds n_dof <= {MAX_N}, n_d <= {MAX_ND}")
    t = symbolic_terms(robot)
    T = t.terms
    nm = _ident(robot.name)
    P = list(t.p.values())
    state = [("x", t.x), ("qa", t.qa), ("qd", t.qd), ("x_dot", t.dx), ("qa_dot", t.dqa),
             ("qd_dot", t.dqd), ("p", P)]
    # (void) casts keep unused-parameter warnings away for robots whose terms skip an input
    void = ["(void)x; (void)qa; (void)qd; (void)x_dot; (void)qa_dot; (void)qd_dot; (void)p;"]
    where = str(robot.source)
    where = where[where.find("pkmcross/"):] if "pkmcross/" in where else where
    src = [f"/* Generated by pkmcross.model.derive_c from the declaration of robot {robot.name!r}\n"
           f"   ({where}). Do not edit: regenerate with\n"
           f"   python -m pkmcross.model.robots.declared --c DIR {robot.name}\n"
           f"   key {key} */\n",
           "#include <math.h>\n#include \"pkm_model.h\"\n",
           "static double pkm__coulomb(double v, double vc) {\n"
           "    /* the Coulomb shape of eq. (58): sign(v), or tanh(v/vc) when vc > 0 */\n"
           "    return vc == 0.0 ? (double)((v > 0.0) - (v < 0.0)) : tanh(v / vc);\n}\n"]
    src.append(_function(
        f"static void pkm_{nm}_closures(const double *x, const double *qa, const double *qd, "
        "const double *p, double *h, double *h_a)",
        ["(void)x; (void)qa; (void)qd; (void)p; (void)h_a;"]
        + _body([("h", T["h"]), ("h_a", T["h_a"])],
                [("x", t.x), ("qa", t.qa), ("qd", t.qd), ("p", P)])))
    geo = [("x", t.x), ("qa", t.qa), ("qd", t.qd), ("p", P)]
    for fn, outs in (("h", [("h", T["h"])]), ("h_A", [("h", T["h"]), ("A", T["A"])]),
                     ("h_a", [("h_a", T["h_a"])]), ("h_a_Jd", [("h_a", T["h_a"]), ("Jd", T["Jd"])])):
        args = ", ".join(f"double *{o}" for o, _ in outs)
        src.append(_function(
            f"static void pkm_{nm}_{fn}(const double *x, const double *qa, const double *qd, "
            f"const double *p, {args})",
            ["(void)x; (void)qa; (void)qd; (void)p;"]
            + (_body(outs, geo) if all(len(m) for _, m in outs) else [])))
    src.append(_function(
        f"static void pkm_{nm}_kinematics(const double *x, const double *qa, const double *qd, "
        "const double *x_dot, const double *qa_dot, const double *qd_dot, const double *p, "
        "pkm_kin *k)",
        void + _body([(f"k->{n}", T[n]) for n in KIN_TERMS], state)))
    pre = [f"const double {s.name} = pkm__coulomb({v.name}, coulomb_velocity);"
           for s, v in zip(t.S, t.dqa)]
    # qa_dot is unpacked whole when friction reads it: the Coulomb shapes come first
    dyn_unpack = [(s, syms) for s, syms in state]
    dyn_lines = _body([(f"d->{n}", T[n]) for n in DYN_TERMS], dyn_unpack, pre=pre)
    for j, v in enumerate(t.dqa):            # friction needs every qa_dot it names
        decl = f"const double {v.name} = qa_dot[{j}];"
        if any(f"pkm__coulomb({v.name}," in ln for ln in dyn_lines) and decl not in dyn_lines:
            dyn_lines.insert(0, decl)
    src.append(_function(
        f"static void pkm_{nm}_dynamics(const double *x, const double *qa, const double *qd, "
        "const double *x_dot, const double *qa_dot, const double *qd_dot, const double *p, "
        "double coulomb_velocity, pkm_dyn *d)",
        void + ["(void)coulomb_velocity;"] + dyn_lines))
    if robot.working_modes is not None:
        wm = list(robot.working_modes(Ops(sp.sin, sp.cos, sp.sqrt), _named_params(robot, t.p),
                                      Named(robot, "x", robot.x_names, t.x),
                                      Named(robot, "qa", robot.qa_names, t.qa)))
    else:
        wm = [sp.Integer(1)] * robot.n_dof
    src.append(_function(
        f"static void pkm_{nm}_working_modes(const double *x, const double *qa, "
        "const double *p, double *out)",
        ["(void)x; (void)qa; (void)p;"]
        + _body([("out", sp.Matrix([sp.sympify(e) for e in wm]))],
                [("x", t.x), ("qa", t.qa), ("p", P)])))
    names = ", ".join(f'"{n}"' for n in robot.parameter_names)
    src.append(f"static const char *const pkm_{nm}_parameters[] = {{{names}}};\n")
    src.append(f"const pkm_model pkm_model_{nm} = {{\"{robot.name}\", \"{key}\", {robot.n_dof}, {robot.n_d}, "
               f"{len(P)}, {len(wm)}, pkm_{nm}_parameters, pkm_{nm}_closures, "
               f"pkm_{nm}_kinematics, pkm_{nm}_dynamics, pkm_{nm}_working_modes, "
               f"pkm_{nm}_h, pkm_{nm}_h_A, pkm_{nm}_h_a, pkm_{nm}_h_a_Jd}};\n")
    return "\n".join(src)


def _named_params(robot, symbols):
    class _P:
        def __getattr__(self, name):
            try:
                return symbols[name]
            except KeyError:
                raise robot.refuse(f"parameter {name!r} is used but not declared") from None
    return _P()


#: id(robot) -> (robot, its c_key): computed once per declaration and process (hashing its
#: fingerprint and the generators' sources took 3.4 ms, paid at every controller file made)
_C_KEYS: dict = {}


def c_key(robot: Robot) -> str:
    """The cache key of a declaration's C source: the numpy module's key and this file."""
    hit = _C_KEYS.get(id(robot))
    if hit is not None and hit[0] is robot:
        return hit[1]
    h = hashlib.sha256(cache_key(robot).encode())
    h.update(Path(__file__).read_bytes())
    key = h.hexdigest()[:16]
    _C_KEYS[id(robot)] = (robot, key)
    return key


def _cache_dirs():
    dirs = [Path(os.environ[CACHE_ENV])] if os.environ.get(CACHE_ENV) else []
    return dirs + [Path(__file__).resolve().parent / "__pycache__" / "derived",
                   Path(tempfile.gettempdir()) / f"pkmcross-derived-{os.getuid()}"]


def c_source(robot: Robot) -> str:
    """The C source of ``robot`` (see :func:`generate_c`): read from the cache of the
    derived models when there, else generated and written there (atomically)."""
    key = c_key(robot)
    name = f"{robot.name}_{key}.c"
    for d in _cache_dirs():
        if (d / name).exists():
            return (d / name).read_text()
    src = generate_c(robot, key)
    for d in _cache_dirs():
        try:
            d.mkdir(parents=True, exist_ok=True)
            tmp = d / f".{name}.{os.getpid()}.tmp"
            tmp.write_text(src)
            os.replace(tmp, d / name)
            for old in d.glob(f"{robot.name}_*.c"):
                if old.name != name and len(old.stem) == len(robot.name) + 17:
                    old.unlink(missing_ok=True)
            break
        except OSError:
            continue
    return src


def write_c(robots: dict, names, out, err=None) -> int:
    """Write ``pkm_model.h`` and ``pkm_model_NAME.c`` of ``robots`` (name → declaration; the
    ``names`` among them, all when empty) to the directory ``out``; 0, or 2 (nothing
    written) for an unknown name."""
    err = sys.stderr if err is None else err
    bad = [n for n in names if n not in robots]
    if bad:
        print(f"unknown robot(s) {bad}; expected some of {sorted(robots)}", file=err)
        return 2
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "pkm_model.h").write_text(MODEL_H)
    for n in names or sorted(robots):
        (out / f"pkm_model_{n}.c").write_text(c_source(robots[n]))
        print(out / f"pkm_model_{n}.c")
    return 0
