"""The robot model: kinematics, differential IK, the momentum observer and the contact wrench.

The boundary to Pinocchio; nothing here knows of the wire protocol.
"""
