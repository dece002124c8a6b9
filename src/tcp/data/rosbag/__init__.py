"""ROS bags without ROS (issue 3 B): write a run log as a ROS 1 or ROS 2 bag, read ROS 1 / ROS 2 bags into a RunLog.

Uses the pure-Python ``rosbags`` package. The package's modules, each one part of the work:

* :mod:`~tcp.data.rosbag.topics`: what a tcp bag holds: the default topics, their message types, the raw
  image encodings, the ``rosbags`` type stores of ROS 1 and ROS 2;
* :mod:`~tcp.data.rosbag.config`: :class:`~tcp.data.rosbag.config.RosbagConfig`, how a bag is read
  (``data.bag``), and which of its options a model file may carry;
* :mod:`~tcp.data.rosbag.sidefile`: the side file (format ``tcp-rosbag-extrinsics``) of the camera pose,
  the robot geometry and the frame ids, which no ROS message holds;
* :mod:`~tcp.data.rosbag.writer`: :func:`~tcp.data.rosbag.writer.write_rosbag`, a run log as a bag and its
  side file;
* :mod:`~tcp.data.rosbag.reader`: :func:`~tcp.data.rosbag.reader.read_rosbag`, a bag's topics read into a
  RunLog;
* :mod:`~tcp.data.rosbag.decode`: the messages of each topic as the RunLog's calibration, IMU and
  odometry arrays, REP-103 converted to the world frame of SPEC §1, every value checked;
* :mod:`~tcp.data.rosbag.frames`: the frames' bytes extracted once to ``<cache>/bags/<hash>/images/``.
"""
