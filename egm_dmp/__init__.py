"""egm-dmp: temporally coupled Cartesian DMPs for the ABB YuMi over EGM.

Inside this package every quantity is SI (m, rad, s, N, N·m) and every
quaternion is a unit quaternion stored as a NumPy array ``(w, x, y, z)``.
ABB units (mm, degrees, ABB axis order) exist only in :mod:`egm_dmp.egm.codec`,
and Pinocchio's ``(x, y, z, w)`` order only in :mod:`egm_dmp.robot.kinematics`.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
