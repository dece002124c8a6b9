<!-- tcp's costmap node (tcp ros). Against a bag, with ROS_PACKAGE_PATH naming tcp's ros/ folder:
       roslaunch tcp_costmap costmap.launch model:=MODEL use_sim_time:=true
     and in another shell rosbag play with its clock option (docs/ros.md). The node runs in tcp's interpreter (scripts/tcp_node: $TCP_PYTHON, else the checkout's .venv). -->
<launch>
  <arg name="model" doc="the model file (tcp train's model.npz), run id or URI"/>
  <arg name="image_topic" default="/camera/image/compressed"/>
  <arg name="compressed" default="true" doc="sensor_msgs/CompressedImage (true) or sensor_msgs/Image (false)"/>
  <arg name="odom_topic" default="/odom"/>
  <arg name="odom_frame" default="odom"/>
  <arg name="base_frame" default="base_link"/>
  <arg name="camera_frame" default="camera_optical_frame"/>
  <arg name="grid_size" default="200"/>
  <arg name="resolution" default="0.05"/>
  <arg name="max_age" default="30.0"/>
  <arg name="learn" default="false" doc="learn while driving (docs/ros.md): the IMU topic below, snapshots to snapshot"/>
  <arg name="imu_topic" default="/imu/data" doc="sensor_msgs/Imu, subscribed with learn:=true"/>
  <arg name="snapshot" default="" doc="the learnt model file, rewritten atomically (empty: none)"/>
  <arg name="use_sim_time" default="false" doc="true for a bag played with its clock: stamps and age limits in bag time"/>
  <arg name="rviz" default="false"/>

  <param name="/use_sim_time" value="$(arg use_sim_time)"/>

  <node pkg="tcp_costmap" type="tcp_node" name="tcp_costmap" output="screen" required="true">
    <param name="model" value="$(arg model)"/>
    <param name="image_topic" value="$(arg image_topic)"/>
    <param name="compressed" value="$(arg compressed)"/>
    <param name="odom_topic" value="$(arg odom_topic)"/>
    <param name="odom_frame" value="$(arg odom_frame)"/>
    <param name="base_frame" value="$(arg base_frame)"/>
    <param name="camera_frame" value="$(arg camera_frame)"/>
    <param name="grid_size" value="$(arg grid_size)"/>
    <param name="resolution" value="$(arg resolution)"/>
    <param name="max_age" value="$(arg max_age)"/>
    <param name="learn" value="$(arg learn)"/>
    <param name="imu_topic" value="$(arg imu_topic)"/>
    <param name="snapshot" value="$(arg snapshot)"/>
  </node>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find tcp_costmap)/rviz/costmap.rviz"/>
</launch>
