"""pkmcross — parallel robots tracking trajectories through type 2 and LPJTS singularities.

Implements Six, Briot, Chriette, Martinet, "A Controller Avoiding Dynamic Model Degeneracy
of Parallel Robots During Singularity Crossing", ASME J. Mechanisms Robotics 9(5), 2017.
Equation numbers in docstrings are that paper's.
"""

from pkmcross import _moved

_moved.install()           # the old module names, for one release (pkmcross._moved)

from pkmcross.core.errors import InputError, InputTypeError, NumericalError, PkmcrossError
from pkmcross.model import Dynamics, FiveBar, FiveBarDyad, Kinematics, Mechanism, State, ThreeRPR

#: the package version (PEP 440), as in pyproject.toml
__version__ = "0.1.0"

__all__ = ["Mechanism", "State", "Kinematics", "Dynamics", "FiveBar", "FiveBarDyad", "ThreeRPR",
           "PkmcrossError", "InputError", "InputTypeError", "NumericalError", "__version__"]
