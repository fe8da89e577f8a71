"""Which assembly mode is the robot in? An observer fed by encoders and drive torques only.

The paper's first open problem (sec. 5): validate the operating-mode change of a singularity
crossing without exteroceptive sensors. :class:`ModeObserver` sees what a real drive gives —
time, measured ``qa``, ``q̇a`` and the applied torque ``τ`` — and decides among the
*hypotheses* the model admits at the measured joints: every DGM branch ``x`` at ``qa``
(:meth:`~pkmcross.model.Mechanism.dgm_branches`) and, for each, every passive branch
``qd`` (:meth:`~pkmcross.model.Mechanism.passive_branches`; the elbow of the dyad).

Each hypothesis j predicts the joint motion through the model's constrained forward
dynamics in that branch, the classical joint-space model of eq. (12) with eqs. (29)–(30):

    M_j(qa) q̈a + h_j(qa, q̇a) = τ      ⇒      q̈a = M_j⁻¹ (τ − h_j),

which is exact wherever the branch is regular. Over a sliding window of the last
``window_s`` seconds the predicted accelerations are integrated (linear in time over each
sample, the torque held — the drive's zero-order hold) and compared with the measured
positions. The window is a regression per hypothesis,

    qa_meas(t_m) = q0 + v0 (t_m − t_0) + ∬ q̈a_j(δ) + e,     e ~ N(0, σ²),

with nuisance parameters profiled out: the initial joint state (q0, v0); the relative
errors δ of the model's dynamic parameters (prior N(0, s²), s = rel/√3 for a uniform error
of ±rel, Gauss–Newton steps from the estimate the hypothesis' chain had at the previous
sample — δ = 0 where a chain starts — until no δ_k moves by more than ``GN_TOL``, at most
``gauss_newton_steps``; the dynamics is linear in them, so
``M(δ) = M0 + Σ δ_k M_k``, ``h(δ) = h0 + Σ δ_k h_k``, exact); and a free impulse for every
sample interval in which a joint's Coulomb friction is ambiguous (its velocity within
``ambiguous_velocity`` of zero or changing sign: the friction there depends on a reversal
time no encoder resolves). σ² is the encoder noise plus quantisation, step²/12.

The result is a penalised cost c_j per hypothesis (−2 × its profile log-likelihood). Two
hypotheses are compared on the window they share, with a quasi-likelihood dispersion
φ = max(1, c_best/dof) that discounts windows no hypothesis explains (unmodelled effects):

    LLR_ab = (c_b − c_a) / (2 φ).

The decision is the hypothesis whose smallest LLR against the others is largest; it is
*confident* when that LLR ≥ ``threshold`` and otherwise "undecided" — unless a branch was
confidently decided before and has not coincided with another since: the robot cannot
have left it, so the decision is held (while the robot rests, say, and the window has no
information) until the evidence speaks against it or it meets another. A branch is decided
only if it explains the data (cost/dof ≤ ``max_dispersion``) with parameter errors the model
is trusted to (|δ| ≤ ``max_parameter_error``), where its model is regular (1/κ ≥
``regular_inv_kappa``), and after passing all of that ``confirm_samples`` times in a row;
two hypotheses also coincide within what the encoder noise scatters them by, or when a fast
approach passes the merge distance between two samples; nothing is decided for
``min_window_s`` after branches vanish (a pair meeting at a fold, or a reading that cannot
be assembled there — the robot may be in them). Near the singularity
the hypotheses coincide: when two of them come within ``merge_distance`` (and
``merge_angle`` for passive branches) of each other, the robot may change branch there, so
their evidence is discarded and the windows restart — the observer is undecided there by
construction, and decides again as the branches separate.

The observer is causal: the decision returned by ``update`` at sample k uses samples ≤ k
only. It lags by ``velocity_halfwidth`` samples: velocities for the predictions are central
differences of the positions over ±that many samples.

Two backends compute the same thing: ``"numpy"`` (the readable reference) and
``"compiled"`` (numba, for mechanisms with kernels); tests hold them together. The compiled
observer fits its windows recursively by default (``fit="recursive"``,
:mod:`pkmcross.observer.recursive_nb`): each interval's accelerations linearised once about
its chain's estimate, the window fitted in closed form from running sums — O(1) in the
window's length — and relinearised where the fitted δ moves more than ``relinearize_tol``
(twice ``GN_TOL``, the Gauss–Newton path's own tolerance); :func:`linearised_window_fit` is
its numpy reference and
``fit="exact"`` the Gauss–Newton fits of both backends. Math only:
no I/O. Also here: :func:`brake_torque`, the law that brings the robot to rest in the
observed branch after a failed crossing, and :class:`ObserverDGMEstimator`, the DGM
estimator that follows the observer's branch.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from pkmcross.control.estimators import DGMEstimator
from pkmcross.core.checks import positive_int, real
from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.core.sensors import SensorModel
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.idm import joint_space_classical, sigma_blend
from pkmcross.model.mechanism import Mechanism, inv_cond
from pkmcross.observer import observer_nb as OK
from pkmcross.observer import recursive_nb as RK

__all__ = ["ModeObserver", "ModeDecision", "hypothesis_terms", "window_fit",
           "linearised_window_fit", "replay",
           "brake_torque", "branch_at", "branch_sigma", "branch_spread", "branch_inv_kappa",
           "stop_outcome",
           "ObserverDGMEstimator", "has_passive_branches",
           "position_noise", "BACKENDS", "BRAKE_GAIN", "STOP_GRACE_S", "GN_TOL"]

#: the observer's backends: the readable numpy path and its compiled twin
BACKENDS = ("numpy", "compiled")
#: gain of :func:`brake_torque` in a stop, 1/s (joint rates decay as exp(−gain·t) until the
#: torque limit or the friction takes over)
BRAKE_GAIN = 40.0
#: a stop waits this long after the planned singular zone for a robot that is still near
#: the singularity (it may yet cross; braking next to the locus could carry it through), s
STOP_GRACE_S = 0.1


@dataclass(frozen=True)
class ModeDecision:
    """What the observer concludes at one sample.

    t : s, the time of the sample fed last; t_evaluated : s, the newest sample of the window
    (t minus the velocity half-width). decided : confident (llr ≥ threshold). mode : the
    label of the best hypothesis — the sign of det A (type 2) or of det J_d (LPJTS) — or 0
    when undecided. x (n_dof,), qd (n_d,) : the best hypothesis' platform pose and passive
    joints (NaN when there is none). llr : its smallest log-likelihood ratio against the
    other hypotheses (0 when they cannot be compared). posterior : 1/(1 + Σ exp(−LLR)).
    n_hypotheses : branches at the measured joints; window : samples in the shortest
    comparison window. held : the decision is carried over from an earlier confident one on
    the same branch (no branch has coincided with it since, so the robot cannot have left
    it), the current window alone being inconclusive (e.g. at rest). inv_kappa : 1/κ at the
    evaluated sample's measured joints — of A in weighted coordinates (type 2) or of J_d
    (LPJTS) — at the best hypothesis (the smallest over the hypotheses when there is no
    best; 0 when the reading cannot be assembled or branches have just vanished: the robot
    is at a fold); see :meth:`near_singular`.
    """

    t: float
    t_evaluated: float
    decided: bool
    mode: int
    x: np.ndarray
    qd: np.ndarray
    llr: float
    posterior: float
    n_hypotheses: int
    window: int
    best_label: int = 0
    held: bool = False
    inv_kappa: float = 1.0

    def near_singular(self, eps: float) -> bool:
        """Whether the encoders say the robot is next to the singularity: σ of eq. (39)
        (type 2) or (42) (LPJTS) with threshold ``eps`` below 1 at the measured joints, i.e.
        ``inv_kappa < 2 eps`` — from the readings alone, no velocity, no window. With the
        plan, the third verdict: a robot still singular when the plan says it has left."""
        return bool(self.inv_kappa < 2.0 * eps)


@renamed_kwargs(model="mechanism")
def has_passive_branches(mechanism) -> bool:
    """Whether the passive joints of ``mechanism`` have branches of their own (more than one
    ``qd`` closing the loops at a pose: the dyad's elbow), i.e. an LPJTS mode to observe;
    mechanisms whose passive joints the pose fixes keep the default
    :meth:`~pkmcross.model.Mechanism.passive_branches`."""
    return type(mechanism).passive_branches is not Mechanism.passive_branches


def position_noise(sensor=None, noise_std=None, step=None) -> float:
    """Standard deviation of one encoder reading, joint units: noise and quantisation
    (a uniform error of ±step/2 has variance step²/12). From a
    :class:`~pkmcross.simulation.SensorModel` or the two values."""
    if sensor is not None:
        noise_std, step = sensor.noise_std, sensor.step
    noise_std = 0.0 if noise_std is None else float(noise_std)
    step = 0.0 if step is None else float(step)
    return math.sqrt(noise_std**2 + step**2 / 12.0)


# ---- one hypothesis at one sample ------------------------------------------------------

def hypothesis_terms(copies, x, qa, qa_dot, qd, coulomb_velocity):
    """The joint-space dynamics of one branch and its parameter sensitivities.

    Parameters
    ----------
    copies : sequence of mechanisms: the model, then one copy per uncertain parameter with
        that parameter doubled (the dynamics is linear in each, so the difference of the
        two models is the exact derivative with respect to the relative error δ_k).
    x (n,), qa (n,), qa_dot (n,), qd (n_d,) : the branch's state (SI units).
    coulomb_velocity : v_c of the friction's regularised sign tanh(q̇/v_c).

    Returns
    -------
    M0 (n, n), h0 (n,) : eq. (12) terms of the model without the actuator friction;
    F0 (n,) : the friction (regularised sign); Mk (p, n, n), hk (p, n), Fk (p, n) : their
    derivatives with respect to each relative parameter error. τ = M q̈a + h + F.

    Raises ``numpy.linalg.LinAlgError`` / ``ValueError`` where the branch is exactly
    singular (A or J_d not invertible for the velocities).
    """
    model = copies[0]
    n = model.n_dof
    s = model.state(x, qa, qa_dot=qa_dot, qd=qd)
    kin = model.kinematics(s)
    Ms, hs, Fs = [], [], []
    for c in copies:
        M, h = joint_space_classical(kin, c.dynamics(s), n)
        Ms.append(M)
        hs.append(h - c.friction(qa_dot, 0.0))              # friction enters h as is (ca)
        Fs.append(c.friction(qa_dot, coulomb_velocity))
    M0, h0, F0 = Ms[0], hs[0], Fs[0]
    Mk = np.array([M - M0 for M in Ms[1:]]).reshape(len(copies) - 1, n, n)
    hk = np.array([h - h0 for h in hs[1:]]).reshape(len(copies) - 1, n)
    Fk = np.array([F - F0 for F in Fs[1:]]).reshape(len(copies) - 1, n)
    return M0, h0, F0, Mk, hk, Fk


# ---- the window regression --------------------------------------------------------------

def integration_matrices(L: int, T: float):
    """(Ps, Pe), each (L+1, L): positions at the L+1 samples of a window starting at rest at
    the origin, for accelerations varying linearly over each sample interval from a_s(l) to
    a_e(l): q = Ps a_s + Pe a_e (exact for piecewise-linear acceleration)."""
    m = np.arange(L + 1)[:, None]
    k = m - np.arange(L)[None, :] - 1
    Ps = np.where(k >= 0, T**2 * (k / 2 + 1 / 3), 0.0)
    Pe = np.where(k >= 0, T**2 * (k / 2 + 1 / 6), 0.0)
    return Ps, Pe


def _accelerations(delta, tau, M0, h0, F0, Mk, hk, Fk, keep, sens):
    """Start and end accelerations of every interval (and their δ-sensitivities)."""
    M = M0 + np.einsum("k,skij->sij", delta, Mk)
    F = F0 + np.einsum("k,ski->si", delta, Fk)
    h = h0 + np.einsum("k,ski->si", delta, hk)
    Minv = np.linalg.inv(M)
    hs = h[:-1] + F[:-1] * keep                 # friction of an ambiguous interval: free impulse
    he = h[1:] + F[1:] * keep
    a_s = np.einsum("lij,lj->li", Minv[:-1], tau - hs)
    a_e = np.einsum("lij,lj->li", Minv[1:], tau - he)
    if not sens:
        return a_s, a_e, None, None
    ts = np.einsum("lkij,lj->lki", Mk[:-1], a_s) + hk[:-1] + Fk[:-1] * keep[:, None, :]
    te = np.einsum("lkij,lj->lki", Mk[1:], a_e) + hk[1:] + Fk[1:] * keep[:, None, :]
    da_s = -np.einsum("lij,lkj->lik", Minv[:-1], ts)            # (L, n, p)
    da_e = -np.einsum("lij,lkj->lik", Minv[1:], te)
    return a_s, a_e, da_s, da_e


#: a window fit's Gauss–Newton iterations stop once no relative parameter error moves more
#: (the step just taken is then the last of any weight: the next would be of order its
#: square; measured on the benchmark's two streams against 1e-3: every decision the same,
#: LLRs below 100 within 0.0035)
GN_TOL = 1e-2
#: default ``relinearize_llr`` of the recursive fits, in units of the decision threshold
RELINEARIZE_LLR_FACTOR = 10.0
#: default ``relinearize_tol`` of the recursive fits (see ModeObserver)
RELINEARIZE_TOL = 2 * GN_TOL


def window_fit(q, tau, M0, h0, F0, Mk, hk, Fk, amb, T, sigma, s_prior, steps=4,
               delta0=None):
    """Penalised least-squares fit of one hypothesis over one window (numpy reference).

    Parameters
    ----------
    q (L+1, n) : measured joint positions at the window's samples.
    tau (L, n) : torque held over each interval.
    M0, h0, F0, Mk, hk, Fk : :func:`hypothesis_terms` at each of the L+1 samples.
    amb (L, n) bool : intervals in which a joint's friction is ambiguous (a free impulse).
    T : sample period, s; sigma : position noise std; s_prior : prior std of δ.
    steps : most Gauss–Newton steps (the acceleration is not linear in δ: M(δ)⁻¹; one
        step from δ = 0 leaves errors of order δ² |q̈a|, above the noise at 10 % errors);
        they stop once a step moves no δ_k by more than ``GN_TOL``.
    delta0 (p,) : where the steps start (default δ = 0). The observer starts each fit from
        its chain's estimate at the previous sample, which a window one sample longer
        barely moves: one step then usually meets ``GN_TOL`` (in 315 of 526 fits on the
        five-bar benchmark stream, 639 of 848 on the dyad's).

    Returns
    -------
    (cost, delta, n_nuisance) : cost = |P (q − q̂(δ))|²/σ² + |δ|²/s² at the last δ, P the
    projection off the nuisance columns (initial position and velocity of every joint, one
    impulse per ambiguous interval and joint), and the number of those columns.
    """
    L, n = tau.shape
    p = Mk.shape[1]
    Ps, Pe = integration_matrices(L, T)
    keep = (~np.asarray(amb, bool)).astype(float)
    cols = []
    idx = np.arange(L + 1, dtype=float)
    for j in range(n):
        for c in (np.ones(L + 1), idx):
            col = np.zeros((L + 1, n))
            col[:, j] = c
            cols.append(col.ravel())
    Minv0 = np.linalg.inv(M0)
    for l, c in zip(*np.nonzero(np.asarray(amb, bool))):
        ramp = np.where(idx >= l + 1, idx - l - 0.5, 0.0) * T**2   # constant acceleration over l
        cols.append(np.outer(ramp, Minv0[l][:, c]).ravel())
    N = np.array(cols).T
    Q = np.linalg.qr(N)[0]

    def proj(v):
        return v - Q @ (Q.T @ v)

    qv = proj(q.ravel())
    delta = np.zeros(p) if delta0 is None else np.array(delta0, dtype=float).reshape(p)
    for it in range(steps):
        a_s, a_e, da_s, da_e = _accelerations(delta, tau, M0, h0, F0, Mk, hk, Fk, keep, True)
        r = qv - proj((Ps @ a_s + Pe @ a_e).ravel())
        J = (Ps @ da_s.reshape(L, n * p) + Pe @ da_e.reshape(L, n * p)).reshape((L + 1) * n, p)
        J = J - Q @ (Q.T @ J)
        A = J.T @ J / sigma**2 + np.eye(p) / s_prior**2
        step = np.linalg.solve(A, J.T @ r / sigma**2 - delta / s_prior**2)
        delta = delta + step
        if np.max(np.abs(step)) < GN_TOL:
            break
    a_s, a_e, _, _ = _accelerations(delta, tau, M0, h0, F0, Mk, hk, Fk, keep, False)
    r = qv - proj((Ps @ a_s + Pe @ a_e).ravel())
    cost = float(r @ r / sigma**2 + delta @ delta / s_prior**2)
    return cost, delta, N.shape[1]


def linearised_window_fit(q, a_s, a_e, da_s, da_e, lin, M0, amb, T, sigma, s_prior):
    """The fit of :func:`window_fit` with each interval's accelerations linearised about a
    point of its own — the statistic the recursive fits compute from running sums
    (:mod:`pkmcross.observer.recursive_nb`), here from the window's columns directly
    (numpy reference).

    Parameters
    ----------
    q (L+1, n) : measured positions. a_s, a_e (L, n) : each interval's start and end
    accelerations at its linearisation point lin (L, p); da_s, da_e (L, p, n) : their
    δ-sensitivities there, so that a(δ) = a(lin) + ∂a/∂δ (δ − lin). M0 (L+1, n, n) : the
    records' inertia (the directions of the friction impulses). amb (L, n) bool, T, sigma,
    s_prior : as in :func:`window_fit`.

    Returns
    -------
    (cost, delta, n_nuisance) : the minimum over δ and the nuisance of
    |q − q̂(δ) − N β|²/σ² + |δ|²/s² — linear least squares, solved by QR.
    """
    L, n = a_s.shape
    p = da_s.shape[1]
    Ps, Pe = integration_matrices(L, T)
    base_s = a_s - np.einsum("lki,lk->li", da_s, lin)
    base_e = a_e - np.einsum("lki,lk->li", da_e, lin)
    y = (q - Ps @ base_s - Pe @ base_e).ravel()
    X = (np.einsum("ml,lki->mik", Ps, da_s) + np.einsum("ml,lki->mik", Pe, da_e))
    X = X.reshape((L + 1) * n, p)
    idx = np.arange(L + 1, dtype=float)
    cols = []
    for j in range(n):
        for c in (np.ones(L + 1), idx):
            col = np.zeros((L + 1, n))
            col[:, j] = c
            cols.append(col.ravel())
    for l, c in zip(*np.nonzero(np.asarray(amb, bool))):
        ramp = np.where(idx >= l + 1, idx - l - 0.5, 0.0)
        cols.append(np.outer(ramp, np.linalg.inv(M0[l])[:, c]).ravel())
    N = np.array(cols).T
    if N.shape[1] >= N.shape[0]:
        return 0.0, np.zeros(p), N.shape[1]
    # the prior as p extra rows: |δ|²/s² = |(σ/s) δ|²/σ²
    Ab = np.zeros(((L + 1) * n + p, N.shape[1] + p))
    Ab[: (L + 1) * n, : N.shape[1]] = N
    Ab[: (L + 1) * n, N.shape[1]:] = X
    Ab[(L + 1) * n:, N.shape[1]:] = np.eye(p) * sigma / s_prior
    rhs = np.concatenate([y, np.zeros(p)])
    Qf, Rf = np.linalg.qr(Ab)
    theta = np.linalg.solve(Rf, Qf.T @ rhs)
    r = rhs - Ab @ theta
    return float(r @ r / sigma**2), theta[N.shape[1]:], N.shape[1]


# ---- the observer ------------------------------------------------------------------------

def _angle_distance(a, b) -> float:
    """|a − b| with every component wrapped to (−π, π]."""
    d = np.remainder(np.asarray(a, float) - np.asarray(b, float) + np.pi, 2 * np.pi) - np.pi
    return float(math.sqrt(float(d @ d)))


class ModeObserver:
    """Assembly-mode observer from (t, qa, q̇a, applied τ) (see the module docstring).

    Parameters
    ----------
    mechanism : the mechanism model (the controller's; the plant may differ).
    rate_hz : sample rate of the stream, Hz (samples must be 1/rate apart).
    kind : ``"type2"`` — the mode is the assembly mode, sign of det A; ``"lpjts"`` — the
        passive-leg mode, sign of det J_d (the dyad's elbow). Both decide among every
        (DGM branch, passive branch) pair.
    sensor : a :class:`~pkmcross.simulation.SensorModel` giving the encoder noise and
        quantisation (or give ``noise_std``: the reading's std, joint units).
    parameters : names of the dynamic parameters whose error the observer accounts for
        (default: every one of the model's ``dynamic_parameter_names`` that is non-zero).
    rel : half-width of their relative error (uniform ±rel; prior std rel/√3). Default 0.1.
    window_s : longest window, s (default 0.25). min_window_s : shortest window compared.
    threshold : LLR for a confident decision (default 10: posterior odds e¹⁰ ≈ 22 000).
    merge_distance : hypotheses closer than this (m, weighted platform coordinates, see
        ``Mechanism.branch_distance``) … merge_angle : … and whose passive joints differ by
        less than this (rad) coincide: evidence is discarded there.
    velocity_halfwidth : samples each side of the central difference (the observer's lag).
    ambiguous_velocity : a joint slower than this (joint units/s) has ambiguous friction.
    max_ambiguous : most free friction impulses in a window (older samples are dropped).
    coulomb_velocity : v_c of the friction's regularised sign tanh(q̇/v_c).
    max_hypotheses : most branches considered at a sample.
    gauss_newton_steps : most iterations of each window fit (see :func:`window_fit`).
    dgm_every : solve the full DGM (every branch) every this many samples, and in between
        continue each branch from the previous sample with ``Mechanism.dgm_consistent``
        (for mechanisms whose DGM is costly, e.g. the 3-RPR's polynomial, or solved in Python:
        the compiled fast path continues them in its kernel, ``continue_branches``); a full
        solve is also made whenever two branches come within twice the merge distance in
        pose and (with passive joints) twice the merge angle in those, or one cannot be
        continued as measured. Default 1; the shipped robots' observers use 100 (five-bar,
        dyad) or 10 (3-RPR, 3-RRR; ``Robot.observer``): their branches appear or vanish only
        where two of them meet or at the workspace's boundary, where the continuation fails
        and a full solve is made.
    max_dispersion : a branch whose fit exceeds this many times the noise variance
        (cost/dof) is never decided (the data are not explained by it). Default 4.
    max_parameter_error : nor one whose fit needs a relative parameter error above this
        (default 1.5·rel: half as much again as the model is trusted to).
    merge_noise : hypotheses also coincide when closer than this many standard deviations
        of the scatter the encoder noise gives them (:func:`branch_spread`). Default 3.
    regular_inv_kappa : a branch is newly decided only where its model is regular,
        1/κ(A) (type 2, weighted) or 1/κ(J_d) (LPJTS) ≥ this: near the singularity the
        branches' predictions are ill-conditioned (default 0.2, where σ of eq. 39 with the
        paper's ε = 0.1 reaches 1). A decision made before is held through it.
    confirm_samples : a branch is newly decided once it has passed every test (LLR,
        fit, parameter errors, regularity) at this many samples in a row. Default 5.
    refit_every, skip_llr : while a fresh decision's LLR is at least ``skip_llr`` (default
        100 × threshold) and no chain breaks, the windows are refitted every ``refit_every``
        samples only (default 10) and the decision carried in between — an overwhelming
        decision cannot turn within a sample, and the branches meeting (the only way the
        robot can change branch) breaks the chains and refits at once.
    backend : ``"numpy"`` (reference), ``"compiled"`` (numba) or None (compiled where the
        model has kernels).
    fit : how the windows are fitted: ``"exact"`` — Gauss–Newton on the model itself, every
        window's dynamics evaluated anew at each step (:func:`window_fit`; both backends) —
        or ``"recursive"`` — each interval's accelerations linearised once about its chain's
        estimate and the window fitted in closed form from running sums, relinearised where
        the fitted δ moves more than ``relinearize_tol`` (:mod:`pkmcross.observer.recursive_nb`;
        compiled backend, O(1) in the window's length). None: ``"recursive"`` where it can
        run, else ``"exact"``.
    relinearize_llr : recursive fits only — a pair's worse fit is not relinearised when,
        fitted on its chain's linearisation, it already trails the better (relinearised) one
        by at least this LLR (default 10 × threshold; ``inf``: every fit relinearised where
        it needs it). Relinearisation moves such a cost by a few per cent: on the five-bar's
        bench stream it changed those LLRs by a factor 0.13–1.7, which leaves the pair far
        past the threshold and its posterior 1 to rounding; and it is the worse fits whose
        δ moves most from sample to sample (70 % of the relinearisations there).
    relinearize_tol : recursive fits only — a window is relinearised where an interval's
        linearisation point is more than this from the fitted δ (any component; default
        ``RELINEARIZE_TOL`` = 2 × ``GN_TOL``, the exact fits' step tolerance): the model error
        left is of order its square. Against GN_TOL on the bench streams: every decision
        the same, LLRs within 1.5 % (five-bar) and 4.3 % (dyad) where above 1, and 12–17 %
        less time a sample.

    Raises ``ValueError`` naming the value at construction.
    """

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, rate_hz, *, kind="type2", sensor=None, noise_std=None,
                 parameters=None, rel=0.1, window_s=0.25, min_window_s=0.01, threshold=10.0,
                 merge_distance=2e-3, merge_angle=0.02, velocity_halfwidth=3,
                 ambiguous_velocity=0.04, max_ambiguous=24, coulomb_velocity=0.01,
                 max_hypotheses=8, gauss_newton_steps=4, dgm_every=1, max_dispersion=4.0,
                 max_parameter_error=None, merge_noise=3.0, regular_inv_kappa=0.2,
                 confirm_samples=5, refit_every=10, skip_llr=None, backend=None, fit=None,
                 relinearize_llr=None, relinearize_tol=RELINEARIZE_TOL):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        if kind not in ("type2", "lpjts"):
            raise InputError(f"kind must be 'type2' or 'lpjts', got {kind!r}")
        if kind == "lpjts" and not has_passive_branches(mechanism):
            raise InputError(
                f"kind='lpjts' decides the passive legs' branch (the sign of det J_d, e.g. the "
                f"elbow of FiveBarDyad's dyad), but a {type(mechanism).__name__} has one passive "
                "branch at every pose (no LPJTS mode to tell apart): use kind='type2' or a "
                "mechanism with a passive dyad (FiveBarDyad)")
        self.model, self.kind = mechanism, kind
        self.rate_hz = real("rate_hz", rate_hz, lo=0.0, lo_open=True, what=" > 0 Hz")
        self.T = 1.0 / self.rate_hz
        if sensor is not None and noise_std is not None:
            raise InputError("give sensor or noise_std, not both")
        if sensor is not None:
            if not isinstance(sensor, SensorModel):
                raise InputTypeError(f"sensor must be a SensorModel, got {type(sensor).__name__}")
            sig = position_noise(sensor)
        else:
            sig = real("noise_std", 0.0 if noise_std is None else noise_std, lo=0.0)
        # an ideal encoder still rounds in floating point: keep σ > 0 (a nano-radian)
        self.sigma = max(sig, 1e-9)
        self.rel = real("rel", rel, lo=0.0, lo_open=True, hi=1.0, hi_open=True)
        self.s_prior = self.rel / math.sqrt(3.0)
        if parameters is None:
            parameters = tuple(k for k in mechanism.dynamic_parameter_names
                               if _param_value(mechanism, k) != 0.0)
        parameters = tuple(parameters)
        unknown = [k for k in parameters if k not in mechanism.dynamic_parameter_names]
        if unknown:
            raise InputError(f"parameters {unknown} are not dynamic parameters of "
                            f"{type(mechanism).__name__}; expected some of "
                            f"{list(mechanism.dynamic_parameter_names)}")
        if not parameters:
            raise InputError("parameters must name at least one dynamic parameter")
        self.parameters = parameters
        self.copies = [mechanism] + [mechanism.scaled({k: 2.0}) for k in parameters]
        self.window = max(2, int(round(real("window_s", window_s, lo=0.0, lo_open=True,
                                                what=" > 0 s") * self.rate_hz)))
        self.min_window = max(2, int(round(real("min_window_s", min_window_s, lo=0.0,
                                                    lo_open=True, what=" > 0 s") * self.rate_hz)))
        if self.min_window > self.window:
            raise InputError(f"min_window_s={min_window_s} must not exceed window_s={window_s}")
        self.threshold = real("threshold", threshold, lo=0.0, lo_open=True)
        self.merge_distance = real("merge_distance", merge_distance, lo=0.0, lo_open=True,
                                   what=" > 0 m")
        self.merge_angle = real("merge_angle", merge_angle, lo=0.0, lo_open=True,
                                what=" > 0 rad")
        self.D = positive_int("velocity_halfwidth", velocity_halfwidth)
        self.v_amb = real("ambiguous_velocity", ambiguous_velocity, lo=0.0)
        self.max_amb = positive_int("max_ambiguous", max_ambiguous, minimum=0)
        self.v_c = real("coulomb_velocity", coulomb_velocity, lo=0.0, lo_open=True)
        self.Hmax = positive_int("max_hypotheses", max_hypotheses, minimum=2)
        self.steps = positive_int("gauss_newton_steps", gauss_newton_steps)
        self.dgm_every = positive_int("dgm_every", dgm_every)
        self.max_dispersion = real("max_dispersion", max_dispersion, lo=1.0)
        self.merge_noise = real("merge_noise", merge_noise, lo=0.0)
        self.regular_inv_kappa = real("regular_inv_kappa", regular_inv_kappa, lo=0.0, hi=1.0)
        self.confirm = positive_int("confirm_samples", confirm_samples)
        self.refit_every = positive_int("refit_every", refit_every)
        self.skip_llr = (100.0 * self.threshold if skip_llr is None else
                         real("skip_llr", skip_llr, lo=0.0, lo_open=True))
        if relinearize_llr is None:
            self.relinearize_llr = RELINEARIZE_LLR_FACTOR * self.threshold
        elif relinearize_llr == np.inf:
            self.relinearize_llr = np.inf
        else:
            self.relinearize_llr = real("relinearize_llr", relinearize_llr, lo=self.threshold,
                                        what=f" ≥ the threshold ({self.threshold:g}) or inf")
        self.relinearize_tol = real("relinearize_tol", relinearize_tol, lo=0.0, lo_open=True)
        self.max_parameter_error = (1.5 * self.rel if max_parameter_error is None else
                                    real("max_parameter_error", max_parameter_error, lo=0.0,
                                         lo_open=True))
        if backend not in (None, "numpy", "compiled"):
            raise InputError(f"backend must be 'numpy', 'compiled' or None, got {backend!r}")
        spec = mk.spec(mechanism)
        if backend == "compiled" and spec is None:
            raise InputError(f"backend='compiled' needs kernels for {type(mechanism).__name__}; "
                            "use backend='numpy'")
        self.backend = backend or ("compiled" if spec is not None else "numpy")
        if self.backend == "compiled":
            self._mid = spec[0]
            self._P = np.ascontiguousarray([mk.spec(c)[1] for c in self.copies], dtype=float)
            self._W = np.ascontiguousarray(mechanism.x_weights, dtype=float)
            self._xang = _angle_mask(mechanism)
            # the whole record in one kernel (OK.step) where the mechanism's branch distance
            # is the weighted one it can compute; the Python bookkeeping otherwise
            self._fast = self._xang is not None
            self._prm = np.array([self.merge_distance, self.merge_angle, self.merge_noise,
                                  self.sigma, self.v_amb, self.v_c, self.T, self.s_prior,
                                  self.threshold, self.max_dispersion, self.max_parameter_error,
                                  self.regular_inv_kappa, self.skip_llr,
                                  self.relinearize_tol, self.relinearize_llr, self.rate_hz],
                                 dtype=float)
        if fit not in (None, "exact", "recursive"):
            raise InputError(f"fit must be 'exact', 'recursive' or None, got {fit!r}")
        can_recurse = self.backend == "compiled" and self._fast
        if fit == "recursive" and not can_recurse:
            raise InputError(
                "fit='recursive' runs in the compiled observer's record kernel: it needs "
                "backend='compiled' and a mechanism whose branch distance is the weighted "
                f"Euclidean one (got backend={self.backend!r} for {type(mechanism).__name__}); "
                "use fit='exact'")
        self.fit = fit or ("recursive" if can_recurse else "exact")
        if self.backend == "compiled":
            self._iprm = np.array([self.min_window, self.window, self.max_amb, self.steps,
                                   self.confirm, self.refit_every, int(kind == "lpjts"),
                                   self._mid, int(self.fit == "recursive"), self.D,
                                   self.dgm_every], dtype=np.int64)
        self.reset()

    @property
    def mechanism(self):
        """The observer's mechanism model: the object held as ``model`` (its older name, still
        there)."""
        return self.model

    # ---- state --------------------------------------------------------------------------
    def reset(self):
        """Forget the stream (call before a new run)."""
        n, nd, H, p = self.model.n_dof, self.model.n_d, self.Hmax, len(self.parameters)
        R = self.window + 2
        self._R = R
        self._q = []                       # measured positions and torques, per sample
        self._t = []
        self._tau = []
        self._rec = -1                     # index of the newest record (= evaluated sample)
        # the record state: views of three flat buffers (observer_nb.FLOAT_STATE, …), which
        # the compiled record kernel takes whole
        F = RK.acc_size(n, p)
        shapes = OK.state_shapes(R, H, n, nd, p, F)
        self._dims = np.array([R, H, n, nd, p, F], np.int64)
        for table, dtype, attr in ((OK.FLOAT_STATE, np.float64, "_fb"),
                                   (OK.INT_STATE, np.int64, "_ib"),
                                   (OK.BOOL_STATE, np.bool_, "_bb")):
            buf = np.zeros(sum(math.prod(shapes[k]) for k, _ in table), dtype)
            setattr(self, attr, buf)
            o = 0
            for k, _ in table:
                size = math.prod(shapes[k])
                setattr(self, k, buf[o:o + size].reshape(shapes[k]))
                o += size
        self._ok = self.ok
        self.LINK[:] = -1                  # (R, H): the previous record's hypothesis, or -1
        self.X[:] = np.nan                 # (R, H, n), QD (R, H, nd): each hypothesis' pose
        self.QD[:] = np.nan
        # AMB (R, n): the interval ending at this record; TAU (R, n): torque over it; CERT
        # (R, H): the branch was confidently decided; CONF (R, H): consecutive records it
        # passed every test; SPREAD (R, H, 3): branch_spread and 1/κ of each hypothesis
        self._quiet = 0            # records left during which no decision is made
        self._last = None          # the last full evaluation (see refit_every)
        # EST (R, H, p): each chain's latest estimate of the parameter errors δ: a record
        # inherits its predecessor's, a fit there starts from it and writes its own (see
        # window_fit). The compiled fits' cache: AS, AE, DAS, DAE; the recursive fits' state
        # (recursive_nb): LIN, each interval's linearisation point, ACC, each chain's two
        # accumulators, ORG their origins, UI (R, H, n, n) each record's impulse directions
        self.ORG[:] = -1
        if self.backend == "compiled":
            self._ist = np.zeros(OK.IST_SIZE, np.int64)
            self._ist[OK.IST_REC] = -1
            self._fst = np.zeros(OK.FST_SIZE)
            self._out = np.zeros(OK.OUT_SIZE)
            # the readings the velocities need, for OK.feed: (joints, torques) of the last
            # 2D + 3 samples (what the lists of the other path keep)
            self._hist = np.zeros((2, 2 * self.D + 3, n))
            # what observer_nb.feed (after the history) and step_packed take, in order
            self._kernel_args = (self._P, self._W, self._xang, self._fb, self._ib, self._bb,
                                 self._dims, self._prm, self._iprm, self._ist, self._fst,
                                 self._out)
        self.last = None

    # ---- hypotheses at one sample ---------------------------------------------------------
    def hypotheses(self, qa, previous=None):
        """Every (x, qd) the model admits at joints ``qa``: the DGM branches and, for each,
        its passive branches. With ``previous`` (a list of (x, qd)) each is continued to qa
        instead (see ``dgm_every``); None when that cannot be done cleanly."""
        m = self.model
        if previous is not None:
            return self._continue(qa, previous)
        out = []
        try:
            branches = m.dgm_branches(qa)
        except ValueError:
            return out
        for x in branches:
            try:
                qds = m.passive_branches(x, qa)
            except ValueError:          # the passive legs cannot reach x
                continue
            for qd in qds:
                out.append((np.asarray(x, float), np.asarray(qd, float)))
        return out[: self.Hmax]

    def _continue(self, qa, previous):
        m = self.model
        out = []
        for x0, qd0 in previous:
            try:
                if self.backend == "compiled":
                    x, q_used = np.empty(m.n_dof), np.empty(m.n_dof)
                    code = mk.dgm_consistent(self._mid, self._P[0], qa,
                                             np.ascontiguousarray(x0, dtype=float), x, q_used)
                    if code != 0:            # projected or failed: solve for every branch
                        return None
                else:
                    x, q_used = m.dgm_consistent(qa, x0)
            except ValueError:
                return None
            if not np.allclose(q_used, qa, rtol=0.0, atol=1e-12):
                return None                  # the reading cannot be assembled as measured
            if not m.n_d:
                qd = np.asarray(qd0, float)
            elif self.backend == "compiled":
                qd = np.empty(m.n_d)
                if not mk.passive_nearest(self._mid, self._P[0], x, np.asarray(qa, float),
                                          np.ascontiguousarray(qd0, dtype=float), qd):
                    return None              # the passive legs cannot reach x
            else:
                qd = m.passive_nearest(x, qa, qd0)
            out.append((np.asarray(x, float), np.asarray(qd, float)))
        for a in range(len(out)):
            for b in range(a + 1, len(out)):
                # near a merge — in the pose and, with passive joints, in them too (the
                # dyad's two elbow modes share the five-bar's pose): solve for every branch
                if self.model.branch_distance(out[a][0], out[b][0]) < 2 * self.merge_distance \
                        and (not m.n_d or _angle_distance(out[a][1], out[b][1])
                             < 2 * self.merge_angle):
                    return None
        return out

    def label(self, x, qd, qa) -> int:
        """The mode label of a hypothesis: sign of det A (type 2) or of det J_d (LPJTS)."""
        m = self.model
        if self.kind == "lpjts":
            return 1 if m.lpjts_indicator(x, qa, qd) >= 0 else -1
        return int(m.assembly_mode(x, qa))

    def _spread(self, s, j) -> float:
        """How far the reading's noise scatters hypothesis j of slot s, in merge units."""
        sx, sd = self.SPREAD[s, j, :2]
        c = sx * self.sigma / self.merge_distance
        if self.model.n_d:
            c = max(c, sd * self.sigma / self.merge_angle)
        return float(c)

    def _separation(self, a, b) -> float:
        """How far apart two hypotheses are, in merge units: below 1 they coincide (within
        ``merge_distance`` and, with passive joints, ``merge_angle``)."""
        c = self.model.branch_distance(a[0], b[0]) / self.merge_distance
        if self.model.n_d:
            c = max(c, _angle_distance(a[1], b[1]) / self.merge_angle)
        return c

    def _x_distances(self, xa, xb):
        """(len(xa), len(xb)) branch distances (vectorised when the mechanism uses the
        default weighted Euclidean ``branch_distance``)."""
        m = self.model
        if type(m).branch_distance is Mechanism.branch_distance:
            d = (np.asarray(xa)[:, None, :] - np.asarray(xb)[None, :, :]) * m.x_weights
            return np.sqrt(np.sum(d * d, axis=-1))
        return np.array([[m.branch_distance(a, b) for b in xb] for a in xa])

    def _qd_distances(self, qa_, qb_):
        d = np.asarray(qa_)[:, None, :] - np.asarray(qb_)[None, :, :]
        d = np.remainder(d + np.pi, 2 * np.pi) - np.pi
        return np.sqrt(np.sum(d * d, axis=-1))

    def _near_matrix(self, A, B):
        """_near for every pair of two lists of hypotheses."""
        d = self._x_distances([a[0] for a in A], [b[0] for b in B]) / self.merge_distance
        if self.model.n_d:
            d = d + self._qd_distances([a[1] for a in A], [b[1] for b in B]) / self.merge_angle
        return d

    def _separation_matrix(self, A):
        d = self._x_distances([a[0] for a in A], [a[0] for a in A]) / self.merge_distance
        if self.model.n_d:
            d = np.maximum(d, self._qd_distances([a[1] for a in A], [a[1] for a in A])
                           / self.merge_angle)
        return d

    def _near(self, a, b) -> float:
        d = self.model.branch_distance(a[0], b[0]) / self.merge_distance
        if self.model.n_d:
            d += _angle_distance(a[1], b[1]) / self.merge_angle
        return d

    # ---- the stream ---------------------------------------------------------------------------
    def update(self, t, qa, qa_dot, tau) -> ModeDecision:
        """Feed one sample and return the decision.

        t : s. qa (n,) : measured joints. qa_dot (n,) : measured rates (accepted for the
        interface; the observer differentiates the positions itself, see the module doc).
        tau (n,) : the torque applied over the last sample period (t − 1/rate, t] — what
        moved the robot to this reading (zeros at the first sample).
        """
        if self.backend == "compiled" and self._fast:
            return self._feed(t, qa, qa_dot, tau)
        n = self.model.n_dof
        t = real("t", t)
        qa = _vec("qa", qa, n)
        _vec("qa_dot", qa_dot, n)
        tau = _vec("tau", tau, n)
        if self._t and abs((t - self._t[-1]) * self.rate_hz - 1.0) > 1e-6:
            raise InputError(f"samples must be 1/rate_hz = {self.T:g} s apart; got t={t!r} "
                            f"after t={self._t[-1]!r}")
        self._t.append(t)
        self._q.append(qa)
        self._tau.append(tau)
        k = len(self._q) - 1
        keep = 2 * self.D + 2               # the stream history the velocities need
        if len(self._q) > keep + 1:
            drop = len(self._q) - (keep + 1)
            del self._q[:drop], self._t[:drop], self._tau[:drop]
        self._k = k
        i = k - self.D
        if i < 0:
            dec = self._undecided(t, t - self.D * self.T, 0)
            self.last = dec
            return dec
        self._add_record(i)
        dec = self._decide(t)
        self.last = dec
        return dec

    def _feed(self, t, qa, qa_dot, tau):
        """:meth:`update` in one kernel (:func:`observer_nb.feed`: the checks, the stream, the
        velocity, the DGM continued, the record and its decision), the full DGM in Python
        where it cannot be continued. Readings that are not contiguous float arrays of the
        right length are converted (and checked) first; a refused reading changes nothing."""
        n = self.model.n_dof
        if (type(t) is float or type(t) is np.float64) and _is_vec(qa, n) \
                and _is_vec(qa_dot, n) and _is_vec(tau, n):
            t = float(t)
        else:
            t = real("t", t)
            qa = np.ascontiguousarray(_vec("qa", qa, n))
            qa_dot = np.ascontiguousarray(_vec("qa_dot", qa_dot, n))
            tau = np.ascontiguousarray(_vec("tau", tau, n))
        code = OK.feed(t, qa, qa_dot, tau, self._hist, *self._kernel_args)
        if code == OK.FEED_BAD:
            real("t", t)
            for name, v in (("qa", qa), ("qa_dot", qa_dot), ("tau", tau)):
                _vec(name, v, n)
            raise InputError("t, qa, qa_dot and tau must be finite")   # (not reached)
        if code == OK.FEED_SPACING:
            raise InputError(f"samples must be 1/rate_hz = {self.T:g} s apart; got t={t!r} "
                            f"after t={float(self._fst[OK.FST_T])!r}")
        ist = self._ist.tolist()
        self._k = ist[OK.IST_K] - 1
        if code == OK.FEED_WAIT:
            dec = self._undecided(t, t - self.D * self.T, 0)
            self.last = dec
            return dec
        self._rec = r = ist[OK.IST_REC]
        s = r % self._R
        if code == OK.FEED_DGM:
            hyps = self.hypotheses(self.Q[s].copy())
            for j, (x, qd) in enumerate(hyps):
                self.X[s, j], self.QD[s, j] = x, qd
            self._out[OK.OUT_H] = OK.step_packed(r, len(hyps), *self._kernel_args)
            ist = self._ist.tolist()
        self._quiet = ist[OK.IST_QUIET]
        dec = self._decision(t, s)
        self.last = dec
        return dec

    def _decision(self, t, s):
        """The ModeDecision of record slot s from the kernel's ``out``."""
        o = self._out.tolist()              # (python floats: a tenth of numpy's scalars)
        te = t - self.D * self.T
        H = int(o[OK.OUT_H])
        post, ik = o[OK.OUT_POST], o[OK.OUT_IK]
        case = o[OK.OUT_CASE]
        if case == OK.CASE_DECIDE:
            best = int(o[OK.OUT_BEST])
            decided = bool(o[OK.OUT_DECIDED])
            lab = int(self.LAB[s, best])
            return _decision(t, te, decided, lab if decided else 0, self.X[s, best].copy(),
                             self.QD[s, best].copy(), o[OK.OUT_LLR], post, H,
                             int(o[OK.OUT_WINDOW]), lab, bool(o[OK.OUT_HELD]), ik)
        if case == OK.CASE_ONE:
            x, qd, lab = self.X[s, 0].copy(), self.QD[s, 0].copy(), int(self.LAB[s, 0])
        else:
            x = np.full(self.model.n_dof, np.nan)
            qd = np.full(self.model.n_d, np.nan)
            lab = 0
        return _decision(t, te, False, 0, x, qd, 0.0, post, H, 0, lab, False, ik)

    def _local(self, i):
        """The stored stream entry of absolute sample i."""
        return len(self._q) - 1 - (self._k - i)

    def _next_record(self, i):
        """The next record's inputs for absolute sample i: (qa, its central-difference
        velocity, record number, ring slot, hypotheses — the DGM branches at qa, or the
        previous record's followed when ``dgm_every`` skips the solve)."""
        D, T = self.D, self.T
        lo, hi = max(0, i - D), i + D
        ql = self._q[self._local(i)]
        v = (self._q[self._local(hi)] - self._q[self._local(lo)]) / ((hi - lo) * T)
        prev = self._rec
        self._rec = r = prev + 1
        s = r % self._R
        hyps = None
        if self.dgm_every > 1 and prev >= 0 and r % self.dgm_every and not self._quiet:
            ps = prev % self._R
            Hp = int(self.NH[ps])
            if Hp >= 2:
                hyps = self.hypotheses(ql, [(self.X[ps, j].copy(), self.QD[ps, j].copy())
                                            for j in range(Hp)])
        if hyps is None:
            hyps = self.hypotheses(ql)
        return ql, v, r, s, hyps

    def _add_record(self, i):
        ql, v, r, s, hyps = self._next_record(i)
        prev = r - 1
        if self.backend == "compiled":
            hyps = self._record_terms_compiled(s, hyps, ql, v)
        else:
            hyps = self._record_terms_numpy(s, hyps, ql, v)
        H = len(hyps)
        self.NH[s] = H
        self.Q[s], self.V[s] = ql, v
        self.TAU[s] = self._tau[self._local(i)]
        self.LINK[s] = -1
        self.CERT[s] = False
        self.CONF[s] = 0
        self.EST[s] = 0.0
        if self.backend == "numpy":          # the compiled path labels in its kernel
            for j, (x, qd) in enumerate(hyps):
                self.LAB[s, j] = self.label(x, qd, ql)
        # ambiguity of the friction over the interval (r−1, r]
        if prev >= 0:
            vp = self.V[prev % self._R]
            self.AMB[s] = (np.minimum(np.abs(vp), np.abs(v)) < self.v_amb) | \
                          (np.sign(vp) != np.sign(v))
        else:
            self.AMB[s] = True
        # continuity: link each hypothesis to the previous sample's nearest one, unless two
        # hypotheses coincide (the robot may change branch there) or the match is ambiguous
        if prev >= 0 and H < int(self.NH[prev % self._R]):
            # branches vanished (a pair meeting at a fold, or a reading that cannot be
            # assembled there): the robot may have been in them, and the others then say
            # nothing about it; decide nothing until the windows have been rebuilt
            self._quiet = self.min_window
        elif self._quiet:
            self._quiet -= 1
        if prev >= 0 and H >= 2 and int(self.NH[prev % self._R]):
            self._link_records(s, prev % self._R, hyps, H)
        if self.backend == "compiled" and self.fit == "recursive":
            ps = (r - 1) % self._R
            for a in range(H):
                b = int(self.LINK[s, a])
                if b >= 0:
                    RK.interval_at(s, a, ps, b, self.EST[s, a], self.M0, self.H0, self.F0,
                                   self.MK, self.HK, self.FK, self.TAU, self.AMB, self.AS,
                                   self.AE, self.DAS, self.DAE, self.LIN)
                RK.accumulate(s, a, ps, b, r, self.window, False, self.Q, self.V, self.AS,
                              self.AE, self.DAS, self.DAE, self.LIN, self.ACC, self.ORG, self.T)
        elif self.backend == "compiled" and prev >= 0 and H >= 2 and \
                int(self.NH[prev % self._R]):
            ps = prev % self._R
            OK.record_intervals(s, ps, self.NH, self.LINK, self.M0, self.H0, self.F0, self.MK,
                                self.HK, self.FK, self.TAU, self.AMB, self.AS, self.AE,
                                self.DAS, self.DAE)

    def _link_records(self, s, ps, hyps, H):
        """The continuity links of slot s's H hypotheses to those of slot ps."""
        Hp = int(self.NH[ps])
        prevh = [(self.X[ps, j], self.QD[ps, j]) for j in range(Hp)]
        dist = self._near_matrix(hyps, prevh)
        fwd = np.argmin(dist, axis=1)
        back = np.argmin(dist, axis=0)
        sep_now = self._separation_matrix(hyps)
        sep_prev = self._separation_matrix(prevh)
        # two hypotheses coincide — the robot may change branch there — when they are within
        # the merge distance, or within what the reading's noise scatters them by (near a
        # singularity the DGM of a noisy reading scatters), or were so between the two
        # samples: closer than one sample of their approach (a fast crossing passes the
        # merge between samples)
        merged = set()
        for a in range(H):
            for b in range(a + 1, H):
                c_now = sep_now[a, b]
                c_prev = sep_prev[fwd[a], fwd[b]] if fwd[a] != fwd[b] else 0.0
                noise = self.merge_noise * math.hypot(self._spread(s, a), self._spread(s, b))
                if min(c_now, c_prev) < 1.0 + noise + abs(c_now - c_prev):
                    merged.update((a, b))       # these chains restart here
        for a in range(H):
            b = fwd[a]
            row = dist[a]
            others = [row[c] for c in range(Hp) if c != b]
            clear = not others or row[b] < 0.5 * min(others)
            # mutual nearest, clearly nearer than any other, same label: the same branch
            if a not in merged and back[b] == a and clear and \
                    self.LAB[s, a] == self.LAB[ps, b]:
                self.LINK[s, a] = fwd[a]
                self.CERT[s, a] = self.CERT[ps, fwd[a]]
                self.CONF[s, a] = self.CONF[ps, fwd[a]]
                self.EST[s, a] = self.EST[ps, fwd[a]]

    def _record_terms_numpy(self, s, hyps, qa, v):
        """Store the terms of every regular hypothesis in slot s; return those kept."""
        kept = []
        for x, qd in hyps:
            try:
                tt = hypothesis_terms(self.copies, x, qa, v, qd, self.v_c)
            except (ValueError, np.linalg.LinAlgError, ZeroDivisionError):
                continue
            if not all(np.all(np.isfinite(a)) for a in tt):
                continue
            j = len(kept)
            self.X[s, j], self.QD[s, j] = x, qd
            self.SPREAD[s, j, :2] = branch_spread(self.model, x, qa, qd)
            self.SPREAD[s, j, 2] = branch_inv_kappa(self.model, x, qa, qd, self.kind)
            (self.M0[s, j], self.H0[s, j], self.F0[s, j], self.MK[s, j], self.HK[s, j],
             self.FK[s, j]) = tt
            kept.append((x, qd))
        return kept

    def _record_terms_compiled(self, s, hyps, qa, v):
        H = len(hyps)
        for j, (x, qd) in enumerate(hyps):
            self.X[s, j], self.QD[s, j] = x, qd
        OK.record_terms(self._mid, self._P, self.X[s], self.QD[s], H, qa, v, self.v_c,
                        self.kind == "lpjts", self._W, self.M0[s], self.H0[s], self.F0[s],
                        self.MK[s], self.HK[s], self.FK[s], self._ok, self.LAB[s],
                        self.SPREAD[s])
        keep = [j for j in range(H) if self._ok[j]]
        if len(keep) < H:                       # compact the regular ones to the front
            for new, old in enumerate(keep):
                for arr in (self.X, self.QD, self.M0, self.H0, self.F0, self.MK, self.HK,
                            self.FK, self.LAB, self.SPREAD):
                    arr[s, new] = arr[s, old]
        if self.fit == "recursive":
            RK.impulse_directions(self.M0[s], len(keep), self.UI[s])
        return [hyps[j] for j in keep]

    def _chain_lengths(self):
        """Intervals each hypothesis of the newest record can look back over."""
        r = self._rec
        s = r % self._R
        H = int(self.NH[s])
        out = np.zeros(H, np.int64)
        for a in range(H):
            j, L, namb, rr = a, 0, 0, r
            while L < self.window and rr > 0:
                ss = rr % self._R
                lk = int(self.LINK[ss, j])
                if lk < 0:
                    break
                namb += int(np.sum(self.AMB[ss]))
                if namb > self.max_amb:
                    break
                j, L, rr = lk, L + 1, rr - 1
            out[a] = L
        return out

    def _gather(self, a, L):
        """The window arrays of hypothesis a of the newest record over its last L intervals."""
        r = self._rec
        slots, hyp = [], []
        j = a
        for step in range(L + 1):
            ss = (r - step) % self._R
            slots.append(ss)
            hyp.append(j)
            if step < L:
                j = int(self.LINK[ss, j])
        slots, hyp = np.array(slots[::-1]), np.array(hyp[::-1])
        return (self.Q[slots], self.TAU[slots[1:]], self.M0[slots, hyp], self.H0[slots, hyp],
                self.F0[slots, hyp], self.MK[slots, hyp], self.HK[slots, hyp],
                self.FK[slots, hyp], self.AMB[slots[1:]])

    def _cost(self, a, L):
        if self.backend == "compiled":
            return OK.chain_fit(self, a, L)
        q, tau, M0, h0, F0, Mk, hk, Fk, amb = self._gather(a, L)
        s = self._rec % self._R
        b = int(self.LINK[s, a])
        start = self.EST[(self._rec - 1) % self._R, b] if b >= 0 else None
        cost, delta, nn = window_fit(q, tau, M0, h0, F0, Mk, hk, Fk, amb, self.T, self.sigma,
                                     self.s_prior, self.steps, delta0=start)
        self.EST[s, a] = delta
        return cost, nn, float(np.max(np.abs(delta)))

    def pairwise_llr(self):
        """(LLR, L, fit, dmax), each (H, H), of the newest record's hypotheses: LLR[a, b] > 0
        favours a over b (see the module docstring), L[a, b] their common window (intervals),
        fit[a, b] = c_a/dof on it (≈ 1 when a explains the data to the noise) and dmax[a, b]
        the largest relative parameter error a's fit needs there (inf when not compared)."""
        if self.backend == "compiled":
            return OK.pairwise_llr(self)
        s = self._rec % self._R
        H = int(self.NH[s])
        lens = self._chain_lengths()
        n, p = self.model.n_dof, len(self.parameters)
        cache = {}

        def cost(a, L):
            if (a, L) not in cache:
                cache[(a, L)] = self._cost(a, L)
            return cache[(a, L)]

        llr = np.zeros((H, H))
        Lab = np.zeros((H, H), np.int64)
        fit = np.full((H, H), np.inf)
        dmax = np.full((H, H), np.inf)
        for a in range(H):
            for b in range(a + 1, H):
                L = int(min(lens[a], lens[b]))
                Lab[a, b] = Lab[b, a] = L
                if L < self.min_window:
                    continue
                (ca, na, da), (cb, nb, db) = cost(a, L), cost(b, L)
                dof = max(1, n * (L + 1) - max(na, nb) - p)
                phi = max(1.0, min(ca, cb) / dof)
                llr[a, b] = 0.5 * (cb - ca) / phi
                llr[b, a] = -llr[a, b]
                fit[a, b], fit[b, a] = ca / dof, cb / dof
                dmax[a, b], dmax[b, a] = da, db
        return llr, Lab, fit, dmax

    def _inv_kappa(self, best=None) -> float:
        """1/κ of the evaluated record (see ModeDecision.inv_kappa)."""
        if self._rec < 0:
            return 1.0                      # nothing evaluated yet: no evidence of a fold
        s = self._rec % self._R
        H = int(self.NH[s])
        if H == 0 or self._quiet:
            return 0.0
        if best is not None:
            return float(self.SPREAD[s, best, 2])
        return float(np.min(self.SPREAD[s, :H, 2]))

    def _undecided(self, t, te, H):
        nan_x = np.full(self.model.n_dof, np.nan)
        nan_d = np.full(self.model.n_d, np.nan)
        return ModeDecision(t=t, t_evaluated=te, decided=False, mode=0, x=nan_x, qd=nan_d,
                            llr=0.0, posterior=0.0 if H == 0 else 1.0 / max(H, 1),
                            n_hypotheses=H, window=0, inv_kappa=self._inv_kappa())

    def _decide(self, t):
        s = self._rec % self._R
        H = int(self.NH[s])
        te = t - self.D * self.T
        if H < 2:
            self._last = None
        if H == 0:
            return self._undecided(t, te, 0)
        if H == 1:
            d = self._undecided(t, te, 1)
            return ModeDecision(**{**d.__dict__, "x": self.X[s, 0].copy(),
                                   "qd": self.QD[s, 0].copy(),
                                   "best_label": int(self.LAB[s, 0]),
                                   "inv_kappa": self._inv_kappa(0)})
        if self._quiet:
            self.CERT[s] = False
            self._last = None
            return self._undecided(t, te, H)
        lp = self._last
        if (lp is not None and lp["llr"] >= self.skip_llr and lp["n"] < self.refit_every
                and H == lp["H"] and all(self.LINK[s, a] >= 0 for a in range(H))):
            # an overwhelming decision on unbroken chains cannot turn in a sample: refit
            # only every ``refit_every`` samples (chains broken, branches met: at once)
            cur = [a for a in range(H) if self.LINK[s, a] == lp["best"]]
            if cur:
                best = cur[0]
                lp.update(best=best, n=lp["n"] + 1)
                lab = int(self.LAB[s, best])
                return ModeDecision(t=t, t_evaluated=te, decided=lp["decided"],
                                    mode=lab if lp["decided"] else 0, x=self.X[s, best].copy(),
                                    qd=self.QD[s, best].copy(), llr=lp["llr"],
                                    posterior=lp["posterior"], n_hypotheses=H,
                                    window=lp["window"], best_label=lab, held=lp["held"],
                                    inv_kappa=self._inv_kappa(best))
        llr, Lab, fit, dmax = self.pairwise_llr()
        worst = np.array([min(llr[a, b] for b in range(H) if b != a) for a in range(H)])
        best = int(np.argmax(worst))
        # confident only in a branch that explains the data, with parameter errors within
        # what the model is trusted to (when none does — the robot's branch missing from a
        # noisy reading at the fold, a model worse than trusted — the ratio between two
        # wrong explanations means nothing)
        others = [b for b in range(H) if b != best]
        passing = (worst[best] >= self.threshold
                   and max(fit[best, b] for b in others) <= self.max_dispersion
                   and max(dmax[best, b] for b in others) <= self.max_parameter_error
                   and self.SPREAD[s, best, 2] >= self.regular_inv_kappa)
        # … for ``confirm_samples`` records in a row (a one-off excess is not a decision)
        run = int(self.CONF[s, best]) + 1 if passing else 0
        self.CONF[s] = 0
        self.CONF[s, best] = run
        decided = run >= self.confirm
        held = False
        if decided:
            self.CERT[s] = False
            self.CERT[s, best] = True
        else:
            # a branch decided earlier stays decided until it coincides with another (the
            # robot cannot leave it otherwise) unless the evidence now speaks against it
            for a in range(H):
                if self.CERT[s, a]:
                    if max(llr[b, a] for b in range(H) if b != a) >= self.threshold:
                        self.CERT[s, a] = False
                    else:
                        best, decided, held = a, True, True
        lb = float(worst[best])
        others = [b for b in range(H) if b != best]
        post = 1.0 / (1.0 + sum(math.exp(-min(llr[best, b], 700.0)) for b in others))
        lab = int(self.LAB[s, best])
        window = int(min(Lab[best, b] for b in others))
        self._last = dict(best=best, n=0, H=H, llr=lb if decided and not held else 0.0,
                          decided=bool(decided), posterior=post, window=window, held=held)
        return ModeDecision(t=t, t_evaluated=te, decided=bool(decided),
                            mode=lab if decided else 0, x=self.X[s, best].copy(),
                            qd=self.QD[s, best].copy(), llr=lb, posterior=post,
                            n_hypotheses=H, window=window, best_label=lab, held=held,
                            inv_kappa=self._inv_kappa(best))

    def contradicts(self, decision, x_planned, qd_planned=None, planned_mode=None) -> bool:
        """Whether a confident ``decision`` contradicts the plan: with ``planned_mode`` (the
        planned label, sign of det A or of det J_d) whether it names the other mode — what
        a failed crossing does, whatever the tracking error; without it, whether it names
        another branch than the one nearest the planned pose (x_planned (n,), qd_planned
        (n_d,) or None) among the hypotheses of the sample it was made on (with a large
        tracking error the nearest branch to the planned pose can be another one than the
        robot's although the mode is as planned: the stop uses the labels)."""
        if not decision.decided or self._rec < 0:
            return False
        if planned_mode is not None:
            return int(decision.mode) != int(planned_mode)
        s = self._rec % self._R
        H = int(self.NH[s])
        if H < 2:
            return False
        plan = (np.asarray(x_planned, float),
                self.QD[s, 0] if qd_planned is None else np.asarray(qd_planned, float))
        hyps = [(self.X[s, j], self.QD[s, j]) for j in range(H)]
        if qd_planned is None:               # compare platforms only
            i_plan = int(np.argmin([self.model.branch_distance(h[0], plan[0]) for h in hyps]))
        else:
            i_plan = int(np.argmin([self._near(h, plan) for h in hyps]))
        i_best = int(np.argmin([self._near(h, (decision.x, decision.qd)) for h in hyps]))
        return i_plan != i_best

    def describe(self) -> dict:
        """The observer's settings as plain data (recorded with results)."""
        return {"observer": "ModeObserver", "kind": self.kind, "rate_hz": self.rate_hz,
                "position_noise": self.sigma, "parameters": list(self.parameters),
                "rel": self.rel, "window_s": self.window / self.rate_hz,
                "min_window_s": self.min_window / self.rate_hz, "threshold": self.threshold,
                "merge_distance_m": self.merge_distance, "merge_angle_rad": self.merge_angle,
                "velocity_halfwidth": self.D, "ambiguous_velocity": self.v_amb,
                "max_ambiguous": self.max_amb, "coulomb_velocity": self.v_c,
                "gauss_newton_steps": self.steps, "dgm_every": self.dgm_every,
                "max_dispersion": self.max_dispersion,
                "max_parameter_error": self.max_parameter_error, "merge_noise": self.merge_noise,
                "regular_inv_kappa": self.regular_inv_kappa, "confirm_samples": self.confirm,
                "refit_every": self.refit_every, "skip_llr": self.skip_llr,
                "backend": self.backend, "fit": self.fit,
                "relinearize_llr": (self.relinearize_llr if math.isfinite(self.relinearize_llr)
                                    else "inf"),
                "relinearize_tol": self.relinearize_tol}


def _angle_mask(mechanism):
    """(n_dof,) bool: the platform coordinates ``branch_distance`` wraps modulo 2π — found by
    probing it — or None when it is not the weighted distance ‖W (x1 − x2)‖ with those
    coordinates wrapped (the compiled bookkeeping cannot follow it then)."""
    n = mechanism.n_dof
    W = np.asarray(mechanism.x_weights, float)
    z = np.zeros(n)
    mask = np.array([mechanism.branch_distance(z, 2 * np.pi * np.eye(n)[i]) < 1e-9 * W[i]
                     for i in range(n)])
    rng = np.random.default_rng(0)
    for _ in range(4):
        a, b = rng.normal(size=n), rng.normal(size=n)
        d = b - a
        d = np.where(mask, np.remainder(d + np.pi, 2 * np.pi) - np.pi, d) * W
        if not math.isclose(mechanism.branch_distance(a, b), float(np.sqrt(d @ d)),
                            rel_tol=1e-12, abs_tol=1e-15):
            return None
    return mask


def _param_value(mechanism, name):
    """Current value of a dynamic parameter (through ``scaled``: 2·v − v)."""
    try:
        a = mechanism.scaled({name: 2.0})
    except (ValueError, NotImplementedError):
        return 0.0
    sa, sb = mk.spec(a), mk.spec(mechanism)
    if sa is not None:
        return float(np.max(np.abs(sa[1] - sb[1])))
    return 1.0 if a != mechanism else 0.0


def _is_vec(v, n):
    """v is already what the kernels take: a contiguous (n,) float64 array."""
    return (type(v) is np.ndarray and v.dtype == np.float64 and v.shape == (n,)
            and v.flags.c_contiguous)


_FIELDS = tuple(f.name for f in dataclasses.fields(ModeDecision))


def _decision(*values):
    """A ModeDecision of its fields in order, the instance the dataclass' own __init__ makes
    (which, the class being frozen, sets each field through object.__setattr__: 2.8 µs
    against 1.0 µs here, per sample); the class has no __post_init__ to run."""
    d = object.__new__(ModeDecision)
    d.__dict__.update(zip(_FIELDS, values))
    return d


def _vec(name, v, n):
    arr = np.asarray(v, dtype=float)
    # (math.isfinite on the elements: a tenth of np.isfinite's cost on a few joints)
    if arr.shape != (n,) or not all(map(math.isfinite, arr.tolist())):
        raise InputError(f"{name} must be a finite ({n},) array, got {v!r}")
    return arr


# ---- replay on a recorded stream ------------------------------------------------------------

def replay(observer: ModeObserver, t, qa, qa_dot, tau_prev, n_valid=None) -> dict:
    """Run ``observer`` (reset first) over a recorded stream and return its decisions.

    t (N,) s; qa, qa_dot (N, n) measured; tau_prev (N, n) the torque applied over the
    period before each sample (row 0: zeros). Returns arrays (N,): ``mode`` (int, 0
    undecided), ``llr``, ``best_label``, and ``x`` (N, n), ``qd`` (N, n_d) of the best
    hypothesis (NaN after ``n_valid``)."""
    N = len(t)
    n_valid = N if n_valid is None else int(n_valid)
    n, nd = observer.model.n_dof, observer.model.n_d
    out = {"mode": np.zeros(N, np.int64), "llr": np.full(N, np.nan),
           "best_label": np.zeros(N, np.int64), "x": np.full((N, n), np.nan),
           "qd": np.full((N, nd), np.nan)}
    observer.reset()
    for k in range(n_valid):
        d = observer.update(t[k], qa[k], qa_dot[k], tau_prev[k])
        out["mode"][k], out["llr"][k], out["best_label"][k] = d.mode, d.llr, d.best_label
        out["x"][k], out["qd"][k] = d.x, d.qd
    return out


# ---- after a failed crossing: stop in the observed branch ---------------------------------------

@renamed_kwargs(model="mechanism")
def brake_torque(mechanism, x, qd, qa, qa_dot, gain, limit=None):
    """Torque that brings the joints to rest in the branch (x, qd), within ``limit``.

    Computed torque on the classical model of that branch (eq. 12): τ = M (−gain q̇a) + c,
    c the velocity terms without the actuator friction (friction helps to stop; compensating
    it from a noisy rate near rest would chatter). With a limit (scalar or (n,)) the whole
    vector is scaled down to it, which keeps the joints decelerating along their current
    direction. gain : 1/s.
    """
    n = mechanism.n_dof
    s = mechanism.state(np.asarray(x, float), np.asarray(qa, float),
                        qa_dot=np.asarray(qa_dot, float), qd=np.asarray(qd, float))
    M, h = joint_space_classical(mechanism.kinematics(s), mechanism.dynamics(s), n)
    c = h - mechanism.friction(qa_dot, 0.0)
    tau = M @ (-float(gain) * np.asarray(qa_dot, float)) + c
    if limit is not None:
        lim = np.broadcast_to(np.asarray(limit, float), (n,))
        big = np.max(np.abs(tau) / lim)
        if big > 1.0:
            tau = tau / big
    return tau


@renamed_kwargs(model="mechanism")
def branch_spread(mechanism, x, qa, qd):
    """(‖W A⁻¹B‖_F, ‖J_d⁻¹(J_x A⁻¹B + J_a)‖_F) at a branch: how far a unit error of the
    joint readings moves the branch's platform pose (weighted coordinates, m) and its
    passive joints (rad) — by eqs. (1)–(2). Large near the singularities, where the DGM of a
    noisy reading scatters; inf on them."""
    A, B, Jx, Ja, Jd = mechanism.first_order(np.asarray(x, float), np.asarray(qa, float),
                                             np.asarray(qd, float))
    try:
        G = np.linalg.solve(A, B)
        sx = float(np.linalg.norm(mechanism.x_weights[:, None] * G))
        sd = float(np.linalg.norm(np.linalg.solve(Jd, Jx @ G + Ja))) if mechanism.n_d else 0.0
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")
    return sx, sd


@renamed_kwargs(model="mechanism")
def branch_inv_kappa(mechanism, x, qa, qd, kind="type2") -> float:
    """1/κ at a branch: of A in weighted coordinates (type 2) or of J_d (LPJTS)."""
    A, _, _, _, Jd = mechanism.first_order(np.asarray(x, float), np.asarray(qa, float),
                                           np.asarray(qd, float))
    return float(inv_cond(Jd) if kind == "lpjts" else inv_cond(A / mechanism.x_weights))


@renamed_kwargs(model="mechanism")
def branch_sigma(mechanism, x, qa, qd, kind="type2", eps=0.1) -> float:
    """σ of eq. (39) (type 2: 1/κ(A) in weighted coordinates) or eq. (42) (LPJTS: 1/κ(J_d))
    at a branch (x, qd) of joints qa: 1 away from the singularity, < 1 near it."""
    A, _, _, _, Jd = mechanism.first_order(np.asarray(x, float), np.asarray(qa, float),
                                           np.asarray(qd, float))
    ik = inv_cond(Jd) if kind == "lpjts" else inv_cond(A / mechanism.x_weights)
    return float(sigma_blend(ik, eps))


@renamed_kwargs(model="mechanism")
def branch_at(mechanism, qa, x_prev, qd_prev):
    """(x, qd): the branch at joints ``qa`` continuing (x_prev, qd_prev) — the DGM branch
    nearest x_prev and its passive branch nearest qd_prev (the previous values are kept when
    qa cannot be assembled)."""
    try:
        x, q_used = mechanism.dgm_consistent(np.asarray(qa, float), np.asarray(x_prev, float))
    except ValueError:
        return np.asarray(x_prev, float), np.asarray(qd_prev, float)
    qd = np.asarray(qd_prev, float)
    if mechanism.n_d:
        try:
            qd = mechanism.passive_nearest(x, q_used, qd_prev)
        except ValueError:
            pass
    return np.asarray(x, float), qd


@renamed_kwargs(model="mechanism")
def stop_outcome(rec, filled, k_stop, kind, mechanism, limit, x_branch, qd_branch, T,
                 rest_speed=0.01, rest_time=0.05) -> dict:
    """How a stop ended (plain data): ``at_rest`` (every joint slower than ``rest_speed``,
    joint units/s, over the last ``rest_time`` s), ``in_observed_mode`` (the plant in the
    branch the stop braked in: the DGM/passive branch nearest the plant's own pose at its
    final joints is the one nearest (x_branch, qd_branch)), ``within_torque_limit`` (the
    applied and the commanded torques after the stop never above the limit),
    ``final_speed``, ``peak_abs_effort_after_stop`` (applied) and
    ``peak_abs_commanded_effort_after_stop`` (N·m or N, the joints' efforts) and
    ``time_to_rest`` (s)."""
    f = filled
    qa_dot = rec["qa_dot"][:f]
    nrest = max(1, int(round(rest_time / T)))
    tail = np.abs(qa_dot[max(k_stop, f - nrest):f])
    at_rest = bool(f - k_stop >= nrest and np.all(tail < rest_speed))
    qa, x = rec["qa"][f - 1], rec["x"][f - 1]
    in_mode = None
    try:
        if kind == "lpjts" and rec.get("qd") is not None:
            cands = mechanism.passive_branches(x, qa)
            dist = [_angle_distance(c, rec["qd"][f - 1]) for c in cands]
            mine = [_angle_distance(c, qd_branch) for c in cands]
        else:
            cands = mechanism.dgm_branches(qa)
            dist = [mechanism.branch_distance(c, x) for c in cands]
            mine = [mechanism.branch_distance(c, x_branch) for c in cands]
        if len(cands):
            in_mode = bool(int(np.argmin(dist)) == int(np.argmin(mine)))
    except ValueError:
        in_mode = None
    after = slice(k_stop, f)
    peak = np.max(np.abs(rec["tau"][after]), axis=0) if f > k_stop else np.zeros(qa.size)
    peak_cmd = np.max(np.abs(rec["tau_cmd"][after]), axis=0) if f > k_stop else peak
    within = True
    if limit is not None:
        lim = np.broadcast_to(np.asarray(limit, float), peak.shape)
        within = bool(np.all(peak <= lim * (1 + 1e-12)) and np.all(peak_cmd <= lim * (1 + 1e-9)))
    return {"at_rest": at_rest, "in_observed_mode": in_mode, "within_torque_limit": within,
            "final_speed": np.abs(qa_dot[f - 1]).tolist(),
            "peak_abs_effort_after_stop": peak.tolist(),
            "peak_abs_commanded_effort_after_stop": peak_cmd.tolist(),
            "time_to_rest": _time_to_rest(qa_dot, k_stop, rest_speed, T)}


def _time_to_rest(qa_dot, k_stop, rest_speed, T):
    slow = np.all(np.abs(qa_dot[k_stop:]) < rest_speed, axis=1)
    # the first sample from which the joints stay slow
    bad = np.flatnonzero(~slow)
    k = 0 if bad.size == 0 else bad[-1] + 1
    return None if k >= slow.size else float(k * T)


class ObserverDGMEstimator(DGMEstimator):
    """The DGM estimator of :mod:`~pkmcross.control.estimators` that, whenever the observer
    has decided, takes the observer's branch (platform and passive joints) instead of the
    one continuity from its own previous estimate would give."""

    name = "dgm-observed"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, eps=0.1):
        super().__init__(mechanism, eps)
        self.follow(None)

    def follow(self, decision):
        """The observer's latest decision (a :class:`ModeDecision`), or None."""
        self._follow = decision if decision is not None and decision.decided else None

    def estimate(self, t, qa, qa_dot, desired):
        """As :meth:`DGMEstimator.estimate
        <pkmcross.control.estimators.DGMEstimator.estimate>`, but on the branch the observer
        decided (see :meth:`follow`) when it has decided."""
        d = self._follow
        if d is not None:
            m = self.model
            try:
                x, q_used = m.dgm_consistent(np.asarray(qa, float), d.x)
                self._x, self._xd = x, (self._xd if self._xd is not None else np.zeros(m.n_dof))
                self._t = float(t)
                if m.n_d:
                    qd = m.passive_nearest(x, q_used, d.qd)
                    self._qd = qd
                    self._qdd = self._qdd if self._qdd is not None else np.zeros(m.n_d)
            except ValueError:
                pass
        return super().estimate(t, qa, qa_dot, desired)
