rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 133150099754
  files:
  - duration:
      nanoseconds: 133150099754
    message_count: 8979
    path: marmotte_boreal_run3_part3.mcap
    starting_time:
      nanoseconds_since_epoch: 1706203748387889624
  message_count: 8979
  relative_file_paths:
  - marmotte_boreal_run3_part3.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1706203748387889624
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 2619
    topic_metadata:
      name: /left_sprocket_speed
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 2619
    topic_metadata:
      name: /right_sprocket_speed
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 1122
    topic_metadata:
      name: /ground_truth/odom
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 2619
    topic_metadata:
      name: /imu/data
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  version: 9
