"""navkf as a ROS 2 participant without ROS: rmw_zenoh's wire form and rosbag2's MCAP.

* :mod:`navkf.ros2.messages` — navkf's records as standard ROS 2 messages
  (``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/Vector3Stamped``,
  ``diagnostic_msgs/msg/DiagnosticArray``, ``sensor_msgs/msg/Imu``,
  ``geometry_msgs/msg/PointStamped``): CDR and RIHS01 hashes from ``rosbags``;
* :mod:`navkf.ros2.graph` — rmw_zenoh_cpp's data keys, liveliness tokens, QoS
  strings, GIDs and attachments (pure string and byte formats);
* :mod:`navkf.ros2.bag` — rosbag2-compatible MCAP files (``ros2msg`` schemas,
  ``cdr`` messages, the ``rosbag2`` metadata record), as ``ros2 bag record -s mcap``.

The Zenoh sides live with their users: ``navkf.service.ros2`` (the daemon's
node) and ``navkf.client`` (a subscriber). ``docs/ros2.md`` is the user's guide.
"""
