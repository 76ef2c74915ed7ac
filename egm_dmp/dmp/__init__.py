"""The paper's mathematics: unit quaternions, Gaussian bases, DMP learning and I/O,
the temporally coupled loop.

Nothing here knows of sockets, processes or the robot model.
"""
