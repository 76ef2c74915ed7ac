"""The synthetic demonstration of :mod:`egm_dmp.offline.demos`, for the tests.

Import it from a test module as ``from demos import synthetic_demo`` (pytest puts
the tests directory on the path). The generator itself lives in the package,
because the bundled setups and the benchmark use it too.
"""

from egm_dmp.offline.demos import demo_orientation, demo_position, min_jerk, synthetic_demo

__all__ = ["demo_orientation", "demo_position", "min_jerk", "synthetic_demo"]
