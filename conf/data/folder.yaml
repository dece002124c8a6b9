# Run logs recorded by a robot (or written by `tcp simulate`): data.paths=[/path/to/run_a,/path/to/runs]
source: folder
paths: []
# How ROS bags among data.paths are read (fields of tcp.data.rosbag.config.RosbagConfig), e.g. data.bag.imu_axis=x
bag:
  topics:                 # null: the bag's tcp_extrinsics.yaml, else the default in brackets
    image: null           # [/camera/image/compressed] sensor_msgs/CompressedImage or Image (rgb8, bgr8, mono8)
    camera_info: null     # [/camera/camera_info] K, D (plumb_bob or rational_polynomial), size
    imu: null             # [/imu/data] sensor_msgs/Imu
    odom: null            # [/odom] nav_msgs/Odometry
    joint_states: null    # [/joint_states] sensor_msgs/JointState, wheel velocities in rad/s
  odometry: auto          # odom | joint_states | auto (odom when its topic is in the bag, else joint_states)
  wheel_joints: null      # joint_states: the wheel joints (null: all), or {name: +1/-1} for reversed joints
  imu_axis: z             # the IMU axis that points up (x, y or z) ...
  imu_sign: 1             # ... and its sign (+1: REP-103 z up)
  image_type: auto        # auto | CompressedImage | Image
  camera_time_offset: 0.0 # s added to image stamps to reach the IMU clock
  side_file: null         # extrinsics file (camera R, C; robot); null: <bag>/tcp_extrinsics.yaml
  camera: null            # {R, C} (camera pose, SPEC §1) instead of the side file's; K, D come from CameraInfo
  robot: null             # {wheel_radius, track_inner_half, wheel_width, wheelbase} instead of the side file's
  time_base_ns: null      # subtracted from stamps; null: the side file's, else 0
  max_imu_gap: ${pairing.max_imu_gap}  # s; longer IMU gaps are reported when the bag is read ...
  imu_gap: skip           # ... and skip (logged; the pairing skips the frames they touch) or error
