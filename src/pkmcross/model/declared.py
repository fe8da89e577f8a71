"""A Mechanism made from a robot declaration alone (issue 22, step B).

:class:`DeclaredMechanism` (declaration, parameter values) implements the whole
:class:`~pkmcross.model.mechanism.Mechanism` interface:

* ``kinematics``, ``dynamics``, ``closures`` (and so ``first_order``) are the generated
  terms of :mod:`pkmcross.model.derive`; ``friction`` is the declared eq. (58);
* every geometric model is solved numerically from the declared closures, evaluated on
  numpy arrays (the declaration's functions are called with numpy's ``sin``/``cos``/``sqrt``,
  so they are vectorised over points and accept complex arguments: derivatives are taken
  by complex step, exact to rounding), unless the declaration gives a closed form
  (``Robot.igm``/``dgm``/``passive``).

Numerical geometric models
--------------------------
*Structure.* The sparsity of B = ∂h/∂qa and of J_d = ∂h_a/∂qd (at seeded random
configurations) splits each solve into blocks: a leg's closure that depends on one joint
is a 1-D block (every leg of the five-bar, the 3-RPR, the five-bar's distal angles), the
rest are coupled blocks (the dyad's two joints).

*1-D blocks: a polynomial method, complete.* A closure is checked at load time to be a
trigonometric polynomial of degree ≤ 7 in a revolute joint (16 equispaced samples, FFT: the
coefficients are exact, checked at other angles) or a polynomial of degree ≤ 4 in a
prismatic one (5 samples, checked at 2 others). Its real roots are then *every* root on the
unit circle of z^d G(z) (resp. every real root of the polynomial): eigenvalues of the
companion matrix, batched over points, each polished by two Newton steps and kept when the
residual is ≤ 1e-9 of the closure's size. A closure that is not such a polynomial is solved
as a coupled block.

*Coupled blocks and the DGM: multi-start Levenberg–Marquardt, with deduplication.* Starts
on a grid (revolute joints and angle coordinates: the whole circle; positions: the
workspace's bounding box, found at first use by sampling :meth:`in_workspace`), damped
Gauss–Newton in weighted coordinates, solutions kept when the closure residual is ≤ 1e-10
of its scale and merged when closer than 1e-7 (weighted, angles modulo 2π). This is
complete when every solution's Newton basin holds a start: it fails only for solutions
closer to each other than about the grid step (next to a fold, i.e. a type 2 / LPJTS
singularity); the tests hold it to the closed forms of the three robots (the 3-RPR with
0, 2, 4 and 6 real branches).

*Labels.* A working mode is the tuple of signs of the declared ``working_modes``
expressions at (x, qa) (one mode, (1,)*n_dof, when none is declared): the IGM in a mode is
the combination of per-block roots whose label is the mode. Passive branches are the
solutions of h_a that satisfy ``passive_valid`` (> 0), labelled by ``passive_modes``;
:meth:`passive` returns the one labelled ``passive_mode_default``. Joint limits
(``Joint.limits``) discard IGM roots outside the stroke.

Angles returned by the numerical solves are wrapped to (−π, π].

Math only: no I/O (the generated module is read from :mod:`pkmcross.model.derive`'s cache).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.model.declaration import Named, Ops, Robot
from pkmcross.model.derive import derive
from pkmcross.model.mechanism import Dynamics, Kinematics, Mechanism, State, check_finite

__all__ = ["DeclaredMechanism"]

_OPS = Ops(np.sin, np.cos, np.sqrt)
#: complex-step size (relative to the variable's scale)
_CS = 1e-30
#: samples of a revolute 1-D closure (FFT; degree ≤ 7) and of a prismatic one (degree ≤ 4)
_K_REV, _K_PRI = 16, 5


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi)


class _Values:
    """Parameter values by attribute (``p.l11``), for the numeric evaluation and the
    closed forms."""

    def __init__(self, values: dict):
        self.__dict__.update(values)

    def __getattr__(self, name):
        raise InputError(f"parameter {name!r} is not declared")


def _stack(vals, shape):
    """Expressions (numbers or arrays) → one array (*shape, len(vals))."""
    if not vals:
        return np.zeros(shape + (0,))
    arrs = [np.asarray(v) for v in vals]
    dt = np.result_type(*arrs, float)
    return np.stack([np.broadcast_to(a, shape).astype(dt) for a in arrs], -1)


def _sign(v):
    return np.where(np.asarray(v, float) >= 0, 1, -1)


@dataclass(frozen=True, eq=False)
class DeclaredMechanism(Mechanism):
    """The Mechanism of a :class:`~pkmcross.model.declaration.Robot` at parameter values.

    Parameters
    ----------
    robot : the declaration.
    values : parameter name → value (SI; the declaration's defaults for the rest).
    working_mode_default : a working-mode label (default: the declaration's, else all +1).

    Dynamic parameters of unit kg or kg·m² and the Coulomb/viscous friction coefficients
    must be ≥ 0. Two mechanisms are equal when their declaration, values and default mode
    are.
    """

    robot: Robot
    values: dict | tuple | None = None
    working_mode_default: tuple | None = None
    n_dof: int = field(default=0, init=False)
    n_d: int = field(default=0, init=False)

    # ------------------------------------------------------------------ construction
    def __post_init__(self):
        r = self.robot
        if not isinstance(r, Robot):
            raise InputTypeError(f"robot must be a Robot declaration, got {type(r).__name__}")
        given = dict(self.values or {})
        model = derive(r).bind(given)           # refuses unknown names, non-finite values
        vals = dict(zip(r.parameter_names, model.p))
        for prm in r.parameters:
            if prm.kind == "dynamic" and prm.unit in ("kg", "kg·m²") and vals[prm.name] < 0:
                raise InputError(f"parameter {prm.name}={vals[prm.name]!r} {prm.unit} of robot "
                                 f"{r.name!r}: expected >= 0")
        for f in r.friction:
            for term in ("coulomb", "viscous"):
                pn = getattr(f, term)
                if pn is not None and vals[pn] < 0:
                    raise InputError(f"friction {term} {pn}={vals[pn]!r} of robot {r.name!r}: "
                                     "expected >= 0")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("values", tuple(vals.items()))
        set_("n_dof", r.n_dof)
        set_("n_d", r.n_d)
        set_("_model", model)
        set_("_pv", _Values(vals))
        set_("_vals", vals)
        geo = [abs(vals[p.name]) for p in r.parameters if p.kind == "geometric" and p.unit == "m"]
        set_("_S", float(max(sum(geo), 1e-3)) if geo else 1.0)
        set_("_cache", {})
        n_labels = (len(list(r.working_modes(_OPS, self._pv, *self._named(np.zeros(r.n_dof),
                                                                           np.zeros(r.n_dof)))))
                    if r.working_modes is not None else r.n_dof)
        set_("_n_labels", n_labels)
        wm = self.working_mode_default
        if wm is None:
            wm = r.working_mode_default if r.working_mode_default is not None else (1,) * n_labels
        set_("working_mode_default", self._check_mode("working_mode_default", wm))
        n_pl = (len(list(r.passive_modes(_OPS, self._pv, *self._named(
            np.zeros(r.n_dof), np.zeros(r.n_dof), np.zeros(r.n_d)))))
            if r.passive_modes is not None else 0)
        set_("_n_plabels", n_pl)
        pm = r.passive_mode_default if r.passive_mode_default is not None else (1,) * n_pl
        if len(pm) != n_pl:
            raise InputError(f"passive_mode_default {pm!r} of robot {r.name!r}: expected "
                             f"{n_pl} signs (one per passive_modes expression)")
        set_("_pmode", tuple(pm))
        set_("_lim", self._limits())
        W = np.ones(r.n_dof)
        if any(c.unit == "rad" for c in r.x):
            W[[c.unit == "rad" for c in r.x]] = self._characteristic_length()
        set_("_W", W)
        set_("_igm_blocks", self._blocks("qa"))
        set_("_pas_blocks", self._blocks("qd"))

    def _characteristic_length(self) -> float:
        r = self.robot
        if r.characteristic_length is not None:
            L = float(r.characteristic_length(_OPS, self._pv))
        else:       # the platform's radius of gyration (about its centre of mass)
            z = np.zeros
            bodies = [b for b in r.bodies(_OPS, self._pv, *self._named(z(r.n_dof), z(r.n_dof),
                                                                        z(r.n_d)))
                      if b.part == "platform"]
            m = np.array([float(b.mass) for b in bodies])
            c = np.array([[float(b.com[0]), float(b.com[1])] for b in bodies]).reshape(-1, 2)
            M = m.sum()
            if M <= 0:
                L = self._S
            else:
                G = (m[:, None] * c).sum(0) / M
                J = sum(float(b.inertia) for b in bodies) + float(m @ np.sum((c - G)**2, 1))
                L = float(np.sqrt(J / M)) if J > 0 else self._S
        if not (np.isfinite(L) and L > 0):
            raise InputError(f"robot {self.robot.name!r}: the characteristic length is {L!r}; "
                             "expected a length > 0 m")
        return L

    def _limits(self):
        """(2, n_dof) joint limits of qa (±inf where none)."""
        lim = np.array([[-np.inf] * self.n_dof, [np.inf] * self.n_dof])
        for j, jt in enumerate(self.robot.qa):
            if jt.limits is not None:
                for k, b in enumerate(jt.limits):
                    lim[k, j] = self._vals[b] if isinstance(b, str) else float(b)
        return lim

    # ------------------------------------------------------------------ numeric evaluation
    def _named(self, x, qa, qd=None):
        r = self.robot
        out = [Named(r, "x", r.x_names, [x[..., i] for i in range(r.n_dof)]),
               Named(r, "qa", r.qa_names, [qa[..., i] for i in range(r.n_dof)])]
        if qd is not None:
            out.append(Named(r, "qd", r.qd_names, [qd[..., i] for i in range(r.n_d)]))
        return out

    def _eval(self, fn, x, qa, qd=None):
        """A declared function of (x, qa[, qd]) on arrays (..., k) → (..., m)."""
        x, qa = np.asarray(x), np.asarray(qa)
        arrs = [x[..., 0], qa[..., 0]] + ([] if qd is None or qd.shape[-1] == 0
                                          else [np.asarray(qd)[..., 0]])
        shape = np.broadcast_shapes(*(a.shape for a in arrs))
        args = self._named(x, qa, None if qd is None else np.asarray(qd))
        return _stack(list(fn(_OPS, self._pv, *args)), shape)

    def _h(self, x, qa):
        return self._eval(self.robot.h, x, qa)

    def _ha(self, x, qa, qd):
        return self._eval(self.robot.h_a, x, qa, qd)

    def _labels(self, x, qa):
        if self.robot.working_modes is None:
            return np.ones(np.broadcast_shapes(np.shape(x)[:-1], np.shape(qa)[:-1])
                           + (self.n_dof,), int)
        return _sign(self._eval(self.robot.working_modes, x, qa).real)

    def _jac(self, F, z, scale):
        """Complex-step Jacobian of F at real z (..., k) → (..., m, k)."""
        cols = []
        for j in range(z.shape[-1]):
            zc = z.astype(complex)
            zc[..., j] += 1j * _CS * scale[j]
            cols.append(F(zc).imag / (_CS * scale[j]))
        return np.stack(cols, -1)

    # ------------------------------------------------------------------ structure
    def _blocks(self, group):
        """Blocks of the closures in ``group`` ("qa": h in qa, "qd": h_a in qd): a list of
        (rows, cols, kind, degree), kind "rev" / "pri" for a polynomial 1-D block, "multi"
        for a coupled one."""
        r = self.robot
        n, nd = r.n_dof, r.n_d
        k = n if group == "qa" else nd
        if k == 0:
            return []
        rng = np.random.default_rng(22)
        S = self._S
        dep = np.zeros((k, k), bool)
        for _ in range(3):
            x = rng.uniform(-0.3, 0.3, n) * S
            qa = rng.uniform(-np.pi, np.pi, n)
            qd = rng.uniform(-np.pi, np.pi, nd)
            if group == "qa":
                J = self._jac(lambda z: self._h(x, z), qa, np.ones(n))
            else:
                J = self._jac(lambda z: self._ha(x, qa, z), qd, np.ones(nd))
            dep |= np.abs(J) > 1e-14 * max(1.0, np.abs(J).max())
        # connected components of rows ↔ columns
        comp = list(range(2 * k))

        def find(a):
            while comp[a] != a:
                comp[a] = comp[comp[a]]
                a = comp[a]
            return a
        for i, j in zip(*np.nonzero(dep)):
            comp[find(i)] = find(k + j)
        groups: dict = {}
        for a in range(2 * k):
            groups.setdefault(find(a), []).append(a)
        blocks = []
        joints = r.qa if group == "qa" else r.qd
        for members in groups.values():
            rows = [a for a in members if a < k]
            cols = [a - k for a in members if a >= k]
            if len(rows) != len(cols) or not rows:
                return [(list(range(k)), list(range(k)), "multi", 0)]
            kind = "multi"
            deg = 0
            if len(rows) == 1:
                kind, deg = self._poly_degree(group, rows[0], cols[0], joints[cols[0]].type, rng)
            blocks.append((rows, cols, kind, deg))
        return blocks

    def _block_fn(self, group, x, qa, qd, cols):
        """F(t): the closures of ``group`` with joints ``cols`` set to t (..., K) (all of
        them) or (..., K, len(cols)) (each its own)."""
        cols = list(np.atleast_1d(cols))

        def F(t):
            t = np.asarray(t)
            if t.ndim == 0 or t.shape[-1] != len(cols) or t.ndim < 3:
                t = np.repeat(t[..., None], len(cols), -1)
            base = qa if group == "qa" else qd
            shape = np.broadcast_shapes(base.shape[:-1] + (1,), t.shape[:-1])
            q = np.broadcast_to(base[..., None, :], shape + base.shape[-1:]).astype(
                np.result_type(t, float)).copy()
            q[..., cols] = t
            if group == "qa":
                return self._h(x[..., None, :], q)
            return self._ha(x[..., None, :], qa[..., None, :], q)
        return F

    def _poly_degree(self, group, row, col, jtype, rng):
        """("rev"|"pri", degree) when closure ``row`` is a (trigonometric) polynomial of
        joint ``col`` at seeded random configurations, else ("multi", 0)."""
        n, nd, S = self.n_dof, self.n_d, self._S
        deg = 0
        for _ in range(3):
            x = rng.uniform(-0.3, 0.3, (1, n)) * S
            qa = rng.uniform(-np.pi, np.pi, (1, n))
            qd = rng.uniform(-np.pi, np.pi, (1, nd))
            F = self._block_fn(group, x, qa, qd, col)
            tt = rng.uniform(-np.pi, np.pi, (1, 3))
            if jtype == "revolute":
                c = self._trig_coeffs(F(self._rev_nodes()[None, :])[..., row])[0]
                ks = np.arange(-7, 8)
                rec = np.real(np.exp(1j * np.outer(tt[0], ks)) @ c)
                scale = np.abs(c).max()
                d = np.flatnonzero(np.abs(c) > 1e-12 * max(scale, 1e-300))
            else:
                tt = tt / np.pi * S
                c = self._poly_coeffs(F(self._pri_nodes()[None, :])[..., row])[0]
                rec = np.polyval(c, tt[0])
                scale = np.abs(c).max()
                d = np.flatnonzero(np.abs(c) > 1e-12 * max(scale, 1e-300))
            exact = F(tt)[..., row][0].real
            if scale == 0 or np.max(np.abs(rec - exact)) > 1e-9 * max(scale, np.abs(exact).max()):
                return "multi", 0
            if jtype == "revolute":
                deg = max(deg, int(np.max(np.abs(ks[d]))) if d.size else 0)
            else:
                deg = max(deg, int(len(c) - 1 - d[0]) if d.size else 0)
        if deg == 0:
            return "multi", 0
        return ("rev" if jtype == "revolute" else "pri"), deg

    @staticmethod
    def _rev_nodes():
        return 2 * np.pi * np.arange(_K_REV) / _K_REV

    def _pri_nodes(self):
        return self._S * np.linspace(-1.0, 1.0, _K_PRI)

    @staticmethod
    def _trig_coeffs(vals):
        """(..., 15) coefficients c_k, k = −7 … 7, of a trigonometric polynomial sampled at
        the 16 nodes (real part)."""
        F = np.fft.fft(np.real(vals), axis=-1) / _K_REV
        return np.stack([F[..., k % _K_REV] for k in range(-7, 8)], -1)

    def _poly_coeffs(self, vals):
        """(..., 5) coefficients (highest first) of a polynomial of degree ≤ 4 sampled at the
        5 nodes."""
        V = np.vander(self._pri_nodes(), _K_PRI)
        return np.real(vals) @ np.linalg.inv(V).T

    # ------------------------------------------------------------------ 1-D roots
    def _roots_1d(self, F, rows, kind, deg):
        """Every real root (N, 2·deg, len(rows), NaN padded) of the closures ``rows`` of F,
        each in its own 1-D block (see the module docstring): F(t) with t (N, K, len(rows))
        sets each block's joint."""
        nb = len(rows)
        # a trigonometric polynomial of degree deg (the block's, found on 16 nodes when the
        # mechanism was built) is sampled exactly by 2·deg + 1 equispaced nodes: the 3-RRR's
        # closures (deg 1) cost 3 evaluations a point, not 16
        K = 2 * deg + 1
        nodes = 2 * np.pi * np.arange(K) / K if kind == "rev" else self._pri_nodes()
        vals = np.moveaxis(F(np.repeat(nodes[None, :, None], nb, -1))[..., rows], -1, 1)
        N = vals.shape[0]
        vals = vals.reshape(N * nb, -1)
        if kind == "rev":
            Fh = np.fft.fft(np.real(vals), axis=-1) / K
            P = np.stack([Fh[:, k % K] for k in range(deg, -deg - 1, -1)], -1)  # c_d … c_-d
        else:
            c = self._poly_coeffs(vals)                                          # (M, 5)
            P = c[:, _K_PRI - 1 - deg:]
        M, m = P.shape[0], P.shape[1] - 1
        scale = np.abs(P).max(axis=1)
        z = np.full((M, m), np.nan + 0j)
        ok = np.abs(P[:, 0]) > 1e-12 * scale
        if np.any(ok) and m == 2:             # a quadratic: its roots in closed form
            a, b, c = P[ok, 0], P[ok, 1], P[ok, 2]
            sq = np.sqrt(b * b - 4 * a * c + 0j)
            sq = np.where(np.abs(b + sq) >= np.abs(b - sq), sq, -sq)
            q = -(b + sq) / 2
            with np.errstate(divide="ignore", invalid="ignore"):
                z2 = np.where(q != 0, c / np.where(q != 0, q, 1), 0)
            z[ok] = np.stack([q / a, z2], -1)
        elif np.any(ok):
            Cm = np.zeros((int(ok.sum()), m, m), complex)
            Cm[:, 0, :] = -P[ok, 1:] / P[ok, :1]
            if m > 1:
                Cm[:, 1:, :-1] = np.eye(m - 1)
            z[ok] = np.linalg.eigvals(Cm)
        for i in np.flatnonzero(~ok & (scale > 0)):          # a degenerate leading term
            rr = np.roots(np.trim_zeros(np.where(np.abs(P[i]) > 1e-12 * scale[i], P[i], 0), "f"))
            z[i, :len(rr)] = rr
        if kind == "rev":
            t = np.where(np.abs(np.abs(z) - 1) < 1e-6, np.angle(z), np.nan)
        else:
            t = np.where(np.abs(z.imag) < 1e-6 * self._S, z.real, np.nan)
        t = np.real(t).reshape(N, nb, m)
        fin = np.isfinite(t)
        tt = np.where(fin, t, 0.0)
        h = _CS * (1.0 if kind == "rev" else self._S)
        cap = 0.1 if kind == "rev" else 0.1 * self._S
        for it in range(3):                                   # Newton polish (complex step)
            v = np.moveaxis(F(np.moveaxis(tt + 1j * h, 1, -1))[..., rows], -1, 1)
            d = v.imag / h
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(np.abs(d) > 0, v.real / d, 0.0)
            tt = tt - np.where(np.abs(step) < cap, step, 0.0)
        res = np.abs(v.real)                 # at the last iterate but one: converged roots
        good = fin & (res <= 1e-9 * np.maximum(scale, 1e-300).reshape(N, nb)[..., None])
        if kind == "rev":
            tt = _wrap(tt)
        t = np.where(good, tt, np.nan)
        # a double root (a fold) found twice: keep one
        for a in range(m):
            for b in range(a + 1, m):
                dd = t[..., a] - t[..., b]
                dup = np.abs(_wrap(dd) if kind == "rev" else dd)
                t[..., b] = np.where(dup < 1e-7 * (1 if kind == "rev" else self._S), np.nan,
                                     t[..., b])
        return np.moveaxis(t, 1, -1)                                         # (N, m, nb)

    def _one_d_roots(self, group, x, qa, qd, blocks):
        """[(cols, roots (N, R, 1))] of the 1-D blocks, solved together per (kind, degree)."""
        out = []
        kinds = sorted({(kind, deg) for _, _, kind, deg in blocks if kind in ("rev", "pri")})
        for kind, deg in kinds:
            bl = [b for b in blocks if (b[2], b[3]) == (kind, deg)]
            rows, cols = [b[0][0] for b in bl], [b[1][0] for b in bl]
            t = self._roots_1d(self._block_fn(group, x, qa, qd, cols), rows, kind, deg)
            out += [([c], t[..., i:i + 1]) for i, c in enumerate(cols)]
        return out

    # ------------------------------------------------------------------ multi-start LM
    def _lm(self, F, z0, W, iters=60, tol=0.0):
        """Damped Gauss–Newton (Levenberg–Marquardt) on F(z) = 0 from starts z0 (N, k), W
        the variables' weights; returns (z, |F|²). A start stops when |F|² ≤ ``tol``, its step
        is below rounding or its damping has grown past 1e12 (a local minimum)."""
        z = np.array(z0, float)
        f = F(z).real
        cost = np.sum(f * f, -1)
        lam = np.full(z.shape[0], 1e-6)
        scale = 1.0 / W
        act = np.flatnonzero(cost > tol)
        eye = np.eye(z.shape[1])
        for _ in range(iters):
            if act.size == 0:
                break
            za, fa = z[act], f[act]
            J = self._jac(F, za, scale) / W                        # ∂F/∂(W z)
            JT = np.swapaxes(J, -1, -2)
            H = JT @ J
            g = (JT @ fa[..., None])[..., 0]
            D = np.einsum("...ii->...i", H) + 1e-300
            Hd = H + (lam[act, None] * D)[..., None] * eye
            try:
                dy = -np.linalg.solve(Hd, g[..., None])[..., 0]
            except np.linalg.LinAlgError:       # a zero Jacobian somewhere: least squares
                dy = -(np.linalg.pinv(Hd) @ g[..., None])[..., 0]
            zn = za + dy / W
            fn = F(zn).real
            cn = np.sum(fn * fn, -1)
            better = cn < cost[act]
            z[act[better]], f[act[better]], cost[act[better]] = zn[better], fn[better], cn[better]
            lam[act] = np.where(better, lam[act] / 5, lam[act] * 8)
            done = ((cost[act] <= tol) | (lam[act] > 1e12)
                    | (better & (np.linalg.norm(dy, axis=-1) < 1e-15)))
            act = act[~done]
        return z, cost

    def _dedupe(self, sols, rad, W, tol):
        out = []
        for s_ in sols:
            s_ = np.where(rad, _wrap(s_), s_)
            if all(np.linalg.norm(np.where(rad, _wrap(s_ - o), s_ - o) * W) > tol for o in out):
                out.append(s_)
        return out

    def _grid(self, k, rad, lo, hi, per_axis):
        axes = [np.linspace(-np.pi, np.pi, g, endpoint=False) if r_ else np.linspace(a, b, g)
                for r_, a, b, g in zip(rad, lo, hi, per_axis)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, k)

    # ------------------------------------------------------------------ IGM
    def _check_mode(self, name, value, n=None):
        n = self._n_labels if n is None else n
        try:
            vals = tuple(np.atleast_1d(value).tolist())
            ok = len(vals) == n and all(v in (-1, 1) and float(v) == int(v) for v in vals)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"{name} must be {n} signs +1/-1 (a working-mode label of robot "
                             f"{self.robot.name!r}), got {value!r}")
        return tuple(int(v) for v in vals)

    def _igm_roots(self, x, limits=True, margin=0.0):
        """Per-block candidate joints: list of (cols, roots (N, R, |cols|))."""
        N = x.shape[0]
        out = []
        zero = np.zeros((N, self.n_dof))
        blocks = self._one_d_roots("qa", x, zero, None, self._igm_blocks)
        blocks += [(cols, self._multi_igm(x, rows, cols)) for rows, cols, kind, _ in
                   self._igm_blocks if kind == "multi"]
        for cols, t in blocks:
            if limits:
                lo = self._lim[0, cols] + (margin if self.robot.qa[cols[0]].unit == "m" else 0)
                hi = self._lim[1, cols] - (margin if self.robot.qa[cols[0]].unit == "m" else 0)
                bad = np.any((t < lo - 1e-12 * self._S) | (t > hi + 1e-12 * self._S), -1)
                t = np.where(bad[..., None], np.nan, t)
            out.append((cols, t))
        return out

    def _multi_igm(self, x, rows, cols):
        k = len(cols)
        rad = np.array([self.robot.qa[c].unit == "rad" for c in cols])
        W = np.where(rad, 1.0, 1.0 / self._S)
        starts = self._grid(k, rad, -np.ones(k) * self._S, np.ones(k) * self._S, [8] * k)
        res = []
        for xi in x:
            def F(z, xi=xi):
                q = np.zeros(z.shape[:-1] + (self.n_dof,), z.dtype)
                q[..., cols] = z
                return self._h(xi, q)[..., rows]
            tol = (1e-10 * self._S**2) ** 2
            z, c = self._lm(F, starts, W, tol=tol * 1e-8)
            good = z[c <= tol]
            res.append(self._dedupe(good, rad, W, 1e-7))
        R = max([len(s_) for s_ in res] + [1])
        t = np.full((len(x), R, k), np.nan)
        for i, s_ in enumerate(res):
            if s_:
                t[i, :len(s_)] = s_
        return t

    def _combos(self, blocks_roots, n):
        """Candidate full vectors (C, N, n) from per-block roots."""
        N = blocks_roots[0][1].shape[0] if blocks_roots else 0
        cands = []
        for pick in itertools.product(*[range(t.shape[1]) for _, t in blocks_roots]):
            q = np.full((N, n), np.nan)
            for (cols, t), i in zip(blocks_roots, pick):
                q[:, cols] = t[:, i]
            cands.append(q)
        return np.array(cands)

    def igm_array(self, x, working_mode, limits=True) -> np.ndarray:
        """Vectorised IGM: qa (..., n_dof) for x (..., n_dof) in ``working_mode``; NaN where
        there is no solution in that mode (outside the joint limits too, unless
        ``limits=False``)."""
        wm = np.array(self._check_mode("working_mode", working_mode))
        x = np.asarray(x, float)
        shape = x.shape[:-1]
        xf = x.reshape(-1, self.n_dof)
        if self.robot.igm is not None:
            q = np.array([self._closed_igm(xi, wm) for xi in xf]).reshape(shape + (self.n_dof,))
            return q
        cands = self._combos(self._igm_roots(xf, limits), self.n_dof)        # (C, N, n)
        q = np.full(xf.shape, np.nan)
        found = np.zeros(len(xf), bool)
        for c in cands:
            ok = np.all(np.isfinite(c), -1) & ~found
            if not np.any(ok):
                continue
            lab = self._labels(xf[ok], c[ok])
            hit = np.all(lab == wm, -1)
            idx = np.flatnonzero(ok)[hit]
            q[idx] = c[idx]
            found[idx] = True
        return q.reshape(shape + (self.n_dof,))

    def _closed_igm(self, x, wm):
        try:
            return np.asarray(self.robot.igm(self._pv, x, tuple(wm)), float)
        except ValueError:
            return np.full(self.n_dof, np.nan)

    def igm(self, x, working_mode) -> np.ndarray:
        """Inverse geometric model: qa (n_dof,) for x in ``working_mode``. Raises
        ``InputError`` when x is not finite, the mode is not a label, or x has no solution
        in that mode (within the joint limits)."""
        x = check_finite("x", x, (self.n_dof,))
        self._check_mode("working_mode", working_mode)
        q = self.igm_array(x, working_mode)
        if not np.all(np.isfinite(q)):
            raise InputError(f"point x={x.tolist()} is outside the workspace of robot "
                             f"{self.robot.name!r} in working mode {tuple(working_mode)!r} (no "
                             "IGM solution within the joint limits)")
        return q

    def type1_margin(self, x, qa) -> float:
        """1/κ(B) at (x, qa), as the base class: B = ∂h/∂qa does not depend on the passive
        joints, so they are not solved for."""
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        z, zd = np.zeros(self.n_dof), np.zeros(self.n_d)
        B = self.kinematics(State(qa, zd, x, z, zd, z)).B
        e = np.linalg.svd(B, compute_uv=False)
        return float(e[-1] / e[0]) if e[0] > 0 else 0.0

    def working_mode(self, x, qa):
        """The working-mode label: signs of the declared ``working_modes`` (+1 where ≥ 0)."""
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        return tuple(int(v) for v in self._labels(x, qa))

    # ------------------------------------------------------------------ passive joints
    def _passive_cands(self, X, Q):
        """Valid passive candidates (C, N, n_d) at points X, Q (N, n_dof), NaN rows where a
        candidate is not a solution or not valid."""
        r = self.robot
        per = self._one_d_roots("qd", X, Q, np.zeros((len(X), self.n_d)), self._pas_blocks)
        for rows, cols, kind, deg in self._pas_blocks:
            if kind == "multi":
                sols = [self._multi_passive(x, q, rows, cols) for x, q in zip(X, Q)]
                R = max(len(t) for t in sols)
                t = np.full((len(X), R, len(cols)), np.nan)
                for i, ti in enumerate(sols):
                    t[i, :len(ti)] = ti
                per.append((cols, t))
        B = self._combos(per, self.n_d)                                      # (C, N, n_d)
        fin = np.all(np.isfinite(B), -1)
        if r.passive_valid is not None and np.any(fin):
            v = self._eval(r.passive_valid, np.broadcast_to(X, B.shape[:2] + (self.n_dof,)),
                           np.broadcast_to(Q, B.shape[:2] + (self.n_dof,)),
                           np.where(fin[..., None], B, 0.0)).real
            fin &= np.all(v > 0, -1)
        return np.where(fin[..., None], B, np.nan)

    def _passive_all(self, x, qa):
        """(branches (k, n_d), labels (k, L)) at one configuration, ordered by label."""
        if self.n_d == 0:
            return np.zeros((1, 0)), np.zeros((1, 0), int)
        r = self.robot
        if r.passive is not None:
            B = np.asarray(r.passive(self._pv, x, qa), float).reshape(-1, self.n_d)
        else:
            B = self._passive_cands(x[None, :], qa[None, :])[:, 0, :]
            B = B[np.all(np.isfinite(B), -1)]
        if len(B) == 0:
            return B.reshape(0, self.n_d), np.zeros((0, self._n_plabels), int)
        if r.passive_modes is None:
            lab = np.zeros((len(B), 0), int)
        else:
            lab = _sign(self._eval(r.passive_modes, np.broadcast_to(x, (len(B), self.n_dof)),
                                   np.broadcast_to(qa, (len(B), self.n_dof)), B).real)
        order = sorted(range(len(B)), key=lambda i: tuple(-lab[i]) + tuple(B[i]))
        return B[order], lab[order]

    def _multi_passive(self, x, qa, rows, cols, per_axis=8):
        k = len(cols)
        rad = np.array([self.robot.qd[c].unit == "rad" for c in cols])
        W = np.where(rad, 1.0, 1.0 / self._S)
        starts = self._grid(k, rad, -np.ones(k) * self._S, np.ones(k) * self._S,
                            [per_axis] * k)

        def F(z):
            q = np.zeros(z.shape[:-1] + (self.n_d,), z.dtype)
            q[..., cols] = z
            return self._ha(x, qa, q)[..., rows]
        tol = (1e-9 * self._S) ** 2
        # a double root (an LPJTS configuration) converges linearly: iterate far below tol
        z, c = self._lm(F, starts, W, tol=tol * 1e-20)
        good = z[c <= tol]
        sols = self._dedupe(good, rad, W, 1e-7)
        t = np.full((max(len(sols), 1), k), np.nan)
        if sols:
            t[:len(sols)] = sols
        return t

    def passive_branches(self, x, qa) -> np.ndarray:
        """Every branch of the passive joints at (x, qa): (k, n_d), ordered by label
        (+1 first); angles in (−π, π]."""
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        return self._passive_all(x, qa)[0]

    def passive(self, x, qa) -> np.ndarray:
        """The passive joints closing the loops at (x, qa) in the declared default branch
        (``passive_mode_default``). Raises ``InputError`` when the loops cannot close."""
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        B, lab = self._passive_all(x, qa)
        if len(B) == 0:
            raise InputError(f"x={x.tolist()}, qa={qa.tolist()}: the passive joints of robot "
                             f"{self.robot.name!r} cannot close the loops (no real solution of "
                             "h_a)")
        keep = [i for i in range(len(B)) if tuple(lab[i]) == self._pmode]
        return B[keep[0] if keep else 0].copy()

    # ------------------------------------------------------------------ DGM
    def _box(self):
        """(lo, hi) of the workspace's positions and angles (angles: the circle), from
        :meth:`in_workspace` on a grid over ±S (S: the sum of the geometric lengths)."""
        if "box" in self._cache:
            return self._cache["box"]
        n, S = self.n_dof, self._S
        rad = np.array([c.unit == "rad" for c in self.robot.x])
        g = [16 if r_ else (61 if n <= 2 else 41) for r_ in rad]
        P = self._grid(n, rad, -np.ones(n) * S, np.ones(n) * S, g)
        ok = self._reachable(P, passive=False)
        if not np.any(ok):
            raise InputError(f"robot {self.robot.name!r}: no reachable configuration found "
                             f"within ±{S:.3g} m")
        step = 2 * S / (np.array(g) - 1)
        lo = np.where(rad, -np.pi, P[ok].min(0) - 2 * step)
        hi = np.where(rad, np.pi, P[ok].max(0) + 2 * step)
        self._cache["box"] = (lo, hi)
        return lo, hi

    def dgm_branches(self, qa) -> np.ndarray:
        """Every real solution of the DGM at qa: (k, n_dof), by multi-start
        Levenberg–Marquardt (module docstring), ordered by assembly mode (+1 first), then by
        the coordinates; angles in (−π, π]."""
        qa = check_finite("qa", qa, (self.n_dof,))
        if self.robot.dgm is not None:
            return np.asarray(self.robot.dgm(self._pv, qa), float).reshape(-1, self.n_dof)
        n = self.n_dof
        rad = np.array([c.unit == "rad" for c in self.robot.x])
        lo, hi = self._box()
        per = [12 if r_ else (12 if n <= 2 else 7) for r_ in rad]
        starts = self._grid(n, rad, lo, hi, per)
        W = self._W / self._S
        tol = (1e-11 * self._S**2) ** 2
        z, c = self._lm(lambda xx: self._h(xx, qa), starts, W, tol=tol * 1e-8)
        good = z[c <= tol]
        sols = self._dedupe(good, rad, self._W, 1e-7 * self._S)
        if not sols:
            return np.zeros((0, n))
        sols = np.array(sols)
        modes = [self.assembly_mode(s_, qa) for s_ in sols]
        order = sorted(range(len(sols)), key=lambda i: (-modes[i],) + tuple(sols[i][::-1]))
        return sols[order]

    def dgm(self, qa, assembly_mode=None, previous=None, clip: bool = False) -> np.ndarray:
        """The DGM branch of ``assembly_mode`` and/or nearest ``previous`` (see
        :meth:`Mechanism.dgm`); with ``clip``, where qa cannot be assembled, the pose of
        :meth:`dgm_consistent`."""
        qa = check_finite("qa", qa, (self.n_dof,))
        if assembly_mode is not None and assembly_mode not in (-1, 1):
            raise InputError(f"assembly_mode must be +1, -1 or None, got {assembly_mode!r}")
        if clip and previous is not None and len(self.dgm_branches(qa)) == 0:
            return self.dgm_consistent(qa, previous)[0]
        return super().dgm(qa, assembly_mode, previous)

    def dgm_consistent(self, qa, previous):
        """``(x, qa_used)``: the branch reached from ``previous`` by damped Gauss–Newton on
        h(·, qa) when it closes the loops (qa_used = qa), else the nearest real branch; when
        qa cannot be assembled, the least-squares pose x* = argmin |h(x, qa)|² from
        ``previous`` (there Aᵀh = 0 with h ≠ 0: a type 2 pose) with qa_used the IGM of x*
        nearest qa (the nearest assemblable configuration to the reading)."""
        qa = check_finite("qa", qa, (self.n_dof,))
        previous = check_finite("previous", previous, (self.n_dof,))
        W = self._W / self._S
        z, c = self._lm(lambda xx: self._h(xx, qa), previous[None, :], W,
                        tol=(1e-15 * self._S**2) ** 2)
        x = z[0]
        if c[0] <= (1e-11 * self._S**2) ** 2:
            return x, qa
        branches = self.dgm_branches(qa)
        if len(branches):
            d = [self.branch_distance(b, previous) for b in branches]
            return branches[int(np.argmin(d))], qa
        cands = self._combos(self._igm_roots(x[None, :], limits=False), self.n_dof)[:, 0]
        cands = cands[np.all(np.isfinite(cands), -1)]
        if len(cands) == 0:
            raise InputError(f"qa={qa.tolist()}: no consistent configuration near "
                             f"{previous.tolist()}")
        rad = np.array([u == "rad" for u in self.joint_units])
        dq = np.where(rad, _wrap(cands - qa), cands - qa)
        q_used = cands[int(np.argmin(np.linalg.norm(dq, axis=-1)))]
        return x, np.where(rad, qa + _wrap(q_used - qa), q_used)

    # ------------------------------------------------------------------ singularities
    def _type2(self, x, qa):
        """Normalised det(A W⁻¹) at points (..., n), A by complex step of h."""
        A = self._jac(lambda z: self._h(z, qa), x, np.full(self.n_dof, self._S)) / self._W
        nr = np.prod(np.linalg.norm(A, axis=-1), axis=-1)
        det = np.linalg.det(A)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(nr > 0, det / np.where(nr > 0, nr, 1.0), 0.0)

    def type2_indicator(self, x, qa) -> float:
        """Signed, normalised det A at (x, qa): det(A W⁻¹)/Π‖row‖ ∈ [−1, 1], zero on the
        type 2 locus (A = ∂h/∂x does not depend on qd)."""
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        return float(self._type2(x, qa))

    def lpjts_indicator(self, x, qa, qd) -> float:
        """Signed, normalised det J_d: det J_d / Π‖column‖ ∈ [−1, 1] (1 when n_d = 0), zero
        at an LPJTS singularity. Columns, not rows (the base class): a column is one passive
        joint's effect and stays finite, while a row of J_d can vanish with det J_d (the
        dyad's stretched configuration), where the row-normalised det does not go to 0."""
        if self.n_d == 0:
            return 1.0
        Jd = self.first_order(check_finite("x", x, (self.n_dof,)),
                              check_finite("qa", qa, (self.n_dof,)),
                              check_finite("qd", qd, (self.n_d,)))[4]
        nc = np.prod(np.linalg.norm(Jd, axis=0))
        return float(np.linalg.det(Jd) / nc) if nc > 0 else 0.0

    def _indicator(self, x, working_mode, limits=True):
        x = np.asarray(x, float)
        q = self.igm_array(x, working_mode, limits=limits)
        fin = np.all(np.isfinite(q), -1)
        s = np.full(x.shape[:-1], np.nan)
        if np.any(fin):
            s[fin] = self._type2(x[fin], q[fin])
        return s

    def singularity_indicator(self, x, working_mode) -> np.ndarray:
        """:meth:`type2_indicator` at the IGM of points x (..., n_dof) in ``working_mode``
        (NaN where there is none within the joint limits)."""
        self._check_mode("working_mode", working_mode)
        return self._indicator(x, working_mode)

    def nearest_singular(self, p, working_mode):
        """Nearest type 2 configuration to p in the weighted metric of :attr:`x_weights`:
        ``(x_s, distance)``. The type 2 locus is det A = 0 at the IGM of the working mode
        (joint limits not imposed). Starts: the first sign change of the indicator along
        rays from p (72 directions in the plane, 300 on the sphere, else 500 random),
        refined by brentq; then SLSQP minimises ‖W (x − p)‖² subject to the indicator being
        0 from the three nearest; a result is kept when on the locus (|s| < 1e-10) and no
        farther than its start."""
        from scipy.optimize import brentq, minimize

        p = check_finite("p", p, (self.n_dof,))
        wm = self._check_mode("working_mode", working_mode)
        n, W = self.n_dof, self._W

        def s_of(y):
            return float(self._indicator(p + np.asarray(y) / W, wm, limits=False))

        if s_of(np.zeros(n)) == 0.0:
            return p.copy(), 0.0
        if n == 2:
            a = np.linspace(0, 2 * np.pi, 72, endpoint=False)
            dirs = np.stack([np.cos(a), np.sin(a)], -1)
        elif n == 3:
            k = np.arange(300) + 0.5
            th, ph = np.arccos(1 - 2 * k / 300), np.pi * (1 + 5**0.5) * k
            dirs = np.stack([np.cos(ph) * np.sin(th), np.sin(ph) * np.sin(th), np.cos(th)], -1)
        else:
            dirs = np.random.default_rng(0).normal(size=(500, n))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        lo, hi = self._box()
        R = float(np.linalg.norm(np.where(np.isfinite(hi - lo), hi - lo, 0) * W))
        # 100 samples a ray (was 300: 2.4 → 1.1 s for the 3-RRR's preset, the same x_s to
        # 3e-12 m): the brackets only seed brentq and SLSQP, which find the nearest point
        t = np.linspace(0.0, R, 100)
        S = self._indicator(p + t[None, :, None] * dirs[:, None, :] / W, wm, limits=False)
        brackets = []                       # (distance, i, k): first sign change per ray
        for k in range(len(dirs)):
            idx = np.flatnonzero(S[k, :-1] * S[k, 1:] <= 0)
            if idx.size:
                brackets.append((t[idx[0]], idx[0], k))
        if not brackets:
            raise InputError(f"no type 2 configuration found within {R:.3g} m (weighted) of "
                             f"p={p.tolist()} in working mode {wm}")
        refined = []
        for _, i, k in sorted(brackets)[:5]:       # the five nearest, refined by brentq
            if S[k, i + 1] == 0.0:
                refined.append(t[i + 1] * dirs[k])
                continue
            tk = brentq(lambda tt, k=k: s_of(tt * dirs[k]), t[i], t[i + 1], xtol=1e-14 * R)
            refined.append(tk * dirs[k])
        refined = sorted(refined, key=np.linalg.norm)
        h = 1e-7 * self._S
        steps = np.vstack([np.eye(n), -np.eye(n)]) * h

        def s_jac(y):
            v = self._indicator(p + (np.asarray(y) + steps) / W, wm, limits=False)
            return ((v[:n] - v[n:]) / (2 * h))[None, :]

        best = refined[0]
        for y0 in refined[:3]:
            res = minimize(lambda y: y @ y, y0, jac=lambda y: 2 * y, method="SLSQP",
                           constraints=[{"type": "eq", "fun": s_of, "jac": s_jac}],
                           options={"ftol": 1e-12 * max(y0 @ y0, 1e-30), "maxiter": 100})
            y = res.x
            sv = s_of(y)
            if np.isfinite(sv) and abs(sv) < 1e-10 and y @ y <= y0 @ y0 and y @ y < best @ best:
                best = y
        return p + best / W, float(np.linalg.norm(best))

    # ------------------------------------------------------------------ workspace
    def _reachable(self, x, margin=0.0, passive=True):
        """Whether points x (N, n) have an IGM solution (some working mode, within the
        joint limits shrunk by ``margin`` for prismatic joints) and, with ``passive``,
        passive joints closing the loops."""
        x = np.asarray(x, float)
        cands = self._combos(self._igm_roots(x, True, margin), self.n_dof)
        fin = np.all(np.isfinite(cands), -1)                       # (C, N)
        ok = np.any(fin, 0)
        if passive and self.n_d and np.any(ok):
            first = np.argmax(fin, 0)
            q = cands[first, np.arange(len(x))]
            idx = np.flatnonzero(ok)
            if self.robot.passive is not None:
                ok[idx] = [len(self._passive_all(x[i], q[i])[0]) > 0 for i in idx]
            elif all(kind in ("rev", "pri") for _, _, kind, _ in self._pas_blocks):
                ok[idx] = np.any(np.all(np.isfinite(self._passive_cands(x[idx], q[idx])), -1), 0)
            else:
                ok[idx] = [self._passive_exists(x[i], q[i]) for i in idx]
        return ok

    def _passive_exists(self, x, qa):
        """Whether the passive joints close at (x, qa): a coarse multi-start (4 starts per
        joint) first, the full solve only when validity must be checked."""
        for rows, cols, kind, deg in self._pas_blocks:
            if kind == "multi":
                t = self._multi_passive(x, qa, rows, cols, per_axis=4)
                if not np.any(np.isfinite(t)):
                    return False
        if self.robot.passive_valid is None and all(
                kind == "multi" for _, _, kind, _ in self._pas_blocks):
            return True
        return len(self._passive_all(x, qa)[0]) > 0

    def in_workspace(self, x, margin: float = 0.0) -> np.ndarray:
        """Whether points x (..., n_dof) can be reached: an IGM solution exists within the
        joint limits (prismatic ones shrunk by ``margin`` m) and the passive joints close
        the loops; with ``margin`` > 0 the IGM must also exist at x ± margin along each
        position coordinate."""
        x = np.asarray(x, float)
        shape = x.shape[:-1]
        xf = x.reshape(-1, self.n_dof)
        ok = self._reachable(xf, margin)
        if margin > 0:
            for j, c in enumerate(self.robot.x):
                if c.unit == "m":
                    for sgn in (1, -1):
                        y = xf.copy()
                        y[:, j] += sgn * margin
                        ok &= self._reachable(y, margin, passive=False)
        return ok.reshape(shape)

    def bounding_box(self, pad: float = 0.005):
        """(xmin, xmax, ymin, ymax) m of the reachable positions (sampled, see _box)."""
        lo, hi = self._box()
        return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad

    # ------------------------------------------------------------------ figures
    def link_polylines(self, x, qa, qd=None) -> list:
        """The declared ``links`` at (x, qa, qd) as (k, 2) arrays, m (qd from
        :meth:`passive` when not given)."""
        if self.robot.links is None:
            return super().link_polylines(x, qa, qd)
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        qd = self.passive(x, qa) if qd is None else check_finite("qd", qd, (self.n_d,))
        lines = self.robot.links(_OPS, self._pv, *self._named(x, qa, qd))
        return [np.array([[float(pt[0]), float(pt[1])] for pt in line]) for line in lines]

    def fixed_points(self) -> np.ndarray:
        """(k, 2) m: the first point of each declared link polyline that does not move
        (checked at two configurations)."""
        if self.robot.links is None:
            return super().fixed_points()
        n, nd = self.n_dof, self.n_d
        a = [self.robot.links(_OPS, self._pv, *self._named(v * np.ones(n), v * np.ones(n),
                                                            v * np.ones(nd)))
             for v in (0.1234, -0.4321)]
        pts = [np.array([float(l0[0][0]), float(l0[0][1])]) for l0, l1 in zip(*a)
               if np.allclose([float(l0[0][0]), float(l0[0][1])],
                              [float(l1[0][0]), float(l1[0][1])], rtol=0, atol=1e-15)]
        return np.array(pts).reshape(-1, 2)

    # ------------------------------------------------------------------ names and units
    @property
    def coordinate_names(self):
        return self.robot.x_names

    @property
    def coordinate_units(self):
        return tuple(c.unit for c in self.robot.x)

    @property
    def joint_names(self):
        return self.robot.qa_names

    @property
    def joint_units(self):
        return tuple(j.unit for j in self.robot.qa)

    @property
    def x_weights(self) -> np.ndarray:
        """1 for a position, the characteristic length for an angle: the declared
        ``characteristic_length``, else the platform's radius of gyration."""
        return self._W.copy()

    def branch_distance(self, x1, x2) -> float:
        """‖W (x1 − x2)‖ with angle coordinates wrapped to (−π, π]."""
        dx = np.asarray(x1, float) - np.asarray(x2, float)
        rad = np.array([c.unit == "rad" for c in self.robot.x])
        return float(np.linalg.norm(np.where(rad, _wrap(dx), dx) * self._W))

    # ------------------------------------------------------------------ parameters
    @property
    def parameters(self) -> dict:
        """Parameter name → value."""
        return dict(self._vals)

    @property
    def dynamic_parameter_names(self):
        """The declaration's dynamic parameters (the identified base set first)."""
        return tuple(p.name for p in self.robot.parameters if p.kind == "dynamic")

    @property
    def geometry_parameter_names(self):
        """The declaration's geometric parameters of unit m, but the joint limits."""
        lim = {b for j in self.robot.qa + self.robot.qd for b in (j.limits or ())
               if isinstance(b, str)}
        return tuple(p.name for p in self.robot.parameters
                     if p.kind == "geometric" and p.unit == "m" and p.name not in lim)

    def replace(self, **changes) -> "DeclaredMechanism":
        """A copy with parameter values (by name) and/or ``working_mode_default`` changed."""
        wm = changes.pop("working_mode_default", self.working_mode_default)
        unknown = sorted(set(changes) - set(self._vals))
        if unknown:
            raise InputError(f"robot {self.robot.name!r} has no parameter(s) {unknown}; "
                             f"expected some of {self.robot.parameter_names}")
        new = object.__new__(type(self))       # a robot's own subclass stays itself
        DeclaredMechanism.__init__(new, self.robot, dict(self._vals, **changes), wm)
        return new

    def _changed(self, what, allowed, changes, op):
        unknown = sorted(set(changes) - set(allowed))
        if unknown:
            raise InputError(f"unknown {what} {unknown}; expected some of {list(allowed)}")
        new = {}
        for k, v in changes.items():
            try:
                f = float(v)
            except (TypeError, ValueError):
                f = float("nan")
            if not np.isfinite(f):
                raise InputError(f"{what} {k}={v!r}: expected a finite number")
            new[k] = op(self._vals[k], f)
        return self.replace(**new)

    def scaled(self, factors: dict) -> "DeclaredMechanism":
        """A copy with dynamic parameters multiplied by ``factors`` (name → factor)."""
        return self._changed("dynamic parameters", self.dynamic_parameter_names, factors,
                             lambda a, f: a * f)

    def shifted(self, deltas: dict) -> "DeclaredMechanism":
        """A copy with geometric values shifted by ``deltas`` (name → m)."""
        return self._changed("geometric values", self.geometry_parameter_names, deltas,
                             lambda a, d: a + d)

    def __eq__(self, other):
        return (type(other) is type(self) and other.robot is self.robot
                and other.values == self.values
                and other.working_mode_default == self.working_mode_default)

    def __hash__(self):
        return hash((self.robot.name, self.values, self.working_mode_default))

    # ------------------------------------------------------------------ models
    def closures(self, x, qa, qd):
        """The declared closures ``(h (n_dof,), h_a (n_d,))`` (zero on the manifold)."""
        h, ha = self._model.closures(x, qa, qd)
        return np.asarray(h, float), np.asarray(ha, float)

    def kinematics(self, s: State) -> Kinematics:
        return self._model.kinematics(s)

    def dynamics(self, s: State) -> Dynamics:
        return self._model.dynamics(s)

    def friction(self, qa_dot, coulomb_velocity: float = 0.0) -> np.ndarray:
        """The declared actuator friction (eq. 58): fs·S(q̇) + fv·q̇ + f_off, S = sign or
        tanh(q̇/v_c) when ``coulomb_velocity`` v_c > 0."""
        qa_dot = np.asarray(qa_dot, float)
        shape = np.sign(qa_dot) if coulomb_velocity == 0 else np.tanh(qa_dot / coulomb_velocity)
        out = np.zeros(self.n_dof)
        idx = {n: i for i, n in enumerate(self.robot.qa_names)}
        for f in self.robot.friction:
            i = idx[f.joint]
            v = self._vals
            out[i] = ((v[f.coulomb] * shape[i] if f.coulomb else 0.0)
                      + (v[f.viscous] * qa_dot[i] if f.viscous else 0.0)
                      + (v[f.offset] if f.offset else 0.0))
        return out

