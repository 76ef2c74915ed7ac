"""External force/torque sensors: the RDT wire codec and a non-blocking UDP client.

ATI's Net F/T and OnRobot's HEX (EtherDAQ) stream their readings over UDP with the same
Raw Data Transfer (RDT) protocol: :mod:`~egm_dmp.sensors.rdt` is the pure codec,
:mod:`~egm_dmp.sensors.netft` the client for one sensor, driven from a single-threaded poll
loop. Both give the wrench as the sensor reports it (sensor frame, about the sensor origin, SI
units); turning that into the contact wrench at tool0 in base axes is the robot layer's job
(:mod:`egm_dmp.robot.sensor_wrench`).

This package imports only :mod:`egm_dmp.errors`, the standard library and NumPy.
"""
