"""egm-dmp as a ROS 2 citizen: topic names and conversions shared by the rosbag2 export
and the live bridge.

Nothing here imports ROS at module level: :mod:`egm_dmp.ros.naming` and
:mod:`egm_dmp.ros.convert` are plain Python, :mod:`egm_dmp.ros.bag` needs ``rosbags``
and :mod:`egm_dmp.ros.bridge` needs ``rclpy`` (both in the ``ros`` extra).
"""
