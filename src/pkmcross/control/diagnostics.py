"""What one control step reports: the :class:`Diagnostics` record, its flag bits and branch
names — one type for every controller, their compiled twins and the LQR (whose extra
fields ``k`` and ``y`` are None for the others). ``LQRDiagnostics`` is a deprecated alias
of :class:`Diagnostics` for one release."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Diagnostics", "FLAG_HELD", "FLAG_ESTIMATE_PROJECTED", "FLAG_TORQUE_LIMIT",
           "BRANCHES"]

#: bit of ``Diagnostics.flags``: the step returned the previous torque (invalid input)
FLAG_HELD = 1                 # the step returned the previous torque (invalid input)
#: bit of ``Diagnostics.flags``: the estimator could not use the reading as is
FLAG_ESTIMATE_PROJECTED = 2   # the estimator could not use the reading as is (see estimators)
#: bit of ``Diagnostics.flags``: the controller's own torque limit clipped τ
FLAG_TORQUE_LIMIT = 4         # the controller's own torque limit clipped τ
#: Diagnostics.branch codes
BRANCHES = {0: "hold", 1: "type2", 2: "lpjts", 3: "classical", 4: "pd", 5: "lqr"}



@dataclass
class Diagnostics:
    """What one control step computed (SI units).

    sigma, sigma_s, sigma_p, sigma_sp : blends of eqs. (39), (52), (42) and the LPJTS
    projection; inv_kappa_A, inv_kappa_Jd : 1/κ in the 2-norm (0 on the singularity; A in
    weighted coordinates, see ``Mechanism.x_weights``); criterion_residual : |v_nᵀ w|/|w|
    of the unprojected desired wrench (type 2 branch); x_est, x_dot_est : estimated
    platform state; u : the auxiliary control (eq. 55); branch : which model produced τ
    (a :data:`BRANCHES` name); flags : bit set of FLAG_HELD, FLAG_ESTIMATE_PROJECTED,
    FLAG_TORQUE_LIMIT; reason : why the step held, if it did.

    The LQR's (:class:`~pkmcross.control.lqr.SingularityLQR`) fields, None for every other
    controller and for a held step: k : the control sample whose gains acted (the one at or
    before t); y : (2n,) its local coordinates of the error, y = U_kᵀ (ẑ − z*). For the LQR
    ``u`` holds the feedback torque −K_k y (N·m) and ``inv_kappa_A`` is the reference's at
    t_k (tabulated offline).
    """

    t: float = float("nan")
    sigma: float = 1.0
    sigma_s: float = 1.0
    sigma_p: float = 1.0
    sigma_sp: float = 1.0
    inv_kappa_A: float = 1.0
    inv_kappa_Jd: float = 1.0
    criterion_residual: float = 0.0
    x_est: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x_dot_est: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    branch: str = ""
    flags: int = 0
    reason: str = ""
    k: int | None = None
    y: np.ndarray | None = None

    @property
    def held(self) -> bool:
        """Whether the step returned the previous torque (invalid input, ``FLAG_HELD``)."""
        return bool(self.flags & FLAG_HELD)

    @property
    def estimate_projected(self) -> bool:
        """Whether the estimator could not use the reading as is (``FLAG_ESTIMATE_PROJECTED``)."""
        return bool(self.flags & FLAG_ESTIMATE_PROJECTED)

    @property
    def torque_clipped(self) -> bool:
        """Whether the controller's own torque limit clipped τ (``FLAG_TORQUE_LIMIT``)."""
        return bool(self.flags & FLAG_TORQUE_LIMIT)

    @property
    def kappa_A(self) -> float:
        """κ(A) in the 2-norm (inf on the type 2 singularity)."""
        return 1.0 / self.inv_kappa_A if self.inv_kappa_A > 0 else float("inf")

    @property
    def kappa_Jd(self) -> float:
        """κ(J_d) in the 2-norm (inf on the LPJTS singularity)."""
        return 1.0 / self.inv_kappa_Jd if self.inv_kappa_Jd > 0 else float("inf")


def __getattr__(name):
    if name == "LQRDiagnostics":
        warnings.warn("pkmcross.control.diagnostics.LQRDiagnostics is now "
                      "pkmcross.control.diagnostics.Diagnostics (its fields k and y are None "
                      "for the controllers other than the LQR); the old name works for one "
                      "release", DeprecationWarning, stacklevel=2)
        return Diagnostics
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
