"""Controllers and the inverse dynamic models they use."""

from .controllers import ClassicalCTC, Diagnostics, PDFriction, SingularityCTC, gain_matrix
from .estimators import DesiredEstimator, DGMEstimator
from .idm import sigma_blend

__all__ = ["SingularityCTC", "ClassicalCTC", "PDFriction", "Diagnostics", "DesiredEstimator",
           "DGMEstimator", "sigma_blend", "gain_matrix"]
