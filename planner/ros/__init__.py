"""ROS 2 interop without a ROS installation: rosbag2 recordings (sqlite3 or MCAP) read and written
with the pure-Python ``rosbags`` library.

* :mod:`planner.ros.bag`: the type store, opening bags for reading/writing, message builders;
* :mod:`planner.ros.export`: trajectories (``trajectory_msgs/JointTrajectory`` + ``nav_msgs/Path``),
  executor logs and ``crp-dataset/1`` recordings written as bags (Foxglove opens them);
* :mod:`planner.datasets.rosbag`: a bag with actuator commands and motion-capture markers read
  into ``crp-dataset/1`` (time alignment, fitted delay). See docs/ros.md.
"""
