rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    arash_format: '1'
    namespace: /arash
    note: 'in-process emulated session (arash_control.excitation_bag): trajectory
      excitation, truth truth_seed1: identified with masses (and inertias) x U(1 +-
      0.1) and joint losses x U(1 +- 0.25), seed 1'
    start_time: '2027-01-15T08:00:00.000000+00:00'
    start_time_ns: '1800000000000000000'
    trainee: excitation
  duration:
    nanoseconds: 16749020000
  files:
  - duration:
      nanoseconds: 16749020000
    message_count: 16751
    path: excitation_seed1.mcap
    starting_time:
      nanoseconds_since_epoch: 1800000000000000000
  message_count: 16751
  relative_file_paths:
  - excitation_seed1.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1800000000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 16750
    topic_metadata:
      name: /arash/measured_js
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 1000\n  durability: 2\n  history:
        1\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 1
    topic_metadata:
      name: /arash/operating_state
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 1\n  durability: 1\n  history:
        1\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 8
