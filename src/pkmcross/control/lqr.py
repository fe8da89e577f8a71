"""A peer controller: the singularity-robust LQR of Bordalba, Porta and Ros (IROS 2018).

R. Bordalba, J. M. Porta, L. Ros, *A Singularity-Robust LQR Controller for Parallel Robots*,
IEEE/RSJ IROS 2018. Only the paper's abstract and introduction could be read while writing
this (a stored copy of its first page): they say the controller is a linear quadratic
regulator adapted to parallel robots, that it needs no inverse dynamics online, that it
stays stable at forward (type 2) singularities, and that it is shown on a five-bar crossing
singularities. Everything else below is a reconstruction, and the choices it makes are
ours (listed under *Assumptions*).

The law
-------
State: all joints and their rates, ``z = (qa, qd, x, q̇a, q̇d, ẋ)`` (the layout of
:class:`~pkmcross.plants.KKTPlant`), on the manifold F(z) = [Φ(q); Φ_q q̇] = 0 with
Φ_q = C = [[B, 0, A], [−Ja, −Jd, Jx]] (the rows of eqs. 1–2). C keeps full rank at a type 2
singularity (only A drops rank), so the tangent space ker F_z has dimension 2·n_dof there
too, and the forward dynamics (the KKT system of the Lagrangian, KKTPlant.accelerations)
stay well posed.

Offline, at each control instant t_k = t0 + k/rate of the horizon:

1. z*_k from the reference table; u*_k the torque :class:`SingularityCTC` returns at zero
   tracking error (the degeneracy-free inverse dynamic model, eqs. 18, 38, 43–45, 49–52).
2. A basis of ker F_z(z*_k): with T_q an orthonormal basis of ker C and
   G = ∂(C(q) q̇)/∂q, the tangent vectors are (T_q α, T_q β − C⁺ G T_q α). G T_q is exact by
   polarisation of the velocity-product terms (b, d) of eqs. (26)–(27):
   G w = [Γ(q̇ + w) − Γ(q̇ − w)]/4 for w ∈ ker C, Γ(v) = (b, d) at velocity v (Γ is
   quadratic in the rates, and C(q̇ ± w) = 0, so no finite-difference error enters).
   The basis is orthonormalised in the Bryson-scaled coordinates D z (D = diag(1/e_i),
   the expected errors) and rotated to the orthogonal matrix closest to the previous
   sample's (Procrustes), so it is continuous along the trajectory. Local coordinates
   ``y = P_k (z − z*_k)`` with ``P_k = Ũ_kᵀ D`` (2n, m); back to the manifold by Newton
   (:meth:`SingularityLQR.chart_inverse`).
3. The one-period map y_k → y_{k+1} under a zero-order-hold torque, linearised about
   (y = 0, u*_k) by central differences of the controller's own model's compiled KKT plant
   (:func:`pkmcross.model.forward_nb.rk4`): y_{k+1} ≈ A_k y_k + B_k δu_k + d_k, d_k the
   defect of the reference under the held torque (O(T²)).
4. A finite-horizon discrete LQR on that time-varying affine system, cost
   Σ_k (y_kᵀ Q_k y_k + δu_kᵀ R δu_k) + y_Nᵀ P_N y_N, by the backward Riccati recursion

       K_k = (R + B_kᵀ P_{k+1} B_k)⁻¹ B_kᵀ P_{k+1} A_k,
       P_k = Q_k + A_kᵀ P_{k+1} (A_k − B_k K_k),
       κ_k = (R + B_kᵀ P_{k+1} B_k)⁻¹ B_kᵀ (P_{k+1} d_k + s_{k+1}),
       s_k = (A_k − B_k K_k)ᵀ (P_{k+1} d_k + s_{k+1}),

   with the affine terms (κ, s) only when ``feedforward="zoh"`` (they correct u* for the
   zero-order hold; ``"ctc"`` keeps u* as is, d_k then acts as a disturbance).

Online, one matrix–vector product per step (plus the estimator)::

    τ = ū_k − K_k U_kᵀ (ẑ − z*_k),   ū_k = u*_k − κ_k,   clipped to ``torque_limit``.

The tables are flat arrays per control sample: :meth:`SingularityLQR.gains` gives
``(u_star (n,), K (n, 2n), U (m, 2n), z_star (m,))`` and :meth:`SingularityLQR.table_rows`
the (N, n + 2n² + 2nm + m) rows [ū, K row-major, U row-major, z*] a compiled twin can read.

Assumptions (what the paper's first page does not say)
-------------------------------------------------------
* Discrete time at the control period with the ZOH one-period map, not the
  continuous-time Riccati differential equation: it is exact for a sampled controller.
* The linearisation is of the controller's *model* (never the plant), Coulomb friction
  excluded from the derivatives: it enters as a feedforward at the reference rate
  f_C(q̇a*_k) (its derivative, fs/v_c near rest, is not a damping a controller can rely on).
* The reference is this project's criterion-respecting crossing reference, with u* from the
  degeneracy-free model of Six et al.; the original plans its own dynamically feasible
  trajectories (its u* comes from that planning).
* Full state: the original assumes all joints and rates are measured or estimated. Here
  only encoders exist, and the estimators of the other controllers are reused:
  ``"dgm"`` — :class:`~pkmcross.control.DGMEstimator` gives the full state, y = P_k (ẑ − z*);
  ``"desired"`` — the unmeasured joints are the reference's, as in the paper of Six et al.;
  since an actuated error with zero platform error is not a tangent vector, y is the
  least-squares tangent vector that fits the measured (qa, q̇a) error with weight 1 and
  the reference's (qd, x) with weight ``prior_weight`` μ: y = (Ũ_aᵀŨ_a + μ Ũ_uᵀŨ_u)⁻¹
  Ũ_aᵀ D_a e_a. μ → 0 is the first-order DGM (singular at a type 2 singularity, where the
  encoders cannot see a platform motion with locked actuators); μ = 1 the orthogonal
  projection of (qa, x*, ...) (it lets the feedback fade near the singularity); μ = 0.01
  keeps the measured error almost exact away from it and the gain bounded at it. It is
  folded into the U table (rows of unmeasured coordinates zero).

Defaults and why
----------------
* Bryson's rule in the scaled coordinates: Q = diag(1/e²) on z, so Q_k = I in y; expected
  errors e = 1° for every angle (qa, qd, platform angles), 1 mm for every length, and
  rate errors e·ω (ω = ``omega`` = 30 rad/s: the error the CTC's loop removes in 1/ω);
  R = diag(1/τ_e²) with τ_e,j = ω² e_qa,j M_jj, M the classical joint-space inertia at
  the start of the reference — the torque the CTC (kp = ω²) spends on an error e. With
  these numbers the LQR's loop sits near the CTC's bandwidth, so a comparison measures the
  structure of the two laws more than their gains: on the five-bar round trip, where
  1/κ(A) > 0.2, the closed-loop poles (log|eig(A_k − B_k K_k)|·rate) are −28 … −82 rad/s,
  the slowest −28 … −37, against the CTC's double pole at −30; on the 3-RPR crossing
  −4.6 … −1056 rad/s (its qd and platform-angle weights make some modes much faster).
* Terminal weight ``"dare"``: the infinite-horizon cost of holding the final sample (the
  discrete algebraic Riccati equation of its linearisation), so the gains do not roll off at
  the end of the horizon. Horizon: the reference's span (``horizon`` = its end time).

Offline cost: :attr:`SingularityLQR.offline` (seconds per stage, bytes of the online
tables). Five-bar round trip at 1 kHz (1,401 samples): 0.6–0.9 s on a 2-core machine,
0.78 MB of online tables (3.3 MB with the linearisation kept for inspection); 3-RPR
crossing (1,601 samples): 0.9 s, 1.9 MB (``benchmarks/bench_lqr.py``).
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from pkmcross.control.compiled import choose_backend
from pkmcross.control.controllers import JointController, SingularityCTC, gain_matrix
from pkmcross.control.diagnostics import (FLAG_ESTIMATE_PROJECTED, FLAG_HELD, FLAG_TORQUE_LIMIT,
                                          Diagnostics)
from pkmcross.control.estimators import DesiredEstimator, DGMEstimator
from pkmcross.core.checks import real, real_array
from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError, InputTypeError, NumericalError
from pkmcross.core.grid import control_grid
from pkmcross.deploy.backend import CStep
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.forward import compiled_params
from pkmcross.model.forward_nb import rk4
from pkmcross.model.idm import joint_space_classical
from pkmcross.model.mechanism import Mechanism, State, inv_cond

__all__ = ["SingularityLQR", "tangent_basis", "procrustes", "riccati"]


# ---------------------------------------------------------------------- building blocks
def procrustes(V: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """V R with R the orthogonal matrix minimising ‖V R − prev‖_F (V, prev: (m, r) with
    orthonormal columns): the basis of span V closest to ``prev``."""
    W, _, Zt = np.linalg.svd(V.T @ prev)
    return V @ (W @ Zt)


def tangent_basis(C: np.ndarray, GT: np.ndarray, Tq: np.ndarray) -> np.ndarray:
    """Tangent vectors (2m_q, 2r) of F(z) = [Φ(q); C(q) q̇] = 0 at a point: columns
    (T_q α, T_q β − C⁺ G T_q α) for unit α, β. C (m_c, m_q), ``GT`` = G T_q (m_c, r),
    T_q (m_q, r) a basis of ker C."""
    mq, r = Tq.shape
    V = np.zeros((2 * mq, 2 * r))
    V[:mq, :r] = Tq
    V[mq:, :r] = -np.linalg.pinv(C) @ GT
    V[mq:, r:] = Tq
    return V


def riccati(A, B, Q, R, P_end, d=None):
    """Backward Riccati recursion of the finite-horizon discrete LQR (module docstring).

    A (N, s, s), B (N, s, n), Q (N, s, s), R (n, n), P_end (s, s) the cost-to-go after the
    last transition, d (N, s) optional defects. Returns (K (N, n, s), kappa (N, n),
    P (N + 1, s, s)) with P[N] = P_end."""
    N, s, _ = A.shape
    n = B.shape[2]
    K = np.zeros((N, n, s))
    kap = np.zeros((N, n))
    P = np.zeros((N + 1, s, s))
    P[N] = P_end
    sv = np.zeros(s)
    for k in range(N - 1, -1, -1):
        Pn, Ak, Bk = P[k + 1], A[k], B[k]
        PB = Pn @ Bk
        H = R + Bk.T @ PB
        K[k] = np.linalg.solve(H, PB.T @ Ak)
        Acl = Ak - Bk @ K[k]
        Pk = Q[k] + Ak.T @ Pn @ Acl
        P[k] = 0.5 * (Pk + Pk.T)
        if d is not None:
            g = Pn @ d[k] + sv
            kap[k] = np.linalg.solve(H, Bk.T @ g)
            sv = Acl.T @ g
    return K, kap, P


def _state_vector(s: State) -> np.ndarray:
    return np.concatenate([s.qa, s.qd, s.x, s.qa_dot, s.qd_dot, s.x_dot])


class _Kin:
    """(C, Γ) of the model at a state: C = [[B, 0, A], [−Ja, −Jd, Jx]], Γ = (b, d). Uses
    the mechanism's compiled kinematics when it has them (the numpy path otherwise)."""

    def __init__(self, mechanism: Mechanism):
        self.m = mechanism
        self.n, self.nd = n, nd = mechanism.n_dof, mechanism.n_d
        self.spec = mk.spec(mechanism)
        self._mk = mk
        self._bufs = [np.empty(sh) for sh in ((n, n), (n, n), (nd, n), (nd, n), (nd, nd), (n,),
                                              (nd,))]

    def __call__(self, z):
        n, nd = self.n, self.nd
        mq = 2 * n + nd
        qa, qd, x = z[:n], z[n:n + nd], z[n + nd:mq]
        wa, wd, wx = z[mq:mq + n], z[mq + n:mq + n + nd], z[mq + n + nd:]
        if self.spec is not None:
            A, B, Jx, Ja, Jd, b, d = self._bufs
            self._mk.kin(self.spec[0], self.spec[1], np.ascontiguousarray(x),
                         np.ascontiguousarray(qa), np.ascontiguousarray(qd),
                         np.ascontiguousarray(wx), np.ascontiguousarray(wa),
                         np.ascontiguousarray(wd), A, B, Jx, Ja, Jd, b, d)
        else:
            k = self.m.kinematics(State(qa, qd, x, wa, wd, wx))
            A, B, Jx, Ja, Jd, b, d = k.A, k.B, k.Jx, k.Ja, k.Jd, k.b, k.d
        C = np.zeros((n + nd, mq))
        C[:n, :n], C[:n, n + nd:] = B, A
        C[n:, :n], C[n:, n:n + nd], C[n:, n + nd:] = -Ja, -Jd, Jx
        return C, np.concatenate([b, d]), A


def _without_coulomb(mechanism: Mechanism):
    """The model with its Coulomb friction (parameters named fs…) set to zero."""
    names = [nm for nm in getattr(mechanism, "dynamic_parameter_names", ()) if nm.startswith("fs")]
    return mechanism.scaled({nm: 0.0 for nm in names}) if names else mechanism


_UNIT_ERRORS = {"rad": np.radians(1.0), "m": 1e-3}


# ---------------------------------------------------------------------- the controller
class SingularityLQR(JointController):
    """Time-varying LQR on the tangent space of the state manifold (Bordalba et al. 2018;
    module docstring for the law, the assumptions and the defaults).

    Parameters
    ----------
    mechanism : the controller's own mechanism model (with compiled kernels: FiveBar, ThreeRPR,
        FiveBarDyad).
    reference : a :class:`~pkmcross.reference.Reference` (tabulated on the control grid).
    rate_hz : design control rate, Hz: the tables are on t0 + k/rate_hz and the gains are
        for that period. A loop at another rate runs too (zero-order hold of the gains
        between the design instants, :meth:`step`); build it at the loop's rate for the
        gains of the loop's period.
    omega : rad/s, sets the default rate errors (e·ω) and torque scale (ω² e M_jj).
    position_errors : (2n + n_d,) expected errors of (qa, qd, x) in their units (Bryson);
        default 1° per angle, 1 mm per length (joint_units / coordinate_units; qd angles).
    rate_errors : (2n + n_d,) expected rate errors; default position_errors·ω.
    torque_scale : (n,) expected feedback torque per actuator (N·m or N); default
        ω² e_qa,j M_jj (M: classical joint-space inertia at the reference's start).
    Q : None (Bryson: diag(1/e²) on z), an (m,) diagonal or an (m, m) PSD weight on z − z*;
        Q_k = U_kᵀ Q U_k must be positive definite on every tangent space.
    R : None (Bryson: diag(1/τ_e²)), scalar, (n,) or (n, n) positive definite.
    terminal : ``"dare"`` (default), or a weight on z like ``Q``, or a float c (c·Q).
    horizon : end time of the horizon, s (default the reference's end; after it the last
        sample's gains hold the final pose).
    feedforward : ``"zoh"`` (default: u* corrected for the zero-order hold by the affine
        Riccati terms) or ``"ctc"`` (u* as SingularityCTC returns it).
    eps, eps_s : thresholds of the degeneracy-free model giving u* (eqs. 39, 52); 0.1 for
        the five-bar, 0.05 for the 3-RPR crossing (see ``rpr_crossing``).
    estimator : ``"desired"`` or ``"dgm"`` (or an estimator object giving a full State).
    prior_weight : μ of the ``desired`` estimator's fit (module docstring), in (0, 1].
    model_dt : integration step of the model's KKT plant in the linearisation (default
        half the control period, at most 5e-4 s).
    fd_step : central-difference step in the scaled coordinates (1 = one expected error).
    table : a ReferenceTable of ``reference`` on this controller's grid (shared; optional).
    on_bad_input, torque_limit : as for the other controllers.

    Real time: the online tables exist from construction on, so every step on the grid
    already costs one row; :meth:`prepare` only checks its arguments.
    backend : ``"numpy"``, ``"c"`` (``"compiled"`` is the same) or None (the C step where
        it can run): the C library's online step (:class:`~pkmcross.deploy.backend.CStep`)
        on the same tables, either estimator.

    Raises
    ------
    InputTypeError (a TypeError) for a model that is not a Mechanism; InputError (a
    ValueError) for a bad option, a weight that is not positive definite on a tangent
    space, or a model without compiled kernels; NumericalError (an ArithmeticError) when
    the reference cannot be linearised (a non-finite one-period map), the Riccati
    recursion fails, or the default torque scale is not finite at the reference's start.
    """

    name = "lqr"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, reference, *, rate_hz=1000.0, omega=30.0, position_errors=None,
                 rate_errors=None, torque_scale=None, Q=None, R=None, terminal="dare",
                 horizon=None, feedforward="zoh", eps=0.1, eps_s=None, estimator="desired",
                 prior_weight=0.01, model_dt=None, fd_step=1e-4, table=None,
                 on_bad_input="raise", torque_limit=None, backend=None):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        if mk.spec(mechanism) is None:
            raise InputError(f"SingularityLQR linearises the compiled KKT plant of its model; "
                            f"{type(mechanism).__name__} has no kernels")
        if feedforward not in ("zoh", "ctc"):
            raise InputError(f"feedforward must be 'zoh' or 'ctc', got {feedforward!r}")
        self.rate_hz = real("rate_hz", rate_hz, lo=0.0, lo_open=True, what=" > 0 Hz")
        self.omega = real("omega", omega, lo=0.0, lo_open=True, what=" > 0 rad/s")
        self.prior_weight = real("prior_weight", prior_weight, lo=0.0, hi=1.0, lo_open=True)
        self.fd_step = real("fd_step", fd_step, lo=0.0, hi=1.0, lo_open=True)
        self.feedforward = feedforward
        self.eps = real("eps", eps, lo=0.0, hi=0.5, lo_open=True, hi_open=True)
        self.eps_s = self.eps if eps_s is None else real("eps_s", eps_s, lo=0.0, hi=0.5,
                                                          lo_open=True, hi_open=True)
        T = 1.0 / self.rate_hz
        self.model_dt = (min(T / 2, 5e-4) if model_dt is None else
                         real("model_dt", model_dt, lo=0.0, lo_open=True, what=" > 0 s"))
        super().__init__(mechanism, reference, estimator, on_bad_input, torque_limit, "numpy")
        n, nd = self.n, mechanism.n_d
        self.nd = nd
        self.mq = mq = 2 * n + nd
        self.m = 2 * mq
        # None: the C step with the desired estimator (the dgm estimator's LQR stays on
        # numpy unless asked: its diagnostics' y needs the estimated passive joints)
        can = isinstance(self.estimator, DesiredEstimator)
        chosen = choose_backend(self, backend if backend is not None or can else "numpy")
        self._build(table, horizon, position_errors, rate_errors, torque_scale, Q, R, terminal)
        if chosen == "c":          # the C library's online step (pkmcross.deploy)
            self._fast, self.backend = CStep(self, Diagnostics, (
                FLAG_HELD, FLAG_ESTIMATE_PROJECTED, FLAG_TORQUE_LIMIT)), "c"

    # ------------------------------------------------------------------ offline
    def _scales(self, position_errors, rate_errors):
        m = self.model
        nd, mq = self.nd, self.mq
        if position_errors is None:
            units = list(m.joint_units) + ["rad"] * nd + list(m.coordinate_units)
            pe = np.array([_UNIT_ERRORS.get(u, 1e-3) for u in units], float)
        else:
            pe = real_array("position_errors", position_errors, (mq,))
        re = pe * self.omega if rate_errors is None else real_array("rate_errors", rate_errors,
                                                                     (mq,))
        e = np.concatenate([pe, re])
        if np.any(e <= 0):
            raise InputError(f"expected errors must be > 0, got {e.tolist()}")
        return e

    def _weight(self, name, W, m):
        W = real_array(name, W)
        if W.ndim == 1 and W.shape == (m,):
            W = np.diag(W)
        if W.shape != (m, m):
            raise InputError(f"{name} must be ({m},) or ({m}, {m}), got shape {W.shape}")
        if not np.allclose(W, W.T, rtol=1e-12, atol=1e-12 * np.abs(W).max()):
            raise InputError(f"{name} must be symmetric")
        return W

    def _build(self, table, horizon, position_errors, rate_errors, torque_scale, Q, R, terminal):
        cost = {}
        t_start = time.perf_counter()
        model, ref = self.model, self.reference
        n, nd, mq, m = self.n, self.nd, self.mq, self.m
        r = 2 * n
        T = 1.0 / self.rate_hz
        t_end = ref.t_end if horizon is None else real(
            "horizon", horizon, lo=ref.t_start, hi=ref.t_end, lo_open=True,
            what=f" in ({ref.t_start:g}, {ref.t_end:g}] s")
        self.horizon = t_end
        tgrid = control_grid(ref, self.rate_hz, t_end)
        if table is None or not table.matches(tgrid):
            table = ref.tabulate(tgrid)
        self.table = table
        N = tgrid.size
        self.t0, self.N = float(tgrid[0]), N
        Z = np.hstack([table.qa, table.qd.reshape(N, nd), table.x, table.qa_dot,
                       table.qd_dot.reshape(N, nd), table.x_dot])
        self._z = np.ascontiguousarray(Z)
        cost["tabulate_s"] = time.perf_counter() - t_start

        # ---- scales (Bryson) and weights
        e = self._scales(position_errors, rate_errors)
        self.errors = e
        D, Dinv = 1.0 / e, e
        s0 = table.sample(0)[0]
        if torque_scale is None:
            Mj, _ = joint_space_classical(model.kinematics(s0), model.dynamics(s0), n)
            tau_e = self.omega**2 * e[:n] * np.abs(np.diag(Mj))
            if not np.all(np.isfinite(tau_e) & (tau_e > 0)):
                raise NumericalError("the default torque scale needs a regular start of the "
                                     f"reference (ω² e M_jj = {tau_e.tolist()}); pass "
                                     "torque_scale")
        else:
            tau_e = real_array("torque_scale", torque_scale, (n,))
            if np.any(tau_e <= 0):
                raise InputError(f"torque_scale must be > 0, got {tau_e.tolist()}")
        self.torque_scale = tau_e
        self.R = np.diag(1.0 / tau_e**2) if R is None else gain_matrix("R", R, n)
        Qz = None if Q is None else self._weight("Q", Q, m)

        # ---- feedforward: the degeneracy-free model at zero tracking error
        t1 = time.perf_counter()
        # (the default backend: the C step wherever it can, whatever the online law's; its
        # feedforward is the same to 1e-10, and on numpy the design takes 0.5 s more)
        ctc = SingularityCTC(model, ref, kp=self.omega**2, kd=2 * self.omega, eps=self.eps,
                             eps_s=self.eps_s, estimator="desired")
        uff = np.empty((N, n))
        for k in range(N):
            uff[k] = ctc.step(float(tgrid[k]), table.qa[k], table.qa_dot[k],
                              desired=table.sample(k))
        self._ctc = ctc
        nofs = _without_coulomb(model)
        fC = np.array([model.friction(w) - nofs.friction(w) for w in table.qa_dot])
        cost["feedforward_s"] = time.perf_counter() - t1

        # ---- tangent bases, continuous along the trajectory
        t1 = time.perf_counter()
        kin = _Kin(model)
        Ut = np.empty((N, m, r))        # orthonormal in D z
        ikA = np.empty(N)
        W = np.asarray(model.x_weights, float)
        prev = None
        for k in range(N):
            z = Z[k]
            C, _, Ak = kin(z)
            ikA[k] = inv_cond(Ak / W)
            Tq = np.linalg.svd(C)[2][n + nd:].T                    # ker C, (mq, n)
            GT = np.empty((n + nd, n))
            for j in range(n):
                zp, zm = z.copy(), z.copy()
                zp[mq:] += Tq[:, j]
                zm[mq:] -= Tq[:, j]
                GT[:, j] = (kin(zp)[1] - kin(zm)[1]) / 4.0            # polarisation
            V = D[:, None] * tangent_basis(C, GT, Tq)
            if prev is None:
                Va = V[np.r_[0:n, mq:mq + n]]                        # actuated rows
                if inv_cond(Va) > 1e-3:
                    V = V @ np.linalg.inv(Va)                        # y ≈ scaled qa, q̇a errors
            Uo = np.linalg.qr(V)[0]
            Uo = procrustes(Uo, V / np.linalg.norm(V, axis=0) if prev is None else prev)
            Ut[k] = Uo
            prev = Uo
        self._Ut = Ut
        self._Uphys = Dinv[None, :, None] * Ut              # tangent vectors, physical units
        self._P = np.transpose(Ut, (0, 2, 1)) * D[None, None, :]   # y = P (z − z*), (N, r, m)
        self._ikA = ikA
        cost["bases_s"] = time.perf_counter() - t1

        # ---- linearisation of the one-period map of the model's KKT plant (ZOH)
        t1 = time.perf_counter()
        # the model's forward dynamics without Coulomb friction (fed forward instead)
        kind, pp = compiled_params(nofs, 0.0)
        self.linearisation_model, self._fC = nofs, fC
        self._kind, self._pp = kind, pp
        A = np.empty((N, r, r))
        B = np.empty((N, r, n))
        dfx = np.empty((N, r))
        h = self.fd_step
        out_p, out_m = np.empty(m), np.empty(m)
        dt = self.model_dt
        for k in range(N):
            kn = min(k + 1, N - 1)
            z0 = Z[k]
            tau0 = uff[k] - fC[k]
            Pn = self._P[kn]
            for j in range(r):
                dz = h * self._Uphys[k][:, j]
                rk4(kind, pp, z0 + dz, tau0, T, dt, out_p)
                rk4(kind, pp, z0 - dz, tau0, T, dt, out_m)
                A[k][:, j] = Pn @ (out_p - out_m) / (2 * h)
            for i in range(n):
                du = np.zeros(n)
                du[i] = h * tau_e[i]
                rk4(kind, pp, z0, tau0 + du, T, dt, out_p)
                rk4(kind, pp, z0, tau0 - du, T, dt, out_m)
                B[k][:, i] = Pn @ (out_p - out_m) / (2 * du[i])
            rk4(kind, pp, z0, tau0, T, dt, out_p)
            dfx[k] = Pn @ self._wrap(out_p - Z[kn])
        bad = np.flatnonzero(~(np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
                               & np.isfinite(dfx).all(axis=1)))
        if bad.size:
            k = bad[0]
            raise NumericalError(f"the model's one-period map is not finite at "
                                 f"t={tgrid[k]:.4f} s (u* = {uff[k].tolist()} N·m): the "
                                 "reference cannot be linearised")
        self.A, self.B, self.d = A, B, dfx
        cost["linearisation_s"] = time.perf_counter() - t1

        # ---- weights on the tangent spaces, terminal weight, Riccati
        t1 = time.perf_counter()
        if Qz is None:
            Qy = np.broadcast_to(np.eye(r), (N, r, r)).copy()
        else:
            Qy = np.einsum("kmi,mn,knj->kij", self._Uphys, Qz, self._Uphys)
            ev = np.linalg.eigvalsh(Qy).min(axis=1)
            bad = np.flatnonzero(ev <= 0)
            if bad.size:
                raise InputError(f"Q is not positive definite on the tangent space at "
                                f"t={tgrid[bad[0]]:.4f} s (smallest eigenvalue {ev[bad[0]]:.3g})")
        self.Qy = Qy
        if isinstance(terminal, str):
            if terminal != "dare":
                raise InputError(f"terminal must be 'dare', a float or a weight on z, got "
                                f"{terminal!r}")
            P_end = self._dare(A[-1], B[-1], Qy[-1], self.R)
        elif np.ndim(terminal) == 0:
            c = real("terminal", terminal, lo=0.0, lo_open=True)
            P_end = c * Qy[-1]
        else:
            Wt = self._weight("terminal", terminal, m)
            P_end = self._Uphys[-1].T @ Wt @ self._Uphys[-1]
        self.terminal = terminal
        # transitions k → k+1 for k < N−1; the last sample's gain is the terminal's own
        try:
            K, kap, Pc = riccati(A[:-1], B[:-1], Qy[:-1], self.R, P_end,
                                 dfx[:-1] if self.feedforward == "zoh" else None)
        except np.linalg.LinAlgError as exc:
            raise NumericalError(f"the Riccati recursion failed ({exc}); largest |u*| "
                                 f"{np.abs(uff).max():.3g}, largest |B| "
                                 f"{np.abs(B).max():.3g}") from exc
        H = self.R + B[-1].T @ P_end @ B[-1]
        K_last = np.linalg.solve(H, B[-1].T @ P_end @ A[-1])
        self.K = np.concatenate([K, K_last[None]], axis=0)
        self.kappa = np.concatenate([kap, np.zeros((1, n))], axis=0)
        self.cost_to_go = Pc                          # (N, r, r): P_0 … P_{N−1} = P_end
        self.u_ff = uff
        self.u_star = uff - self.kappa
        cost["riccati_s"] = time.perf_counter() - t1

        # ---- the U table the online law multiplies with
        if isinstance(self.estimator, DesiredEstimator):
            self._U = self._desired_projection()
        else:
            self._U = np.ascontiguousarray(np.transpose(self._P, (0, 2, 1)))
        self._rows = self._pack()
        self._lean = isinstance(self.estimator, DesiredEstimator)
        meas = np.r_[0:n, mq:mq + n]
        # the desired estimator's law on (qa − qa*, q̇a − q̇a*) alone: K_k U_k[meas]ᵀ (n, 2n)
        self._Kc = np.ascontiguousarray(np.einsum("kij,kmj->kim", self.K, self._U[:, meas]))
        self._zc = np.ascontiguousarray(Z[:, meas])
        cost["total_s"] = time.perf_counter() - t_start
        cost["table_bytes"] = int(self._rows.nbytes)
        cost["all_arrays_bytes"] = int(sum(a.nbytes for a in (
            self._rows, self.A, self.B, self.d, self.cost_to_go, self._Ut, self._Uphys, self._P,
            self.Qy, self._z, self.K, self.u_star, self.u_ff)))
        cost["samples"] = N
        self.offline = cost

    def _dare(self, A, B, Q, R):
        from scipy.linalg import solve_discrete_are
        try:
            P = solve_discrete_are(A, B, Q, R)
        except (ValueError, np.linalg.LinAlgError):
            return Q.copy()
        return 0.5 * (P + P.T) if np.all(np.isfinite(P)) else Q.copy()

    def _desired_projection(self):
        """U_k with y = U_kᵀ e for e = (qa − qa*, 0, 0, q̇a − q̇a*, 0, 0): the regularised
        fit of the module docstring, folded into the table."""
        n, mq, m, r = self.n, self.mq, self.m, 2 * self.n
        meas = np.r_[0:n, mq:mq + n]
        Dm = 1.0 / self.errors[meas]
        mu = self.prior_weight
        U = np.zeros((self.N, m, r))
        for k in range(self.N):
            Ua = self._Ut[k][meas]                               # (2n, r)
            Mk = (1 - mu) * Ua.T @ Ua + mu * np.eye(r)           # Ũ_aᵀŨ_a + μ Ũ_uᵀŨ_u
            G = np.linalg.solve(Mk, Ua.T * Dm[None, :])          # (r, 2n)
            U[k][meas] = G.T
        return U

    def _pack(self):
        N, n, m, r = self.N, self.n, self.m, 2 * self.n
        return np.ascontiguousarray(np.hstack([self.u_star, self.K.reshape(N, n * r),
                                               self._U.reshape(N, m * r), self._z]))

    # ------------------------------------------------------------------ tables
    @property
    def row_layout(self) -> dict:
        """Offsets of :meth:`table_rows`: name → (start, stop, shape)."""
        n, m, r = self.n, self.m, 2 * self.n
        o = np.cumsum([0, n, n * r, m * r, m])
        return {"u_star": (o[0], o[1], (n,)), "K": (o[1], o[2], (n, r)),
                "U": (o[2], o[3], (m, r)), "z_star": (o[3], o[4], (m,))}

    def table_rows(self) -> np.ndarray:
        """(N, n + 2n² + 2nm + m) float rows, one per control sample: [ū, K (row-major),
        U (row-major), z*] (see :attr:`row_layout`)."""
        return self._rows

    def gains(self, k: int):
        """``(u_star (n,), K (n, 2n), U (m, 2n), z_star (m,))`` of control sample k (0 ≤ k <
        N; the law is τ = u_star − K Uᵀ (ẑ − z_star))."""
        k = int(k)
        if not 0 <= k < self.N:
            raise InputError(f"sample index must be in [0, {self.N}), got {k}")
        return self.u_star[k], self.K[k], self._U[k], self._z[k]

    def actuated_law(self):
        """``(u_star (N, n), Kc (N, n, 2n), zc (N, 2n))``: the ``desired`` estimator's law
        on the encoder errors alone, τ = u_star_k − Kc_k ((qa, q̇a) − zc_k), Kc_k = K_k U_kᵀ
        restricted to the measured rows (what :meth:`step` computes)."""
        return self.u_star, self._Kc, self._zc

    def copy(self) -> "SingularityLQR":
        """A controller sharing this one's (read-only) offline tables with its own
        estimator and torque state — e.g. one per trial of a batch, without a rebuild."""
        import copy as _copy
        new = _copy.copy(self)
        est = self.estimator
        if type(est) is DesiredEstimator:
            new.estimator = DesiredEstimator(self.model)
        elif type(est) is DGMEstimator:
            new.estimator = DGMEstimator(self.model, eps=est.eps)
        else:
            new.estimator = _copy.deepcopy(est)
        if self._fast is not None:       # its own C controller, the same rows
            new._fast = self._fast.copy_for(new)
        new.reset()
        return new

    def times(self) -> np.ndarray:
        """(N,) s: the control instants of the tables."""
        return self.table.t

    # ------------------------------------------------------------------ charts
    def _wrap(self, dz):
        """z differences with the passive-joint angles wrapped to (−π, π]."""
        n, nd = self.n, self.nd
        if nd:
            s = slice(n, n + nd)
            dz = dz.copy()
            dz[s] = (dz[s] + np.pi) % (2 * np.pi) - np.pi
        return dz

    def chart(self, k: int, z) -> np.ndarray:
        """Local coordinates y = P_k (z − z*_k) (2n,) of a full state z (m,)."""
        return self._P[k] @ self._wrap(np.asarray(z, float) - self._z[k])

    def constraint(self, z) -> np.ndarray:
        """F(z) = [closures h, h_a; C(q) q̇] of the model (zero on the state manifold)."""
        n, nd, mq = self.n, self.nd, self.mq
        z = np.asarray(z, float)
        h, ha = self.model.closures(z[n + nd:mq], z[:n], z[n:n + nd])
        C = _Kin(self.model)(z)[0]
        return np.concatenate([np.atleast_1d(h), np.atleast_1d(ha), C @ z[mq:]])

    def chart_inverse(self, k: int, y, tol: float = 1e-13, iters: int = 30) -> np.ndarray:
        """The state z on the manifold with P_k (z − z*_k) = y: Newton on
        [F(z); P_k (z − z*_k) − y] = 0 from z*_k + U_k y (F_z by central differences).
        Raises :class:`~pkmcross.core.errors.NumericalError` if it does not converge."""
        y = real_array("y", y, (2 * self.n,))
        z = self._z[k] + self._Uphys[k] @ y
        P = self._P[k]
        m = self.m
        for _ in range(iters):
            res = np.concatenate([self.constraint(z), P @ (z - self._z[k]) - y])
            if np.max(np.abs(res)) < tol:
                return z
            J = np.empty((res.size, m))
            for j in range(m):
                hj = 1e-7 * max(1.0, abs(z[j]))
                zp, zm = z.copy(), z.copy()
                zp[j] += hj
                zm[j] -= hj
                J[:-P.shape[0], j] = (self.constraint(zp) - self.constraint(zm)) / (2 * hj)
            J[-P.shape[0]:] = P
            z = z - np.linalg.solve(J, res)
        raise NumericalError(f"chart_inverse did not converge at k={k} in {iters} Newton "
                             f"steps (residual {np.max(np.abs(res)):.3g} > tol {tol:g})")

    def period_map(self, k: int, y, du) -> np.ndarray:
        """y_{k+1} of the model's one-period map from local coordinates y at sample k under
        the held torque u*_k + du (the map the Riccati recursion linearises; Coulomb
        friction as the feedforward f_C(q̇a*_k))."""
        z = self.chart_inverse(k, y)
        out = np.empty(self.m)
        tau = self.u_ff[k] - self._fC[k] + np.asarray(du, float)
        rk4(self._kind, self._pp, np.ascontiguousarray(z), tau, 1.0 / self.rate_hz,
            self.model_dt, out)
        kn = min(k + 1, self.N - 1)
        return self.chart(kn, out)

    # ------------------------------------------------------------------ online
    def prepare(self, rate_hz, t0=None, t_end=None):
        """The real-time entry of the other controllers (``JointController.prepare``):
        the LQR's tables are built at construction on its own grid t0 + k/rate_hz (the
        reference's start, the ``rate_hz`` it was built with), so there is nothing left to
        tabulate; returns ``self``. A loop at another rate or start is accepted: its steps
        between this controller's instants hold the gains of the sample before them
        (:meth:`step`).

        Raises :class:`~pkmcross.core.errors.InputError` (a ValueError) naming the value
        for a rate that is not a finite number > 0, a t0 that is not finite, or a t_end
        that is not finite or before t0; InputTypeError for a non-number."""
        real("rate_hz", rate_hz, lo=0.0, lo_open=True, what=" > 0 Hz")
        t0 = self.t0 if t0 is None else real("t0", t0, what=" of seconds")
        if t_end is not None:
            real("t_end", t_end, lo=t0, what=f" >= t0 = {t0:g} s")
        return self

    def hold_index(self, t):
        """``(k, on_table)`` for times t (scalar or (N,) array, s): the control sample
        whose gain K_k, feedforward ū_k and tangent map U_k act at t — the one at or before
        t (zero-order hold: k = ⌊(t − t0)·rate_hz⌋, an instant within 1e-6 of a period
        counting as on the grid), 0 before t0 and N − 1 after the last sample — and whether
        the reference's state at t is the table's z*_k (t on the grid, or outside
        [t0, t_{N−1}], where the end samples are held)."""
        scalar = np.ndim(t) == 0
        kf = (np.atleast_1d(np.asarray(t, float)) - self.t0) * self.rate_hz
        kr = np.rint(kf)
        grid = np.abs(kf - kr) <= 1e-6
        k = np.where(grid, kr, np.floor(kf))
        outside = (k < 0) | (k > self.N - 1)
        k = np.clip(k, 0, self.N - 1).astype(np.int64)
        on = grid | outside
        return (int(k[0]), bool(on[0])) if scalar else (k, on)

    def step(self, t, qa, qa_dot, desired=None) -> np.ndarray:
        """Joint torques τ (n,) at any time t (s) for encoder readings qa, q̇a.

        τ = ū_k − K_k U_kᵀ (ẑ − z*(t)) with k the sample at or before t
        (:meth:`hold_index`): between two control instants the gain and the feedforward
        of the earlier one are held — what a controller sampled at ``rate_hz`` applies —
        while the error is taken to the reference at t (z*(t) = z*_k on the grid; off it
        the loop's ``desired`` sample, else the reference sampled at t, as the CTC
        does). Before the reference's start and after the last sample the end samples
        are held (the CTC sees a reference at rest there: the same values when the
        horizon is the reference's end). So a loop at another rate than the LQR's design
        rate runs; its gains are still the ones designed for a period of 1/rate_hz.

        With the ``desired`` estimator and float arrays of the right shape this is the
        lean path τ = ū_k − K_k U_kᵀ e (U_kᵀ e read on the measured rows only; the C step
        with ``backend="c"``); otherwise, and for invalid input, :meth:`step_diag`."""
        if self._fast is not None:
            return self._fast.step(t, qa, qa_dot, desired)
        return self._step_numpy(t, qa, qa_dot, desired)

    def _step_numpy(self, t, qa, qa_dot, desired=None) -> np.ndarray:
        n = self.n
        if (self._lean and type(qa) is np.ndarray and type(qa_dot) is np.ndarray
                and qa.shape == (n,) and qa_dot.shape == (n,) and qa.dtype == np.float64
                and qa_dot.dtype == np.float64 and type(t) in (float, np.float64)
                and np.isfinite(t)):
            k, on = self.hold_index(t)
            if on:
                zc = self._zc[k]
                e = np.concatenate([qa, qa_dot]) - zc
                tau = self.u_star[k] - self._Kc[k] @ e
                if np.isfinite(tau).all():
                    if self.torque_limit is not None:
                        tau = np.clip(tau, -self.torque_limit, self.torque_limit)
                    self._last_tau = tau
                    return tau.copy()
        return self.step_diag(t, qa, qa_dot, desired)[0]

    def step_diag(self, t, qa, qa_dot, desired=None):
        """``(τ, Diagnostics)`` of :meth:`step` (with the LQR's ``k`` and ``y``). On the
        grid the reference sample comes from the controller's own table; off it from
        ``desired`` (the loop's sample at t) when given, else from the reference."""
        tau, d = super().step_diag(t, qa, qa_dot, (None, None) if desired is None else desired)
        if self._fast is not None and not d.held and isinstance(self.estimator, DesiredEstimator):
            # the C step's diagnostics have no k, y, u: the same tables give them
            k, zs = self._reference_state(d.t, desired)
            n, mq = self.n, self.mq
            e = np.zeros(self.m)
            e[:n] = np.asarray(qa, float) - zs[:n]
            e[mq:mq + n] = np.asarray(qa_dot, float) - zs[mq:mq + n]
            d.k, d.y = k, self._U[k].T @ e
            d.u = -self.K[k] @ d.y
            d.inv_kappa_A = float(self._ikA[k])    # the table's (C: the same, to rounding)
        return tau, d

    def _reference_state(self, t, desired):
        """(k, z*): the control sample whose gains act at t and the reference state there
        (the table's on the grid, else ``desired``'s or the reference's sample at t)."""
        k, on = self.hold_index(t)
        if on:
            return k, self._z[k]
        ds = self.reference.sample(t)[0] if desired is None or desired[0] is None \
            else desired[0]
        return k, _state_vector(ds)

    def _step_diag_numpy(self, t, qa, qa_dot, desired=None):
        return super()._step_diag_numpy(t, qa, qa_dot,
                                        (None, None) if desired is None else desired)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        k, on = self.hold_index(t)
        n, mq = self.n, self.mq
        if on:
            ds = None
            zs = self._z[k]
        else:
            ds = self.reference.sample(t)[0] if desired is None else desired
            zs = _state_vector(ds)
        if isinstance(self.estimator, DesiredEstimator):
            e = np.zeros(self.m)
            e[:n] = qa - zs[:n]
            e[mq:mq + n] = qa_dot - zs[mq:mq + n]
            s = None
        else:
            s = self.estimator.estimate(t, qa, qa_dot, self.table.sample(k)[0] if on else ds)
            e = self._wrap(_state_vector(s) - zs)
        y = self._U[k].T @ e
        du = -self.K[k] @ y
        d = Diagnostics(k=k, y=y, u=du, branch="lqr", inv_kappa_A=float(self._ikA[k]),
                        x_est=zs[n + self.nd:mq] if s is None else s.x,
                        x_dot_est=zs[mq + n + self.nd:] if s is None else s.x_dot)
        return self.u_star[k] + du, d


def __getattr__(name):
    if name == "LQRDiagnostics":
        warnings.warn("pkmcross.control.lqr.LQRDiagnostics is now "
                      "pkmcross.control.diagnostics.Diagnostics (also pkmcross.control."
                      "Diagnostics); the old name works for one release", DeprecationWarning,
                      stacklevel=2)
        return Diagnostics
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
