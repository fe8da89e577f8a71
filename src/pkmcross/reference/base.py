"""One reference interface for crossing (type 2) and contact (LPJTS) references.

A reference gives the platform motion x(t), ẋ(t), ẍ(t) (:meth:`Reference.cartesian`) and
the passive joints qd(t) and their rates (:meth:`Reference.passive`); the joint-space image
follows from the mechanism, generically (:meth:`Reference.joint`): the IGM, then eqs. (1)
and (26) solved with B (never with A), so it stays finite at type 2 singularities,

    q̇a = −B⁻¹ A ẋ,    q̈a = −B⁻¹ (A ẍ + b).

A simulation tabulates a reference once on its control grid (:meth:`Reference.tabulate`,
a :class:`ReferenceTable` that all trials of a study can share) and hands one row per
control period to the controller.

Math only: no I/O.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.model.mechanism import Mechanism, State

__all__ = ["TrajectoryError", "Crossing", "Reference", "ReferenceTable", "check_path"]


class TrajectoryError(InputError):
    """A motion that cannot cross as requested; the message names the offending value."""


@dataclass(frozen=True)
class Crossing:
    """A located crossing of a reference: time (s), platform point, the normalised
    criterion residual there (Table 1), the planned modes on either side (the sign of
    det A for a type 2 crossing, of det J_d for an LPJTS contact) and its segment."""

    t_s: float
    point: np.ndarray
    criterion_residual: float
    assembly_mode_before: int
    assembly_mode_after: int
    segment: int

    def to_json(self) -> dict:
        """Plain-data form (``trajectory.json``): instant (s), point (m), criterion residual
        (and as an angle, deg), the assembly modes before and after, the segment index."""
        return {"t_s": self.t_s, "point": np.asarray(self.point).tolist(),
                "criterion_residual": self.criterion_residual,
                "criterion_residual_deg": float(np.degrees(np.arcsin(min(1.0, self.criterion_residual)))),
                "assembly_mode_before": self.assembly_mode_before,
                "assembly_mode_after": self.assembly_mode_after, "segment": self.segment}


@dataclass(frozen=True)
class ReferenceTable:
    """A reference sampled on a time grid: every array has N rows.

    t (N,) s; x, x_dot, x_ddot (N, n_dof); qa, qa_dot, qa_ddot (N, n_dof); qd, qd_dot,
    qd_ddot (N, n_d); planned_mode (N,) int (the sign the crossing indicator should have).
    ``reference`` is the reference it samples.
    """

    reference: "Reference"
    t: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    x_ddot: np.ndarray
    qa: np.ndarray
    qa_dot: np.ndarray
    qa_ddot: np.ndarray
    qd: np.ndarray
    qd_dot: np.ndarray
    qd_ddot: np.ndarray
    planned_mode: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    def sample(self, k: int):
        """(desired State, q̈a) of row k — what a controller step needs."""
        return (State(self.qa[k], self.qd[k], self.x[k], self.qa_dot[k], self.qd_dot[k],
                      self.x_dot[k]), self.qa_ddot[k])

    def matches(self, t) -> bool:
        """Whether this table is sampled exactly at times ``t`` (N,)."""
        t = np.asarray(t, float)
        return t.shape == self.t.shape and bool(np.all(t == self.t))


class Reference(abc.ABC):
    """A reference motion of ``mechanism`` in ``working_mode`` on ``[t_start, t_end]``.

    Attributes
    ----------
    mechanism : the mechanism model the reference was planned on.
    working_mode : its working mode.
    crossings : tuple of :class:`Crossing` (type 2 crossings or LPJTS contacts).
    kind : ``"type2"`` or ``"lpjts"`` — which singularity the crossings are of, i.e. which
        indicator (det A or det J_d) a simulation watches.
    name : preset name or ``"custom"``.
    """

    mechanism: Mechanism
    working_mode: tuple
    crossings: tuple
    name: str
    kind: str = "type2"

    @property
    @abc.abstractmethod
    def t_start(self) -> float:
        """Start of the reference, s."""

    @property
    @abc.abstractmethod
    def t_end(self) -> float:
        """End of the reference, s."""

    @abc.abstractmethod
    def cartesian(self, t):
        """(x, ẋ, ẍ) at t: a scalar gives (n_dof,) arrays, an array (N,) gives (N, n_dof)."""

    @abc.abstractmethod
    def planned_mode(self, t) -> np.ndarray:
        """Planned sign of the crossing indicator at times t (N,) → (N,) int."""

    # ------------------------------------------------------------------ generic
    def passive(self, t):
        """(qd, q̇d, q̈d), each (N, n_d), at times t (N,). Default: the mechanism's
        passive joints at the IGM, q̇d and q̈d from eqs. (2) and (27) solved with J_d
        (valid away from LPJTS singularities; contact references override this)."""
        t = np.atleast_1d(np.asarray(t, float))
        x, v, a = self.cartesian(t)
        q, qa_dot, qa_ddot = self.joint(t)
        m = self.mechanism
        out = [np.empty((t.size, m.n_d)) for _ in range(3)]
        for i in range(t.size):
            qd = m.passive(x[i], q[i])
            _, _, Jx, Ja, Jd = m.first_order(x[i], q[i], qd)
            qd_dot = np.linalg.solve(Jd, Jx @ v[i] - Ja @ qa_dot[i])
            kin = m.kinematics(State(q[i], qd, x[i], qa_dot[i], qd_dot, v[i]))
            out[0][i], out[1][i] = qd, qd_dot
            out[2][i] = np.linalg.solve(Jd, Jx @ a[i] - Ja @ qa_ddot[i] + kin.d)
        return tuple(out)

    def joint_unwrap_guide(self):
        """``None`` when no revolute actuated joint of the IGM passes its ±π cut along the
        reference, else ``(t (G,), qa (G, n))``: the IGM's joints on a dense grid, unwrapped
        in time (one sample per 0.5 ms at least: a joint moves far less than π between two).
        :meth:`unwrap_joints` places any IGM value on this continuous branch."""
        cached = self.__dict__.get("_unwrap_guide", False)
        if cached is not False:
            return cached
        m = self.mechanism
        revolute = np.array([u == "rad" for u in getattr(m, "joint_units", ("rad",) * m.n_dof)])
        guide = None
        if revolute.any():
            G = max(2001, int(np.ceil((self.t_end - self.t_start) / 5e-4)) + 1)
            tg = np.linspace(self.t_start, self.t_end, G)
            x = self.cartesian(tg)[0]
            fast = getattr(m, "igm_array", None)
            q = (np.asarray(fast(x, self.working_mode), float) if fast is not None else
                 np.array([m.igm(xi, self.working_mode) for xi in x]))
            if np.all(np.isfinite(q)) and np.any(np.abs(np.diff(q[:, revolute], axis=0)) > np.pi):
                qu = q.copy()
                qu[:, revolute] = np.unwrap(q[:, revolute], axis=0)
                guide = (tg, qu)
        self.__dict__["_unwrap_guide"] = guide
        return guide

    def unwrap_joints(self, t, q):
        """IGM joints ``q`` (N, n) at times ``t`` (N,) moved by multiples of 2π onto the
        continuous branch of :meth:`joint_unwrap_guide` (unchanged when no joint wraps)."""
        guide = self.joint_unwrap_guide()
        if guide is None:
            return q
        tg, qg = guide
        t = np.atleast_1d(np.asarray(t, float))
        q = np.array(q, float, copy=True)
        for j in range(q.shape[1]):
            ref = np.interp(t, tg, qg[:, j])
            q[:, j] += 2 * np.pi * np.round((ref - q[:, j]) / (2 * np.pi))
        return q

    def _joint_rows(self, x, v, a, qd=None, t=None):
        """qa, q̇a, q̈a (each (N, n_dof)) of platform rows x, v, a through the IGM and
        eqs. (1), (26) solved with B; with the instants ``t``, qa continuous in time (a joint
        passing the IGM's ±π cut is unwrapped, see :meth:`unwrap_joints`)."""
        m = self.mechanism
        q, qdot, qddot = np.empty_like(x), np.empty_like(x), np.empty_like(x)
        fast = getattr(m, "igm_array", None)        # a declared robot's vectorised IGM
        Q = np.asarray(fast(x, self.working_mode), float) if fast is not None else None
        for i in range(x.shape[0]):
            q[i] = Q[i] if Q is not None and np.all(np.isfinite(Q[i])) else \
                m.igm(x[i], self.working_mode)
            qd_i = m.passive(x[i], q[i]) if qd is None else qd[i]
            A, B, _, _, _ = m.first_order(x[i], q[i], qd_i)
            qdot[i] = -np.linalg.solve(B, A @ v[i])
            # b depends on (x, qa, ẋ, q̇a) only: passive rates are not needed for it
            kin = m.kinematics(State(q[i], qd_i, x[i], qdot[i], np.zeros(m.n_d), v[i]))
            qddot[i] = -np.linalg.solve(B, A @ a[i] + kin.b)
        if t is not None:
            q = self.unwrap_joints(t, q)
        return q, qdot, qddot

    def joint(self, t):
        """(qa, q̇a, q̈a) through the IGM and eqs. (1), (26) solved with B; scalar t gives
        (n_dof,) arrays, an array (N,) gives (N, n_dof)."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, float))
        x, v, a = self.cartesian(tt)
        q, qd, qdd = self._joint_rows(x, v, a, t=tt)
        return (q[0], qd[0], qdd[0]) if scalar else (q, qd, qdd)

    def tabulate(self, t) -> ReferenceTable:
        """Sample everything a run needs at times t (N,), once."""
        t = np.atleast_1d(np.asarray(t, float))
        if not np.all(np.isfinite(t)):
            raise InputError(f"t must be finite, got {t!r}")
        x, v, a = self.cartesian(t)
        qd, qd_dot, qd_ddot = self.passive(t)
        q, qdot, qddot = self._joint_rows(x, v, a, qd, t=t)
        return ReferenceTable(self, t, x, v, a, q, qdot, qddot, qd, qd_dot, qd_ddot,
                              np.asarray(self.planned_mode(t), int))

    def sample(self, t):
        """(desired State, q̈a) at scalar time t."""
        return self.tabulate(np.array([float(t)])).sample(0)

    def state(self, t) -> State:
        """The complete desired :class:`State` at scalar time t (passive joints included)."""
        return self.sample(t)[0]

    def segment_times(self) -> list:
        """(t0, t_mid_in, t_mid_out, tf) of each segment, for arrows on path figures."""
        return [(s.t0, 0.5 * (s.t0 + getattr(s, "t_si", 0.5 * (s.t0 + s.tf))),
                 0.5 * (getattr(s, "t_so", 0.5 * (s.t0 + s.tf)) + s.tf), s.tf)
                for s in self.segments]


@renamed_kwargs(mech="mechanism")
def check_path(mechanism, t, x, working_mode, label, type1_tol, each=None):
    """Refuse a sampled path (t (N,), x (N, n)) that leaves the workspace or meets a type 1
    singularity; ``each(t, x, qa)`` may add a check of its own per sample."""
    # a mechanism with a vectorised IGM (a declared robot's, solved numerically) maps the
    # whole path at once; a sample it cannot reach is refused below by its own igm
    Q = None
    if hasattr(mechanism, "igm_array"):
        Q = np.asarray(mechanism.igm_array(np.asarray(x, float), working_mode), float)
    for i, (ti, xi) in enumerate(zip(t, x)):
        try:
            q = Q[i] if Q is not None and np.all(np.isfinite(Q[i])) else \
                mechanism.igm(xi, working_mode)
        except ValueError:
            raise TrajectoryError(f"{label}: the path leaves the workspace at t={ti:.4f} s, "
                                  f"x={xi.tolist()}") from None
        m = mechanism.type1_margin(xi, q)
        if m < type1_tol:
            raise TrajectoryError(f"{label}: type 1 singularity on the path at t={ti:.4f} s, "
                                  f"x={xi.tolist()} (margin {m:.3g} < {type1_tol:g})")
        if each is not None:
            each(ti, xi, q)
