<?xml version="1.0"?>
<!-- A ROS 1 package only so that roslaunch finds tcp's launch file and node script: put this folder's parent
     (tcp's ros/) on ROS_PACKAGE_PATH; no catkin build. The node is tcp's own (`tcp ros`, src/tcp/ros/). -->
<package format="2">
  <name>tcp_costmap</name>
  <version>0.1.0</version>
  <description>tcp's traversability costmap node on the streaming engine (tcp ros)</description>
  <maintainer email="tcp@example.invalid">tcp</maintainer>
  <license>MIT</license>
  <exec_depend>rospy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
</package>
