"""Plan a crossing automatically: from two poses to a checked crossing reference.

:func:`plan_crossing_auto` (and :func:`plan_crossing_search`, the same function) takes a
start and an end pose and returns a :class:`PlanResult` whose ``reference`` is a
:class:`~pkmcross.reference.CrossingTrajectory` — the eq. (61) arcs with quintic blends of
:func:`~pkmcross.reference.plan_crossing`, every check of that function passed — choosing
what a user of ``plan_crossing`` chooses by hand; the rest of the result says how it was
found (candidates, predicted torque, settings).

1. **Whether to cross.** The assembly modes (sign of det A: ``mech.assembly_mode``) of the
   poses visited (start → end, or start → end → start with ``round_trip``) decide, leg by
   leg, whether the leg crosses the type 2 locus once or stays in its aspect. A leg that
   stays is the rest-to-rest quintic straight path, refused with the reason if that path
   leaves the workspace, meets a type 1 singularity or changes aspect.
2. **Candidates.** For a crossing leg p0 → p1 a candidate is a crossing pose x_s on the
   type 2 locus; a velocity ẋ_s = v d, d the unit locus normal in the weighted coordinates
   W x (``Mechanism.x_weights``) oriented from p0's aspect to p1's, optionally tilted along
   the locus by up to 45° (|cos| to the normal ≥ 0.71, far above ``tangent_tol``); an
   acceleration on the plane of accelerations that satisfy the type 2 criterion at
   (x_s, ẋ_s) (Table 1, read off :func:`~pkmcross.reference.design_acceleration`); and
   the five times: t_s − t0 = f_in L_in / v, tf − t_s = f_out L_out / v (L the weighted
   distances p0–x_s and x_s–p1; f = 1.875 makes each blend half of a minimum-jerk motion)
   and the arc [t_s − δ, t_s + δ], δ = f_arc min(t_s − t0, tf − t_s).
3. **Checks and cost.** A candidate is built at a reference time scale and refused when
   its path leaves the workspace (or a stroke), comes within ``type1_tol`` of a type 1
   singularity, or changes aspect other than once on its arc (the same checks as
   ``plan_crossing``, on coarser samples; ``plan_crossing`` itself checks the final
   choice). The actuator efforts the degeneracy-free inverse dynamic model predicts along
   it (τ = M q̈a + h: a compiled :class:`~pkmcross.control.SingularityCTC` stepped at zero
   tracking error, see :func:`predicted_torque`) are sampled at three time scales k.
   Slowing a motion down k times scales every term of that model by a power of 1/k —
   inertia and velocity products 1/k², viscous friction 1/k, Coulomb friction and offsets
   1 — and leaves the type 2 criterion and the σ blends unchanged, so
   τ_k(k t) = A(t)/k² + B(t)/k + C(t) exactly: three evaluations give the predicted peak
   torque of every time scaling of the candidate.
4. **Friction lost in the projection.** Within σ_s < 1 the wrench projection of eq. (52)
   removes, with the rest of the wrench along the uncontrollable direction, the actuator
   friction's share of it, (1 − σ_s) Bᵀu_n u_nᵀB⁻ᵀ f (u_n the last left singular vector of
   A W⁻¹): that friction is not compensated while the plant is locally underactuated.
   On the LS2N five-bar a 0.2 m/s crossing of the symmetric axis with ẍ_s = 0 loses the
   whole 0.6 N·m for 0.1 s: predicted peak 0.55 N·m, in closed loop 2.8 N·m and 1.7°
   of error — 0.56 N·m and 0.12° once friction is compensated outside the projection (a
   change the controller would need). The time-integral of the lost compensation
   relative to the friction level (s, ∝ k) is kept within ``max_lost_friction``, which
   with ``min_speed`` bounds how slowly a candidate may cross. It is a heuristic: other
   near-singular effects also cost torque the model does not predict, hence item 7.
5. **Search.** Seeded locus points (the five-bar's ``type2_locus``, the 3-RPR's
   ``type2_curves`` over φ slices around the poses', ``nearest_singular`` from points of
   the chord for any other mechanism, and the chord p0–p1 projected on the locus): the
   shortest paths p0 → x_s → p1 first and a seeded random share of the others, each with
   the default shape (f_in = f_out = 1.875, f_arc = 0.25, normal velocity, minimum-norm
   admissible acceleration); then Nelder–Mead from the best few over the crossing pose
   (moved along the locus), the timing factors, the acceleration and the tilt. A crossing
   leg with no usable candidate (its path would meet another part of the locus, e.g.
   from the five-bar's lower aspect −1 to above its upper one) is split at a seeded via
   pose into a crossing leg and a straight one.
6. **Combination.** Each leg's evaluated candidates give a lower envelope of predicted
   peak against leg duration. ``objective="peak_torque"``: the smallest level every leg
   can keep within the total ``duration`` (a bisection on the level), each leg then
   taking the shortest duration that meets it. ``objective="duration"``: each leg's
   shortest duration keeping its predicted peak within (1 − ``torque_margin``) times the
   torque limit (a leg whose predicted peak on the ``rate_hz`` grid is above that is
   slowed down until it is not). The result goes through :func:`plan_crossing`.
7. **Closed-loop check** (``verify``, e.g. ``pkmcross.cli.plan.closed_loop_verifier``:
   the singularity-robust CTC on the KKT plant of the controller's own model). A leg that
   does not cross is dropped; one that crosses but needs more torque than predicted (by
   more than ``torque_margin``, or beyond the limit) has the excess added to its
   prediction — and to those of the candidates within 4 mm — and the combination is
   redone, at most ``max_verify`` checks; the best combination that passed is returned.

Everything random (which locus points are tried, the search's starting simplices, the via
poses) comes from ``numpy.random.SeedSequence([seed, leg])``: a seed gives one plan. Math
only: no I/O, no plotting (``pkmcross plan`` draws the candidates); the closed-loop check
is passed in.

Refusals raise :class:`~pkmcross.reference.TrajectoryError` naming the reason: an
unreachable pose, a pose at a type 1 singularity or on the type 2 locus, a same-aspect leg
whose straight path cannot be used, no candidate passing the checks (with the count per
reason), limits no candidate meets (with the smallest torque limit that works — checked by
planning with it, closed-loop check included, see :func:`_limit_refusal` — or the smallest
duration the predictions allow). A torque limit below :func:`friction_floor` (the friction
the actuators must overcome moving at all) is refused at once, before any search. A path
along which a revolute actuated joint passes the IGM's ±π cut (on the five-bar: crossing
y = 0 left of A21) is planned like any other: references
are continuous in time (:meth:`~pkmcross.reference.Reference.unwrap_joints`); the plan
records it (``config["planner"]["joint_wrap"]``).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from pkmcross.control import SingularityCTC
from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError, InputTypeError, NumericalError
from pkmcross.core.signs import sign_changes
from pkmcross.model.idm import joint_space_classical
from pkmcross.model.mechanism import Mechanism, check_finite
from pkmcross.reference.base import TrajectoryError, check_path
from pkmcross.reference.crossing import (CrossingSegment, CrossingTrajectory, _check_segment,
                                         _locate_crossings, design_acceleration, plan_crossing)

__all__ = ["plan_crossing_auto", "plan_crossing_search", "predicted_torque", "friction_floor",
           "PlanResult", "Candidate", "OBJECTIVES", "REASONS"]

#: what :func:`plan_crossing_auto` can minimise
OBJECTIVES = ("peak_torque", "duration")
#: categories of a refused candidate (``Candidate.status``)
REASONS = ("workspace", "type 1", "mode change", "timing", "model",
           "friction", "plan_crossing", "closed loop")

_V_REF = 0.5                      # m/s (weighted): crossing speed of a shape at scale k = 1
_SCALES = np.array([1.0, 2.0, 4.0])
_V_INV = np.linalg.inv(np.stack([1 / _SCALES**2, 1 / _SCALES, np.ones(3)], axis=1))
_DEFAULT = dict(f_in=1.875, f_out=1.875, f_arc=0.25)
_BOUNDS = dict(f_in=(1.0, 4.0), f_out=(1.0, 4.0), f_arc=(0.05, 0.6), beta=3.0, tilt=1.0,
               shift=0.04)
_K_STRAIGHT = 50.0                # a straight leg may last up to 50 reference durations


def _unit(mechanism) -> str:
    """Unit of the actuator efforts: N·m (revolute), N (prismatic), or both."""
    u = {"rad": "N·m", "m": "N"}
    units = sorted({u.get(j, "N·m") for j in mechanism.joint_units})
    return units[0] if len(units) == 1 else "N or N·m"


@dataclass(frozen=True)
class Candidate:
    """One candidate the search considered (JSON: :meth:`to_json`).

    Attributes
    ----------
    leg : index of the leg (segment of the trajectory) it is for.
    crossing : whether that leg crosses the locus (False: the straight path).
    x_s : (n,) — crossing pose (m; rad for an angle); the mid-point of a straight leg.
    direction : (n,) — unit direction of the crossing velocity, weighted coordinates.
    params : the shape: ``f_in``, ``f_out``, ``f_arc``, ``beta`` (acceleration along the
        admissible plane, units of v²/L), ``tilt``, ``shift`` (m along the locus).
    status : ``"ok"`` or the refusal category (one of :data:`REASONS`).
    reason : the refusal message ("" when ok).
    objective : the leg's objective for this candidate alone — predicted peak |τ| at the
        leg's share of the duration, or the shortest duration under the torque limit —
        ``inf`` when refused or when no time scale meets the limits.
    peak_torque, duration_s, speed : predicted peak |τ| (N·m or N), leg duration and
        crossing speed (weighted m/s) at that time scale (NaN when refused).
    lost_friction_s : friction compensation lost in the projection zone at that scale, s
        of full friction (module docstring, item 4; NaN when refused).
    excess : torque the closed-loop check found above the prediction, learned for this
        candidate (module docstring, item 7; 0 when none).
    chosen : whether the plan uses it.
    stage : ``"seed"`` (first pass) or ``"refine"`` (Nelder–Mead).
    """

    leg: int
    crossing: bool
    x_s: np.ndarray
    direction: np.ndarray
    params: dict
    status: str
    reason: str
    objective: float
    peak_torque: float
    duration_s: float
    speed: float
    lost_friction_s: float = float("nan")
    excess: float = 0.0
    chosen: bool = False
    stage: str = "seed"

    def to_json(self) -> dict:
        """Plain-data form (``candidates.json``): the candidate's leg, pose (m), direction,
        parameters, status and reason, objective, peak torque (N·m), duration (s), speed and
        lost friction; non-finite numbers become null."""
        def f(v):
            return float(v) if np.isfinite(v) else None
        return {"leg": self.leg, "crossing": self.crossing, "x_s": np.asarray(self.x_s).tolist(),
                "direction": np.asarray(self.direction).tolist(),
                "params": {k: (np.asarray(v).tolist() if np.ndim(v) else float(v))
                           for k, v in self.params.items()},
                "status": self.status, "reason": self.reason, "objective": f(self.objective),
                "peak_torque": f(self.peak_torque), "duration_s": f(self.duration_s),
                "speed": f(self.speed), "lost_friction_s": f(self.lost_friction_s),
                "excess": f(self.excess), "chosen": self.chosen, "stage": self.stage}


@dataclass(frozen=True)
class PlanResult:
    """What :func:`plan_crossing_auto` / :func:`plan_crossing_search` found.

    Attributes
    ----------
    reference : the checked :class:`CrossingTrajectory` (what ``simulate`` and the
        controllers take); ``config["planner"]`` holds :meth:`summary`.
    candidates : tuple of :class:`Candidate`, every leg's, in the order tried.
    poses : (m + 1, n) — the poses visited (start, end[, start]).
    modes : (m + 1,) — their assembly modes.
    crossing_legs : per leg, whether it crosses the type 2 locus.
    predicted_peak_torque : (n,) — peak |τ| per actuator predicted along the trajectory
        on the ``rate_hz`` grid (N·m; N for a prismatic joint).
    duration_s : total duration, s.
    objective, torque_limit, duration_limit, seed, planning_time_s : what was asked (the
        duration bound used) and how long the search took, s.
    settings : the other options.

    Deprecated for one release (DeprecationWarning naming the new form): ``.trajectory``
    (now ``.reference``), and the reference's own attributes read on the result
    (``plan.crossings``, ``plan.sample(t)``, …: now ``plan.reference.crossings``) — what
    code written when :func:`plan_crossing_auto` returned the trajectory does.
    """

    reference: CrossingTrajectory
    candidates: tuple
    poses: np.ndarray
    modes: tuple
    crossing_legs: tuple
    predicted_peak_torque: np.ndarray
    duration_s: float
    objective: str
    torque_limit: float | None
    duration_limit: float | None
    seed: int
    planning_time_s: float
    settings: dict = field(default_factory=dict)

    @property
    def peak_torque(self) -> float:
        """Largest predicted |τ| over actuators and time."""
        return float(np.max(self.predicted_peak_torque))

    @property
    def trajectory(self) -> CrossingTrajectory:
        """Deprecated name of :attr:`reference`."""
        warnings.warn("PlanResult.trajectory is now PlanResult.reference; the old name works "
                      "for one release", DeprecationWarning, stacklevel=2)
        return self.reference

    def __getattr__(self, name):
        # only for names PlanResult lacks: the reference's, as when plan_crossing_auto
        # returned the trajectory itself (one release)
        if name.startswith("__") or name == "reference":
            raise AttributeError(name)
        try:
            ref = object.__getattribute__(self, "reference")
        except AttributeError:
            raise AttributeError(name) from None
        if not hasattr(ref, name):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        warnings.warn(f"plan_crossing_auto returns a PlanResult: use .reference.{name} (the "
                      f"reference's attributes on the result work for one release)",
                      DeprecationWarning, stacklevel=2)
        return getattr(ref, name)

    def summary(self) -> dict:
        """Plain data (JSON-ready): what was asked, what was found, how long it took."""
        refused = {}
        for c in self.candidates:
            if c.status != "ok":
                refused[c.status] = refused.get(c.status, 0) + 1
        return {"objective": self.objective, "torque_limit": self.torque_limit,
                "duration_limit_s": self.duration_limit, "seed": self.seed,
                "poses": np.asarray(self.poses).tolist(), "assembly_modes": list(self.modes),
                "crossing_legs": list(self.crossing_legs),
                "predicted_peak_torque": np.asarray(self.predicted_peak_torque).tolist(),
                "predicted_peak_torque_max": self.peak_torque,
                "effort_unit": _unit(self.reference.mechanism),
                "duration_s": self.duration_s, "planning_time_s": self.planning_time_s,
                "candidates_evaluated": len(self.candidates), "candidates_refused": refused,
                **self.settings}


# ------------------------------------------------------------------ predicted torque

def _controller(mechanism, reference, eps, eps_s):
    return SingularityCTC(mechanism, reference, kp=900.0, kd=60.0, eps=eps, eps_s=eps_s)


def _torque_on(ctrl, t, qa, qa_dot, scale=1.0, sigma_s=None):
    """τ (N, n) of ``ctrl`` stepped at times scale·t with encoder readings on the
    reference slowed down ``scale`` times (zero tracking error); with ``sigma_s`` (N,),
    the σ_s of eq. (52) of each step is written there."""
    out = np.empty(qa.shape)
    ctrl.reset()
    for i in range(t.size):
        q, qd = np.ascontiguousarray(qa[i]), np.ascontiguousarray(qa_dot[i] / scale)
        if sigma_s is None or sigma_s[i] >= 1.0:
            out[i] = ctrl.step(float(scale * t[i]), q, qd)
        else:
            out[i], d = ctrl.step_diag(float(scale * t[i]), q, qd)
            sigma_s[i] = d.sigma_s
    return out


def predicted_torque(reference, *, rate_hz: float = 1000.0, eps: float = 0.1,
                     eps_s: float | None = None, t=None):
    """The actuator efforts the degeneracy-free inverse dynamic model predicts along
    ``reference``: a :class:`~pkmcross.control.SingularityCTC` (eqs. 18, 38, 52; compiled
    where the mechanism has kernels) stepped on the reference itself, so that the tracking
    error is zero and τ = M q̈a + h (eq. 54 with u = q̈a).

    Parameters
    ----------
    reference : a type 2 :class:`~pkmcross.reference.Reference`.
    rate_hz : Hz — the grid t0 + k/rate_hz that :func:`~pkmcross.simulation.simulate`
        samples, unless ``t`` (N,) s is given.
    eps, eps_s : the controller's thresholds of eqs. (39), (52) (eps_s defaults to eps).

    Returns
    -------
    (t (N,) s, tau (N, n_dof) N·m — N for a prismatic joint).
    """
    if t is None:
        n = int(np.floor((reference.t_end - reference.t_start) * rate_hz + 1e-9)) + 1
        t = reference.t_start + np.arange(n) / rate_hz
    t = np.asarray(t, float)
    tab = reference.tabulate(t)
    ctrl = _controller(reference.mechanism, reference, eps, eps if eps_s is None else eps_s)
    return t, _torque_on(ctrl, t, tab.qa, tab.qa_dot)


# ------------------------------------------------------------------ locus geometry

def _grad(mechanism, x, wm, h=1e-7):
    """∇s (n,) of the type 2 indicator at x, central differences, plain coordinates."""
    n = mechanism.n_dof
    E = np.eye(n) * h
    s = mechanism.singularity_indicator(np.vstack([x + E, x - E]), wm)
    return (s[:n] - s[n:]) / (2 * h)


def _project(mechanism, x, wm, W, iters=12):
    """Newton steps along the weighted gradient onto s = 0; None when that fails."""
    x = np.array(x, float)
    for _ in range(iters):
        s = float(mechanism.singularity_indicator(x, wm))
        if not np.isfinite(s):
            return None
        if abs(s) < 1e-12:
            return x
        gw = _grad(mechanism, x, wm) / W                    # ∂s/∂(W x)
        g2 = gw @ gw
        if not np.isfinite(g2) or g2 == 0:
            return None
        x = x - (s * gw / g2) / W
    s = float(mechanism.singularity_indicator(x, wm))
    return x if np.isfinite(s) and abs(s) < 1e-9 else None


def _frame(mechanism, x_s, wm, W):
    """(n̂, T): unit locus normal in weighted coordinates (along ∇s) and an orthonormal
    basis T (n − 1, n) of the tangent space, weighted; (None, None) without a normal."""
    gw = _grad(mechanism, x_s, wm) / W
    ng = np.linalg.norm(gw)
    if not np.isfinite(ng) or ng == 0:
        return None, None
    nh = gw / ng
    return nh, np.linalg.svd(nh[None, :])[2][1:]


def _admissible(mechanism, x_s, xd_s, wm, W):
    """(p, D): the accelerations satisfying the type 2 criterion at (x_s, ẋ_s) are
    W⁻¹(p + Dᵀβ) — p the one of least weighted norm, D (n − 1, n) an orthonormal basis of
    the plane's directions, both weighted — read off :func:`design_acceleration`."""
    n = mechanism.n_dof
    mag = 10.0
    for _ in range(6):
        try:
            a_plus = design_acceleration(mechanism, x_s, xd_s, mag, wm, hint=np.ones(n) / W) * W
            a_minus = design_acceleration(mechanism, x_s, xd_s, mag, wm, hint=-np.ones(n) / W) * W
            break
        except TrajectoryError as e:
            if "at least" not in str(e):
                raise
            mag *= 100.0
    p = 0.5 * (a_plus + a_minus)
    dirs = []
    for h in [np.ones(n)] + list(np.eye(n)):
        try:
            d = design_acceleration(mechanism, x_s, xd_s, mag, wm, hint=h / W) * W - p
        except TrajectoryError:
            continue
        for e in dirs:
            d = d - (d @ e) * e
        if np.linalg.norm(d) > 1e-6 * mag:
            dirs.append(d / np.linalg.norm(d))
        if len(dirs) == n - 1:
            break
    return p, np.array(dirs).reshape(len(dirs), n)


def _friction(mechanism, qa_dot):
    """Actuator friction of each row of qa_dot (N, n) → (N, n)."""
    qa_dot = np.asarray(qa_dot, float).reshape(-1, mechanism.n_dof)
    return np.array([mechanism.friction(q) for q in qa_dot]).reshape(qa_dot.shape)


@renamed_kwargs(mech="mechanism")
def friction_floor(mechanism, poses, working_mode=None):
    """A lower bound on the peak actuator effort of any rest-to-rest motion through
    ``poses`` (consecutive legs), from the actuators' friction alone — cheap, before any
    search. Returns (bound, joint index) or (0.0, None) when it does not apply.

    Energy: rest to rest with no potential forces (every mechanism here moves in a
    horizontal plane; where the model has a static load the bound is not used), the work
    of the efforts equals what the friction takes, ∫τᵀq̇ dt = KE_end + Σ_j ∫ (fs_j |q̇_j| +
    f_off,j q̇_j) dt ≥ Σ_j (fs_j − |f_off,j|) ∫|q̇_j| dt, while ∫τᵀq̇ ≤ max|τ| Σ_j ∫|q̇_j|.
    So max|τ| ≥ min_j (fs_j − |f_off,j|) over the joints that move (those whose value
    differs between consecutive poses). It holds for the plant in closed loop (its smoothed
    Coulomb sign takes less only below its regularising velocity) and for the model's
    torque outside the singular zone; it is a floor, far below what a crossing needs."""
    n = mechanism.n_dof
    wm = tuple(mechanism.working_mode_default if working_mode is None else working_mode)
    z = np.zeros(n)
    fs, off = np.empty(n), np.empty(n)
    for j in range(n):                          # ±e and ±2e: the viscous part cancels
        e = np.zeros(n)
        e[j] = 1e-9
        f1 = np.asarray(mechanism.friction(e))[j] - np.asarray(mechanism.friction(-e))[j]
        f2 = np.asarray(mechanism.friction(2 * e))[j] - np.asarray(mechanism.friction(-2 * e))[j]
        fs[j] = f1 - 0.5 * f2
        off[j] = 0.5 * (np.asarray(mechanism.friction(e))[j]
                        + np.asarray(mechanism.friction(-e))[j])
    qs = [np.asarray(mechanism.igm(np.asarray(x, float), wm), float) for x in poses]
    for x, q in zip(poses, qs):                  # a static load (gravity): no bound
        st = mechanism.state(np.asarray(x, float), q)
        h = joint_space_classical(mechanism.kinematics(st), mechanism.dynamics(st), n)[1]
        if np.max(np.abs(h - np.asarray(mechanism.friction(z)))) > 1e-9 * (1.0 + np.max(fs)):
            return 0.0, None
    moving = np.zeros(n, bool)
    for q0, q1 in zip(qs, qs[1:]):
        d = q1 - q0
        rev = np.array([u != "m" for u in mechanism.joint_units])
        d[rev] = np.angle(np.exp(1j * d[rev]))
        moving |= np.abs(d) > 1e-9
    if not np.any(moving):
        return 0.0, None
    net = np.where(moving, fs - np.abs(off), np.inf)
    j = int(np.argmin(net))
    return (float(net[j]), j) if net[j] > 0 else (0.0, None)


def _resample(c, step):
    """Points every ``step`` of arc length along the polyline c (k, d)."""
    c = np.asarray(c, float)
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))]
    if d[-1] <= step:
        return c[[len(c) // 2]]
    s = np.arange(0.5 * step, d[-1], step)
    return np.column_stack([np.interp(s, d, c[:, j]) for j in range(c.shape[1])])


# ------------------------------------------------------------------ one candidate

class _Shape:
    """A leg at the reference time scale (k = 1), its checks, the three components of
    its predicted torque and its lost-friction integrand (module docstring, items 3–4)."""

    def __init__(self, leg, seg, x_s, direction, params, stage, status="ok", reason=""):
        self.leg, self.seg, self.x_s, self.direction = leg, seg, x_s, direction
        self.params, self.stage, self.status, self.reason = params, stage, status, reason
        self.parts = None                           # (3, N, n): A, B, C
        self.wraps = False                          # a joint passes the IGM's ±π cut
        self.excess = 0.0                           # closed-loop peak above the prediction
        self.lost = None                            # (LC (Z, n), Lv (Z, n), dt, F)
        self.kmax = np.nan
        self.T_ref = seg.tf - seg.t0 if seg is not None else np.nan
        self.best = (np.inf, np.nan, np.nan, np.nan)

    @property
    def ok(self):
        return self.status == "ok"

    def peak(self, k):
        """Predicted peak |τ| at time scales k (K,) → (K,)."""
        A, B, C = self.parts
        k = np.atleast_1d(np.asarray(k, float))[:, None, None]
        return np.max(np.abs(A / k**2 + B / k + C), axis=(1, 2))

    def lost_friction(self, k):
        """Friction compensation lost in the projection zone, s of full friction, at
        scales k (K,) → (K,)."""
        k = np.atleast_1d(np.asarray(k, float))
        LC, Lv, dt, F = self.lost
        if LC.shape[0] == 0 or F == 0:
            return np.zeros(k.size)
        n = np.linalg.norm(LC[None] + Lv[None] / k[:, None, None], axis=2)
        return k * n.sum(axis=1) * dt / F

    def scaled(self, k, t0=0.0):
        """The segment slowed down k times, starting at t0."""
        s = self.seg
        return CrossingSegment(t0 + k * s.t0, t0 + k * s.t_si, t0 + k * s.t_s, t0 + k * s.t_so,
                               t0 + k * s.tf, s.x_start, s.x_end, s.x_s, s.xd_s / k,
                               s.xdd_s / k**2)


class _Leg:
    """The candidates of one leg p0 → p1 and their search."""

    def __init__(self, planner, index, p0, p1, rng, budget=np.inf):
        self.P, self.index, self.p0, self.p1 = planner, index, p0, p1
        self.m0, self.m1 = planner.mode(p0), planner.mode(p1)
        self.crossing, self.rng, self.budget = self.m0 != self.m1, rng, budget
        self.shapes: list[_Shape] = []
        self.sign = self.m1 if self.crossing else 0
        self.chord = float(np.linalg.norm(planner.W * (p1 - p0)))
        self.kmax = _V_REF / planner.min_speed if self.crossing else _K_STRAIGHT

    @property
    def usable(self):
        return any(s.ok for s in self.shapes)

    def add(self, sh):
        self.shapes.append(sh)
        if sh.ok:
            sh.status, sh.reason = self.P.check_path(sh, self.crossing)
        if sh.ok:
            self.P.evaluate(sh, self)
        return sh

    def straight(self):
        """The rest-to-rest quintic straight path (minimum jerk), written as a
        CrossingSegment: two quintic halves joined at mid-time by a constant-velocity arc
        of 1e-6 of the duration (the minimum-jerk motion has zero acceleration there and
        jerk −30 D/T³, so this is that quintic to within ~1e-5 of the distance D)."""
        P = self.P
        T = 1.875 * self.chord / _V_REF
        v = 1.875 * (self.p1 - self.p0) / T
        xm = 0.5 * (self.p0 + self.p1)
        d = 1e-6 * T
        seg = CrossingSegment(0.0, 0.5 * T - d, 0.5 * T, 0.5 * T + d, T, self.p0, self.p1, xm,
                              v, np.zeros(P.n))
        return self.add(_Shape(self.index, seg, xm, P.W * (self.p1 - self.p0) / self.chord,
                               {}, "seed"))

    def build(self, x_base, z, stage):
        """A crossing candidate from a locus point and the parameter vector z."""
        P, n, W = self.P, self.P.n, self.P.W
        shift, f_in, f_out, f_arc, beta, tilt = P.unpack(z)
        params = dict(f_in=f_in, f_out=f_out, f_arc=f_arc, beta=beta.copy(), tilt=tilt.copy(),
                      shift=shift.copy())
        x_s = np.asarray(x_base, float)

        def refused(status, reason, x=x_s, d=np.zeros(n)):
            return self.add(_Shape(self.index, None, x, d, params, stage, status, reason))

        if np.any(shift != 0):
            _, T0 = _frame(P.mech, x_s, P.wm, W)
            moved = None if T0 is None else _project(P.mech, x_s + (shift @ T0) / W, P.wm, W)
            if moved is None:
                return refused("workspace", "moving the crossing pose along the locus left "
                               "the workspace")
            x_s = moved
        nh, T = _frame(P.mech, x_s, P.wm, W)
        if nh is None:
            return refused("workspace", "no locus normal at the crossing pose", x_s)
        dw = self.sign * nh + tilt @ T
        dw = dw / np.linalg.norm(dw)
        xd_s = _V_REF * dw / W
        L_in = float(np.linalg.norm(W * (x_s - self.p0)))
        L_out = float(np.linalg.norm(W * (self.p1 - x_s)))
        L = max(min(L_in, L_out), 1e-3)
        try:
            p, D = P.admissible(x_s, xd_s)
        except TrajectoryError as e:
            return refused("model", str(e), x_s, dw)
        acc_w = p + (_V_REF**2 / L) * (beta[:len(D)] @ D) if len(D) else p
        T_in, T_out = f_in * L_in / _V_REF, f_out * L_out / _V_REF
        d = f_arc * min(T_in, T_out)
        try:
            seg = CrossingSegment(0.0, T_in - d, T_in, T_in + d, T_in + T_out, self.p0,
                                  self.p1, x_s, xd_s, acc_w / W)
        except TrajectoryError as e:
            return refused("timing", str(e), x_s, dw)
        return self.add(_Shape(self.index, seg, x_s, dw, params, stage))

    def search(self):
        P = self.P
        if not self.crossing:
            self.straight()
            return
        z0 = P.pack()
        seeds = P.locus_seeds(self.p0, self.p1, self.rng)
        for x in seeds:
            self.build(x, z0, "seed")
        if sum(s.ok for s in self.shapes) < 3:
            # few usable: aim the crossing velocity along the locus towards p1 (tilt ±45°)
            for x in seeds:
                nh, T = _frame(P.mech, x, P.wm, P.W)
                if nh is None:
                    continue
                aim = T @ (P.W * (self.p1 - x))
                if np.linalg.norm(aim) > 0:
                    z = z0.copy()
                    z[2 * P.n + 1:3 * P.n] = aim / np.linalg.norm(aim)
                    self.build(x, z, "seed")
        good = sorted((s for s in self.shapes if s.ok), key=lambda s: s.best[:2])
        for sh in good[:P.n_refine]:
            self.refine(sh)

    def refine(self, start):
        """Nelder–Mead over (shift, log f_in, log f_out, f_arc, beta, tilt) from a seed."""
        from scipy.optimize import minimize

        P = self.P
        z0 = P.pack()
        step = P.simplex_scale()
        simplex = [z0]
        for i in range(z0.size):
            z = z0.copy()
            z[i] += step[i] * (1.0 if self.rng.random() < 0.5 else -1.0)
            simplex.append(z)

        def f(z):
            if not P.in_bounds(z):
                return 1e9
            sh = self.build(start.x_s, z, "refine")
            if not sh.ok:
                return 1e9
            obj, peak = sh.best[:2]
            return obj if np.isfinite(obj) else 1e6 + peak

        minimize(f, z0, method="Nelder-Mead",
                 options=dict(initial_simplex=np.array(simplex), maxfev=P.maxfev,
                              xatol=1e-3, fatol=1e-4))


class _Planner:
    """Options, the mechanism-level helpers and the per-candidate work of a plan."""

    def __init__(self, mechanism, wm, **opt):
        self.mech, self.wm, self.n = mechanism, wm, mechanism.n_dof
        self.W = np.asarray(mechanism.x_weights, float)
        self.__dict__.update(opt)
        self.target = None if self.torque_limit is None else \
            self.torque_limit * (1.0 - self.torque_margin)
        self._adm = {}
        self._T_grid = None
        self.verify_cache = {}

    # ---- poses
    def mode(self, x):
        return int(self.mech.assembly_mode(x, self.mech.igm(x, self.wm)))

    def check_pose(self, name, x):
        m = self.mech
        try:
            qa = m.igm(x, self.wm)
        except ValueError as e:
            raise TrajectoryError(f"{name} {np.asarray(x).tolist()} is not reachable in working "
                                  f"mode {self.wm}: {e}") from None
        margin = m.type1_margin(x, qa)
        if margin < self.type1_tol:
            raise TrajectoryError(f"{name} {np.asarray(x).tolist()} is at a type 1 singularity "
                                  f"(margin {margin:.3g} < type1_tol {self.type1_tol:g}): no "
                                  "trajectory can start or end there")
        s = float(m.type2_indicator(x, qa))
        if abs(s) < 1e-3:
            raise TrajectoryError(f"{name} {np.asarray(x).tolist()} lies on the type 2 locus "
                                  f"(indicator {s:.2g}): its assembly mode is undefined and the "
                                  "robot cannot rest there; move it off the locus")

    # ---- parameters: z = (shift (n-1), log f_in, log f_out, f_arc, beta (n-1), tilt (n-1))
    def pack(self):
        m = self.n - 1
        return np.concatenate([np.zeros(m), np.log([_DEFAULT["f_in"], _DEFAULT["f_out"]]),
                               [_DEFAULT["f_arc"]], np.zeros(m), np.zeros(m)])

    def unpack(self, z):
        m = self.n - 1
        return (z[:m], float(np.exp(z[m])), float(np.exp(z[m + 1])), float(z[m + 2]),
                z[m + 3:2 * m + 3], z[2 * m + 3:3 * m + 3])

    def simplex_scale(self):
        m = self.n - 1
        return np.concatenate([np.full(m, 0.01), [0.25, 0.25, 0.1], np.full(m, 0.5),
                               np.full(m, 0.3)])

    def in_bounds(self, z):
        shift, f_in, f_out, f_arc, beta, tilt = self.unpack(z)
        B = _BOUNDS
        return (B["f_in"][0] <= f_in <= B["f_in"][1] and B["f_out"][0] <= f_out <= B["f_out"][1]
                and B["f_arc"][0] <= f_arc <= B["f_arc"][1]
                and bool(np.all(np.abs(beta) <= B["beta"])) and np.linalg.norm(tilt) <= B["tilt"]
                and np.linalg.norm(shift) <= B["shift"])

    def admissible(self, x_s, xd_s):
        key = tuple(np.round(np.concatenate([x_s, xd_s]), 12))
        if key not in self._adm:
            self._adm[key] = _admissible(self.mech, x_s, xd_s, self.wm, self.W)
        return self._adm[key]

    # ---- locus
    def locus_points(self, p0, p1):
        """Poses on the type 2 locus to start from, (K, n)."""
        m, wm, W = self.mech, self.wm, self.W
        pts = []
        if hasattr(m, "type2_locus"):
            for c in m.type2_locus(wm, 200):
                if len(c) >= 5:
                    pts.append(_resample(c, 0.004))
        elif hasattr(m, "type2_curves") and self.n == 3:
            lo, hi = min(p0[2], p1[2]), max(p0[2], p1[2])
            for phi in np.linspace(lo - 0.25, hi + 0.25, 7):
                for c in m.type2_curves(phi, 80):
                    if len(c) >= 3:
                        c = _resample(c, 0.006)
                        pts.append(np.column_stack([c, np.full(len(c), phi)]))
        chord = [p0 + u * (p1 - p0) for u in np.linspace(0.1, 0.9, 9)]
        found = [y for y in (_project(m, x, wm, W) for x in chord) if y is not None]
        pts += [y[None, :] for y in found]
        if not pts:                                    # any mechanism: nearest_singular
            for x in chord[::2]:
                try:
                    pts.append(np.asarray(m.nearest_singular(x, wm)[0], float)[None, :])
                except ValueError:
                    continue
        if not pts:
            return np.zeros((0, self.n))
        P = np.vstack(pts)
        P = P[np.asarray(m.in_workspace(P), bool)]
        return P[np.isfinite(m.singularity_indicator(P, wm))]

    def locus_seeds(self, p0, p1, rng):
        """The locus points tried first: the shortest weighted paths p0 → x_s → p1 (2/3 of
        ``n_seeds``, at least 4 mm apart) and a seeded random draw of the others, all with
        a type 1 margin of at least 1.5 ``type1_tol``."""
        W = self.W
        keep = []
        for x in self.locus_points(p0, p1):
            try:
                q = self.mech.igm(x, self.wm)
            except ValueError:
                continue
            if self.mech.type1_margin(x, q) >= 1.5 * self.type1_tol:
                keep.append(x)
        if not keep:
            return []
        P = np.array(keep)
        L = np.linalg.norm((P - p0) * W, axis=1) + np.linalg.norm((p1 - P) * W, axis=1)
        order = list(np.argsort(L, kind="stable"))
        chosen = []
        for i in order:
            if all(np.linalg.norm((P[i] - P[j]) * W) > 0.004 for j in chosen):
                chosen.append(i)
            if len(chosen) >= int(np.ceil(self.n_seeds * 2 / 3)):
                break
        rest = [i for i in order if i not in chosen]
        if rest:
            draw = rng.choice(len(rest), size=min(len(rest), self.n_seeds - len(chosen)),
                              replace=False)
            chosen += [rest[i] for i in sorted(draw)]
        return [P[i] for i in chosen]

    # ---- checks and cost
    def check_path(self, sh, crossing):
        """plan_crossing's checks on 241 samples (type 1 on every 8th): (status, reason)."""
        m, wm, seg = self.mech, self.wm, sh.seg
        t = np.linspace(seg.t0, seg.tf, 241)
        x = seg.evaluate(t)[0]
        s = m.singularity_indicator(x, wm)
        if not np.all(np.isfinite(s)):
            i = int(np.argmax(~np.isfinite(s)))
            return "workspace", f"the path leaves the workspace at x={np.round(x[i], 5).tolist()}"
        changes = sign_changes(s)              # across exact zeros (pkmcross.core.signs)
        if crossing:
            if len(changes) != 1:
                return "mode change", (f"the path changes assembly mode {len(changes)} times; it "
                                       "must cross the type 2 locus exactly once")
            if not (seg.t_si - (t[1] - t[0]) <= t[changes[0].i] <= seg.t_so):
                return "mode change", ("the path meets the locus outside the constant-"
                                       "acceleration arc")
        elif changes or np.any(s == 0.0):
            i = int(changes[0].i if changes else np.flatnonzero(s == 0.0)[0])
            return "mode change", (f"it meets the type 2 locus near x={np.round(x[i], 5).tolist()} "
                                   f"({len(changes)} changes of assembly mode)")
        for i in range(0, t.size, 8):
            mg = m.type1_margin(x[i], m.igm(x[i], wm))
            if mg < self.type1_tol:
                return "type 1", (f"it meets a type 1 singularity at x={np.round(x[i], 5).tolist()} "
                                  f"(margin {mg:.3g} < {self.type1_tol:g})")
        return "ok", ""

    def evaluate(self, sh, leg):
        """Torque components, lost friction, slowest scale and leg objective of a shape."""
        m, seg = self.mech, sh.seg
        t = np.linspace(seg.t0, seg.tf, self.n_samples)
        try:
            cand = CrossingTrajectory(m, (seg,), self.wm, (), "candidate")
            tab = cand.tabulate(t)
        except (ValueError, NumericalError, np.linalg.LinAlgError) as e:
            sh.status, sh.reason = "model", f"the reference cannot be sampled: {e}"
            return
        sh.wraps = cand.joint_unwrap_guide() is not None
        try:
            taus = []
            # σ_s < 1 needs 1/κ(A W⁻¹) < 2 ε_s ≤ 0.2, well within |indicator| < 0.9: only
            # those samples ask the controller for σ_s (its diagnostics cost 3 steps)
            sig = np.where(np.abs(m.singularity_indicator(tab.x, self.wm)) < 0.9, 0.0, 1.0)
            for k in _SCALES:
                ref_k = CrossingTrajectory(m, (sh.scaled(k),), self.wm, (), "candidate")
                taus.append(_torque_on(_controller(m, ref_k, self.eps, self.eps_s), t, tab.qa,
                                       tab.qa_dot, k, sig if k == 1.0 else None))
        except (ValueError, NumericalError, np.linalg.LinAlgError) as e:
            sh.status, sh.reason = "model", f"the inverse dynamic model fails on the path: {e}"
            return
        parts = np.einsum("ij,jnm->inm", _V_INV, np.stack(taus))
        if not np.all(np.isfinite(parts)):
            sh.status, sh.reason = "model", "the predicted torque is not finite on the path"
            return
        sh.parts = parts
        sh.lost = self._lost(tab, sig, t[1] - t[0])
        kmax = leg.kmax
        if self.max_lost_friction is not None and sh.lost_friction(kmax)[0] > self.max_lost_friction:
            ks = np.geomspace(1e-3, kmax, 300)
            ok = sh.lost_friction(ks) <= self.max_lost_friction
            if not ok[0]:
                sh.status = "friction"
                sh.reason = ("the wrench projection leaves the actuator friction uncompensated "
                             "for too long at any speed")
                return
            kmax = float(ks[np.flatnonzero(ok)[-1]])
        sh.kmax = kmax
        sh.best = self.leg_objective(leg, sh)

    def _lost(self, tab, sigma_s, dt):
        """Lost friction compensation (module docstring, item 4) on the tabulated samples
        where the controller's σ_s < 1: Coulomb part LC (Z, n) and viscous part Lv (Z, n)
        at k = 1, the sample spacing and the friction level F (largest |f| on the path)."""
        m, W, n = self.mech, self.W, self.n
        fc = _friction(m, 1e-12 * tab.qa_dot)            # Coulomb + offsets
        F = float(np.max(np.linalg.norm(fc, axis=1)))
        zone = np.flatnonzero(sigma_s < 1.0)
        LC, Lv = np.zeros((zone.size, n)), np.zeros((zone.size, n))
        fv = _friction(m, tab.qa_dot[zone]) - fc[zone]
        for j, i in enumerate(zone):
            A, B, *_ = m.first_order(tab.x[i], tab.qa[i], tab.qd[i])
            un = np.linalg.svd(A / W)[0][:, -1]
            g = (1.0 - sigma_s[i]) * (B.T @ un)
            h = np.linalg.lstsq(B.T, np.column_stack([fc[i], fv[j]]), rcond=None)[0]
            LC[j], Lv[j] = g * (un @ h[:, 0]), g * (un @ h[:, 1])
        return LC, Lv, dt, F

    def leg_objective(self, leg, sh):
        """(objective, peak, duration, speed) of a shape for its leg alone."""
        kmax = sh.kmax
        speed = (lambda k: _V_REF / k) if leg.crossing else (lambda k: np.nan)
        if self.objective == "peak_torque":
            k = min(leg.budget / sh.T_ref, kmax)
            pk = float(sh.peak(k)[0])
            return pk, pk, k * sh.T_ref, speed(k)
        k = _min_k(sh, self.target, kmax)
        if k is None:
            return np.inf, float(sh.peak(kmax)[0]), kmax * sh.T_ref, speed(kmax)
        return k * sh.T_ref, float(sh.peak(k)[0]), k * sh.T_ref, speed(k)


def _min_k(sh, target, kmax, kmin=1e-3):
    """Smallest scale k ≤ kmax whose predicted peak is ≤ target (None if none)."""
    ks = np.geomspace(kmin, kmax, 400)
    ok = sh.peak(ks) <= target
    if not np.any(ok):
        return None
    i = int(np.argmax(ok))
    if i == 0:
        return float(ks[0])
    lo, hi = ks[i - 1], ks[i]
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        if sh.peak(mid)[0] <= target:
            hi = mid
        else:
            lo = mid
    return float(hi)


# ------------------------------------------------------------------ combination

def _best_shapes(leg, count):
    """Indices of a leg's usable shapes, best objective first, at most ``count``."""
    idx = [i for i, sh in enumerate(leg.shapes) if sh.ok and sh.parts is not None]
    idx.sort(key=lambda i: leg.shapes[i].best[:2])
    return idx[:count]


class _Envelope:
    """A leg's lower envelope of predicted peak against its duration on a grid."""

    def __init__(self, leg, T_grid, count=40):
        self.T = T_grid
        self.E = np.full(T_grid.size, np.inf)
        self.arg = np.full(T_grid.size, -1)
        for i in _best_shapes(leg, count):
            sh = leg.shapes[i]
            if getattr(sh, "_curve", (None,))[0] is not T_grid:
                k = T_grid / sh.T_ref
                m = k <= sh.kmax * (1 + 1e-12)
                pk = np.full(T_grid.size, np.inf)
                if np.any(m):
                    pk[m] = sh.peak(k[m])
                sh._curve = (T_grid, pk)             # the grid is fixed per plan
            pk = sh._curve[1] + sh.excess
            better = pk < self.E
            self.E[better], self.arg[better] = pk[better], i

    def shortest(self, level, cap=np.inf):
        """(duration, shape index) of the shortest duration ≤ cap with peak ≤ level."""
        ok = (self.E <= level) & (self.T <= cap)
        if not np.any(ok):
            return np.inf, -1
        j = int(np.argmax(ok))
        return float(self.T[j]), int(self.arg[j])

    def lowest(self, cap=np.inf):
        m = self.T <= cap
        return float(np.min(self.E[m])) if np.any(m) else np.inf


def _lowest_level(envs, cap):
    """Smallest level all legs keep within total duration ``cap`` (inf if none)."""
    levels = np.unique(np.concatenate([e.E[np.isfinite(e.E)] for e in envs]))
    if levels.size == 0:
        return np.inf

    def total(level):
        return sum(e.shortest(level)[0] for e in envs)

    if cap is None:
        return max(e.lowest() for e in envs)
    lo, hi = 0, levels.size - 1
    if total(levels[hi]) > cap:
        return np.inf
    while lo < hi:
        mid = (lo + hi) // 2
        if total(levels[mid]) <= cap:
            hi = mid
        else:
            lo = mid + 1
    return float(levels[lo])


def _ceil_text(v, digits=4) -> str:
    """``v`` written with ``digits`` significant digits, rounded up: the value read back
    from the text is ≥ v (a limit or duration suggested as "the smallest that would work"
    must not be rounded below what works)."""
    v = float(v)
    if not np.isfinite(v) or v <= 0:
        return f"{v:.{digits}g}"
    e = int(np.floor(np.log10(v))) - digits + 1
    text = f"{np.ceil(v / 10.0**e - 1e-9) * 10.0**e:.{digits}g}"
    while float(text) < v:                      # the ulp below v after the decimal round trip
        e_up = 10.0 ** (int(np.floor(np.log10(float(text)))) - digits + 1)
        text = f"{float(text) + e_up:.{digits}g}"
    return text


class _LimitError(TrajectoryError):
    """A plan refused by its torque limit: ``need`` is the smallest limit the predictions
    (with the closed-loop excess learned so far) say would work; the message reads
    ``head + need (rounded up) + unit + tail`` (:func:`plan_crossing_search` replaces
    ``need`` by a limit it has checked)."""

    def __init__(self, head, need, unit, tail=""):
        self.head, self.need, self.unit, self.tail = head, float(need), unit, tail
        super().__init__(f"{head}{_ceil_text(need)} {unit}{tail}")


def _combine(P, legs):
    """(shape index, duration) per leg for the objective (module docstring, item 6);
    :class:`_LimitError` naming the smallest limit that would work when none meets them."""
    T_grid = _grid(P, legs)
    envs = [_Envelope(leg, T_grid) for leg in legs]
    cap, u, margin = P.duration, _unit(P.mech), P.torque_margin
    if P.objective == "duration":
        level = P.target
        picks = [e.shortest(level) for e in envs]
        total = sum(T for T, _ in picks)
        if not np.isfinite(total):
            lowest = _lowest_level(envs, cap)
            within = "" if cap is None else f" within {cap:g} s"
            raise _LimitError(
                f"no crossing found keeps the predicted peak torque within the torque limit "
                f"{P.torque_limit:g} {u} (planned for {level:.4g} {u}, the rest is the "
                f"{margin:.0%} tracking margin): the smallest torque limit that would work"
                f"{within} is ", lowest / (1 - margin), u)
        if cap is not None and total > cap * (1 + 1e-9):
            lowest = _lowest_level(envs, cap)
            raise _LimitError(
                f"no plan keeps the predicted peak torque within {P.torque_limit:g} {u} in "
                f"{cap:g} s: the smallest duration that would work is {_ceil_text(total)} s "
                f"(or, in {cap:g} s, a torque limit of ", lowest / (1 - margin), u, ")")
    else:
        level = _lowest_level(envs, cap)
        if not np.isfinite(level):
            shortest = sum(e.shortest(np.inf)[0] for e in envs)
            raise TrajectoryError(f"no crossing found fits in a total duration of {cap:g} s: "
                                  f"the smallest duration that would work is {shortest:.4g} s")
        if P.target is not None and level > P.target * (1 + 1e-9):
            need = sum(e.shortest(P.target)[0] for e in envs)
            alt = (f", or (predicted) a total duration of {_ceil_text(need)} s under this limit"
                   if np.isfinite(need) else "")
            raise _LimitError(
                f"no plan within {cap:g} s keeps the predicted peak torque within the torque "
                f"limit {P.torque_limit:g} {u} (planned for {P.target:.4g} {u}, the rest is "
                f"the {margin:.0%} tracking margin): the smallest torque limit that would work "
                f"is ", level / (1 - margin), u, alt)
        picks = [e.shortest(level) for e in envs]
    return [(i, T) for T, i in picks]


# ------------------------------------------------------------------ public

def plan_crossing_search(mechanism: Mechanism, start, end, *, working_mode=None,
                         torque_limit=None, duration=None, objective="peak_torque", seed=0,
                         round_trip=False, min_speed=0.15, max_lost_friction=0.04,
                         torque_margin=0.05, eps=0.1, eps_s=None, type1_tol=2e-2,
                         tangent_tol=0.05, criterion_tol=1e-2, n_seeds=12, n_refine=2,
                         maxfev=24, n_samples=201, rate_hz=1000.0, verify=None,
                         max_verify=12) -> PlanResult:
    """Plan and check a reference from ``start`` to ``end`` (and back with
    ``round_trip``), crossing the type 2 locus wherever the assembly modes require it
    (algorithm: module docstring). :func:`plan_crossing_auto` is the same function.

    Parameters
    ----------
    mechanism : any :class:`~pkmcross.model.Mechanism` (the five-bar, the 3-RPR, …).
    start, end : (n_dof,) poses (m; rad for an angle).
    working_mode : default the mechanism's ``working_mode_default``.
    torque_limit : actuator limit, N·m (N for a prismatic joint), or None. The plan keeps
        the predicted peak within (1 − ``torque_margin``)·``torque_limit``, leaving the
        rest for the tracking corrections.
    duration : bound on the total duration, s. Default with ``objective="peak_torque"``:
        0.7 s per leg (Table 2's pace); with ``"duration"``: none.
    objective : ``"peak_torque"`` (minimise the predicted peak within ``duration``) or
        ``"duration"`` (minimise the total duration under ``torque_limit``, required).
    seed : int ≥ 0 — seeds the candidate sampling and the search (``SeedSequence``).
    round_trip : plan start → end → start (two crossings when the modes differ).
    min_speed : slowest crossing planned, m/s in the weighted coordinates (> 0).
    max_lost_friction : s — bound on the friction compensation the wrench projection
        removes (module docstring, item 4); None: no bound.
    torque_margin : share of ``torque_limit`` kept for the tracking corrections, [0, 1).
    eps, eps_s : thresholds of the controller whose model predicts the torque (eqs. 39,
        52; eps_s defaults to eps): 0.1 for the five-bar, 0.05 for the IPC 3-RPR.
    type1_tol, tangent_tol, criterion_tol : :func:`plan_crossing`'s tolerances.
    n_seeds, n_refine, maxfev : locus points tried per leg, Nelder–Mead starts per leg,
        evaluations per start.
    n_samples : samples of each candidate's predicted torque.
    rate_hz : Hz — grid of the final torque evaluation (the simulation's control rate).
    verify : optional closed-loop check of each chosen leg, ``verify(reference) -> (ok,
        peak, detail)`` on the leg alone (e.g. a simulation on the controller's model:
        :func:`pkmcross.cli.plan.closed_loop_verifier`); a leg it refuses (``ok`` false,
        ``detail`` saying why) is dropped and the next best combination checked. The
        planner judges the closed-loop ``peak`` against ``torque_limit`` itself (a
        refusal of ``verify`` only about torque says "above the limit" in ``detail``):
        each leg is run once per plan, and the limit a refusal names is judged on the
        same runs.
    max_verify : most calls of ``verify`` per plan.

    Raises
    ------
    TrajectoryError naming the reason (module docstring); ValueError for an invalid
    argument.
    """
    clock = time.perf_counter()
    if not isinstance(mechanism, Mechanism):
        raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                             f"{type(mechanism).__name__}")
    mech, n = mechanism, mechanism.n_dof
    wm = tuple(mech.working_mode_default if working_mode is None else working_mode)
    p_start, p_end = _pose("start", start, n), _pose("end", end, n)
    if objective not in OBJECTIVES:
        raise InputError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    torque_limit = _positive("torque_limit", torque_limit)
    duration = _positive("duration", duration)
    min_speed = _positive("min_speed", min_speed, allow_none=False)
    max_lost_friction = _positive("max_lost_friction", max_lost_friction)
    if objective == "duration" and torque_limit is None:
        raise InputError("objective='duration' minimises the duration under a torque limit: "
                        "give torque_limit")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise InputTypeError(f"seed must be a non-negative integer, got {seed!r} "
                             f"({type(seed).__name__})")
    if seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    if not (0.0 <= torque_margin < 1.0):
        raise InputError(f"torque_margin must lie in [0, 1), got {torque_margin!r}")
    for name, v in (("n_seeds", n_seeds), ("maxfev", maxfev), ("n_samples", n_samples)):
        if int(v) != v or v < (3 if name == "n_samples" else 1):
            raise InputError(f"{name} must be a positive integer, got {v!r}")
    eps_s = eps if eps_s is None else eps_s
    P = _Planner(mech, wm, objective=objective, torque_limit=torque_limit, duration=duration,
                 min_speed=min_speed, max_lost_friction=max_lost_friction,
                 torque_margin=float(torque_margin), eps=eps, eps_s=eps_s, type1_tol=type1_tol,
                 n_seeds=int(n_seeds), n_refine=int(n_refine), maxfev=int(maxfev),
                 n_samples=int(n_samples), rate_hz=float(rate_hz))
    P.check_pose("start", p_start)
    P.check_pose("end", p_end)
    if mech.branch_distance(p_start, p_end) < 1e-9:
        raise TrajectoryError(f"start and end are the same pose {p_start.tolist()}: there is "
                              "nothing to plan")
    asked = [p_start, p_end] + ([p_start] if round_trip else [])
    if torque_limit is not None:            # refused at once below the friction floor
        floor, j = friction_floor(mech, asked, wm)
        floor *= 1.0 - 1e-9                 # rounding slack: the bound as printed passes
        if torque_limit < floor:
            u = _unit(mech)
            raise TrajectoryError(
                f"the torque limit {torque_limit:g} {u} is below what any motion from start "
                f"to end needs: moving rest to rest the actuators must overcome their "
                f"Coulomb friction, so the peak effort is at least {_ceil_text(floor)} {u} "
                f"(joint {mech.joint_names[j]}: static friction less its offset; an energy "
                f"bound). A crossing needs more still: give a limit of at least "
                f"{_ceil_text(floor)} {u} and the refusal, if any, names the smallest that "
                "works")
    if objective == "peak_torque" and P.duration is None:
        P.duration = 0.7 * (len(asked) - 1)
    legs, vias = _search_legs(P, asked, seed)
    poses = [legs[0].p0] + [leg.p1 for leg in legs]
    modes = tuple(P.mode(p) for p in poses)
    tols = (type1_tol, tangent_tol, criterion_tol)
    snap = _snapshot(legs)
    try:
        chosen, specs, loops, traj = _settle(P, legs, tols, verify, int(max_verify))
    except TrajectoryError as e:
        if torque_limit is None:
            raise
        raise _limit_refusal(P, legs, snap, asked, seed, tols, verify, int(max_verify),
                             e) from None
    _, tau = predicted_torque(traj, rate_hz=rate_hz, eps=eps, eps_s=eps_s)
    used = {id(sh): k for _, sh, k in chosen}
    cands = []
    for leg in legs:
        for sh in leg.shapes:
            o = sh.best
            if id(sh) in used:
                k = used[id(sh)]
                pk = float(sh.peak(k)[0])
                o = (pk if objective == "peak_torque" else k * sh.T_ref, pk, k * sh.T_ref,
                     _V_REF / k if leg.crossing else np.nan)
            elif not sh.ok:
                o = (np.inf, np.nan, np.nan, np.nan)
            lost = (float(sh.lost_friction(o[2] / sh.T_ref)[0])
                    if sh.lost is not None and np.isfinite(o[2]) else np.nan)
            cands.append(Candidate(leg.index, leg.crossing, np.asarray(sh.x_s, float),
                                   np.asarray(sh.direction, float), dict(sh.params), sh.status,
                                   sh.reason, *(float(v) for v in o), lost, float(sh.excess),
                                   id(sh) in used, sh.stage))
    settings = {"min_speed": min_speed, "max_lost_friction_s": max_lost_friction,
                "torque_margin": float(torque_margin), "eps": eps, "eps_s": eps_s,
                "n_seeds": int(n_seeds), "n_refine": int(n_refine), "maxfev": int(maxfev),
                "n_samples": int(n_samples), "rate_hz": float(rate_hz),
                "round_trip": bool(round_trip),
                "joint_wrap": any(sh.wraps for _, sh, _ in chosen),
                "via_poses": [np.asarray(v).tolist() for v in vias],
                "closed_loop": None if loops is None else
                [{"ok": ok, "peak_torque": peak, "detail": detail} for ok, peak, detail in loops]}
    res = PlanResult(traj, tuple(cands), np.array(poses), modes,
                     tuple(leg.crossing for leg in legs), np.max(np.abs(tau), axis=0),
                     float(traj.t_end - traj.t_start), objective, torque_limit, P.duration,
                     int(seed), time.perf_counter() - clock, settings)
    traj = replace(traj, config={**traj.config, "planner": res.summary()})
    return replace(res, reference=traj)


def _search_legs(P, asked, seed):
    """The searched legs through the poses ``asked`` (and the via poses used)."""
    chords = np.array([float(np.linalg.norm(P.W * (b - a))) for a, b in zip(asked, asked[1:])])
    budgets = (P.duration * chords / chords.sum() if P.duration is not None
               else np.full(chords.size, np.inf))
    legs, vias = [], []
    for j, (a, b) in enumerate(zip(asked, asked[1:])):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), j]))
        legs += _plan_legs(P, a, b, rng, budgets[j], vias)
    for i, leg in enumerate(legs):
        leg.index = i
        for sh in leg.shapes:
            sh.leg = i
    return legs, vias


def _settle(P, legs, tols, verify, max_verify):
    """(chosen, specs, closed-loop results, trajectory): the choice (:func:`_choose`)
    assembled and checked by plan_crossing; a finer check than the search's refuses a
    choice: that candidate is dropped and the choice redone."""
    for _ in range(20):
        chosen, specs, loops = _choose(P, legs, tols, verify, max_verify)
        try:
            return chosen, specs, loops, _assemble(P.mech, P.wm, legs, chosen, specs, *tols)
        except TrajectoryError as e:        # a finer check than the search's: drop, redo
            k = int(str(e).split(":")[0].split()[-1]) if str(e).startswith("segment") else 0
            sh = chosen[k][1]
            sh.status, sh.reason = "plan_crossing", str(e)
            _refuse_leg(chosen[k][0])
    raise TrajectoryError("plan_crossing refused every combination of the best "
                          "candidates")                   # pragma: no cover - defensive


def _snapshot(legs):
    """What choosing changes in the searched candidates (refusals, learned excess), to
    choose again from the search's state."""
    return [(sh, sh.status, sh.reason, sh.excess) for leg in legs for sh in leg.shapes]


def _restore(snap):
    for sh, status, reason, excess in snap:
        sh.status, sh.reason, sh.excess = status, reason, excess


#: most plans tried when looking for the smallest torque limit that works
_LIMIT_TRIES = 8


def _limit_refusal(P, legs, snap, asked, seed, tols, verify, max_verify, err):
    """The refusal of a plan under its torque limit, naming the smallest limit that works
    — checked: a plan asked with that limit (the value as printed) passes every check a
    plan asked with it would pass (the same search; with ``verify`` the same closed-loop
    runs, judged against that limit).

    Why a check: the limit a plan needs is what the predictions need (the planner keeps
    them within (1 − torque_margin) of it) *and* what the closed loop needs, which is
    learned only by running the candidates; a value read off the predictions alone (with
    the excess learned so far) is refused again when passed back. Here: a lower bound
    (the predictions with nothing learned: no smaller limit can pass), a value that
    passes (from a plan without a limit: its closed-loop peak, its predictions over
    1 − margin), raised until a plan with it passes, then bisected down between the
    largest limit seen to fail and the smallest seen to pass, to within 1 %.
    Returns the TrajectoryError to raise (``err`` itself when no limit helps)."""
    import copy
    lim0, margin = P.torque_limit, P.torque_margin
    u = _unit(P.mech)

    def attempt(limit):
        """(ok, closed-loop peak or nan, the planner's need when refused by the limit)."""
        if P.objective == "duration":        # the search depends on the limit: search again
            Q = copy.copy(P)
            Q.torque_limit, Q.target, Q._T_grid = limit, limit * (1.0 - margin), None
            try:
                qlegs = _search_legs(Q, asked, seed)[0]
            except TrajectoryError:
                return False, np.nan, np.nan
        else:                                # the same search: choose again from its state
            _restore(snap)
            Q, qlegs = P, legs
            P.torque_limit, P.target = limit, limit * (1.0 - margin)
        try:
            _, _, loops, _ = _settle(Q, qlegs, tols, verify, max_verify)
        except _LimitError as e:
            return False, np.nan, e.need
        except TrajectoryError:
            return False, np.nan, np.nan
        return True, (max(l[1] for l in loops) if loops else np.nan), np.nan

    try:
        # a lower bound: the predictions alone, nothing learned (no smaller limit passes)
        _restore(snap)
        P.torque_limit, P.target = None, None
        obj, P.objective = P.objective, "peak_torque"
        try:
            floor = _lowest_level([_Envelope(leg, _grid(P, legs)) for leg in legs],
                                  P.duration) / (1.0 - margin)
            # a limit that should pass: the plan without a limit, checked in closed loop
            _restore(snap)
            _, _, loops, traj = _settle(P, legs, tols, verify, max_verify)
        finally:
            P.objective = obj
        pk = float(np.max(np.abs(predicted_torque(traj, rate_hz=P.rate_hz, eps=P.eps,
                                                  eps_s=P.eps_s)[1])))
        guess = max(pk / (1.0 - margin), floor,
                    max((l[1] for l in loops or ()), default=0.0) * (1.0 + 1e-9))
    except TrajectoryError:
        guess = floor = np.nan
    if not np.isfinite(guess):
        _restore(snap)
        P.torque_limit, P.target = lim0, None if lim0 is None else lim0 * (1.0 - margin)
        return err
    # fail: the largest limit a plan was refused with; bound: below it no limit passes —
    # the floor (one search for every limit: nothing learned, the predictions alone), or,
    # where each limit has its own search (objective "duration", a search per try), as
    # far as the refused runs' own needs tell
    fresh = P.objective == "duration"
    fail = lim0
    bound = max(lim0, (err.need if isinstance(err, _LimitError) else 0.0) if fresh else
                floor * (1.0 - 1e-9))
    passed, tries = None, 0

    def trial(limit) -> bool:
        """Plan with ``limit``: the smallest passing one is kept, a refusal raises the bound."""
        nonlocal fail, bound, passed, tries
        tries += 1
        ok, peak, need = attempt(limit)
        if ok:
            passed = (limit, peak)
        else:
            fail = max(fail, limit)
            bound = max(bound, limit, need if fresh and np.isfinite(need) else 0.0)
        return ok

    hi = float(_ceil_text(max(guess, bound, lim0 * (1.0 + 1e-3))))
    while tries < _LIMIT_TRIES and passed is None:              # up until one passes
        if not trial(hi):
            hi = float(_ceil_text(max(hi * 1.02, bound)))
    if passed is not None and floor > bound and tries < _LIMIT_TRIES:   # the floor may pass
        f = float(_ceil_text(floor))
        if f < passed[0]:
            trial(f)
    while passed is not None and tries < _LIMIT_TRIES and passed[0] > bound * 1.01:
        mid = float(_ceil_text(np.sqrt(bound * passed[0])))      # down to within 1 %
        if not bound < mid < passed[0]:
            break
        trial(mid)
    _restore(snap)
    P.torque_limit, P.target = lim0, lim0 * (1.0 - margin)
    head = err.head if isinstance(err, _LimitError) else (
        f"no plan keeps within the torque limit {lim0:g} {u} ({err}): the smallest torque "
        "limit that would work is ")
    tail = err.tail if isinstance(err, _LimitError) else ""
    if passed is None:
        return TrajectoryError(
            f"{head}more than {_ceil_text(fail)} {u} (a plan with that limit was still "
            f"refused; the predictions alone need at least {_ceil_text(floor)} {u}){tail}")
    best, peak = passed
    cl = (f", closed-loop peak {peak:.4g} {u}" if np.isfinite(peak) else "")
    below = (f"; {_ceil_text(fail)} {u} does not" if fail > lim0 else "")
    return TrajectoryError(
        f"{head}{_ceil_text(best)} {u} (checked: a plan with that limit passes, keeping the "
        f"predicted peak within {1 - margin:.0%} of it{cl}{below}){tail}")


def _grid(P, legs):
    """The duration grid of the plan's envelopes (fixed per plan, see :func:`_combine`)."""
    if getattr(P, "_T_grid", None) is None:
        T_all = []
        for leg in legs:
            for sh in leg.shapes:
                if sh.ok and sh.parts is not None:
                    T_all += [1e-2 * sh.T_ref, sh.kmax * sh.T_ref]
        P._T_grid = np.geomspace(max(min(T_all), 1e-3), max(T_all), 800)
    return P._T_grid


def _plan_legs(P, a, b, rng, budget, vias):
    """The searched legs from a to b: one leg, or — when a crossing leg has no usable
    candidate — a crossing leg and a straight one through a via pose (appended to
    ``vias``); raises naming why when neither works."""
    leg = _Leg(P, 0, a, b, rng, budget)
    leg.search()
    if leg.usable or not leg.crossing:
        _refuse_leg(leg)
        return [leg]
    tried = _via_poses(P, a, b, rng)
    for v, first in tried:
        la, lb = np.linalg.norm(P.W * (v - a)), np.linalg.norm(P.W * (b - v))
        parts = [_Leg(P, 0, a, v, rng, budget * la / (la + lb)),
                 _Leg(P, 0, v, b, rng, budget * lb / (la + lb))]
        for part in parts:
            part.search()
        if all(part.usable for part in parts):
            vias.append(v)
            return parts
    try:
        _refuse_leg(leg)
    except TrajectoryError as e:
        raise TrajectoryError(f"{e}; and no leg through a via pose worked ({len(tried)} "
                              "tried)") from None


def _refuse_leg(leg):
    """Raise when a leg has no usable candidate, naming why."""
    j, m0, m1 = leg.index, leg.m0, leg.m1
    if not leg.crossing:
        sh = leg.shapes[0]
        if not sh.ok:
            raise TrajectoryError(
                f"leg {j}: {leg.p0.tolist()} and {leg.p1.tolist()} are in the same assembly mode "
                f"({m0:+d}), so no crossing is needed, but the rest-to-rest straight path between "
                f"them cannot be used: {sh.reason}; a crossing-free path would have to go around "
                "(plan via an intermediate pose)")
        return
    if leg.usable:
        return
    counts = {}
    for s in leg.shapes:
        counts[s.status] = counts.get(s.status, 0) + 1
    if not counts:
        raise TrajectoryError(f"leg {j}: no point of the type 2 locus is reachable with a type 1 "
                              f"margin to cross it from {leg.p0.tolist()} (mode {m0:+d}) to "
                              f"{leg.p1.tolist()} (mode {m1:+d})")
    detail = ", ".join(f"{k} {v}" for k, v in counts.items())
    example = next((s.reason for s in leg.shapes if s.reason), "")
    raise TrajectoryError(
        f"leg {j}: no crossing from {leg.p0.tolist()} (mode {m0:+d}) to {leg.p1.tolist()} "
        f"(mode {m1:+d}) passes the checks: all {len(leg.shapes)} candidates were refused "
        f"({detail}; e.g. {example})")


def _straight_ok(P, a, b, mode):
    """Whether the straight path a → b stays in the workspace, in assembly mode ``mode``,
    away from type 1 (2 type1_tol)."""
    m = P.mech
    x = a + np.linspace(0.0, 1.0, 41)[:, None] * (b - a)
    s = m.singularity_indicator(x, P.wm)
    if not np.all(np.isfinite(s)) or np.any(np.where(s >= 0, 1, -1) != mode):
        return False
    for i in range(0, 41, 5):
        q = m.igm(x[i], P.wm)
        if m.type1_margin(x[i], q) < 2 * P.type1_tol:
            return False
    return True


def _via_poses(P, p0, p1, rng, count=3):
    """Rest poses v to split a crossing leg p0 → p1 that has no usable candidate (its
    path would meet another part of the locus) into a crossing leg and a straight one:
    [(v, crossing_first)] — v in p1's aspect reached by a straight path from v to p1
    (crossing first) or in p0's aspect reached straight from p0 — sampled (seeded) in the
    workspace away from both singularities, whose chord to the other pose changes aspect
    exactly once; shortest detours first."""
    m, W, n = P.mech, P.W, P.n
    x0, x1, y0, y1 = m.bounding_box(pad=0.0)
    N = 600
    X = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N)])
    if n == 3:
        lo, hi = min(p0[2], p1[2]) - 0.5, max(p0[2], p1[2]) + 0.5
        X = np.column_stack([X, rng.uniform(lo, hi, N)])
    elif n != 2:
        return []
    s = m.singularity_indicator(X, P.wm)
    X = X[np.isfinite(s) & (np.abs(s) > 0.1)]
    L = np.linalg.norm((X - p0) * W, axis=1) + np.linalg.norm((p1 - X) * W, axis=1)
    out = {True: [], False: []}
    m1 = P.mode(p1)
    for i in np.argsort(L, kind="stable"):
        v = X[i]
        if all(len(o) >= count for o in out.values()):
            break
        try:
            q = m.igm(v, P.wm)
        except ValueError:
            continue
        if m.type1_margin(v, q) < 5 * P.type1_tol:
            continue
        mv = P.mode(v)
        first = mv == m1                      # cross first, then straight in p1's aspect
        a, b = (p0, v) if first else (v, p1)
        if len(out[first]) >= count or not _straight_ok(P, *((v, p1) if first else (p0, v)),
                                                         mv):
            continue
        x = a + np.linspace(0.0, 1.0, 61)[:, None] * (b - a)
        sa = m.singularity_indicator(x, P.wm)
        if not np.all(np.isfinite(sa)):
            continue
        if np.count_nonzero(np.diff(np.where(sa >= 0, 1, -1))) == 1:
            out[first].append((v, first))
    both = out[True] + out[False]
    return sorted(both, key=lambda vf: float(np.linalg.norm((vf[0] - p0) * W)
                                               + np.linalg.norm((p1 - vf[0]) * W)))


def _leg_reference(P, leg, spec, tols):
    """One leg on its own clock (t0 = 0), checked: plan_crossing for a crossing leg, the
    straight segment otherwise."""
    spec = dict(spec)
    t0 = spec["t0"]
    for k in ("t0", "t_si", "t_s", "t_so", "tf"):
        spec[k] = spec[k] - t0
    seg = CrossingSegment(*(spec[k] for k in ("t0", "t_si", "t_s", "t_so", "tf", "x_start",
                                               "x_end", "x_s", "xd_s", "xdd_s")))
    crossings = ()
    if leg.crossing:                  # located as plan_crossing does; it checks the final plan
        found = _locate_crossings(P.mech, seg, P.wm, 0)[0]
        if len(found) != 1:
            raise TrajectoryError(f"the path changes assembly mode {len(found)} times")
        crossings = tuple(found)
    return CrossingTrajectory(P.mech, (seg,), P.wm, crossings, "planned-leg")


def _choose(P, legs, tols, verify, max_verify):
    """Combine, check, verify (module docstring, item 6 and ``verify``).

    Each chosen leg goes through plan_crossing, has its predicted peak on the ``rate_hz``
    grid held to the target (slowed down a little where the coarse samples missed a
    peak) and, with ``verify``, is tracked in closed loop. A leg plan_crossing refuses, or
    that does not cross in closed loop, is dropped. A leg that crosses but needs more
    torque than predicted (beyond the limit, or by more than ``torque_margin``) keeps the
    excess — so do the candidates within 4 mm of it — and the combination is redone; the
    best combination that passed is kept, and returned when ``max_verify`` runs out.
    Returns (chosen [(leg, shape, k)], specs, closed-loop results per leg or None)."""
    done, built, best = {}, {}, None
    for _ in range(200):
        try:
            picks = _combine(P, legs)
        except TrajectoryError:
            if best is not None:
                return best[1]
            raise
        chosen, bad = [], None
        for leg, (i, T) in zip(legs, picks):
            sh = leg.shapes[i]
            key = (id(sh), round(T / sh.T_ref, 9))
            if key not in built:
                try:
                    built[key] = _held_to_target(P, leg, sh, T / sh.T_ref, tols)
                except TrajectoryError as e:
                    built[key] = str(e)
            if isinstance(built[key], str):
                bad = (sh, "plan_crossing", built[key])
                break
            chosen.append((leg, sh, *built[key]))
        honest = True
        if bad is None and verify is not None:
            for leg, sh, k, ref, pk in chosen:
                key = (id(sh), round(k, 9))
                if key not in done:
                    if len(done) >= max_verify:
                        if best is not None:
                            return best[1]
                        raise TrajectoryError(
                            f"no plan passed the closed-loop check in {max_verify} tries (the "
                            f"last: {done[list(done)[-1]][2]})")
                    ok, peak, detail = _judge(P, verify, ref)
                    done[key] = (bool(ok), float(peak), str(detail), _crossed(ok, detail))
                ok, peak, detail, crossed = done[key]
                if not crossed:
                    bad = (sh, "closed loop", detail)
                    break
                if not ok or peak > pk * (1.0 + P.torque_margin) + 1e-9:
                    honest = False                      # learn the excess, try again
                    extra = peak - pk
                    for other in leg.shapes:
                        if np.linalg.norm((other.x_s - sh.x_s) * P.W) <= 0.004:
                            other.excess = max(other.excess, extra)
                    if not ok:
                        bad = (None, "", "")
                        break
        if bad is None:
            specs, t0 = [], 0.0
            for leg, sh, k, _, _ in chosen:
                specs.append(_spec(sh.scaled(k, t0)))
                t0 = specs[-1]["tf"]
            loops = None if verify is None else [done[(id(sh), round(k, 9))][:3]
                                                 for _, sh, k, _, _ in chosen]
            out = ([(leg, sh, k) for leg, sh, k, _, _ in chosen], specs, loops)
            if honest:
                return out
            score = (max(l[1] for l in loops) if P.objective == "peak_torque"
                     else specs[-1]["tf"])
            if best is None or score < best[0]:
                best = (score, out)
            continue
        if bad[0] is not None:
            bad[0].status, bad[0].reason = bad[1], bad[2]
        for leg in legs:
            if best is not None and not leg.usable:
                return best[1]
            _refuse_leg(leg)
    if best is not None:
        return best[1]
    raise TrajectoryError("the checks refused every combination of the best candidates")


def _held_to_target(P, leg, sh, k, tols):
    """(k, reference, predicted peak) of a leg slowed down until its predicted peak on the
    ``rate_hz`` grid is within the target (at most to the slowest scale)."""
    ref = _leg_reference(P, leg, _spec(sh.scaled(k)), tols)
    pk = float(np.max(np.abs(predicted_torque(ref, rate_hz=P.rate_hz, eps=P.eps,
                                              eps_s=P.eps_s)[1])))
    for _ in range(6):
        if P.target is None or pk <= P.target or k >= sh.kmax:
            break
        k = min(k * (1.0 + 0.5 * (pk / P.target - 1.0) + 1e-3), sh.kmax)
        ref = _leg_reference(P, leg, _spec(sh.scaled(k)), tols)
        pk = float(np.max(np.abs(predicted_torque(ref, rate_hz=P.rate_hz, eps=P.eps,
                                                  eps_s=P.eps_s)[1])))
    return k, ref, pk


def _crossed(ok, detail):
    """Whether the plant crossed as planned in a closed-loop check (a refusal only about
    torque says "above the limit")."""
    return bool(ok) or "above the limit" in detail


def _leg_key(ref) -> bytes:
    """What identifies a leg reference for the closed-loop check (its segments)."""
    return b"".join(np.concatenate([[s.t0, s.t_si, s.t_s, s.t_so, s.tf], s.x_start, s.x_end,
                                    s.x_s, s.xd_s, s.xdd_s]).tobytes()
                    for s in ref.segments)


def _judge(P, verify, ref):
    """``verify(ref)`` judged against the plan's own torque limit: (ok, peak, detail).

    The check of a leg is run once per plan (cached on its segments: the search for the
    smallest limit that works re-judges the same runs against other limits); a run that
    crossed as planned passes when its closed-loop peak is within ``P.torque_limit``,
    whatever limit ``verify`` itself was built with — so a limit the planner suggests is
    judged exactly as a plan asked with that limit would be."""
    cache = P.verify_cache
    key = _leg_key(ref)
    if key not in cache:
        ok, peak, detail = verify(ref)
        cache[key] = (bool(ok), float(peak), str(detail))
    ok, peak, detail = cache[key]
    if not _crossed(ok, detail):
        return ok, peak, detail
    if P.torque_limit is not None and peak > P.torque_limit:
        return False, peak, (f"closed loop: peak |τ| {peak:.4g} above the limit "
                             f"{P.torque_limit:g}")
    return True, peak, detail if ok else f"closed loop: peak |τ| {peak:.4g}"


def _spec(seg):
    return dict(x_start=seg.x_start, x_end=seg.x_end, x_s=seg.x_s, xd_s=seg.xd_s,
                xdd_s=seg.xdd_s, t0=seg.t0, t_si=seg.t_si, t_s=seg.t_s, t_so=seg.t_so, tf=seg.tf)


def _assemble(mechanism, wm, legs, chosen, specs, type1_tol, tangent_tol, criterion_tol):
    """The CrossingTrajectory of the chosen legs: :func:`plan_crossing` when every leg
    crosses; otherwise the same segments with the crossing legs checked as plan_crossing
    does and the straight legs checked for workspace, type 1 and a constant aspect."""
    if all(leg.crossing for leg in legs):
        return plan_crossing(mechanism, specs, wm, type1_tol=type1_tol, tangent_tol=tangent_tol,
                             criterion_tol=criterion_tol, name="planned")
    segs, crossings = [], []
    for k, ((leg, _, _), spec) in enumerate(zip(chosen, specs)):
        seg = CrossingSegment(spec["t0"], spec["t_si"], spec["t_s"], spec["t_so"], spec["tf"],
                              spec["x_start"], spec["x_end"], spec["x_s"], spec["xd_s"],
                              spec["xdd_s"])
        segs.append(seg)
        if leg.crossing:
            crossings.append(_check_segment(mechanism, seg, wm, k, criterion_tol, type1_tol,
                                            tangent_tol))
            continue
        t = np.linspace(seg.t0, seg.tf, 701)
        x = seg.evaluate(t)[0]
        check_path(mechanism, t, x, wm, f"segment {k}", type1_tol)
        s = mechanism.singularity_indicator(x, wm)
        if sign_changes(s) or np.any(s == 0.0):
            raise TrajectoryError(f"segment {k}: the straight path meets the type 2 locus "
                                  "(it changes assembly mode or touches the singularity)")
    config = {"snap": False, "design": False, "criterion_tol": criterion_tol,
              "type1_tol": type1_tol, "tangent_tol": tangent_tol}
    return CrossingTrajectory(mechanism, tuple(segs), wm, tuple(crossings), "planned", config)


def plan_crossing_auto(mechanism: Mechanism, start, end, *, working_mode=None,
                       torque_limit=None, duration=None, objective="peak_torque", seed=0,
                       **options) -> PlanResult:
    """A checked reference from ``start`` to ``end`` (``round_trip=True``: and back),
    crossing the type 2 locus where the assembly modes require it, minimising the peak
    torque the degeneracy-free inverse dynamic model predicts within ``duration``
    (``objective="peak_torque"``) or the duration under ``torque_limit``
    (``objective="duration"``).

    Returns the :class:`PlanResult` of :func:`plan_crossing_search` (one result type for
    both): its ``reference`` is the same :class:`CrossingTrajectory` as
    :func:`plan_crossing`, named ``"planned"``, whose ``config["planner"]`` records the
    search (:meth:`PlanResult.summary`). Until issue 21 this returned the trajectory
    itself; for one release its attributes still read through the result, with a
    DeprecationWarning. Every option of :func:`plan_crossing_search` is accepted; the
    module docstring gives the algorithm.

    Examples
    --------
    The paper's A → B → A (Table 2) from its two poses (about 2 s; tests/test_planner.py
    runs it, so it is skipped here, where the compiled kernels may not be built yet):

    >>> from pkmcross import FiveBar
    >>> robot = FiveBar.ls2n()
    >>> plan = plan_crossing_auto(robot, (0.0, 0.15), (0.0, 0.02),
    ...                           round_trip=True)  # doctest: +SKIP
    >>> [(c.assembly_mode_before, c.assembly_mode_after)
    ...  for c in plan.reference.crossings]  # doctest: +SKIP
    [(1, -1), (-1, 1)]

    Raises
    ------
    TrajectoryError naming the reason: an unreachable pose, no feasible crossing (with the
    smallest torque limit or duration that would work), a same-mode leg whose straight
    path cannot be used.
    """
    return plan_crossing_search(mechanism, start, end, working_mode=working_mode,
                                torque_limit=torque_limit, duration=duration,
                                objective=objective, seed=seed, **options)


def _pose(name, value, n):
    try:
        return check_finite(name, value, (n,))
    except ValueError as e:
        raise InputError(f"{e} ({n} coordinates for this mechanism)") from None


def _positive(name, value, allow_none=True):
    if value is None and allow_none:
        return None
    if not isinstance(value, (int, float, np.integer, np.floating)) \
            or isinstance(value, (bool, np.bool_)):
        raise InputTypeError(f"{name} must be a finite number > 0, got {value!r} "
                             f"({type(value).__name__})")
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)
