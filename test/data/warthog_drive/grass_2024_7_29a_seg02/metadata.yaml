rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 21650049674
  files:
  - duration:
      nanoseconds: 21650049674
    message_count: 1043
    path: grass_2024_7_29a_seg02.mcap
    starting_time:
      nanoseconds_since_epoch: 1722276355822979166
  message_count: 1043
  relative_file_paths:
  - grass_2024_7_29a_seg02.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1722276355822979166
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 434
    topic_metadata:
      name: /left_sprocket_speed
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 434
    topic_metadata:
      name: /right_sprocket_speed
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 175
    topic_metadata:
      name: /ground_truth/odom
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  version: 9
