"""``tcp ros``: the ROS 1 node on the streaming engine (:func:`tcp.ros.node.run_node`)."""

from __future__ import annotations

import argparse

DESCRIPTION = """The ROS 1 node: camera frames (sensor_msgs/CompressedImage or Image) and nav_msgs/Odometry in,
the rolling costmap (nav_msgs/OccupancyGrid, cost and std), the exact per-frame costs (sensor_msgs/PointCloud2),
an overlay image and /diagnostics out. Other arguments are ROS's: private parameters as _name:=value
(_image_topic:=/camera/image/compressed _compressed:=true _odom_topic:=/odom _grid_size:=200 ...) and remaps
(/odom:=/robot/odom). Against a bag: tcp ros --model M --sim-time, then rosbag play --clock BAG. Learning while
driving: _learn:=true (sensor_msgs/Imu on _imu_topic:=/imu/data), _snapshot:=PATH writes the learnt model."""


def ros(argv):
    # deferred: torch, GPyTorch and Debian's rospy, for `tcp ros` only
    from tcp.ros.node import run_node

    p = argparse.ArgumentParser(prog="tcp ros", description=DESCRIPTION)
    p.add_argument("--model", default=None, metavar="M", help="the model file, run id or URI (or _model:=M)")
    p.add_argument(
        "--sim-time",
        action="store_true",
        help="set /use_sim_time to true on the master first (stamps and age limits in bag time: rosbag play --clock)",
    )
    a, rest = p.parse_known_args(argv)
    unknown = [arg for arg in rest if ":=" not in arg]
    if unknown:
        p.error(f"unrecognized arguments: {' '.join(unknown)} (ROS arguments are name:=value)")
    return run_node(rest, model=a.model, sim_time=a.sim_time)
