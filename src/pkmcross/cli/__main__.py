"""``python -m pkmcross.cli``: the same as the ``pkmcross`` command."""

import sys

from pkmcross.cli import main

sys.exit(main())
