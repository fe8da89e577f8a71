"""Crossing despite encoder calibration error: the singular CTC with a crossing layer
(:class:`CrossingCTC`, controller name ``"crossing"``; derivation in docs/crossing.md).

A type 2 singularity is, in joint space, the fold of the direct geometric model: the
boundary S of the joints the current assembly branch can reach. A planned crossing
touches S from inside at t_s, with the criterion (59) holding there. An encoder offset b
(reading = true joint + b) moves the robot, which tracks the reading, by −b: its normal
component n̂·b (n̂ the outward normal of S at the touch point, eq. C3) decides whether
the robot reaches S at all. When n̂·b > 0 the robot stays inside S by n̂·b and cannot
change assembly mode, whatever the torque (its platform only comes close to the
singular pose and returns): the campaigns' failed crossings are these.

The layer does three things, on top of :class:`~pkmcross.control.SingularityCTC`:

1. **Press through** (eqs. C4, C5, C8): from t_s − T to t_s + T/4 (:func:`press_window`)
   the PD target is moved outward along n̂ by the margin m = (1 + α) Σ_i β_i |n̂_i|, the
   largest n̂·b an offset with |b_i| ≤ β_i (``offset_bound``, the calibration accuracy)
   can have plus an allowance α = 0.25 for the loop's lag; T = max(2/√λ_min(K_p),
   0.75 √(2m/a)), a the reference's normal acceleration away from S. The robot then
   reaches S; the mechanism itself stops it there (the target lies outside what the
   chain can reach, so only an internal force results; the model part of the torque
   is the singular CTC's, at the planned state). The press lets go right after the
   touch, so that the platform's momentum carries it across.
2. **Measure** (eqs. C6, C7): while the robot is pressed onto S the true joints lie on
   S, so the largest excursion of the corrected readings beyond S over the window,
   γ = max [n̂·Δq − ½ Δqᵀ Q Δq] with Δq = q_m − b̂ − q_s and Q the boundary's curvature
   (:func:`boundary_curvature`), is n̂·(b − b̂): the gap constraint at the singularity is
   an exact measurement of the offset's normal component (to third order in the contact's
   distance from q_s, and the encoder noise).
3. **Correct**: b̂ ← b̂ + γ n̂ at the end of the window (blended in over ``blend_s``), the
   readings are used as q_m − b̂ from then on, and the margin of every later crossing
   whose boundary normal is the measured one (|n̂_j · n̂_k| ≥ 0.99) drops to
   ``margin_after`` (default m/4).

The tangential part of b (along S) leaves no trace in the encoders and stays
uncorrected; so does all of b before the first crossing.
"""

from __future__ import annotations

import numpy as np

from pkmcross.control.controllers import SingularityCTC, gain_matrix
from pkmcross.core.checks import real, real_array
from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError, InputTypeError, NumericalError
from pkmcross.model.mechanism import Mechanism

__all__ = ["CrossingCTC", "outward_normal", "press_margin", "press_window", "boundary_curvature",
           "boundary_excursion", "approach_acceleration", "SAME_NORMAL"]

#: two boundary normals are the same measurement when |n̂_j · n̂_k| is at least this
SAME_NORMAL = 0.99
#: the press lets go over this fraction of T after the touch (press_window)
RELEASE = 0.25
#: the margin's allowance for the loop's lag: m = (1 + allowance) Σ β_i |n̂_i| (eq. C4)
ALLOWANCE = 0.25
#: the press time's share of the interval the target moved by m stays beyond S (eq. C8)
SPAN = 0.75
#: s on either side of t_s the reference's approach to S is measured over (eq. C8)
APPROACH_H = 0.02


def outward_normal(mechanism: Mechanism, state, weights=None) -> np.ndarray:
    """The outward unit normal n̂ (n_dof,) of the type 2 boundary S in joint space at a
    state on (or next to) it, eq. (C3): n̂ ∝ s·Bᵀw with w the left singular vector of A of
    its smallest singular value and s = sign(wᵀ b(ẋ = v)), v the right one: a platform
    velocity along v leaves the joints still to first order, and eq. (26) makes the joints'
    second-order motion point along −s Bᵀw, into the reachable side.

    ``weights``: the mechanism's ``x_weights`` (A in weighted coordinates, as the
    controllers use it); default the mechanism's. Raises ``NumericalError`` when Bᵀw
    vanishes (a type 1 singularity as well) or the second-order term is zero (not a fold).
    """
    W = np.asarray(mechanism.x_weights if weights is None else weights, float)
    kin = mechanism.kinematics(state)
    U, _, Vt = np.linalg.svd(kin.A / W)
    w, v = U[:, -1], Vt[-1] / W                        # v back in unweighted coordinates
    n = kin.B.T @ w
    nn = float(np.linalg.norm(n))
    if not nn > 1e-12 * max(1.0, float(np.linalg.norm(kin.B))):
        raise NumericalError("the type 2 boundary has no normal here: Bᵀw = 0 (a type 1 "
                             "singularity too)")
    b = mechanism.kinematics(mechanism.state(state.x, state.qa, x_dot=v)).b
    s = float(w @ b)
    if not abs(s) > 1e-12 * max(1.0, float(np.linalg.norm(b))):
        raise NumericalError("the type 2 boundary's side is undecided here: wᵀb(v) = 0")
    return np.sign(s) * n / nn


def _on_locus(mechanism, x, wm, g, W, iters=30):
    """x moved along g (weighted coordinates) onto the type 2 locus f(x) = 0, by secant
    steps on f(x + μ g); None when it does not converge."""
    f = lambda mu: mechanism.type2_indicator(x + mu * g / W, mechanism.igm(x + mu * g / W, wm))
    a, fa = 0.0, f(0.0)
    b = -fa / float(g @ g) if g @ g > 0 else 0.0
    fb = f(b)
    for _ in range(iters):
        if abs(fb) < 1e-13:
            return x + b * g / W
        if fb == fa:
            return None
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        fb = f(b)
    return x + b * g / W if abs(fb) < 1e-10 else None


def boundary_curvature(mechanism: Mechanism, x_s, working_mode, normal, scale) -> np.ndarray:
    """Q (n, n): the type 2 boundary S in joint space near its point q_s = IGM(x_s), to
    second order, is n̂·Δq = ½ Δqᵀ Q Δq (eq. C7; Q acts on the tangential part only).

    Points of S are the IGM of poses on the platform's type 2 locus f(x) = 0 (f the
    normalised det A): poses x_s + h d along the locus's tangent directions d (and their
    sums), pulled back onto it along ∇f, then Q is the least-squares fit of
    n̂·Δq = ½ zᵀ K z with z the tangential coordinates of Δq (Q = T K Tᵀ). ``scale``: the
    joint displacement (joint units) the points are taken at. Zeros when no point can be
    found (a boundary taken as flat)."""
    n = mechanism.n_dof
    W = np.asarray(mechanism.x_weights, float)
    x_s = np.asarray(x_s, float)
    q_s = mechanism.igm(x_s, working_mode)
    nrm = np.asarray(normal, float)
    f = lambda x: mechanism.type2_indicator(x, mechanism.igm(x, working_mode))
    hx = 1e-6
    g = np.array([(f(x_s + hx * e / W) - f(x_s - hx * e / W)) / (2 * hx) for e in np.eye(n)])
    D = np.linalg.svd(g[None, :])[2][1:]              # tangent directions (weighted x)
    T = np.linalg.svd(nrm[None, :])[2][1:].T          # tangent basis in joint space (n, n-1)
    dirs = [d for d in D] + [D[i] + D[j] for i in range(len(D)) for j in range(i + 1, len(D))]
    Z, Y = [], []
    for d in dirs:
        d = d / np.linalg.norm(d)
        # the step that moves the joints by about `scale`
        q1 = mechanism.igm(x_s + 1e-4 * d / W, working_mode)
        rate = np.linalg.norm(q1 - q_s) / 1e-4
        h = scale / rate if rate > 0 else 0.0
        for sgn in (1.0, -1.0):
            x = _on_locus(mechanism, x_s + sgn * h * d / W, working_mode, g, W)
            if x is None:
                continue
            dq = mechanism.igm(x, working_mode) - q_s
            Z.append(T.T @ dq)
            Y.append(nrm @ dq)
    m = n - 1
    iu = [(i, j) for i in range(m) for j in range(i, m)]
    if len(Y) < len(iu):
        return np.zeros((n, n))
    # ½ zᵀ K z = Σ_i ½ K_ii z_i² + Σ_{i<j} K_ij z_i z_j
    X = np.array([[0.5 * z[i] * z[j] if i == j else z[i] * z[j] for i, j in iu] for z in Z])
    k = np.linalg.lstsq(X, np.array(Y), rcond=None)[0]
    K = np.zeros((m, m))
    for v, (i, j) in zip(k, iu):
        K[i, j] = K[j, i] = v
    return T @ K @ T.T


def boundary_excursion(dq, normal, Q) -> float:
    """Eq. (C6'): how far Δq = q − q_s lies beyond S, n̂·Δq − ½ Δqᵀ Q Δq (0 on S to
    third order, > 0 outside)."""
    dq = np.asarray(dq, float)
    return float(np.asarray(normal, float) @ dq - 0.5 * dq @ Q @ dq)


def press_margin(normal, offset_bound) -> float:
    """Eq. (C4): the largest n̂·b over offsets |b_i| ≤ β_i, i.e. Σ_i β_i |n̂_i|."""
    return float(np.abs(np.asarray(normal, float)) @ np.asarray(offset_bound, float))


def approach_acceleration(reference, t_s, q_s, normal, Q, h=APPROACH_H) -> float:
    """a of eq. (C8): the reference's distance inside S, d(t) = −(eq. C6')(q_ref(t) − q_s),
    grows as ½ a (t − t_s)² about its touch; a from d at t_s ± h (joint units/s²), the
    mean of the sides the reference has."""
    a = []
    for t in (t_s - h, t_s + h):
        if getattr(reference, "t_start", -np.inf) <= t <= getattr(reference, "t_end", np.inf):
            d = -boundary_excursion(reference.state(t).qa - q_s, normal, Q)
            a.append(2.0 * d / h**2)
    return float(np.mean(a)) if a else 0.0


def press_window(dt: float, T: float) -> float:
    """Eq. (C5)'s φ at dt = t − t_s (T > 0, s): 1 for −T/2 ≤ dt ≤ 0, 0 for dt ≤ −T and for
    dt ≥ T/4, C¹ smoothsteps between. The press builds up before the touch and lets go
    right after it: pressed on past t_s, the joints are held on S and the platform on the
    singular pose, where its own momentum has to carry it across."""
    if dt <= 0.0:
        u = min(max((-dt - 0.5 * T) / (0.5 * T), 0.0), 1.0)
    else:
        u = min(dt / (RELEASE * T), 1.0)
    return 1.0 - u * u * (3.0 - 2.0 * u)


class CrossingCTC(SingularityCTC):
    """The singular CTC with the crossing layer of this module (docs/crossing.md).

    Takes :class:`~pkmcross.control.SingularityCTC`'s arguments, and:

    Parameters
    ----------
    offset_bound : β, the calibration accuracy of the encoders: |offset_i| ≤ β_i, joint
        units (rad or m), scalar or (n,), ≥ 0 (default 0: no press before a measurement).
    offsets : the calibration offsets already known (n,), subtracted from every reading
        (default 0).
    allowance : the margin over the largest normal offset, m = (1 + allowance) Σ β_i |n̂_i|
        (eq. C4): the robot lags the moved target, and a worst-case offset met with the bare
        margin leaves it short of S (default 0.25).
    margin_after : the press margin at a crossing whose boundary normal has been measured
        (joint units, ≥ 0); default a quarter of that crossing's first margin.
    press_time : T, s: the press acts for −T < t − t_s < T/4, fully from t_s − T/2 to
        t_s (eq. C5, :func:`press_window`); default, per crossing, eq. (C8):
        T = max(2/√λ_min(K_p), SPAN·√(2m/a)), a the reference's normal acceleration away
        from S at t_s: the longer of two time constants of the slowest PD mode (what the loop
        needs to carry the robot the margin) and a share of the time the target moved by m
        stays beyond S. Given, every crossing uses it.
    estimate_offsets : measure and correct the normal offset at each crossing (default
        True); False keeps the press only.
    blend_s : s over which a new estimate is blended into the readings (≥ 0; default 0.05).

    The press acts at the reference's type 2 crossings only; an LPJTS contact is left to
    the singular CTC. ``offset_estimate`` is the current b̂ (n,), ``measurements`` the list
    of what each crossing window measured.
    """

    name = "crossing"
    compiled_kind = "crossing"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, reference, kp, kd, offset_bound=0.0, offsets=None,
                 margin_after=None, press_time=None, estimate_offsets=True, blend_s=0.05,
                 allowance=ALLOWANCE, **singular):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        n = mechanism.n_dof
        beta = real_array("offset_bound", offset_bound)
        try:
            beta = np.broadcast_to(beta, (n,)).astype(float)
        except ValueError:
            raise InputError(f"offset_bound must be a scalar or ({n},) of bounds >= 0 (joint "
                             f"units), got {offset_bound!r}") from None
        if np.any(beta < 0):
            raise InputError(f"offset_bound must be >= 0 (joint units), got {offset_bound!r}")
        self.offset_bound = beta
        self.offsets = (np.zeros(n) if offsets is None
                        else real_array("offsets", offsets, (n,)).astype(float))
        self.margin_after = (None if margin_after is None else
                             real("margin_after", margin_after, lo=0.0, what=" >= 0 (joint units)"))
        self.blend_s = real("blend_s", blend_s, lo=0.0, what=" >= 0 s")
        self.allowance = real("allowance", allowance, lo=0.0, hi=10.0, what=" in [0, 10]")
        if not isinstance(estimate_offsets, (bool, np.bool_)):
            raise InputTypeError(f"estimate_offsets must be True or False, got {estimate_offsets!r}")
        self.estimate_offsets = bool(estimate_offsets)
        #: the loop's floor of eq. (C8): two time constants of the slowest PD mode
        self.loop_time = 2.0 / np.sqrt(np.linalg.eigvalsh(gain_matrix("kp", kp, n)).min())
        self.press_time = (None if press_time is None else
                           real("press_time", press_time, lo=0.0, lo_open=True, what=" > 0 s"))
        # the crossings before the base constructor: the C twin it builds reads them
        self.model, self.reference = mechanism, reference
        self._crossings = (self._type2_crossings(np.asarray(mechanism.x_weights, float))
                           if hasattr(reference, "sample") else [])
        super().__init__(mechanism, reference, kp, kd, **singular)

    def _type2_crossings(self, W):
        """[(t_s, q_s, n̂, first margin, Q, T)] of the reference's type 2 crossings."""
        out = []
        kind = getattr(self.reference, "kind", "type2")
        if kind != "type2":
            return out
        wm = getattr(self.reference, "working_mode", self.model.working_mode_default)
        for c in getattr(self.reference, "crossings", ()):
            s = self.reference.state(c.t_s)
            nrm = outward_normal(self.model, s, W)
            first = (1.0 + self.allowance) * press_margin(nrm, self.offset_bound)
            # the points S is fitted at: about the offsets' size (a few mrad / mm at least)
            scale = max(2.0 * float(np.max(self.offset_bound)), 3e-3)
            Q = boundary_curvature(self.model, s.x, wm, nrm, scale)
            T = self.press_time
            if T is None:
                a = approach_acceleration(self.reference, c.t_s, s.qa, nrm, Q)
                T = max(self.loop_time, SPAN * np.sqrt(2 * first / a) if a > 0 else 0.0)
            out.append((float(c.t_s), np.asarray(s.qa, float).copy(), nrm, first, Q, float(T)))
        return out

    def reset(self):
        """Forget runs: b̂ back to ``offsets``, every crossing unmeasured."""
        super().reset()
        self._bhat = self.offsets.copy()
        self._blend = None             # (t of the new estimate, old b̂, new b̂)
        self._measured = []            # unit normals measured so far
        self._window = None            # [crossing index, γ_max, last t]
        self.measurements = []

    @property
    def offset_estimate(self) -> np.ndarray:
        """b̂ (n,): the offsets the readings are corrected by (known + measured); the C
        twin's own on the C backend (``measurements`` is kept by the numpy path only)."""
        if self._fast is not None:
            return self._fast.c.offset_estimate()
        return (self._blend[2] if self._blend is not None else self._bhat).copy()

    @property
    def crossing_normals(self) -> np.ndarray:
        """(K, n): the outward normal n̂ of S at each of the reference's K type 2 crossings
        (eq. C3), in their order."""
        return np.array([c[2] for c in self._crossings]).reshape(len(self._crossings), self.n)

    @property
    def press_margins(self) -> np.ndarray:
        """(K,): each crossing's first press margin m (eq. C4), joint units."""
        return np.array([c[3] for c in self._crossings])

    def _correction(self, t):
        if self._blend is None:
            return self._bhat
        t1, old, new = self._blend
        f = 1.0 if self.blend_s == 0 else min(max((t - t1) / self.blend_s, 0.0), 1.0)
        if f >= 1.0:
            self._bhat, self._blend = new, None
            return new
        return old + f * (new - old)

    def _nearest(self, t):
        return min(range(len(self._crossings)), key=lambda k: abs(t - self._crossings[k][0]))

    def _margin(self, k):
        _, _, nrm, first, _, _ = self._crossings[k]
        if any(abs(nrm @ m) >= SAME_NORMAL for m in self._measured):
            return 0.25 * first if self.margin_after is None else self.margin_after
        return first

    def _close_window(self, t):
        k, gmax, _ = self._window
        self._window = None
        _, _, nrm, first, _, _ = self._crossings[k]
        record = {"crossing": k, "t": float(t), "gamma": float(gmax), "normal": nrm.tolist()}
        if self.estimate_offsets and np.isfinite(gmax):
            # the robot cannot stand outside S: γ beyond the whole offset range is not a
            # contact but a disturbance; keep the estimate inside the bound box's range
            g = float(np.clip(gmax, -first, first)) if first > 0 else float(gmax)
            old = self._correction(t)
            self._blend = (float(t), old.copy(), old + g * nrm)
            self._measured.append(nrm)
            record["update"] = g
        self.measurements.append(record)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        qa = qa - self._correction(t)
        self._shift = self._press(t, qa, desired) if self._crossings else None
        try:
            return super()._torque(t, qa, qa_dot, desired, qt_ddot)
        finally:
            self._shift = None

    def _press(self, t, qa, desired):
        """The target's shift m φ n̂ (eq. C5) at t, or None outside every crossing window;
        keeps the window's largest excursion γ (eq. C6) and closes a window that ended."""
        k = self._nearest(t)
        t_s, q_s, nrm, _, Q, T = self._crossings[k]
        phi = press_window(t - t_s, T)
        if self._window is not None and (phi == 0.0 or self._window[0] != k):
            self._close_window(self._window[2])
        if phi == 0.0:
            return None
        kin = self.model.kinematics(desired)
        U, _, _ = np.linalg.svd(kin.A / self._W)
        n_t = kin.B.T @ U[:, -1]
        nn = np.linalg.norm(n_t)
        n_t = nrm if nn == 0 else (n_t / nn if n_t @ nrm >= 0 else -n_t / nn)
        gamma = boundary_excursion(qa - q_s, nrm, Q)
        if self._window is None:
            self._window = [k, gamma, t]
        else:
            self._window[1] = max(self._window[1], gamma)
            self._window[2] = t
        return self._margin(k) * phi * n_t

    _shift = None

    def _aux(self, qa, qa_dot, desired, qt_ddot):
        """Eq. (C5): eq. (55) with the target moved by the press, q_t + m φ n̂."""
        if self._shift is None:
            return super()._aux(qa, qa_dot, desired, qt_ddot)
        return (qt_ddot + self.Kd @ (desired.qa_dot - qa_dot)
                + self.Kp @ (desired.qa + self._shift - qa))
