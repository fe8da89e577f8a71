"""The controllers' ``backend="c"``: a configured controller's step run by the C library.

:class:`CStep` is built by :class:`~pkmcross.control.JointController` for
``backend="c"`` (duck-typed: it reads the controller's attributes, see
:mod:`pkmcross.deploy.config`). The library is compiled on first use
(:func:`~pkmcross.deploy.build.build_library`; a clear error when there is no C compiler)
and the controller file is made in memory. A step at a control instant after
``ctrl.prepare(rate_hz)`` reads the C table (``pkm_step``); any other step — and every step
the loop hands a reference sample to — passes that sample (``pkm_step_desired``), so the
C backend gives the numpy torques at every time, not only on the grid.
"""

from __future__ import annotations

import copy

import numpy as np

from pkmcross.core.errors import NumericalError, refusal
from pkmcross.deploy import file as F
from pkmcross.deploy.binding import CController, Library
from pkmcross.deploy.build import build_library
from pkmcross.deploy.config import controller_data

__all__ = ["CStep", "BRANCH_NAMES"]

#: pkm_diagnostics branch codes → the controllers' branch names
BRANCH_NAMES = {0: "type2", 1: "lpjts", 2: "classical", 3: "pd", 4: "hold", 5: "lqr"}
#: a time on the control grid: within this many periods of a grid point (as the C library)
GRID_TOL = 1e-6


class CStep:
    """The C twin of a configured controller (``step``, ``step_diag``, ``reset``,
    ``tabulate``); ``make_diag(**fields)`` builds the controller's Diagnostics and
    ``flags`` = (held, projected, limited) their bits."""

    def __init__(self, owner, make_diag, flags):
        self.owner = owner
        self.make_diag, (self.F_HELD, self.F_PROJ, self.F_LIM) = make_diag, flags
        self.data = controller_data(owner)
        self.lib = Library.load(build_library([self.data.robot]))
        self.n, self.nd = owner.model.n_dof, owner.model.n_d
        self._grid = self._table = self._c = None
        if self.data.lqr_grid is not None:
            # SingularityLQR: its online tables and its reference rows on its own grid
            self.tabulate(owner.table, self.data.lqr_grid[0])
        self._nan_row = np.full(6 * self.n + 3 * self.nd, np.nan)
        #: t -> the reference's C row at t or None (set by the owner: a compiled sampler of
        #: its reference; None: the reference sampled in Python)
        self.sampler = None

    @property
    def c(self) -> CController:
        """The C controller: the loaded table's, else (no ``prepare`` or run yet; opened at
        first use, which a run that loads its own table skips) a one-row table of the
        reference's start — every step then passes its sample."""
        if self._c is None:
            t0 = float(getattr(self.owner.reference, "t_start", 0.0))
            self._open(1.0, t0, self._row(*self.owner.reference.sample(t0)))
        return self._c

    def _open(self, rate, t0, rows):
        self._bytes = F.encode(self.data, rate, t0, np.atleast_2d(rows))
        self._c = CController(self.lib, data=self._bytes)

    def copy_for(self, owner):
        """A twin for ``owner`` (a copy of this one's controller): the same library, data and
        table, its own C controller (its own estimator state and last torque)."""
        new = copy.copy(self)
        new.owner = owner
        if self._c is not None:
            new._c = CController(self.lib, data=self._bytes)
        return new

    def _row(self, s, qa_ddot):
        n, nd = self.n, self.nd
        r = np.zeros(6 * n + 3 * nd)
        r[0:n], r[n:2 * n], r[2 * n:3 * n] = s.qa, s.qa_dot, qa_ddot
        r[3 * n:4 * n], r[4 * n:5 * n] = s.x, s.x_dot
        r[6 * n:6 * n + nd], r[6 * n + nd:6 * n + 2 * nd] = s.qd, s.qd_dot
        return r

    def tabulate(self, table, rate_hz):
        """Load the reference table of ``prepare`` (rows at t0 + k/rate_hz). The LQR's is
        its own grid's, loaded once: a loop's table at another rate is not its (its steps
        there pass their reference sample, as off any grid)."""
        if self.data.lqr_grid is not None and self._grid is not None:
            return
        grid = (float(table.t[0]), float(rate_hz), len(table.t))
        if self._grid == grid and self._table is table:     # loaded already (a batch's
            self._c.reset()                                 # trials share one table)
            return
        self._open(rate_hz, grid[0], F.table_rows(table))
        self._grid, self._table = grid, table

    def reset(self):
        """Reset the C controller (estimator state, last torque)."""
        if self._c is not None:
            self._c.reset()

    def _readings(self, t, qa, qa_dot):
        """(t, qa, q̇a): as given when they are a real time and float arrays (n,), else
        checked by the owner; NaN for what it refuses (the C step then holds, and
        :meth:`_refused` names the problem)."""
        shape = (self.n,)
        if (type(t) in (float, int, np.float64) and type(qa) is np.ndarray
                and type(qa_dot) is np.ndarray and qa.dtype == np.float64
                and qa_dot.dtype == np.float64 and qa.shape == shape and qa_dot.shape == shape):
            return t, qa, qa_dot
        t_, q, qd, problems = self.owner._check(t, qa, qa_dot)
        nan = self._nan_row[:self.n]
        if problems:
            return float("nan"), nan, nan
        return t_, q, qd

    def _call(self, t, qa, qa_dot, desired):
        t, qa, qa_dot = self._readings(t, qa, qa_dot)
        if desired is not None and desired[0] is None:       # the LQR's "no sample given"
            desired = None
        tf = float(t)                               # a real number or NaN by now
        g = self._grid
        if desired is None and g is not None:
            s = (tf - g[0]) * g[1]
            k = round(s) if s == s and abs(s) < 1e15 else -1
            if 0 <= k < g[2] and abs(s - k) <= GRID_TOL:       # on the grid: the C table
                return self.c.step(tf, qa, qa_dot)
        row = None
        if desired is None and self.sampler is not None:      # compiled reference sampling
            row = self.sampler(tf)
        if row is None:
            if desired is None and np.isfinite(tf):
                desired = self.owner.reference.sample(tf)
            row = self._row(*desired) if desired is not None else self._nan_row
        return self.c.step_desired(tf, np.ravel(qa), np.ravel(qa_dot), row)

    def step(self, t, qa, qa_dot, desired=None):
        """The torques (n,) of the C step at time t (s) for the readings qa, q̇a (rad or m,
        per s); a refused input is handled as the owner's ``on_bad_input`` says."""
        code, tau = self._call(t, qa, qa_dot, desired)
        if code != 0:
            return self._refused(code, t, qa, qa_dot, tau)[0]
        return tau

    def _refused(self, code, t, qa, qa_dot, tau):
        o = self.owner
        _, _, _, problems = o._check(t, qa, qa_dot)
        reason = "; ".join(map(str, problems)) or f"C step code {code}"
        if o.on_bad_input == "raise":
            raise refusal(problems) if problems else NumericalError(reason)
        return tau, self.make_diag(t=float("nan"), flags=self.F_HELD, branch="hold",
                                   reason=reason)

    def step_diag(self, t, qa, qa_dot, desired=None):
        """``(tau (n,), Diagnostics)`` of the C step, as the owner's ``step_diag``."""
        code, tau = self._call(t, qa, qa_dot, desired)
        if code != 0:
            return self._refused(code, t, qa, qa_dot, tau)
        g = self.c.diagnostics()
        x, xd = self.c.estimate()
        flags = (self.F_PROJ if int(g[7]) & 1 else 0) | (self.F_LIM if int(g[7]) & 2 else 0)
        return tau, self.make_diag(t=float(t), sigma=g[0], sigma_s=g[1], sigma_p=g[2],
                                   sigma_sp=g[3], inv_kappa_A=g[4], inv_kappa_Jd=g[5],
                                   branch=BRANCH_NAMES[int(g[6])], flags=flags, x_est=x,
                                   x_dot_est=xd, u=self.c.auxiliary(), criterion_residual=g[9])
