"""``python -m sim_server``: the simulated YuMi EGM controller (see :mod:`sim_server.cli`)."""

import sys

from .cli import main

sys.exit(main())
