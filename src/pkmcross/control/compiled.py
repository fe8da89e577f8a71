"""The ``"compiled"`` backend of the controllers: the same constructor arguments, the same
``step``/``step_diag``, computed by the numba kernels of :mod:`pkmcross.control.controllers_nb`.

A :class:`CompiledController` is built from a configured numpy controller (it reads its
gains, thresholds, options and model) and packs everything into two flat arrays, so a step
called from Python crosses the boundary once. The reference is sampled, in order of
preference, from a table on a fixed control grid (:meth:`CompiledController.tabulate`,
which also tabulates M and h for the ``desired`` estimator; called by the public
:meth:`~pkmcross.control.JointController.prepare` and by the loop), from its piecewise polynomial
(crossing references), or in Python (other references).
"""

from __future__ import annotations

import threading

import numpy as np

from pkmcross.control import controllers_nb as K
from pkmcross.control.diagnostics import BRANCHES, FLAG_HELD, Diagnostics
from pkmcross.core.errors import InputError, NumericalError, refusal
from pkmcross.model import mechanism_nb as mk
from pkmcross.reference import crossing_nb as RK

__all__ = ["choose_backend", "make_impl", "CompiledController", "CompiledLQR", "kernels_available"]

_F8 = np.dtype(np.float64)
#: tabulated model terms along a reference, shared by the controllers of a batch (same
#: table object, rate and configuration): key → (table, rows); the oldest entries go first
_TERMS: dict = {}
_TERMS_MAX = 8
_TERMS_LOCK = threading.Lock()


def kernels_available(ctrl) -> bool:
    """Whether ``ctrl`` can run compiled: its model has kernels and its estimator is one of
    the built-in ones."""
    est = getattr(ctrl, "estimator", None)
    return (mk.spec(ctrl.model) is not None
            and getattr(est, "name", None) in ("desired", "dgm")
            and type(est).__module__.startswith("pkmcross."))


def choose_backend(ctrl, backend):
    """The backend a controller runs on: ``backend`` when it can (``"compiled"`` needs
    kernels for the controller's mechanism and estimator), ``"compiled"`` where available
    for None, else ``"numpy"``.

    Raises ``InputError`` for an unknown backend or a compiled one without kernels."""
    if backend not in (None, "numpy", "compiled"):
        raise InputError(f"backend must be 'numpy', 'compiled' or None, got {backend!r}")
    avail = kernels_available(ctrl)
    if backend == "compiled" and not avail:
        raise InputError(f"backend='compiled' needs kernels for {type(ctrl.model).__name__} and "
                        "a built-in estimator ('desired' or 'dgm'); use backend='numpy'")
    return backend or ("compiled" if avail else "numpy")


def make_impl(ctrl):
    """The compiled implementation of controller ``ctrl`` (a :class:`CompiledController`)."""
    return CompiledController(ctrl)


def pack_sample(state, qa_ddot, n, nd, out=None):
    """The kernel layout of a reference sample (x, ẋ, qa, q̇a, q̈a, qd, q̇d)."""
    out = np.empty(RK.sample_size(n, nd)) if out is None else out
    out[0:n], out[n:2 * n] = state.x, state.x_dot
    out[2 * n:3 * n], out[3 * n:4 * n], out[4 * n:5 * n] = state.qa, state.qa_dot, qa_ddot
    out[5 * n:5 * n + nd], out[5 * n + nd:5 * n + 2 * nd] = state.qd, state.qd_dot
    return out


def pack_table(table, n, nd):
    """(N, sample_size) rows of a ReferenceTable."""
    return np.ascontiguousarray(np.hstack([table.x, table.x_dot, table.qa, table.qa_dot,
                                           table.qa_ddot, table.qd.reshape(len(table), nd),
                                           table.qd_dot.reshape(len(table), nd)]), dtype=float)


class CompiledController:
    """Compiled twin of a configured :class:`~pkmcross.control.JointController`."""

    def __init__(self, owner):
        self.owner = owner
        m = owner.model
        self.n, self.nd = n, nd = m.n_dof, m.n_d
        mid, mp = mk.spec(m)
        kind = {"singular": K.KIND_SINGULAR, "classical": K.KIND_CLASSICAL,
                "pd": K.KIND_PD}.get(getattr(owner, "compiled_kind", None))
        if kind is None:
            raise InputError(f"no compiled backend for {type(owner).__name__}")
        scal = np.zeros(K.F_SCALARS)
        if kind == K.KIND_SINGULAR:
            scal[K.F_EPS], scal[K.F_EPS_S] = owner.eps, owner.eps_s
            scal[K.F_EPS_P], scal[K.F_EPS_SP] = owner.eps_p, owner.eps_sp
        scal[K.F_RCOND] = 1e-13
        scal[K.F_RCOND_CLASSIC] = getattr(owner, "rcond", 1e-12)
        est_eps = getattr(owner.estimator, "eps", 0.1)
        scal[K.F_EST_EPS] = est_eps
        v = getattr(owner, "v", None)
        lim = owner.torque_limit
        blocks = [scal, mp, owner.Kp.ravel(), owner.Kd.ravel(),
                  np.zeros(n) if v is None else np.asarray(v, float),
                  np.zeros(n) if lim is None else lim, np.asarray(m.x_weights, float),
                  np.zeros(K.est_size(n, nd))]
        offs = np.cumsum([0] + [b.size for b in blocks])
        self.F = np.ascontiguousarray(np.concatenate(blocks), dtype=float)
        I = np.zeros(K.I_SIZE, np.int64)
        I[K.I_KIND], I[K.I_MID], I[K.I_N], I[K.I_ND] = kind, mid, n, nd
        I[K.I_EST] = 1 if owner.estimator.name == "dgm" else 0
        I[K.I_FORM] = 1 if getattr(owner, "lpjts_form", "eq20") == "eq24" else 0
        I[K.I_ROWSCALE] = 1 if getattr(owner, "row_scale", "paper") == "matched" else 0
        I[K.I_HAS_V] = v is not None
        I[K.I_HAS_LIM] = lim is not None
        I[K.I_WEIGHTED] = not np.all(np.asarray(m.x_weights) == 1.0)
        I[K.I_OFF_MP], I[K.I_NP] = offs[1], mp.size
        I[K.I_OFF_KP], I[K.I_OFF_KD] = offs[2], offs[3]
        I[K.I_OFF_V], I[K.I_OFF_LIM], I[K.I_OFF_W], I[K.I_OFF_EST] = offs[4:8]
        self.I = I
        self._est = slice(offs[7], offs[8])
        self._tau = np.zeros(n)
        self._dg = np.zeros(K.diag_size(n))
        self._des = np.zeros(RK.sample_size(n, nd))
        self._des1 = np.zeros((1, RK.sample_size(n, nd)))
        self._t1 = np.zeros(1)
        self._qdd1 = np.zeros((1, nd))
        self._empty = np.zeros(0)
        self._width = RK.sample_size(n, nd)
        self._wm = np.asarray(owner.reference.working_mode if hasattr(owner.reference,
                              "working_mode") else np.ones(n), dtype=float)
        pp = getattr(owner.reference, "piecewise_polynomial", None)
        if pp is not None and getattr(owner.reference, "mechanism", None) is not None \
                and mk.spec(owner.reference.mechanism) is not None \
                and type(owner.reference.mechanism) is type(m):
            self._breaks, self._coefs, self._rest = (np.ascontiguousarray(a, dtype=float)
                                                     for a in pp())
            # the reference's own mechanism samples it (it may differ from the model)
            self._ref_p = mk.spec(owner.reference.mechanism)[1]
            self._unwrap = owner.reference.joint_unwrap_guide() is not None
        else:
            self._breaks, self._coefs = np.zeros(1), np.zeros((0, 6, n))
            self._rest = np.zeros((1, n + 1))
            self._ref_p = np.zeros(1)
            self._unwrap = False
        self._tab = np.zeros((0, RK.sample_size(n, nd)))
        self._tab_t0, self._tab_rate = 0.0, 1.0
        self._shape = (n,)
        self._last = np.zeros(n)

    # ------------------------------------------------------------------ state
    def reset(self):
        """Forget the previous step (estimator state and held torque)."""
        self.F[self._est] = 0.0
        self._last = np.zeros(self.n)

    def tabulate(self, table, rate_hz):
        """Use the samples of ``table`` (a ReferenceTable on the grid t0 + k/rate_hz) for
        steps on that grid, and, with the ``desired`` estimator, their model terms (M, h
        depend on time only then). Returns the rows the compiled loop reads. The public
        entry is :meth:`~pkmcross.control.JointController.prepare`."""
        n, nd = self.n, self.nd
        rows = pack_table(table, n, nd)
        if self.I[K.I_EST] == 0 and self.I[K.I_KIND] == K.KIND_SINGULAR:
            key = (id(table), float(rate_hz), self.I.tobytes(), self.F.tobytes())
            hit = _TERMS.get(key)
            if hit is not None and hit[0] is table:
                rows = hit[1]
            else:
                w = rows.shape[1]
                full = np.zeros((rows.shape[0], w + K.tab_width(n)))
                full[:, :w] = rows
                bad = K.tabulate_terms(self.I, self.F, np.ascontiguousarray(table.t, float),
                                       full, w)
                if bad >= 0:
                    raise NumericalError(f"the reference sample at t={table.t[bad]:g} s gives "
                                         "a non-finite model")
                rows = full
                with _TERMS_LOCK:
                    _TERMS[key] = (table, rows)
                    while len(_TERMS) > _TERMS_MAX:
                        _TERMS.pop(next(iter(_TERMS)))
        self._tab = np.ascontiguousarray(rows)
        self._tab_t0, self._tab_rate = float(table.t[0]), float(rate_hz)
        return self._tab

    # ------------------------------------------------------------------ stepping
    def _fast_ok(self, t, qa, qa_dot):
        return (type(qa) is np.ndarray and type(qa_dot) is np.ndarray and qa.dtype == _F8
                and qa_dot.dtype == _F8 and qa.shape == self._shape and qa_dot.shape == self._shape
                and qa.flags.c_contiguous and qa_dot.flags.c_contiguous
                and type(t) in (float, int, np.float64))

    def _sample(self, t, desired):
        """(des, mh row, use_tab) for a step at t; None when the reference must be sampled
        in Python."""
        n, nd = self.n, self.nd
        if desired is not None:
            return pack_sample(desired[0], desired[1], n, nd, self._des), self._empty, False
        tab = self._tab
        if tab.shape[0]:
            kf = (t - self._tab_t0) * self._tab_rate
            k = round(kf)
            if abs(kf - k) < 1e-6 and 0 <= k < tab.shape[0]:
                w = self._width
                return tab[k, :w], tab[k, w:], tab.shape[1] > w
        if self._coefs.shape[0]:
            self._t1[0] = t
            if RK.sample_rows(self.I[K.I_MID], self._ref_p, n, nd, self._wm, self._breaks,
                             self._coefs, self._rest, self._t1, self._des1, self._qdd1) < 0:
                if self._unwrap:              # the IGM's joints onto the continuous branch
                    q = self._des1[:, 2 * n:3 * n]
                    q[:] = self.owner.reference.unwrap_joints(self._t1, q)
                return self._des1[0], self._empty, False
        desired = self.owner.reference.sample(float(t))
        return pack_sample(desired[0], desired[1], n, nd, self._des), self._empty, False

    def _call(self, t, qa, qa_dot, desired):
        des, mh, use_tab = self._sample(t, desired)
        return K.control_step(self.I, self.F, float(t), qa, qa_dot, des, mh, use_tab, self._tau,
                              self._dg, self._empty)

    def _hold(self, t, reason):
        return self._last.copy(), Diagnostics(t=t, flags=FLAG_HELD, branch="hold", reason=reason)

    def step(self, t, qa, qa_dot, desired=None):
        """Joint torques τ (n_dof,) of one step, as the owner's
        :meth:`~pkmcross.control.controllers.JointController.step`: the kernel on valid input,
        the checked path (:meth:`step_diag`) otherwise."""
        if not self._fast_ok(t, qa, qa_dot):
            return self.step_diag(t, qa, qa_dot, desired)[0]
        st = self._call(t, qa, qa_dot, desired)
        if st == 0:
            tau = self._tau.copy()
            self._last = tau
            return tau
        return self.step_diag(t, qa, qa_dot, desired)[0]

    def step_diag(self, t, qa, qa_dot, desired=None):
        """``(τ, Diagnostics)`` of one step, as the owner's ``step_diag``: invalid input raises
        ``InputError`` or holds the previous torque (``on_bad_input``)."""
        owner = self.owner
        t_, qa_, qad_, problems = owner._check(t, qa, qa_dot)
        if problems:
            if owner.on_bad_input == "raise":
                raise refusal(problems)
            return self._last.copy(), Diagnostics(t=t_, flags=FLAG_HELD, branch="hold",
                                                  reason="; ".join(map(str, problems)))
        try:
            st = self._call(t_, qa_, qad_, desired)
        except (ValueError, NumericalError) as e:   # the reference could not be sampled at t
            if owner.on_bad_input == "raise":
                raise
            return self._hold(t_, f"ValueError: {e}")
        if st != 0:
            return self._hold(t_, "non-finite torque" if st == 2 else "non-finite input")
        n = self.n
        dg = self._dg
        tau = self._tau.copy()
        self._last = tau
        v = K.D_VEC
        d = Diagnostics(t=t_, sigma=float(dg[K.D_SIGMA]), sigma_s=float(dg[K.D_SIGMA_S]),
                        sigma_p=float(dg[K.D_SIGMA_P]), sigma_sp=float(dg[K.D_SIGMA_SP]),
                        inv_kappa_A=float(dg[K.D_IKA]), inv_kappa_Jd=float(dg[K.D_IKJ]),
                        criterion_residual=float(dg[K.D_CRIT]), x_est=dg[v:v + n].copy(),
                        x_dot_est=dg[v + n:v + 2 * n].copy(), u=dg[v + 2 * n:v + 3 * n].copy(),
                        branch=BRANCHES[int(dg[K.D_BRANCH])], flags=int(dg[K.D_FLAGS]))
        return tau, d


class CompiledLQR(CompiledController):
    """Compiled twin of a :class:`~pkmcross.control.lqr.SingularityLQR` with the ``desired``
    estimator: its online law τ = ū_k − K_c,k((qa, q̇a) − z_c) read from rows of the
    offline tables (:func:`pkmcross.control.controllers_nb.lqr_step`). A row exists for
    every instant of the controller's grid and of the loop's (:meth:`tabulate`, any rate:
    the gains of the sample at or before the instant, z_c the reference there, as
    :meth:`SingularityLQR.step <pkmcross.control.lqr.SingularityLQR.step>`); a step at
    any other time runs the numpy law, which samples the reference."""

    def __init__(self, owner):       # its own layout: not CompiledController's
        self.owner = owner
        self.n, self.nd = n, nd = owner.n, owner.nd
        self._shape = (n,)
        u, Kc, zc = owner.actuated_law()
        N = u.shape[0]
        self._lqr = np.ascontiguousarray(np.hstack([u, Kc.reshape(N, 2 * n * n), zc,
                                                    np.asarray(owner._ikA, float)[:, None]]))
        lim = owner.torque_limit
        scal = np.zeros(K.F_SCALARS)
        self.F = np.ascontiguousarray(np.concatenate([scal, np.zeros(n) if lim is None else lim]))
        I = np.zeros(K.I_SIZE, np.int64)
        I[K.I_KIND], I[K.I_N], I[K.I_ND] = K.KIND_LQR, n, nd
        I[K.I_HAS_LIM], I[K.I_OFF_LIM] = lim is not None, K.F_SCALARS
        self.I = I
        self._width = RK.sample_size(n, nd)
        self._own, self._own_k = self._rows(owner.table)
        self._loop = None                          # (rows, k, t0, rate) of the loop's grid
        self._tau = np.zeros(n)
        self._dg = np.zeros(K.diag_size(n))
        self._empty = np.zeros(0)
        self._last = np.zeros(n)

    def _rows(self, table):
        """(rows, k): rows [reference sample | LQR row] for the instants of ``table`` (any
        grid) and the LQR sample k (N,) each uses: the gain and feedforward of the sample at
        or before the instant (zero-order hold; the first before t0, the last after the
        final sample: :meth:`~pkmcross.control.lqr.SingularityLQR.hold_index`); z_c is the
        LQR's z*_k where that is the reference at the instant, else the table's (qa, q̇a)."""
        o, n = self.owner, self.n
        k, on = o.hold_index(np.asarray(table.t, float))
        lq = self._lqr[k]
        off = ~on
        if np.any(off):
            zo = n + 2 * n * n
            lq[off, zo:zo + n] = table.qa[off]
            lq[off, zo + n:zo + 2 * n] = table.qa_dot[off]
        rows = np.ascontiguousarray(np.hstack([pack_table(table, self.n, self.nd), lq]))
        return rows, k

    def reset(self):
        """Forget the held torque."""
        self._last = np.zeros(self.n)

    def tabulate(self, table, rate_hz):
        """The rows the compiled loop reads for the samples of ``table`` (a ReferenceTable
        on the loop's grid t0 + j/rate_hz, any rate); kept for steps on that grid."""
        rows, k = self._rows(table)
        self._loop = (rows, k, float(table.t[0]), float(rate_hz))
        return rows

    def _row(self, t):
        """(row, k) of a step at t — from the loop's table when t is on its grid, else
        from the controller's own (t on its grid, or outside its span) — or None."""
        if self._loop is not None:
            rows, ks, t0, rate = self._loop
            jf = (t - t0) * rate
            j = round(jf)
            if abs(jf - j) <= 1e-6 and 0 <= j < rows.shape[0]:
                return rows[j], int(ks[j])
        k, on = self.owner.hold_index(t)
        if on:
            return self._own[k], k
        return None

    def _call(self, t, qa, qa_dot, desired=None):
        """Kernel status of a step at t (1 without a row: the caller runs the numpy law)."""
        hit = self._row(t)
        if hit is None:
            return 1
        row = hit[0]
        return K.control_step(self.I, self.F, float(t), qa, qa_dot, row[:self._width],
                              row[self._width:], True, self._tau, self._dg, self._empty)

    def step(self, t, qa, qa_dot, desired=None):
        """Joint torques τ (n_dof,) of one step of the tabulated LQR; off its grids the numpy
        law (see :meth:`step_diag`)."""
        if not self._fast_ok(t, qa, qa_dot) or not np.isfinite(t):
            return self.step_diag(t, qa, qa_dot, desired)[0]
        if self._call(t, qa, qa_dot) == 0:
            tau = self._tau.copy()
            self._last = tau
            return tau
        return self.step_diag(t, qa, qa_dot, desired)[0]

    def step_diag(self, t, qa, qa_dot, desired=None):
        """``(τ, Diagnostics)`` of one LQR step: the tabulated gains at or before ``t``; invalid
        input raises ``InputError`` or holds the previous torque (``on_bad_input``)."""
        owner = self.owner
        t_, qa_, qad_, problems = owner._check(t, qa, qa_dot)
        if problems:
            if owner.on_bad_input == "raise":
                raise refusal(problems)
            return self._last.copy(), Diagnostics(t=t_, flags=FLAG_HELD, branch="hold",
                                                  reason="; ".join(map(str, problems)))
        hit = self._row(t_)
        if hit is None:                        # off both grids: the numpy law at t
            tau, d = owner._step_diag_numpy(t_, qa_, qad_, desired)
            self._last = tau.copy()
            return tau, d
        row, k = hit
        if self._call(t_, qa_, qad_) != 0:
            return self._last.copy(), Diagnostics(t=t_, flags=FLAG_HELD, branch="hold",
                                                  reason="non-finite torque")
        n, dg = self.n, self._dg
        tau = self._tau.copy()
        self._last = tau
        v = K.D_VEC
        mq = owner.mq
        zo = self._width + n + 2 * n * n
        e = np.zeros(owner.m)
        e[:n], e[mq:mq + n] = qa_ - row[zo:zo + n], qad_ - row[zo + n:zo + 2 * n]
        d = Diagnostics(t=t_, k=k, y=owner._U[k].T @ e, branch="lqr",
                        inv_kappa_A=float(dg[K.D_IKA]), x_est=dg[v:v + n].copy(),
                        x_dot_est=dg[v + n:v + 2 * n].copy(), u=dg[v + 2 * n:v + 3 * n].copy(),
                        flags=int(dg[K.D_FLAGS]))
        return tau, d
