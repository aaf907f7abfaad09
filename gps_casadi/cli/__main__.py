"""``python -m gps_casadi.cli``: the same as the ``gps-casadi`` script."""

import sys

from .main import main

sys.exit(main())
