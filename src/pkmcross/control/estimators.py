"""Estimation of the platform and passive-joint state from encoder data (paper sec. 3.4).

Two ways the paper names:

* :class:`DesiredEstimator` — from the desired trajectory, "as long as the tracking is
  reliable" (as in the paper's experiment): x, ẋ, qd, q̇d are the reference's at time t.
* :class:`DGMEstimator` — from the measured qa through the direct geometric model, the
  branch kept continuous with a prediction from the previous estimate; ẋ from the
  first-order equation (1), extended near a type 2 singularity where A cannot be solved:
  ``[A; ẋ_sᵀ] ẋ = [−B q̇a; ẋ_sᵀ ẋ_prior]`` blended with σ of eq. (39), ẋ_prior being the
  previous estimate. Passive joints likewise: the branch nearest the previous qd, q̇d from
  eq. (2) extended near an LPJTS singularity with
  ``[J_d; q̇_dsᵀ] q̇d = [J_x ẋ − J_a q̇a; q̇_dsᵀ q̇d_prior]``. This uses only encoder data.

One rule for every mechanism (:func:`dgm_platform`, :func:`dgm_passive`; only its closures
are used, and the C library's estimator mirrors it): the root of the closures nearest the
prediction (damped Newton from it, a second start mirrored through it); a reading that
cannot be assembled near the prediction (noise at a type 2 singularity) is replaced by the
nearest configuration of the closures — the edge of the assemblable set, on the
prediction's side — never by another assembly mode a far Newton jump would reach; flagged
in :attr:`DGMEstimator.flag`, never raised. When nothing converges the prediction is kept
(flagged). The robots' own ``dgm_consistent`` (closed forms, per robot) is not used here.

An estimator holds explicit state (the previous estimate), cleared by ``reset()``.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.model.declaration import Robot
from pkmcross.model.declared import DeclaredMechanism
from pkmcross.model.idm import sigma_blend
from pkmcross.model.mechanism import Mechanism, State, inv_cond, kernel_direction

__all__ = ["DesiredEstimator", "DGMEstimator", "make_estimator", "dgm_platform",
           "dgm_passive",
           "FLAG_ESTIMATE_PROJECTED"]

#: estimator flag: the reading could not be used as is and was projected (see module doc)
FLAG_ESTIMATE_PROJECTED = 1


class DesiredEstimator:
    """Platform and passive state taken from the reference at time t."""

    name = "desired"
    flag = 0

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism: Mechanism):
        self.model = mechanism

    @property
    def mechanism(self):
        """The estimator's mechanism model: the object held as ``model`` (its older name, still
        there)."""
        return self.model

    def reset(self):
        """Nothing to forget: this estimator keeps no state."""
        pass

    def estimate(self, t, qa, qa_dot, desired: State) -> State:
        """The desired state at t (the sample the control loop handed over)."""
        return desired


class DGMEstimator:
    """Platform state from measured joints through the DGM, continuous branch.

    Parameters
    ----------
    mechanism : the controller's mechanism model.
    eps : threshold of the σ blend used for the extended first-order equation.

    The branch at the first call is the one nearest the desired pose (the robot starts on
    its reference); after that, the one nearest the prediction (``_prediction``: the line
    through the last two estimates).
    """

    name = "dgm"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism: Mechanism, eps: float = 0.1):
        self.model = mechanism
        self.eps = float(eps)
        self.reset()

    @property
    def mechanism(self):
        """The estimator's mechanism model: the object held as ``model`` (its older name, still
        there)."""
        return self.model

    def reset(self):
        """Forget the previous estimate (the next call starts from the reference's pose)."""
        self._x = None
        self._xd = None
        self._t = None
        self._x_prev = None
        self._t_prev = None
        self._qd = None
        self._qdd = None
        self.flag = 0

    def _prediction(self, t, desired):
        """(platform prediction the branch is chosen by, ẋ prior). The desired pose at the
        first call; x + ẋ Δt at the second; then the line through the last two estimates,
        which stays on the branch the robot is on through a type 2 crossing, where the ẋ of
        the first-order equation (extended with the prior along A's kernel) drifts: with it
        the 3-RPR's estimate kept the old branch for 0.1 s after each crossing of
        rpr-crossing, 0.17 (weighted) from the robot, and the closed loop failed."""
        if self._x is None:
            return np.asarray(desired.x, float), np.zeros(self.model.n_dof)
        if self._x_prev is not None and self._t > self._t_prev:
            v = (self._x - self._x_prev) / (self._t - self._t_prev)
        else:
            v = self._xd
        return self._x + v * (t - self._t), self._xd

    def _platform(self, qa, pred):
        """(x, qa_used, flag): :func:`dgm_platform` (the branch nearest ``pred`` at qa, or the
        nearest configuration of the closures when qa cannot be assembled near it)."""
        return dgm_platform(self.model, qa, pred)

    def estimate(self, t, qa, qa_dot, desired: State) -> State:
        """The platform state (a :class:`~pkmcross.model.mechanism.State`) from the encoder
        readings alone: the DGM branch nearest the previous estimate predicted to ``t`` (the
        reference's pose at the first call), ẋ from eq. (1) extended with the previous estimate
        near the singularity.

        Parameters
        ----------
        t : float
            Time, s.
        qa, qa_dot : (n_dof,) arrays
            Encoder readings, rad and rad/s (m, m/s for prismatic joints).
        desired : State
            The reference sample at ``t`` (used only as the first prediction).

        The estimate's projection onto the reachable set (when a reading has no DGM solution)
        is flagged in ``flag`` (``FLAG_ESTIMATE_PROJECTED``)."""
        m = self.model
        W = m.x_weights
        pred, xd_prior = self._prediction(t, desired)
        x, qa, flag = self._platform(np.asarray(qa, float), pred)
        prev_d = (np.asarray(desired.qd, float) if self._qd is None else
                  self._qd + self._qdd * (t - self._t))
        qd, flag_d = dgm_passive(m, x, qa, prev_d)
        flag = flag or flag_d
        A, B, Jx, Ja, Jd = m.first_order(x, qa, qd)
        Aw = A / W                                   # A in weighted coordinates (Mechanism.x_weights)
        sig = sigma_blend(inv_cond(Aw), self.eps)
        rhs = -B @ qa_dot
        xd = np.zeros(m.n_dof)
        if sig > 0:
            xd += sig * np.linalg.solve(A, rhs)
        if sig < 1:
            k = kernel_direction(Aw) / W            # ẋ_s in plain coordinates
            k = k / np.linalg.norm(k)
            xd += (1 - sig) * np.linalg.lstsq(np.vstack([A, k]),
                                              np.concatenate([rhs, [k @ xd_prior]]), rcond=None)[0]
        if not np.all(np.isfinite(xd)):             # cannot happen for finite input; guard
            xd, flag = xd_prior.copy(), FLAG_ESTIMATE_PROJECTED
        qdd = np.zeros(m.n_d)
        if m.n_d:
            qdd_prior = np.zeros(m.n_d) if self._qdd is None else self._qdd
            sp = sigma_blend(inv_cond(Jd), self.eps)
            rhs_d = Jx @ xd - Ja @ qa_dot
            if sp > 0:
                qdd += sp * np.linalg.solve(Jd, rhs_d)
            if sp < 1:
                kd = kernel_direction(Jd)
                qdd += (1 - sp) * np.linalg.lstsq(np.vstack([Jd, kd]),
                                                  np.concatenate([rhs_d, [kd @ qdd_prior]]),
                                                  rcond=None)[0]
        if self._x is not None:
            self._x_prev, self._t_prev = self._x, self._t
        self._x, self._xd, self._t = x, xd, float(t)
        self._qd, self._qdd = qd, qdd
        self.flag = flag
        return State(qa, qd, x, np.asarray(qa_dot, float), qdd, xd)


# ---- the DGM rule for a reading (one rule: mirrored in the C library,
# src/pkmcross/deploy/c/pkm_control.c, estimate_dgm) ----------------------------------------
#: iteration bounds of the rule's Newton solves and projection (a step's worst case stays
#: bounded) and the halvings of a damped Newton step
DGM_ITERS, DGM_HALVINGS = 60, 12
#: a pose is on the closures when every |h_i| over the norm of its gradient in weighted
#: coordinates (a distance, m) is at most DGM_ROOT_TOL times the pose's size (≥ 1 mm)
DGM_ROOT_TOL = 1e-10
#: weighted distance (m) from the prediction beyond which a second Newton start, the first
#: solution mirrored through the prediction, looks for a nearer branch (near a fold the
#: prediction can lie in the basin of the farther one)
DGM_MIRROR_TOL = 1e-5
#: the second start is needed only where another root can lie nearer the prediction than the
#: root z found, at weighted distance d from it: such a root lies within 2d of z, and two roots
#: at weighted distance s apart make the closures' mean Jacobian between them singular, so
#: σ_min(A W⁻¹) at z is at most L s / 2 < L d (L the Lipschitz constant of A W⁻¹ in weighted
#: coordinates); with 1/κ(A W⁻¹) = σ_min / σ_max that cannot happen while
#: d ≤ (σ_max / L) · 1/κ(A W⁻¹). DGM_FOLD_RADIUS (weighted m; rad for the passive joints, with
#: Jd for A W⁻¹) is a lower bound of σ_max / L over every registered robot (measured ≥ 0.033 m,
#: the 3-RRR; tests/test_conformance.py holds each robot to ≥ 2 DGM_FOLD_RADIUS): the mirror
#: fires when d > max(DGM_MIRROR_TOL, DGM_FOLD_RADIUS / κ) — near a fold, not on every noisy
#: reading
DGM_FOLD_RADIUS = 1e-2
#: the projection's metric: |Δqa|² + |W Δx / DGM_PROJ_X|², so that x moves freely and qa least
DGM_PROJ_X = 1e2
#: the nearest-point Newton iteration of the projection has converged (and stops) at a relative
#: step DGM_ACCEPT_TOL: its iterates then stay at the rounding floor, about 1e-11 relative
#: where the KKT matrix is ill-conditioned (1e7 measured), so a smaller step is not a test
DGM_ACCEPT_TOL = 1e-10
#: the Newton solves stop at the rounding floor: every |h_i| over its gradient's norm within
#: DGM_FLOOR (64 ε) of the pose's size (no step can then decrease |h|; the 12 trial steps that
#: would show it cost a third of a solve)
DGM_FLOOR = 64 * 2.220446049250313e-16
#: central-difference step of the projection's Hessian (in its z coordinates)
_FD_HESS = 1e-6
#: central-difference steps of the closures' Jacobians (weighted m for x; rad or m for qa)
_FD_STEP = 1e-7


def _angle_mask(m) -> np.ndarray:
    """(n_dof,) bool: the platform coordinates that are angles (unit rad in the mechanism's
    declaration), followed modulo 2π."""
    robot = getattr(m, "robot", None) or getattr(type(m), "declaration", None)
    units = [getattr(c, "unit", "") for c in getattr(robot, "x", ())]
    return np.array([u == "rad" for u in units] if len(units) == m.n_dof else [False] * m.n_dof)


def _wrap_near(x, ref, mask):
    """x with its angles moved by whole turns to within π of ref."""
    return np.where(mask, x - 2 * np.pi * np.floor((x - ref + np.pi) / (2 * np.pi)), x)


#: the rule's mechanisms (see _rule_model): id(mechanism) -> (mechanism, its declared twin)
_TWINS: dict = {}
_TWINS_MAX = 64


def _rule_model(m):
    """The mechanism whose closures (h, h_a) and first-order matrices (A, J_d) the DGM rule
    uses: a hand-written robot's declared twin (its declaration at its values: the very
    functions the C library is generated from), else ``m`` itself. The closures' zero set is
    the robot's either way; their parametrisation is not (the five-bar's hand-written h is
    |r| − l, the declared one quadratic), and the rule's iterations — which root a Newton
    start reaches, where a projection lands — follow the parametrisation: with one h the
    numpy rule and the C one land on the same point."""
    if isinstance(m, DeclaredMechanism):
        return m
    hit = _TWINS.get(id(m))
    if hit is not None and hit[0] is m:
        return hit[1]
    robot = getattr(type(m), "declaration", None)
    twin = m
    if isinstance(robot, Robot) and hasattr(m, "declared_values"):
        twin = DeclaredMechanism(robot, m.declared_values())
    if len(_TWINS) >= _TWINS_MAX:
        _TWINS.pop(next(iter(_TWINS)))
    _TWINS[id(m)] = (m, twin)
    return twin


class _Closures:
    """h(x, qa) and h_a(x, qa, qd) of a mechanism (its ``closures``) and their Jacobians by
    central differences (exact Jacobians are not needed: the rule's results — a root of the
    closures, the nearest point of them — do not depend on them, only its iterations do)."""

    def __init__(self, m):
        self.m, self.n, self.W = m, m.n_dof, np.asarray(m.x_weights, float)
        self.qd = np.zeros(m.n_d)

    def h(self, x, qa):
        return np.asarray(self.m.closures(x, qa, self.qd)[0], float)

    def jac(self, x, qa):
        """(∂h/∂x, ∂h/∂qa), (n, n) each."""
        return (_fd(lambda v: self.h(v, qa), x, _FD_STEP / self.W),
                _fd(lambda v: self.h(x, v), qa, np.full(self.n, _FD_STEP)))


def _fd(F, z, steps, f0=None):
    """∂F/∂z by central differences with the given steps (forward ones from ``f0 = F(z)``
    when given: half the evaluations, an error O(step) the Newton iterations tolerate)."""
    cols = []
    for j, d in enumerate(steps):
        e = np.zeros(len(z))
        e[j] = d
        cols.append((F(z + e) - F(z - e)) / (2 * d) if f0 is None else (F(z + e) - f0) / d)
    return np.array(cols).T


def _on_closures(z, r, J, W, tol=DGM_ROOT_TOL) -> bool:
    """Every |r_i| / |∂r_i/∂(W z)| (a distance) is at most tol · max(|W z|, 1e-3)."""
    g = np.linalg.norm(J / W, axis=1)
    size = max(np.abs(z * W).max(), 1e-3)
    return bool(np.all(np.abs(r) <= tol * size * g))


def _newton(F, z, W):
    """Levenberg–Marquardt on F(z) = 0 from z, in weighted coordinates W z: the step
    (JᵀJ + μ I)⁻¹ Jᵀ F (J by forward differences), μ divided by 3 after a step that
    decreases |F| (2-norm) and multiplied by 4 (up to DGM_HALVINGS times) until one does,
    starting at μ = 1e-3 · max diag(JᵀJ): Newton's step near a root, a short gradient step
    where J is singular (a prediction on the type 2 locus), so the iterates stay in the basin
    of the start. Stops at the rounding floor (:func:`_on_closures` within DGM_FLOOR), when no
    step decreases |F|, or after a step below 1e-14. ``(z, converged)``."""
    z = np.array(z, float)
    steps = _FD_STEP / W
    mu = None
    r = J = None                                 # F and its Jacobian at z, when current
    for _ in range(DGM_ITERS):
        r = F(z)
        J = _fd(F, z, steps, r)
        if _on_closures(z, r, J, W, DGM_FLOOR):
            break                                # a root to rounding: no step can decrease |F|
        Jw = J / W
        JtJ, g = Jw.T @ Jw, Jw.T @ r
        if mu is None:
            mu = 1e-3 * max(np.diag(JtJ).max(), 1e-300)
        r0 = np.linalg.norm(r)
        for _ in range(DGM_HALVINGS):
            dzw = np.linalg.solve(JtJ + mu * np.eye(len(z)), g)
            z1 = z - dzw / W
            if np.linalg.norm(F(z1)) < r0:
                mu /= 3.0
                break
            mu *= 4.0
        else:
            break                                # no decrease: stalled
        z, r = z1, None
        if np.abs(dzw).max() <= 1e-14:
            break
    if not np.all(np.isfinite(z)):
        return z, False
    if r is None:
        r = F(z)
        J = _fd(F, z, steps, r)
    return z, _on_closures(z, r, J, W)


def _mirror_needed(d, M) -> bool:
    """Can a root nearer the prediction than the one found (weighted distance ``d``) exist?
    ``M`` is the mechanism's A W⁻¹ (Jd for passive joints) at the root found (see
    DGM_FOLD_RADIUS)."""
    return d > DGM_MIRROR_TOL and d > DGM_FOLD_RADIUS * inv_cond(M)


def _nearest_root(F, pred, W, mask, fold):
    """The root of F reached by damped Newton from ``pred`` and, when another one could lie
    nearer ``pred`` (:func:`_mirror_needed` with ``fold(root)``, the mechanism's A W⁻¹ or Jd
    there), from it mirrored through ``pred``: the nearer one. ``(root, found)``; angles
    (``mask``) followed modulo 2π near ``pred``."""
    def dist(z):
        return float(np.linalg.norm((z - pred) * W))

    z, ok = _newton(F, pred, W)
    if not ok:
        return z, False
    z = _wrap_near(z, pred, mask)
    d = dist(z)
    if d > DGM_MIRROR_TOL and _mirror_needed(d, fold(z)):     # fold(z) only when it can matter
        z2, ok2 = _newton(F, 2 * pred - z, W)
        if ok2:
            z2 = _wrap_near(z2, pred, mask)
            if dist(z2) < dist(z):
                z = z2
    return z, True


def _project(c: _Closures, qa, pred):
    """The point of the closures {h(x, qa′) = 0} nearest (pred, qa) in the metric
    |qa′ − qa|² + |W (x − pred) / DGM_PROJ_X|² (x moves freely, qa least):

    1. onto the closures: damped Gauss–Newton with minimum-norm steps in (W x, qa′) — x and qa
       alike, well conditioned — from (pred, qa), each step halved until |h| decreases;
    2. the nearest point: Newton on its optimality (KKT) conditions from there, in
       z = (W x / DGM_PROJ_X, qa′), z0 = (pred, qa): (z − z0) + Nᵀμ = 0, h(z) = 0, with N the
       exact normals [A, B] of eq. (1) (scaled to z) and ∂(Nᵀμ)/∂z by central differences.
       Its solution does not depend on the closures' scaling (z − z0 normal to them), so every
       implementation lands on the same point, to rounding; kept when it converges, else the
       point of step 1 (a reading far outside the set).

    For a reading a hair outside the assemblable set this is the edge of that set, the type 2
    configuration where the two branches meet, with x near the prediction.
    ``(x, qa_used, converged)``."""
    n = c.n

    def parts(z, S):
        x, q = z[:n] / S, z[n:]
        Jx, Jq = c.jac(x, q)
        return x, q, c.h(x, q), np.hstack([Jx / S, Jq]), Jx

    S1 = c.W                                     # 1: (W x, qa′)
    z = np.concatenate([S1 * pred, qa])
    for _ in range(DGM_ITERS):
        x, q, r, J, Jx = parts(z, S1)
        if _on_closures(x, r, Jx, c.W):
            break
        dz = np.linalg.pinv(J, rcond=1e-12) @ r
        r0, lam = np.linalg.norm(r), 1.0
        for _ in range(DGM_HALVINGS):
            z1 = z - lam * dz
            if np.linalg.norm(c.h(z1[:n] / S1, z1[n:])) < r0:
                break
            lam *= 0.5
        else:
            break
        z = z1
    x, q, r, J, Jx = parts(z, S1)
    if not (np.all(np.isfinite(z)) and _on_closures(x, r, Jx, c.W)):
        return pred.copy(), qa.copy(), False
    S = c.W / DGM_PROJ_X                         # 2: (W x / DGM_PROJ_X, qa′)
    z0 = np.concatenate([S * pred, qa])
    w = np.concatenate([S * x, q])
    qd0 = np.zeros(c.m.n_d)

    def normals(z):
        """[A W⁻¹ DGM_PROJ_X, B] at z, exact (eq. 1's matrices): on the closures their rows
        span the normals of any scaling of h, so the KKT point carries no difference error."""
        A, B = c.m.first_order(z[:n] / S, z[n:], qd0)[:2]
        return np.hstack([A / S, B])

    N = normals(w)
    mu = -np.linalg.pinv(N.T, rcond=1e-12) @ (w - z0)     # the multipliers' least squares
    step = np.inf
    for _ in range(DGM_ITERS):
        _, _, rw, J, _ = parts(w, S)
        N = normals(w)
        H = np.eye(2 * n)
        for j in range(2 * n):                   # ∂(Nᵀμ)/∂z by central differences
            e = np.zeros(2 * n)
            e[j] = _FD_HESS
            H[:, j] += (normals(w + e).T @ mu - normals(w - e).T @ mu) / (2 * _FD_HESS)
        K = np.block([[H, N.T], [J, np.zeros((n, n))]])
        rhs = -np.concatenate([(w - z0) + N.T @ mu, rw])
        try:
            d = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:
            d = np.linalg.pinv(K, rcond=1e-12) @ rhs
        if not np.all(np.isfinite(d)):
            step = np.inf
            break
        w, mu = w + d[:2 * n], mu + d[2 * n:]
        last = step
        step = np.abs(d[:2 * n]).max() / max(1.0, np.abs(w).max())
        if last <= DGM_ACCEPT_TOL:          # converged, and one more step: at rounding now
            step = last
            break
    xw, qw, rw, _, Jxw = parts(w, S)
    if step <= DGM_ACCEPT_TOL and _on_closures(xw, rw, Jxw, c.W):
        x, q = xw, qw
    return x, q, True


def dgm_platform(mechanism, qa, pred):
    """``(x, qa_used, flag)``: the DGM estimator's platform pose for the reading ``qa`` and the
    prediction ``pred`` — one rule for every mechanism (its closures h, and A to tell a fold).

    1. The root of h(·, qa) nearest the prediction (:func:`_nearest_root`: damped Newton from
       ``pred``, and from its root mirrored through ``pred`` when another root could be nearer:
       more than DGM_MIRROR_TOL and DGM_FOLD_RADIUS / κ(A W⁻¹) away). Angles of x (unit rad) followed modulo 2π. qa_used = qa, flag 0.
    2. No root near the prediction (a reading outside the assemblable set, encoder noise at a
       type 2 singularity): the nearest configuration of the closures (:func:`_project`),
       flag FLAG_ESTIMATE_PROJECTED: the estimate stays on the prediction's side, never on
       another assembly mode reached by a far jump.
    3. Neither converges: the prediction with qa as read, flagged."""
    mask = _angle_mask(mechanism)
    mechanism = _rule_model(mechanism)
    c = _Closures(mechanism)
    qa, pred = np.asarray(qa, float), np.asarray(pred, float)
    qd0 = np.zeros(mechanism.n_d)
    x, ok = _nearest_root(lambda v: c.h(v, qa), pred, c.W, mask,
                          lambda v: mechanism.first_order(v, qa, qd0)[0] / c.W)
    if ok:
        return x, qa, 0
    x, q, ok = _project(c, qa, pred)
    if ok:
        return _wrap_near(x, pred, mask), q, FLAG_ESTIMATE_PROJECTED
    return pred.copy(), qa, FLAG_ESTIMATE_PROJECTED


def dgm_passive(mechanism, x, qa, pred_d):
    """``(qd, flag)``: the passive joints for the estimated (x, qa) — the root of h_a(x, qa, ·)
    nearest the prediction ``pred_d`` (:func:`_nearest_root`, unit weights, continuous from
    the prediction), or, when the legs cannot reach x near it, the prediction, flagged."""
    pred_d = np.asarray(pred_d, float)
    if mechanism.n_d == 0:
        return pred_d.copy(), 0
    mechanism = _rule_model(mechanism)
    qd, ok = _nearest_root(lambda v: np.asarray(mechanism.closures(x, qa, v)[1], float),
                           pred_d, np.ones(mechanism.n_d), np.zeros(mechanism.n_d, bool),
                           lambda v: mechanism.first_order(x, qa, v)[4])
    return (qd, 0) if ok else (pred_d.copy(), FLAG_ESTIMATE_PROJECTED)

@renamed_kwargs(model="mechanism")
def make_estimator(spec, mechanism):
    """``"desired"``, ``"dgm"`` or an object with ``reset()`` and
    ``estimate(t, qa, qa_dot, desired_state)``."""
    if isinstance(spec, str) and spec == "desired":
        return DesiredEstimator(mechanism)
    if isinstance(spec, str) and spec == "dgm":
        return DGMEstimator(mechanism)
    if hasattr(spec, "estimate") and hasattr(spec, "reset"):
        return spec
    raise InputError(f"estimator must be 'desired', 'dgm' or an estimator object, got {spec!r}")
