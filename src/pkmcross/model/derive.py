"""The model terms derived from a robot declaration, emitted as numpy source (issue 22).

From a :class:`~pkmcross.model.declaration.Robot`, by symbolic differentiation (sympy):

* eqs. (1), (26): ``A = ∂h/∂x``, ``B = ∂h/∂qa``, ``b = żᵀ (∂²h/∂z²) ż`` with z = (x, qa);
* eqs. (2), (27): ``Jx = ∂h_a/∂x``, ``Ja = −∂h_a/∂qa``, ``Jd = −∂h_a/∂qd``,
  ``d = żᵀ (∂²h_a/∂z²) ż`` with z = (x, qa, qd) — the hand-written robots' signs;
* eqs. (3)–(5), (9)–(11): the kinetic energy of the open tree's bodies in q = (qa, qd),
  T = Σ ½ m |ṗ_G|² + ½ I θ̇², gives ``M = ∂²T/∂q̇²`` and
  ``c = (∂(M q̇)/∂q) q̇ − ∂T/∂q`` (Lagrange's equations, horizontal plane: no gravity);
  ``Ma, Md`` are the rows of M of qa and qd, ``ca`` adds the actuator friction of eq. (58)
  (fs·S(q̇) + fv·q̇ + f_off with S = sign, or tanh(q̇/v_c) for plants); the platform's
  bodies, functions of x, give ``Mx``, ``cx`` the same way.

Every term goes through common-subexpression elimination and is printed as a readable
Python function of flat arrays (scalar ``math``, numpy arrays out): ``closures``,
``kinematics``, ``dynamics``. The source is produced on first use and cached on disk by
:func:`cached_module` (the only I/O here), keyed by a hash of the declaration and of this
generator's source; ``python -m pkmcross.model.robots.declared`` regenerates it.

Why sympy and not CasADi (``benchmarks/bench_declarations.py`` measures both): sympy's
printers give readable numpy (and later C or numba) source, the oracle of "two paths, one
truth"; CasADi evaluates its expression graphs in its own virtual machine, gives no Python
source, and its per-call overhead from Python is several times a generated function's.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.model.declaration import Body, Ops, Robot, evaluate
from pkmcross.model.mechanism import Dynamics, Kinematics, State

__all__ = ["Terms", "Derived", "DerivedModel", "symbolic_terms", "cse_terms", "generate_source",
           "derive", "cached_module", "cache_key", "regenerate"]

#: kinematic terms, in the order ``kinematics`` returns them (fields of Kinematics)
KIN_TERMS = ("A", "B", "Jx", "Ja", "Jd", "b", "d")
#: dynamic terms, in the order ``dynamics`` returns them (fields of Dynamics)
DYN_TERMS = ("Ma", "ca", "Md", "cd", "Mx", "cx")
#: environment variable naming the directory of the generated modules
CACHE_ENV = "PKMCROSS_DERIVED_DIR"


def _sympy():
    import sympy
    return sympy


class Terms:
    """The symbols and symbolic terms of one declaration (sympy Matrices)."""

    def __init__(self, robot: Robot):
        sp = _sympy()
        self.robot = robot
        self.p = {n: sp.Symbol(f"p_{n}") for n in robot.parameter_names}
        self.x = [sp.Symbol(f"x_{n}") for n in robot.x_names]
        self.qa = [sp.Symbol(f"qa_{n}") for n in robot.qa_names]
        self.qd = [sp.Symbol(f"qd_{n}") for n in robot.qd_names]
        self.dx = [sp.Symbol(f"dx_{n}") for n in robot.x_names]
        self.dqa = [sp.Symbol(f"dqa_{n}") for n in robot.qa_names]
        self.dqd = [sp.Symbol(f"dqd_{n}") for n in robot.qd_names]
        #: Coulomb shape S(q̇) of each actuated joint (sign, or tanh(q̇/v_c))
        self.S = [sp.Symbol(f"S_{n}") for n in robot.qa_names]
        self.terms: dict = {}


def _check_depends(robot: Robot, what: str, exprs, allowed: set, terms: Terms):
    sp = _sympy()
    groups = (("qd", terms.qd), ("qa", terms.qa), ("x", terms.x))
    for e in exprs:
        free = sp.sympify(e).free_symbols
        extra = free - allowed
        if extra:
            names = []
            for group, syms in groups:
                names += [f"{group}.{s.name.split('_', 1)[1]}" for s in syms if s in extra]
            raise robot.refuse(f"{what} depends on {sorted(names) or sorted(map(str, extra))}; "
                               f"expected a function of {_allowed_text(allowed, terms)} only")


def _allowed_text(allowed, terms):
    parts = ["the parameters"]
    for group, syms in (("x", terms.x), ("qa", terms.qa), ("qd", terms.qd)):
        if syms and set(syms) <= allowed:
            parts.append(group)
    return ", ".join(parts)


def _lagrange(T, q, dq):
    """(M, c) of T(q, q̇): M = ∂²T/∂q̇², c = (∂(∂T/∂q̇)/∂q) q̇ − ∂T/∂q."""
    sp = _sympy()
    dq_v = sp.Matrix(dq)
    mom = sp.Matrix([sp.diff(T, v) for v in dq])                  # ∂T/∂q̇ = M q̇
    M = mom.jacobian(dq_v)
    c = mom.jacobian(sp.Matrix(q)) * dq_v - sp.Matrix([sp.diff(T, v) for v in q])
    return M, c.applyfunc(sp.expand)


def _kinetic(bodies, q, dq):
    """T = Σ ½ m |ṗ_G|² + ½ I θ̇² of bodies that are functions of q."""
    sp = _sympy()
    T = sp.Integer(0)
    for b in bodies:
        vx = sum(sp.diff(b.com[0], v) * w for v, w in zip(q, dq))
        vy = sum(sp.diff(b.com[1], v) * w for v, w in zip(q, dq))
        om = sum(sp.diff(b.angle, v) * w for v, w in zip(q, dq))
        T += sp.Rational(1, 2) * b.mass * (vx**2 + vy**2) + sp.Rational(1, 2) * b.inertia * om**2
    if T == 0:
        return T
    # trigsimp per coefficient of the velocities' monomials (T is a quadratic form in dq):
    # the same simplified terms as trigsimp on the whole of T (the mass matrices' entries
    # are these coefficients) at a fraction of the cost — the 3-RRR's derivation 9.6 -> 1.1 s
    P = sp.Poly(sp.expand(T), *dq)
    return sp.Add(*[sp.trigsimp(c) * sp.Mul(*[v**k for v, k in zip(dq, mon)])
                    for mon, c in P.terms()])


#: the terms derived in this process, by declaration (identity: id → (declaration, terms)):
#: the numpy, numba and C emitters of one robot share one derivation (the 3-RRR's takes
#: 1.1 s, 9.6 s before _kinetic's trigsimp per coefficient)
_TERMS: dict = {}


def symbolic_terms(robot: Robot) -> Terms:
    """Validate the declaration's functions and derive every term symbolically (once per
    process and declaration: the emitters only read the result).

    Refuses (:class:`~pkmcross.model.declaration.DeclarationError`) what
    :func:`~pkmcross.model.declaration.evaluate` refuses, and: a closure h that depends on qd,
    a tree body that depends on x, a platform body that depends on qa or qd, a mass or an
    inertia that is not a function of the parameters alone.
    """
    if not isinstance(robot, Robot):
        raise InputError(f"expected a Robot declaration, got {type(robot).__name__}")
    hit = _TERMS.get(id(robot))
    if hit is None or hit[0] is not robot:
        if len(_TERMS) >= 32:
            _TERMS.pop(next(iter(_TERMS)))
        hit = _TERMS[id(robot)] = (robot, _derive_terms(robot))
    return hit[1]


def _derive_terms(robot: Robot) -> Terms:
    sp = _sympy()
    t = Terms(robot)
    ops = Ops(sp.sin, sp.cos, sp.sqrt)
    h, ha, bodies = evaluate(robot, ops, t.p, t.x, t.qa, t.qd)
    h = sp.Matrix([sp.sympify(e) for e in h])
    ha = sp.Matrix([sp.sympify(e) for e in ha]) if robot.n_d else sp.zeros(0, 1)
    P = set(t.p.values())
    _check_depends(robot, "h", h, P | set(t.x) | set(t.qa), t)
    _check_depends(robot, "h_a", ha, P | set(t.x) | set(t.qa) | set(t.qd), t)
    tree, platform = [], []
    for b in bodies:
        b = Body(b.name, b.part, sp.sympify(b.mass), tuple(sp.sympify(c) for c in b.com),
                 sp.sympify(b.angle), sp.sympify(b.inertia))
        _check_depends(robot, f"mass of body {b.name!r}", [b.mass], P, t)
        _check_depends(robot, f"inertia of body {b.name!r}", [b.inertia], P, t)
        coords = set(t.qa) | set(t.qd) if b.part == "tree" else set(t.x)
        _check_depends(robot, f"{b.part} body {b.name!r}", [*b.com, b.angle], P | coords, t)
        (tree if b.part == "tree" else platform).append(b)

    X, QA = sp.Matrix(t.x), sp.Matrix(t.qa)
    # eqs. (1), (26)
    z1, dz1 = sp.Matrix(t.x + t.qa), sp.Matrix(t.dx + t.dqa)
    J1 = h.jacobian(z1)
    T = t.terms
    T["h"], T["h_a"] = h, ha
    T["A"], T["B"] = h.jacobian(X), h.jacobian(QA)
    T["b"] = (J1 * dz1).jacobian(z1) * dz1
    # eqs. (2), (27)
    z2, dz2 = sp.Matrix(t.x + t.qa + t.qd), sp.Matrix(t.dx + t.dqa + t.dqd)
    n, nd = robot.n_dof, robot.n_d
    if nd:
        J2 = ha.jacobian(z2)
        T["Jx"], T["Ja"], T["Jd"] = J2[:, :n], -J2[:, n:2 * n], -J2[:, 2 * n:]
        T["d"] = (J2 * dz2).jacobian(z2) * dz2
    else:
        T["Jx"], T["Ja"], T["Jd"], T["d"] = (sp.zeros(0, n), sp.zeros(0, n), sp.zeros(0, 0),
                                             sp.zeros(0, 1))
    # eqs. (3)–(5), (9)–(11): the open tree in q = (qa, qd), the platform in x
    q, dq = t.qa + t.qd, t.dqa + t.dqd
    M, c = _lagrange(_kinetic(tree, q, dq), q, dq)
    fr = {f.joint: f for f in robot.friction}
    fric = []
    for j, name in enumerate(robot.qa_names):
        f = fr.get(name)
        val = sp.Integer(0)
        if f is not None:
            if f.coulomb:
                val += t.p[f.coulomb] * t.S[j]
            if f.viscous:
                val += t.p[f.viscous] * t.dqa[j]
            if f.offset:
                val += t.p[f.offset]
        fric.append(val)
    T["Ma"], T["ca"] = M[:n, :], c[:n, :] + sp.Matrix(fric)
    T["Md"], T["cd"] = M[n:, :], c[n:, :]
    T["Mx"], T["cx"] = _lagrange(_kinetic(platform, t.x, t.dx), t.x, t.dx)
    return t


# ---------------------------------------------------------------------- printing
_HEADER = '''"""Generated by pkmcross.model.derive from the declaration of robot {name!r}
({source}). Do not edit: regenerate with ``python -m pkmcross.model.robots.declared``.

key {key}
"""

import math

import numpy as np

#: the parameters, in the order of the vector ``p`` every function takes
PARAMETERS = {params!r}


def _coulomb(v, vc):
    """The Coulomb shape of eq. (58): sign(v), or tanh(v/vc) when vc > 0 (plants)."""
    return float(np.sign(v)) if vc == 0 else math.tanh(v / vc)
'''


def cse_terms(matrices):
    """Common-subexpression elimination of the entries of ``matrices`` (sympy Matrices,
    flattened in order): ``(temporaries [(symbol t<k>, expression)], the reduced entries,
    the free symbols either uses)`` — for the numpy printer here and the C one
    (:mod:`pkmcross.model.derive_c`)."""
    sp = _sympy()
    flat = [e for mat in matrices for e in mat]
    repl, red = sp.cse(flat, symbols=sp.numbered_symbols("t"), order="none")
    used = set()
    for _, e in repl:
        used |= e.free_symbols
    for e in red:
        used |= sp.sympify(e).free_symbols
    return repl, red, used


def _function(name, args, doc, outputs, unpack, pre=()):
    """Source of one function: unpack the inputs it uses, CSE temporaries, return the
    outputs (name, sympy Matrix, as_vector)."""
    sp = _sympy()
    from sympy.printing.pycode import PythonCodePrinter

    pr = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})
    repl, red, used = cse_terms([mat for _, mat, _ in outputs])
    lines = [f"def {name}({', '.join(args)}):", f'    """{doc}"""']
    for src, syms in unpack:
        names = [s.name if s in used else "_" for s in syms]
        if any(nm != "_" for nm in names):
            lines.append(f"    {', '.join(names)}{',' if len(names) == 1 else ''} = {src}")
    lines.extend(f"    {ln}" for ln in pre)
    for s, e in repl:
        lines.append(f"    {s} = {pr.doprint(e)}")
    k = 0
    rets = []
    for oname, mat, vector in outputs:
        vals = [pr.doprint(e) for e in red[k:k + len(mat)]]
        k += len(mat)
        r, c = mat.shape
        if vector:
            body = "[" + ", ".join(vals) + "]"
        else:
            rows = ["[" + ", ".join(vals[i * c:(i + 1) * c]) + "]" for i in range(r)]
            body = "[" + ", ".join(rows) + "]"
        shape = f".reshape({r},)" if vector else f".reshape({r}, {c})"
        lines.append(f"    {oname} = np.array({body}, dtype=float){shape if 0 in (r, c) else ''}")
        rets.append(oname)
    lines.append(f"    return {', '.join(rets)}")
    return "\n".join(lines) + "\n"


def generate_source(terms: Terms, key: str = "") -> str:
    """The numpy module of one declaration's terms (see the module docstring)."""
    r, t = terms.robot, terms
    P = list(t.p.values())
    src = _HEADER.format(name=r.name, source=r.source, key=key, params=r.parameter_names)
    state = [("x", t.x), ("qa", t.qa), ("qd", t.qd), ("x_dot", t.dx), ("qa_dot", t.dqa),
             ("qd_dot", t.dqd), ("p", P)]
    T = t.terms
    src += "\n\n" + _function(
        "closures", ["x", "qa", "qd", "p"],
        "Loop closures ``(h (n_dof,), h_a (n_d,))`` as declared: zero on the manifold.",
        [("h", T["h"], True), ("h_a", T["h_a"], True)],
        [("x", t.x), ("qa", t.qa), ("qd", t.qd), ("p", P)])
    src += "\n\n" + _function(
        "kinematics", ["x", "qa", "qd", "x_dot", "qa_dot", "qd_dot", "p"],
        "``(A, B, Jx, Ja, Jd, b, d)`` of eqs. (1), (2), (26), (27).",
        [(k, T[k], k in ("b", "d")) for k in KIN_TERMS], state)
    pre = [f"{s.name} = _coulomb({v.name}, coulomb_velocity)" for s, v in zip(t.S, t.dqa)]
    # the Coulomb shapes are computed from q̇a before the temporaries that use them
    src += "\n\n" + _function(
        "dynamics", ["x", "qa", "qd", "x_dot", "qa_dot", "qd_dot", "p", "coulomb_velocity=0.0"],
        "``(Ma, ca, Md, cd, Mx, cx)`` of eqs. (9)–(11), actuator friction of eq. (58) in ca.",
        [(k, T[k], k in ("ca", "cd", "cx")) for k in DYN_TERMS],
        state[:3] + [("x_dot", t.dx), ("qa_dot", t.dqa), ("qd_dot", t.dqd), ("p", P)], pre=pre)
    return src


# ---------------------------------------------------------------------- the cache
def cache_key(robot: Robot) -> str:
    """The key of a declaration's generated module: a hash of its fingerprint (data and
    declaring source), of the declaration format's and this generator's source, and of the
    sympy version."""
    from importlib.metadata import version
    h = hashlib.sha256()
    h.update(robot.fingerprint().encode())
    for f in (sys.modules[Robot.__module__].__file__, __file__):
        h.update(Path(f).read_bytes())
    h.update(version("sympy").encode())
    return h.hexdigest()[:16]


@contextmanager
def _locked(path: Path):
    """An exclusive lock on ``path`` (created), released on exit: two processes missing the
    same module (the test suite's two workers, two first runs) make it once — the second
    waits, then finds it written."""
    import fcntl
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def cached_module(name: str, key: str, make_source, force: bool = False):
    """The generated module ``name`` of ``key``: imported from the cache directory
    (``$PKMCROSS_DERIVED_DIR``, else the package's ``model/__pycache__/derived``, else a
    temporary directory when that is not writable), written there first from
    ``make_source()`` when missing or when ``force`` (the same robot's modules of other keys
    are then removed); one process at a time makes a missing module (a lock file beside it,
    the others wait and read what it wrote). Returns ``(module, path, written)``. The only
    I/O of the derivation."""
    dirs = [Path(os.environ[CACHE_ENV])] if os.environ.get(CACHE_ENV) else []
    dirs += [Path(__file__).resolve().parent / "__pycache__" / "derived",
             Path(tempfile.gettempdir()) / f"pkmcross-derived-{os.getuid()}"]
    written = False
    for d in dirs:
        path = d / f"{name}_{key}.py"
        if path.exists() and not force:
            break
        try:
            d.mkdir(parents=True, exist_ok=True)
            with _locked(d / f".{name}.lock"):
                # another process may have written it while this one waited for the lock
                if path.exists() and not force:
                    break
                src = make_source()
                tmp = d / f".{path.name}.{os.getpid()}.tmp"
                tmp.write_text(src)
                os.replace(tmp, path)
                written = True
                for old in d.glob(f"{name}_*.py"):      # the same robot's stale keys
                    stale = old.stem[len(name) + 1:]
                    if old != path and len(stale) == 16 and all(c in "0123456789abcdef"
                                                                for c in stale):
                        old.unlink(missing_ok=True)
            break
        except OSError:
            continue
    else:
        raise InputError(f"no writable directory for the generated model of {name!r} "
                         f"(tried {[str(d) for d in dirs]}); set {CACHE_ENV}")
    spec = importlib.util.spec_from_file_location(f"pkmcross_derived_{name}_{key}", path)
    module = importlib.util.module_from_spec(spec)
    # registered under its name: numba's on-disk cache re-imports a kernel's module by name
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module, path, written


# ---------------------------------------------------------------------- the models
class Derived:
    """A declaration's generated module. ``seconds``: the derivation and generation time
    of this load (0 when read from the cache); ``path``: the generated file."""

    def __init__(self, robot, module, path, key, seconds):
        self.robot, self.module, self.path, self.key, self.seconds = (
            robot, module, path, key, seconds)

    def bind(self, values: dict | None = None, **more) -> "DerivedModel":
        """The model at parameter values (name → value, SI; defaults for the rest)."""
        vals = self.robot.values(dict(values or {}, **more))
        return DerivedModel(self, [vals[n] for n in self.robot.parameter_names])


class DerivedModel:
    """The generated terms at one parameter vector, on the Mechanism's types."""

    def __init__(self, derived: Derived, p):
        self.derived, self.p = derived, list(map(float, p))
        self.n_dof, self.n_d = derived.robot.n_dof, derived.robot.n_d

    @staticmethod
    def _args(s: State):
        return (np.asarray(s.x, float).tolist(), np.asarray(s.qa, float).tolist(),
                np.asarray(s.qd, float).tolist(), np.asarray(s.x_dot, float).tolist(),
                np.asarray(s.qa_dot, float).tolist(), np.asarray(s.qd_dot, float).tolist())

    def closures(self, x, qa, qd):
        """``(h, h_a)`` as declared at (x, qa, qd)."""
        f = lambda v: np.asarray(v, float).tolist()  # noqa: E731
        return self.derived.module.closures(f(x), f(qa), f(qd), self.p)

    def kinematics(self, s: State) -> Kinematics:
        """A, B, Jx, Ja, Jd, b, d at ``s`` (eqs. 1, 2, 26, 27)."""
        return Kinematics(*self.derived.module.kinematics(*self._args(s), self.p))

    def dynamics(self, s: State, coulomb_velocity: float = 0.0) -> Dynamics:
        """Ma, ca, Md, cd, Mx, cx at ``s`` (eqs. 9–11); Coulomb friction as sign(q̇), or
        tanh(q̇/v_c) when ``coulomb_velocity`` v_c > 0."""
        return Dynamics(*self.derived.module.dynamics(*self._args(s), self.p,
                                                      float(coulomb_velocity)))


def derive(robot: Robot, force: bool = False) -> Derived:
    """The generated model of ``robot``: from the cache when its key is there, else derived
    (validating the declaration first) and written. ``force`` regenerates."""
    if not isinstance(robot, Robot):
        raise InputError(f"expected a Robot declaration, got {type(robot).__name__}")
    key = cache_key(robot)
    t0 = time.perf_counter()
    module, path, written = cached_module(
        robot.name, key, lambda: generate_source(symbolic_terms(robot), key), force=force)
    return Derived(robot, module, path, key, time.perf_counter() - t0 if written else 0.0)


def regenerate(robots: dict, names=(), out=None, err=None, load=None) -> int:
    """Regenerate the modules of ``robots`` (name → Robot; only ``names`` when given),
    saying where and how long on ``out`` (stdout); an unknown name is refused on ``err``
    (stderr) with status 2. The command ``python -m pkmcross.model.robots.declared``.
    ``load(robot, force=True)``: the generator (default :func:`derive`; the kernels'
    :func:`pkmcross.model.derive_nb.nb_module`)."""
    load = derive if load is None else load
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    bad = [n for n in names if n not in robots]
    if bad:
        print(f"unknown robot(s) {bad}; expected some of {sorted(robots)}", file=err)
        return 2
    for name in names or sorted(robots):
        d = load(robots[name], force=True)
        print(f"{name}: {d.path} ({d.seconds:.2f} s)", file=out)
    return 0
