# EXAMPLE, not a trackdyn_odom parameter file: robot_localization's ekf_node fusing the
# trackdyn_odom node's `odom` (dynamics model) with an IMU, in 2D. Adapt the topics, frames and
# the IMU block to your vehicle; see the README, "Fusing the node in robot_localization".
#
#   ros2 run trackdyn_odom node --ros-args --params-file my_site.yaml     # publish_tf false
#   ros2 run robot_localization ekf_node --ros-args --params-file ekf_example.yaml
#
# What is fused from odom: the twist (v_x, v_y, yaw rate) only, with the twist covariance the
# node publishes (`calibrate` writes it from the post-fit residuals). While the node's inputs
# are stale it publishes twist 0 with variance 1e6 on every axis, which the filter all but
# ignores. The pose is not fused: its covariance grows with distance (it is honest for dead
# reckoning on its own, and for replay's 95 % coverage), and robot_localization would combine
# the growing pose with the same twist it already integrates.
ekf_filter_node:
  ros__parameters:
    frequency: 50.0
    sensor_timeout: 0.2
    two_d_mode: true
    publish_tf: true                 # the EKF owns odom -> base_link: keep the node's publish_tf false
    map_frame: map
    odom_frame: odom
    base_link_frame: base_link
    world_frame: odom

    odom0: odom
    # x, y, z, roll, pitch, yaw, vx, vy, vz, vroll, vpitch, vyaw, ax, ay, az
    odom0_config: [false, false, false,
                   false, false, false,
                   true,  true,  false,
                   false, false, true,
                   false, false, false]
    odom0_differential: false        # only concerns fused pose fields; none are fused
    odom0_relative: false
    odom0_queue_size: 10

    imu0: imu/data
    imu0_config: [false, false, false,
                  false, false, true,
                  false, false, false,
                  false, false, true,
                  true,  false, false]
    imu0_differential: false
    imu0_remove_gravitational_acceleration: true
    imu0_queue_size: 10
