"""One control cycle of one arm: feedback estimation, the coupled DMP, IK, command
limits, modes and telemetry.

No I/O: drivers (the daemon, the offline simulator, tests) hand it plain feedback values.
"""
