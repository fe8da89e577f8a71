"""The identification model of a robot: τ = W(qa, q̇a, q̈a) χ + τ₀ (issue 24).

The joint-space inverse dynamic model of eq. (12) (:func:`~pkmcross.model.idm.torque_classical`)
is linear in the robot's dynamic parameters — masses, inertias as declared, friction of eq.
(58) — once the geometry is fixed: its terms M, c (eqs. 9–11) are sums of body masses and
inertias times functions of the state, and the kinematics that map them to the actuators
do not depend on them. The regressor is found **numerically by linearity** from the
declaration's derived model (:mod:`pkmcross.model.derive`): with χ the identified
parameters and every other parameter held at its model value,

    τ₀ = τ(χ = 0),     W[:, k] = τ(χ = e_k) − τ₀,

evaluated at each sample's complete state (platform pose by the DGM in the recording's
assembly mode, passive joints, their rates by eqs. 1–2, 26–27). :meth:`Regressor.check_linear`
verifies that τ really is linear in the χ asked for (a distance such as the five-bar's c12
is not) and refuses the parameter otherwise. Coulomb friction is sign(q̇) (eq. 58).

:func:`base_parameters` finds which of them are identifiable (the base parameters) by a QR
decomposition with column pivoting of the regressor on random states, and how the others
regroup onto them (Gautier's base parameters).

Math only: no I/O.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.errors import InputError, NumericalError
from pkmcross.identification.params import declaration_of, declared_values
from pkmcross.model.derive import derive
from pkmcross.model.idm import torque_classical
from pkmcross.model.mechanism import State

__all__ = ["BASE_TOL", "Regressor", "base_parameters", "default_parameters", "pose_near",
           "random_states"]

#: a column of the (column-normalised) random-state regressor whose pivot |R_kk| is below
#: this fraction of the first one is a combination of the others (rounding gives ~1e-15)
BASE_TOL = 1e-8


def pose_near(mechanism, qa, assembly_mode, previous):
    """The pose at ``qa`` of the DGM branch of ``assembly_mode`` nearest ``previous``:
    continued from ``previous`` by the mechanism's ``dgm_consistent`` (Gauss–Newton on the
    3-RPR and the 3-RRR: 1 ms against 54 ms for the 3-RRR's every-branch DGM) when that
    assembles ``qa`` exactly, in the assembly mode, within 0.01 (weighted) of ``previous``;
    else the full DGM (the first branch of the mode when ``previous`` is None)."""
    if previous is not None:
        try:
            x, used = mechanism.dgm_consistent(qa, previous)
            if (np.array_equal(used, qa) and mechanism.branch_distance(x, previous) < 1e-2
                    and mechanism.assembly_mode(x, qa) == assembly_mode):
                return np.asarray(x, float)
        except (InputError, ValueError, np.linalg.LinAlgError):
            pass
    return mechanism.dgm(qa, assembly_mode=assembly_mode, previous=previous)


def _inv_cond(M: np.ndarray) -> float:
    if M.size == 0:
        return 1.0
    e = np.linalg.svd(M, compute_uv=False)
    return float(e[-1] / e[0]) if e[0] > 0 else 0.0


def default_parameters(decl, values=None) -> list:
    """The parameters identified by default: the declaration's base set (``base=True``),
    else its dynamic parameters that are not lengths (masses, inertias, friction) and are
    not zero in the model (``values``, name → value: the 3-RPR's massless legs are
    declared with zero masses and inertias; ``--parameters`` adds them) — of which
    :class:`Regressor` keeps the base parameters (QR on random states)."""
    base = [p.name for p in decl.parameters if p.base]
    return base or [p.name for p in decl.parameters if p.kind == "dynamic" and p.unit != "m"
                    and (values is None or values.get(p.name, 1.0) != 0.0)]


class Regressor:
    """The regressor of ``mechanism`` (a registry model) for the dynamic parameters
    ``parameters`` (declared names; default the declaration's base set, ``base=True``).

    ``values`` are the model's parameter values by declared name (the geometry, and the
    dynamic parameters not identified, which stay at these values)."""

    def __init__(self, mechanism, parameters=None):
        self.mechanism = mechanism
        self.declaration = decl = declaration_of(mechanism)
        self.values = declared_values(mechanism)
        dynamic = [p.name for p in decl.parameters if p.kind == "dynamic"]
        reduce = parameters is None and not any(p.base for p in decl.parameters)
        if parameters is None:
            parameters = default_parameters(decl, self.values)
        parameters = list(parameters)
        if not parameters:
            raise InputError("no parameter to identify; expected at least one of "
                             f"{dynamic}")
        for k in parameters:
            if k not in dynamic:
                raise InputError(f"parameter {k!r} is not a dynamic parameter of robot "
                                 f"{decl.name!r}; expected some of {dynamic}")
        dup = sorted({k for k in parameters if parameters.count(k) > 1})
        if dup:
            raise InputError(f"parameters {dup} are listed twice; expected each once")
        self.names = tuple(parameters)
        self.units = {p.name: p.unit for p in decl.parameters}
        self.n = decl.n_dof
        self._derived = derive(decl)
        self._models = self._bind(dict.fromkeys(self.names, 0.0))
        if reduce:      # no declared base set: the base parameters of the candidates (QR)
            rng = np.random.default_rng(0)
            base, self.regrouped = base_parameters(self, random_states(self, 4 * len(self.names), rng))
            self.names = tuple(base)
            self._models = self._bind(dict.fromkeys(self.names, 0.0))
        else:
            self.regrouped = {}

    # ------------------------------------------------------------------ models
    def _bind(self, chi: dict):
        """[model at χ = 0, model at χ = e_1, …] with the other parameters at ``values``
        updated by ``chi`` (name → value, for the non-identified ones too)."""
        base = dict(self.values, **chi)
        zero = dict(base, **dict.fromkeys(self.names, 0.0))
        out = [self._derived.bind(zero)]
        for k in self.names:
            out.append(self._derived.bind(dict(zero, **{k: 1.0})))
        return out

    # ------------------------------------------------------------------ states
    def complete(self, qa, qa_dot, qa_ddot, assembly_mode, previous=None):
        """(State, ẍ, q̈d, 1/κ(A), 1/κ(J_d)) at one sample: the platform pose by the DGM
        branch of ``assembly_mode`` (nearest ``previous`` when several), the passive
        joints, ẋ = −A⁻¹B q̇a, q̇d = J_d⁻¹(J_x ẋ − J_a q̇a) (eqs. 1, 2), ẍ = −A⁻¹(B q̈a + b),
        q̈d = J_d⁻¹(J_x ẍ − J_a q̈a + d) (eqs. 26, 27)."""
        m, model = self.mechanism, self._models[0]
        qa = np.asarray(qa, float)
        x = pose_near(m, qa, assembly_mode, previous)
        qd = m.passive(x, qa)
        nd = len(qd)
        k0 = model.kinematics(State(qa, qd, x, np.zeros(self.n), np.zeros(nd),
                                    np.zeros(self.n)))
        x_dot = -np.linalg.solve(k0.A, k0.B @ qa_dot)
        qd_dot = np.linalg.solve(k0.Jd, k0.Jx @ x_dot - k0.Ja @ qa_dot) if nd else qd
        s = State(qa, qd, x, np.asarray(qa_dot, float), qd_dot, x_dot)
        kin = model.kinematics(s)
        x_ddot = -np.linalg.solve(kin.A, kin.B @ qa_ddot + kin.b)
        qd_ddot = (np.linalg.solve(kin.Jd, kin.Jx @ x_ddot - kin.Ja @ qa_ddot + kin.d)
                   if nd else qd)
        return s, kin, x_ddot, qd_ddot, _inv_cond(kin.A * (1.0 / np.asarray(m.x_weights))), \
            _inv_cond(kin.Jd)

    def rows(self, s, kin, qa_ddot, x_ddot, qd_ddot):
        """(W (n, p), τ₀ (n,)) at a completed sample: eq. (12) of the p + 1 bound models
        (χ = 0, then χ = e_k) with their (τ_a, τ_d, w_x) as the columns of one right-hand
        side, so that J_dᵀ and Aᵀ are factored once per sample, not once per parameter
        (:meth:`torque` is the one-model form, and the tests hold the two together)."""
        qdd = np.concatenate([qa_ddot, qd_ddot])
        dyns = [mod.dynamics(s) for mod in self._models]
        tau_a = np.stack([d.Ma @ qdd + d.ca for d in dyns], axis=1)
        tau_d = np.stack([d.Md @ qdd + d.cd for d in dyns], axis=1)
        w_x = np.stack([d.Mx @ x_ddot + d.cx for d in dyns], axis=1)
        lam2 = np.linalg.solve(kin.Jd.T, tau_d)
        taus = tau_a - kin.Ja.T @ lam2 - kin.B.T @ np.linalg.solve(kin.A.T, w_x + kin.Jx.T @ lam2)
        tau0 = taus[:, 0]
        return taus[:, 1:] - tau0[:, None], tau0

    def stack(self, qa, qa_dot, qa_ddot, assembly_mode, rows_of=None, x_start=None):
        """The regressor over samples (N, n) each: W (N, n, p), τ₀ (N, n), the platform
        poses x (N, n), 1/κ(A) (N,) and 1/κ(J_d) (N,). The first sample's pose is the DGM
        branch of ``assembly_mode`` (nearest ``x_start`` when given, else the first the DGM
        lists), the next ones the branch of that mode nearest the previous pose. A sample that cannot be assembled is refused, naming it (its row in
        ``rows_of`` when given: the line of the recording)."""
        N = len(qa)
        W = np.empty((N, self.n, len(self.names)))
        T0 = np.empty((N, self.n))
        X = np.empty((N, self.n))
        ikA = np.empty(N)
        ikJ = np.empty(N)
        prev = None if x_start is None else np.asarray(x_start, float)
        for i in range(N):
            try:
                s, kin, xdd, qdd, ikA[i], ikJ[i] = self.complete(qa[i], qa_dot[i], qa_ddot[i],
                                                                 assembly_mode, prev)
            except (InputError, np.linalg.LinAlgError) as e:
                where = f"line {rows_of[i]}" if rows_of is not None else f"sample {i}"
                raise InputError(f"{where}: qa = {np.asarray(qa[i]).tolist()} has no pose in "
                                 f"assembly mode {assembly_mode:+d} ({e}); the recording must "
                                 "stay in one assembly mode (--assembly-mode)") from None
            W[i], T0[i] = self.rows(s, kin, qa_ddot[i], xdd, qdd)
            X[i] = s.x
            prev = s.x
        return W, T0, X, ikA, ikJ

    # ------------------------------------------------------------------ checks
    def torque(self, chi, s, kin, qa_ddot, x_ddot, qd_ddot, others=None):
        """τ of eq. (12) with the identified parameters at ``chi`` (p,) and the others at
        their values (updated by ``others``): the model the regressor stands for."""
        vals = dict(self.values, **(others or {}), **dict(zip(self.names, map(float, chi))))
        return torque_classical(kin, self._derived.bind(vals).dynamics(s), qa_ddot, x_ddot,
                                qd_ddot)

    def check_linear(self, states, rng, rtol: float = 1e-9):
        """Refuse (InputError naming it) a parameter in which τ is not linear at the
        given completed ``states`` [(s, kin, q̈a, ẍ, q̈d)]: τ(χ₁ + χ₂) − τ(0) must equal
        (τ(χ₁) − τ(0)) + (τ(χ₂) − τ(0)) for random χ, and so for each parameter alone,
        with the other dynamic parameters at random non-zero values (a non-linear
        dependence hidden by a zero, such as c12 with m12 = 0, shows)."""
        p = len(self.names)
        decl = self.declaration
        others = {q.name: float(self.values[q.name] or 1.0) * rng.uniform(0.5, 1.5)
                  for q in decl.parameters if q.kind == "dynamic" and q.name not in self.names}
        scale = np.array([abs(self.values[k]) or 1.0 for k in self.names])
        for j in [*range(p), None]:                  # each parameter, then all together
            mask = np.ones(p) if j is None else np.eye(p)[j]
            c1 = scale * rng.uniform(0.5, 1.5, p) * mask
            c2 = scale * rng.uniform(0.5, 1.5, p) * mask
            for st in states:
                t0 = self.torque(np.zeros(p), *st, others=others)
                lhs = self.torque(c1 + c2, *st, others=others) - t0
                rhs = (self.torque(c1, *st, others=others) - t0) + \
                      (self.torque(c2, *st, others=others) - t0)
                big = max(np.abs(lhs).max(), np.abs(rhs).max(), 1e-300)
                if np.abs(lhs - rhs).max() > rtol * big:
                    what = (f"parameter {self.names[j]!r}" if j is not None else
                            f"the parameters {list(self.names)} together")
                    raise InputError(f"the model of robot {decl.name!r} is not linear in "
                                     f"{what}; identify masses, inertias and friction "
                                     "(a length such as a centre-of-mass distance is not "
                                     "identifiable this way)")


def random_pose(mechanism, rng, box=None):
    """``(x, qa)``: a pose drawn in ``mechanism``'s bounding box (``box``: its
    ``bounding_box(pad=0)``; orientation in [−π, π] when it has one) and its IGM in the
    default working mode, or None when the pose is outside the workspace (1 mm margin) or
    the IGM refuses it."""
    x0, x1, y0, y1 = mechanism.bounding_box(pad=0.0) if box is None else box
    x = [rng.uniform(x0, x1), rng.uniform(y0, y1)]
    if mechanism.n_dof == 3:
        x.append(rng.uniform(-np.pi, np.pi))
    x = np.array(x)
    try:
        if not bool(np.all(mechanism.in_workspace(x, margin=1e-3))):
            return None
        return x, mechanism.igm(x, mechanism.working_mode_default)
    except (ValueError, InputError):
        return None


def random_states(reg: Regressor, n: int, rng, min_inv_kappa: float = 0.05,
                  assembly_mode=None):
    """``n`` completed random states [(s, kin, q̈a, ẍ, q̈d)] of the robot: poses drawn in its
    bounding box (orientation in [−π, π] when it has one), kept when the IGM of the default
    working mode reaches them away from type 1 and type 2 singularities (1/κ(A) and
    1/κ(J_d) ≥ ``min_inv_kappa``); joint rates and accelerations normal, unit scale."""
    m = reg.mechanism
    box = m.bounding_box(pad=0.0)
    out, tries = [], 0
    while len(out) < n:
        tries += 1
        if tries > 200 * n + 1000:
            raise NumericalError(f"found only {len(out)} of {n} regular random states of "
                                 f"robot {reg.declaration.name!r}")
        pose = random_pose(m, rng, box)
        if pose is None:
            continue
        x, qa = pose
        if m.type1_margin(x, qa) < 1e-2:
            continue
        mode = m.assembly_mode(x, qa)
        qa_ddot = rng.normal(size=m.n_dof) * 4
        try:
            st = reg.complete(qa, rng.normal(size=m.n_dof), qa_ddot, mode, previous=x)
        except (InputError, np.linalg.LinAlgError):
            continue
        if np.linalg.norm(st[0].x - x) > 1e-6 or min(st[4], st[5]) < min_inv_kappa:
            continue
        out.append((st[0], st[1], qa_ddot, st[2], st[3]))
    return out


def base_parameters(reg: Regressor, states, tol: float = BASE_TOL):
    """Which of ``reg.names`` are base parameters, by a QR decomposition of the
    column-normalised regressor stacked over ``states`` (completed, with their q̈a), the
    columns in ``reg.names`` order: a column whose |R_kk| is below ``tol`` × the largest is a
    combination of the columns before it (so the parameters declared first are kept).

    Returns ``(base, regrouped)``: the base parameters (in ``reg.names`` order) and, for
    each other parameter, {base name: β} with W[:, other] = Σ β W[:, base] — the base
    parameters then stand for χ_base + β χ_other (a column that is zero maps to {})."""
    rows = [reg.rows(s, kin, qdd, xdd, qddd)[0] for s, kin, qdd, xdd, qddd in states]
    W = np.vstack(rows)
    norms = np.linalg.norm(W, axis=0)
    Wn = W / np.where(norms > 0, norms, 1.0)
    R = np.linalg.qr(Wn, mode="r")
    d = np.abs(np.diag(R))
    top = d.max() if d.size else 0.0
    keep = [k for k in range(W.shape[1]) if norms[k] > 0 and d[k] > tol * top]
    base = [reg.names[k] for k in keep]
    regrouped = {}
    for k in range(W.shape[1]):
        if k in keep:
            continue
        beta = np.linalg.lstsq(W[:, keep], W[:, k], rcond=None)[0] if keep else np.zeros(0)
        regrouped[reg.names[k]] = {reg.names[j]: float(b) for j, b in zip(keep, beta)
                                   if abs(b) > 1e-12 * max(1.0, np.abs(beta).max())}
    return base, regrouped
