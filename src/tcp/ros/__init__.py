"""tcp on the robot through ROS 1 (issue 31): a node on the streaming engine (:mod:`tcp.online.stream`).

Only this package imports ``rospy`` (Debian's ROS 1, found by :mod:`tcp.ros.env`), and only inside the
functions that need it: every module here imports without ROS. :mod:`tcp.ros.convert` and
:mod:`tcp.ros.params` are plain Python; :mod:`tcp.ros.node` is the node (``tcp ros``).
"""
