rosbag2_bagfile_information:
  version: 5
  storage_identifier: mcap
  duration:
    nanoseconds: 966666658
  starting_time:
    nanoseconds_since_epoch: 1699999999999999999
  message_count: 181
  topics_with_message_count:
    - topic_metadata:
        name: /camera/color/image_raw/compressed
        type: sensor_msgs/msg/CompressedImage
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 30
    - topic_metadata:
        name: /camera/depth/camera_info
        type: sensor_msgs/msg/CameraInfo
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 30
    - topic_metadata:
        name: /camera/depth/image_rect_raw/compressedDepth
        type: sensor_msgs/msg/CompressedImage
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 30
    - topic_metadata:
        name: /camera/instances/detections
        type: vision_msgs/msg/Detection2DArray
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 30
    - topic_metadata:
        name: /camera/instances/image/compressed
        type: sensor_msgs/msg/CompressedImage
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 30
    - topic_metadata:
        name: /tf
        type: tf2_msgs/msg/TFMessage
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 30
    - topic_metadata:
        name: /tf_static
        type: tf2_msgs/msg/TFMessage
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - tabletop_bag_0.mcap
    - tabletop_bag_1.mcap
  ros_distro: jazzy
