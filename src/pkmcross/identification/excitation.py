"""Excitation trajectories for identification: finite Fourier series in joint space (issue 24).

Each actuated joint follows (Swevers et al.'s periodic excitation, faded in and out)

    qa_j(t) = q0_j + w(t) Σ_{k=1..K} (a_jk sin(k ω_f t) + b_jk cos(k ω_f t)),   ω_f = 2π / T_f,

with w a quintic fade from 0 to 1 over ``fade_s`` at each end (the run starts and ends at
rest at q0). The platform follows by the DGM in one assembly mode (tracked by continuity),
ẋ = −A⁻¹B q̇a and ẍ = −A⁻¹(B q̈a + b) (eqs. 1, 26): a :class:`FourierReference` is a
:class:`~pkmcross.reference.Reference` every controller and simulation accepts.

:func:`design_excitation` chooses q0 (a regular pose of the working mode) and the
coefficients to minimise the condition number of the column-normalised base regressor
over one period, subject to: the DGM exists in the assembly mode, 1/κ(A) and 1/κ(J_d) stay
above ``min_inv_kappa`` (away from singularities), the type 1 margin above
``min_type1_margin`` (away from joint/stroke limits and leg singularities), the joint
excursion within ``amplitude``, the joint rates within ``max_rate`` (a random search,
then a Nelder–Mead polish, seeded).

Math only: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmcross.core.errors import InputError, NumericalError
from pkmcross.identification.estimate import MIN_SPEED
from pkmcross.identification.regressor import Regressor, pose_near, random_pose
from pkmcross.model.mechanism import State
from pkmcross.reference.base import Reference

__all__ = ["Design", "FourierReference", "check_excitation", "design_excitation"]


def _fade(t, T, fade):
    """w, ẇ, ẅ of the quintic fade-in over [0, fade] and fade-out over [T − fade, T]."""
    t = np.asarray(t, float)
    w = np.ones_like(t)
    wd = np.zeros_like(t)
    wdd = np.zeros_like(t)
    if fade <= 0:
        return w, wd, wdd
    for s, sign in ((t / fade, 1.0), ((T - t) / fade, -1.0)):
        m = s < 1
        u = np.clip(s[m], 0, 1)
        w[m] *= 10 * u**3 - 15 * u**4 + 6 * u**5
        # at most one of the fades is active at once (T ≥ 2 fade)
        wd[m] = sign * (30 * u**2 - 60 * u**3 + 30 * u**4) / fade
        wdd[m] = (60 * u - 180 * u**2 + 120 * u**3) / fade**2
    return w, wd, wdd


class FourierReference(Reference):
    """A joint-space Fourier excitation of ``mechanism`` (see the module docstring):
    q0 (n,), a, b (n, K) (joint units), period T_f (s), duration (s), fade (s), in
    ``working_mode`` (the IGM label, for the passive joints) and ``assembly_mode``."""

    kind = "type2"

    def __init__(self, mechanism, q0, a, b, period, duration, fade=0.5, assembly_mode=1,
                 working_mode=None, name="excitation", guide_dt=2e-3, x0=None):
        self.mechanism = mechanism
        self.q0 = np.asarray(q0, float)
        self.a = np.atleast_2d(np.asarray(a, float))
        self.b = np.atleast_2d(np.asarray(b, float))
        n = mechanism.n_dof
        if self.q0.shape != (n,) or self.a.shape != self.b.shape or self.a.shape[0] != n:
            raise InputError(f"q0 must be ({n},) and a, b ({n}, K), got {self.q0.shape}, "
                             f"{self.a.shape}, {self.b.shape}")
        for nm, v in (("period", period), ("duration", duration)):
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{nm} must be > 0 s, got {v!r}")
        if not (np.isfinite(fade) and 0 <= fade <= duration / 2):
            raise InputError(f"fade must lie in [0, duration/2 = {duration / 2:g}] s, got {fade!r}")
        self.period, self.duration, self.fade = float(period), float(duration), float(fade)
        self.assembly_mode = int(assembly_mode)
        self.working_mode = tuple(mechanism.working_mode_default if working_mode is None
                                  else working_mode)
        self.crossings = ()
        self.segments = ()
        self.name = name
        tg = np.arange(0.0, self.duration + guide_dt / 2, guide_dt)
        qg = self.joint(tg)[0]
        xg = np.empty_like(qg)
        #: the pose at q0 (the branch of the assembly mode nearest it, when it has several)
        self.x0 = None if x0 is None else np.asarray(x0, float)
        prev = self.x0
        for i, q in enumerate(qg):
            try:
                xg[i] = self._pose(q, prev)
            except (InputError, ValueError) as e:
                raise InputError(f"the excitation cannot be assembled at t = {tg[i]:.4f} s "
                                 f"(qa = {q.tolist()}): {e}") from None
            prev = xg[i]
        self._guide = (tg, xg)

    def _pose(self, qa, previous):
        """The pose at ``qa`` of the assembly mode's branch nearest ``previous``
        (:func:`~pkmcross.identification.regressor.pose_near`: continued when it can be)."""
        return pose_near(self.mechanism, qa, self.assembly_mode, previous)

    @property
    def t_start(self) -> float:
        return 0.0

    @property
    def t_end(self) -> float:
        return self.duration

    def joint(self, t):
        """(qa, q̇a, q̈a) of the series; scalar t → (n,), array (N,) → (N, n)."""
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, float))
        K = self.a.shape[1]
        w0 = 2 * np.pi / self.period
        k = np.arange(1, K + 1) * w0                          # (K,)
        s, c = np.sin(np.outer(t, k)), np.cos(np.outer(t, k))  # (N, K)
        F = s @ self.a.T + c @ self.b.T
        Fd = (c * k) @ self.a.T - (s * k) @ self.b.T
        Fdd = -(s * k**2) @ self.a.T - (c * k**2) @ self.b.T
        w, wd, wdd = (v[:, None] for v in _fade(t, self.duration, self.fade))
        q = self.q0 + w * F
        qd = wd * F + w * Fd
        qdd = wdd * F + 2 * wd * Fd + w * Fdd
        return (q[0], qd[0], qdd[0]) if scalar else (q, qd, qdd)

    def _joint_rows(self, x, v, a, qd=None, t=None):
        if t is None:
            raise InputError("a Fourier excitation's joint rows need their times")
        return self.joint(np.asarray(t, float))

    def cartesian(self, t):
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, float))
        key = tt.tobytes()
        hit = self.__dict__.get("_last_cartesian")
        if hit is not None and hit[0] == key:          # tabulate asks twice (pose, passive)
            x, v, acc = hit[1]
            return (x[0], v[0], acc[0]) if scalar else (x.copy(), v.copy(), acc.copy())
        q, qdot, qddot = self.joint(tt)
        m = self.mechanism
        tg, xg = self._guide
        x = np.empty_like(q)
        v = np.empty_like(q)
        acc = np.empty_like(q)
        for i in range(tt.size):
            guess = np.array([np.interp(tt[i], tg, xg[:, j]) for j in range(m.n_dof)])
            x[i] = self._pose(q[i], guess)
            qd_i = m.passive(x[i], q[i])
            A, B, _, _, _ = m.first_order(x[i], q[i], qd_i)
            v[i] = -np.linalg.solve(A, B @ qdot[i])
            kin = m.kinematics(State(q[i], qd_i, x[i], qdot[i], np.zeros(m.n_d), v[i]))
            acc[i] = -np.linalg.solve(A, B @ qddot[i] + kin.b)
        self.__dict__["_last_cartesian"] = (key, (x, v, acc))
        return (x[0], v[0], acc[0]) if scalar else (x.copy(), v.copy(), acc.copy())

    def planned_mode(self, t) -> np.ndarray:
        return np.full(np.atleast_1d(t).shape, self.assembly_mode, dtype=int)

    def to_json(self) -> dict:
        """The excitation as data (``kind`` "fourier"), enough to rebuild it."""
        return {"kind": "fourier", "name": self.name, "q0": self.q0.tolist(),
                "a": self.a.tolist(), "b": self.b.tolist(), "period": self.period,
                "duration": self.duration, "fade": self.fade,
                "assembly_mode": self.assembly_mode, "working_mode": list(self.working_mode),
                "x0": None if self.x0 is None else self.x0.tolist(),
                "units": {"q0": list(self.mechanism.joint_units), "period": "s",
                          "duration": "s", "fade": "s"}}

    @classmethod
    def from_json(cls, mechanism, data: dict) -> FourierReference:
        """The excitation of ``data`` (the dict of excitation.json) on ``mechanism``."""
        return cls(mechanism, data["q0"], data["a"], data["b"], data["period"],
                   data["duration"], data.get("fade", 0.5), data.get("assembly_mode", 1),
                   data.get("working_mode"), data.get("name", "excitation"),
                   x0=data.get("x0"))


@dataclass
class Design:
    """A designed excitation: its reference, the base regressor's condition number over
    one period, the margins met and the settings (with the seed)."""

    reference: FourierReference
    condition_number: float
    margins: dict
    config: dict


def check_excitation(reg: Regressor, q, qdot, qddot, assembly_mode, min_inv_kappa,
                     min_type1_margin, x0=None, min_speed=None):
    """(cost, margins) along samples (N, n) from the pose ``x0``. The cost is the condition
    number of the column-normalised regressor of the equations :func:`identify` would
    keep — those of joints moving at least ``min_speed`` (n,) (default none dropped) —
    times √(N n / equations kept): the standard deviations grow as 1/√(equations), so a
    design whose joints are mostly slow pays for it. It is inf when the DGM fails, the
    pose jumps (another branch), a margin is not met or fewer equations than parameters
    are kept; ``margins`` also reports ``usable_fraction``."""
    m = reg.mechanism
    rows, ik, t1 = [], [], []
    prev = x0
    for i in range(len(q)):
        try:
            s, kin, xdd, qdd, ikA, ikJ = reg.complete(q[i], qdot[i], qddot[i], assembly_mode,
                                                      prev)
        except (InputError, ValueError, np.linalg.LinAlgError):
            return np.inf, {"assembled": False}
        if prev is not None and np.linalg.norm((s.x - prev) * m.x_weights) > 0.05:
            return np.inf, {"assembled": False, "jump": True}
        prev = s.x
        ik.append(min(ikA, ikJ))
        t1.append(m.type1_margin(s.x, s.qa))
        rows.append(reg.rows(s, kin, qddot[i], xdd, qdd)[0])
    margins = {"assembled": True, "min_inv_kappa": float(min(ik)),
               "min_type1_margin": float(min(t1))}
    if margins["min_inv_kappa"] < min_inv_kappa or margins["min_type1_margin"] < min_type1_margin:
        return np.inf, margins
    W = np.vstack(rows)                                   # (N n, p), joint-major per sample
    keep = (np.ones(W.shape[0], bool) if min_speed is None else
            (np.abs(np.asarray(qdot, float)) >= np.asarray(min_speed, float)).ravel())
    margins["usable_fraction"] = float(keep.mean())
    W = W[keep]
    norms = np.linalg.norm(W, axis=0)
    if W.shape[0] < W.shape[1] or np.any(norms == 0):
        return np.inf, margins
    e = np.linalg.svd(W / norms, compute_uv=False)
    return float(e[0] / e[-1]) / np.sqrt(keep.mean()), margins


def _centre(reg, rng, assembly_mode, tries=400):
    """A regular pose of the working mode in ``assembly_mode``: the best of random ones
    by min(1/κ(A), 1/κ(J_d), type 1 margin)."""
    m = reg.mechanism
    box = m.bounding_box(pad=0.0)
    best, score = None, -1.0
    for _ in range(tries):
        pose = random_pose(m, rng, box)
        if pose is None:
            continue
        x, qa = pose
        try:
            if m.assembly_mode(x, qa) != assembly_mode:
                continue
            st = reg.complete(qa, np.zeros(m.n_dof), np.zeros(m.n_dof), assembly_mode, x)
        except (InputError, ValueError, np.linalg.LinAlgError):
            continue
        if np.linalg.norm(st[0].x - x) > 1e-6:
            continue
        sc = min(st[4], st[5], m.type1_margin(x, qa))
        if sc > score:
            best, score = (qa, x), sc
    if best is None:
        raise NumericalError(f"no regular pose found in assembly mode {assembly_mode:+d}")
    return best


def design_excitation(mechanism, duration: float, *, parameters=None, assembly_mode: int = 1,
                      harmonics: int = 5, period: float | None = None, amplitude=None,
                      max_rate=None, min_inv_kappa: float = 0.2,
                      min_type1_margin: float = 0.05, min_speed=None, fade: float = 0.5, samples: int = 80,
                      candidates: int = 60, polish: int = 200, seed: int = 0,
                      progress=None) -> Design:
    """Design an excitation of ``duration`` s (see the module docstring). ``amplitude``:
    the largest joint excursion from q0 (default 0.35 rad or 0.06 m per joint);
    ``max_rate``: the largest joint rate (default 3 rad/s or 0.2 m/s); ``period`` T_f
    (default min(5 s, duration − 2·fade)); ``samples`` per period where the constraints and
    the condition number are evaluated; ``candidates`` random draws then ``polish``
    Nelder–Mead evaluations; ``min_speed`` (n,): the equations of a joint slower than this
    do not count in the cost (:func:`check_excitation`; default :func:`identify`'s,
    0.05 rad/s or m/s). ``progress(fraction)`` is called as it goes."""
    from scipy.optimize import minimize
    if not (np.isfinite(duration) and duration > 2 * fade):
        raise InputError(f"duration must be > 2 × fade = {2 * fade:g} s, got {duration!r}")
    reg = Regressor(mechanism, parameters)
    m = mechanism
    n = m.n_dof
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    prism = np.array([u == "m" for u in m.joint_units])
    amp = np.where(prism, 0.06, 0.35) if amplitude is None else np.broadcast_to(
        np.asarray(amplitude, float), (n,))
    vmax = np.where(prism, 0.2, 3.0) if max_rate is None else np.broadcast_to(
        np.asarray(max_rate, float), (n,))
    T = min(5.0, duration - 2 * fade) if period is None else float(period)
    vmin = (np.array([MIN_SPEED.get(u, 0.05) for u in m.joint_units]) if min_speed is None
            else np.broadcast_to(np.asarray(min_speed, float), (n,)))
    K = int(harmonics)
    q0, x0 = _centre(reg, rng, assembly_mode)
    tt = np.linspace(0.0, T, samples, endpoint=False)
    k = np.arange(1, K + 1) * 2 * np.pi / T
    S, C = np.sin(np.outer(tt, k)), np.cos(np.outer(tt, k))

    def series(z):
        a = z[: n * K].reshape(n, K)
        b = z[n * K:].reshape(n, K)
        q = q0 + S @ a.T + C @ b.T
        qd = (C * k) @ a.T - (S * k) @ b.T
        qdd = -(S * k**2) @ a.T - (C * k**2) @ b.T
        return a, b, q, qd, qdd

    def cost(z):
        a, b, q, qd, qdd = series(z)
        over = max(np.max(np.abs(q - q0) / amp), np.max(np.abs(qd) / vmax)) / 0.95
        if over > 1:
            return 1e6 * over
        # 10 % stricter on the design grid, so that the whole run, sampled finer, meets them
        c, _ = check_excitation(reg, q, qd, qdd, assembly_mode, 1.1 * min_inv_kappa,
                                1.1 * min_type1_margin, x0, vmin)
        return c if np.isfinite(c) else 1e6

    best, best_c = None, np.inf
    for i in range(candidates):
        z = rng.normal(size=2 * n * K) / np.sqrt(np.repeat(np.arange(1, K + 1), 1)[None, :]
                                                 .repeat(2 * n, 0).ravel())
        a, b, q, qd, qdd = series(z)
        scale = 1.0 / max(np.max(np.abs(q - q0) / amp), np.max(np.abs(qd) / vmax)) * 0.9
        z = z * scale * rng.uniform(0.4, 1.0)
        c = cost(z)
        if c < best_c:
            best, best_c = z, c
        if progress:
            progress(0.5 * (i + 1) / candidates)
    if not np.isfinite(best_c) or best_c >= 1e6:
        raise NumericalError(f"no excitation met the constraints in {candidates} random draws "
                             f"(1/κ ≥ {min_inv_kappa:g}, type 1 margin ≥ {min_type1_margin:g}, "
                             f"excursion ≤ {amp.tolist()}, rate ≤ {vmax.tolist()}); relax them "
                             "(min_inv_kappa, min_type1_margin, amplitude, max_rate)")
    if polish:
        count = [0]

        def cb(_):
            count[0] += 1
            if progress:
                progress(0.5 + 0.5 * min(1.0, count[0] / max(polish / 2, 1)))
        r = minimize(cost, best, method="Nelder-Mead", callback=cb,
                     options={"maxfev": int(polish), "xatol": 1e-6, "fatol": 1e-3})
        if r.fun < best_c:
            best, best_c = r.x, float(r.fun)
    a, b, *_ = series(best)
    ref = FourierReference(m, q0, a, b, T, duration, fade, assembly_mode, x0=x0)
    # the whole run (the fades too) must meet the margins
    t_all = np.linspace(0.0, duration, max(200, int(duration * samples / T)))
    q, qd, qdd = ref.joint(t_all)
    c_all, margins = check_excitation(reg, q, qd, qdd, assembly_mode, min_inv_kappa,
                                      min_type1_margin, x0, vmin)
    if not np.isfinite(c_all):
        raise NumericalError(f"the designed excitation leaves the margins over the whole run "
                             f"({margins}); try another --seed")
    if progress:
        progress(1.0)
    config = dict(duration=float(duration), harmonics=K, period=T, amplitude=amp.tolist(),
                  max_rate=vmax.tolist(), min_inv_kappa=min_inv_kappa,
                  min_type1_margin=min_type1_margin, min_speed=vmin.tolist(), fade=fade, samples=samples,
                  candidates=candidates, polish=polish, seed=int(seed),
                  assembly_mode=int(assembly_mode), parameters=list(reg.names))
    return Design(ref, float(best_c), dict(margins, condition_number_whole_run=c_all), config)
