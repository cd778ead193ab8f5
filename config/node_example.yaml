# The node's own parameters beside a vehicle: a starting point for a robot's params file (the
# launch file's default). The vehicle, terrain and model sections are the paper's Table 1
# (config/sand.yaml, a test keeps them equal): replace them with your vehicle's file or with
# the one `trackdyn-odom calibrate` writes. Every node parameter is listed with `--help` and in
# the README ("The ROS 2 node"); the ones here are those a robot usually sets.
/**:   # any node name and namespace (see the README, "Parameter-file keys")
  ros__parameters:
    # frames (REP-105): pose in odom_frame, twist in base_frame
    odom_frame: odom
    base_frame: base_link
    # TF: odom -> base_link from one of the two models (off when robot_localization does it)
    publish_tf: false
    tf_model: dynamics
    # inputs: two std_msgs/Float64 sprocket speeds, or sensor_msgs/JointState
    input: sprockets               # or joint_states (left_joint / right_joint, input_field)
    input_unit: radps              # sprocket rad/s x vehicle.sprocket_radius_m; or mps
    left_sign: 1
    right_sign: 1
    left_joint: left_sprocket_joint
    right_joint: right_sprocket_joint
    input_field: velocity
    input_timeout_s: 0.5
    input_queue_size: 10
    expected_input_rate_hz: 50.0   # a diagnostic WARN outside +-25 %
    max_track_speed_mps: 30.0
    # stepping and publishing
    rate_hz: 100.0
    publish_rate_hz: 50.0
    reset_on_time_jump: true
    diagnostics_period_s: 1.0
    # covariances (robot_localization reads them; 1e6 marks an unobserved axis)
    twist_covariance_diagonal: [0.001, 0.001, 1.0e+6, 1.0e+6, 1.0e+6, 0.01]
    kinematic_twist_covariance_diagonal: [0.001, 0.001, 1.0e+6, 1.0e+6, 1.0e+6, 0.01]
    # a tread or slip off for a whole drive: relative (speed, yaw rate) 1-sigma; calibrate
    # writes it (with its correlation time) from the drives it did not fit
    twist_scale_error: [0.0, 0.0]
    kinematic_twist_scale_error: [0.0, 0.0]
    # the gyro for the heading (sensor_msgs/Imu), off by default: with it, fuse odom's v_x, v_y
    # in robot_localization and the IMU's yaw rate once, not odom's yaw rate beside it
    heading_source: model          # or imu
    imu_topic: imu/data
    imu_yaw_axis: z                # the IMU axis pointing up, -z when mounted upside down
    imu_yaw_scale: 1.0             # `trackdyn-odom calibrate` fits it where the bags have a gyro
    imu_timeout_s: 0.2
    # online adaptation against a position reference (GNSS/INS), off by default
    adapt: false
    reference_topic: reference/odom
    adapt_output_path: trackdyn_odom_adapted.yaml
    # the vehicle: the paper's Table 1 (config/sand.yaml)
    vehicle:
      mass_kg: 13000.0
      yaw_inertia_kgm2: 4500.0
      contact_length_m: 2.78
      tread_m: 1.64
      track_width_m: 0.28
      wheel_contact_length_m: 0.12
      sprocket_radius_m: 0.183
      cog_height_m: 1.059
      road_wheels: 4
      approach_angle_deg: 0.0
      departure_angle_deg: 0.0
    terrain:
      cohesion_pa: 1.3
      friction_angle_deg: 31.1
      shear_modulus_m: 0.012
      rolling_resistance: 0.065
      lateral_shear_ratio: 1.0
    model:
      min_track_speed_mps: 0.05
      rolling_sign_eps_mps: 0.05
      quadrature_points: 5
