"""``python -m casadi_codesign.cli``: the same as the ``casadi-codesign`` command."""

import sys

from .main import main

sys.exit(main())
