"""What a tcp bag holds: the topics by key, the message types each key accepts, the raw image encodings, and
the ``rosbags`` type stores (ROS 2 Humble, ROS 1 Noetic) its messages are built and read in.

Shared by the writer (:mod:`tcp.data.rosbag.writer`), the reader (:mod:`tcp.data.rosbag.reader`), the frame
extraction (:mod:`tcp.data.rosbag.frames`) and the reading options (:mod:`tcp.data.rosbag.config`).
"""

from __future__ import annotations

DEFAULT_TOPICS = {
    "image": "/camera/image/compressed",
    "camera_info": "/camera/camera_info",
    "imu": "/imu/data",
    "odom": "/odom",
    "joint_states": "/joint_states",
}
RAW_IMAGE_TOPIC = "/camera/image_raw"  # the writer's image topic for image_format="raw"

_TYPES = {
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "imu": ("sensor_msgs/msg/Imu",),
    "odom": ("nav_msgs/msg/Odometry",),
    "joint_states": ("sensor_msgs/msg/JointState",),
}
ODOMETRY_KEYS = ("odom", "joint_states")

RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}  # channels


def _typestore(fmt="rosbag2"):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if fmt == "rosbag2" else Stores.ROS1_NOETIC)
