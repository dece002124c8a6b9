"""Finding Debian's ROS 1 Python packages from tcp's own interpreter (issue 31).

Debian installs ``rospy``, ``rosbag`` and the message packages (``python3-rospy``, ``python3-sensor-msgs``, ...)
into its own interpreter's ``/usr/lib/python3/dist-packages``. They are pure Python and work under tcp's
interpreter (a venv with numpy 2 and torch) when that folder is on ``sys.path`` *after* the venv's packages,
so the venv's numpy, OpenCV and YAML win over Debian's (:func:`ros_path`). ``cv_bridge`` is not used: it is
built against numpy 1.
"""

from __future__ import annotations

import importlib.util
import os
import sys

from tcp.core.errors import TcpError

ROS_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
"""Where Debian's ROS 1 Python packages live; ``TCP_ROS_PYTHONPATH`` (folders joined by ``:``) replaces it."""
APT_PACKAGES = (
    "ros-core python3-rospy python3-rosbag python3-sensor-msgs python3-nav-msgs python3-std-msgs "
    "python3-diagnostic-msgs python3-tf2-msgs python3-geometry-msgs"
)
"""The Debian packages the node needs (``apt-get install``)."""
MODULES = ("rospy", "sensor_msgs.msg", "nav_msgs.msg", "diagnostic_msgs.msg", "tf2_msgs.msg", "geometry_msgs.msg")


class RosUnavailable(TcpError):
    """Debian's ROS 1 Python packages cannot be imported."""


def ros_folders() -> list[str]:
    """The folders appended to ``sys.path`` for ROS (``TCP_ROS_PYTHONPATH`` or :data:`ROS_DIST_PACKAGES`)."""
    value = os.environ.get("TCP_ROS_PYTHONPATH")
    return [p for p in (value.split(os.pathsep) if value else [ROS_DIST_PACKAGES]) if p]


def ros_path() -> None:
    """Make ``rospy`` and the message packages importable: append :func:`ros_folders` to ``sys.path`` (at its
    end: the interpreter's own packages win), then check each of :data:`MODULES` can be found.

    Raises
    ------
    RosUnavailable
        One of them cannot be found: names it and the packages to install.
    """
    for folder in ros_folders():
        if folder not in sys.path:
            sys.path.append(folder)
    for name in MODULES:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            raise RosUnavailable(
                f"cannot import {name} (searched {os.pathsep.join(ros_folders())} after {sys.executable}'s own "
                f"packages): install Debian's ROS 1 as root, apt-get install -y {APT_PACKAGES}"
            )


def ros_available() -> bool:
    """Whether :func:`ros_path` succeeds (``roscore`` itself aside)."""
    try:
        ros_path()
    except RosUnavailable:
        return False
    return True
