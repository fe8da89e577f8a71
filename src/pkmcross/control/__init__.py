"""Controllers and the inverse dynamic models they use."""

from pkmcross.control.controllers import (FLAG_ESTIMATE_PROJECTED, FLAG_HELD, FLAG_TORQUE_LIMIT,
                                          ClassicalCTC, Diagnostics, JointController, PDFriction,
                                          SingularityCTC, ThresholdWarning, gain_matrix)
from pkmcross.control.estimators import DesiredEstimator, DGMEstimator
from pkmcross.model.idm import sigma_blend

__all__ = ["SingularityCTC", "ClassicalCTC", "PDFriction", "JointController", "Diagnostics",
           "DesiredEstimator", "DGMEstimator", "sigma_blend", "gain_matrix", "ThresholdWarning",
           "FLAG_HELD", "FLAG_ESTIMATE_PROJECTED", "FLAG_TORQUE_LIMIT"]
