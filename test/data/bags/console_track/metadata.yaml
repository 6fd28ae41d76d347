rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    arash_format: '1'
    controller_config: "control_law: idc\nfriction_feedforward: false\ngain_set: ''\n\
      mode: track\nmodel_params: cad\nstart_type_description_service: true\nsubscribe_measured:
      true\ntrajectory: tracking\ntrajectory_omega: 0.0\nuse_sim_time: false\n"
    end_time: '2026-12-12T17:05:55.953899+00:00'
    messages_received: "/arash/controller_config: 1\n/arash/measured_js: 3175\n/arash/operating_state:
      2\n/arash/buttons: 9\n/arash/measured_cp: 296\n/arash/gravity_js: 296\n/arash/setpoint_js:
      1390\n/arash/servo_jf: 1390\n/diagnostics: 6"
    messages_written: "/arash/controller_config: 1\n/arash/measured_js: 3175\n/arash/operating_state:
      2\n/arash/buttons: 9\n/arash/measured_cp: 296\n/arash/gravity_js: 296\n/arash/setpoint_js:
      1390\n/arash/servo_jf: 1390\n/diagnostics: 6"
    namespace: /arash
    note: emulated console (lock-step), track/tracking, 1500 samples enabled
    publisher_sequence_gaps: '{}'
    software_version: 4e69988-dirty
    start_time: '2026-12-12T17:05:41.973618+00:00'
    start_time_ns: '1797095141973617542'
    stop_reason: SIGINT
    topics_requested: "- /arash/measured_js\n- /arash/setpoint_js\n- /arash/servo_jf\n\
      - /arash/measured_cp\n- /arash/gravity_js\n- /arash/operating_state\n- /arash/buttons\n\
      - /diagnostics"
    trainee: fixture
    trainer: make_fixture_bags.sh
  duration:
    nanoseconds: 9039342068
  files:
  - duration:
      nanoseconds: 9039342068
    message_count: 6565
    path: console_track.mcap
    starting_time:
      nanoseconds_since_epoch: 1797095145931599403
  message_count: 6565
  relative_file_paths:
  - console_track.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1797095145931599403
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1390
    topic_metadata:
      name: /arash/setpoint_js
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 1390
    topic_metadata:
      name: /arash/servo_jf
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 1
    topic_metadata:
      name: /arash/controller_config
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 0, sec: 0}\n  depth: 1\n  durability: 1\n  history: 1\n  lifespan:
        {nsec: 0, sec: 0}\n  liveliness: 0\n  liveliness_lease_duration: {nsec: 0,
        sec: 0}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 296
    topic_metadata:
      name: /arash/measured_cp
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 296
    topic_metadata:
      name: /arash/gravity_js
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3175
    topic_metadata:
      name: /arash/measured_js
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 2
    topic_metadata:
      name: /arash/operating_state
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 1\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 9
    topic_metadata:
      name: /arash/buttons
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 1\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/Joy
      type_description_hash: 
        RIHS01_0d356c79cad3401e35ffeb75a96a96e08be3ef896b8b83841d73e890989372c5
  - message_count: 6
    topic_metadata:
      name: /diagnostics
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: diagnostic_msgs/msg/DiagnosticArray
      type_description_hash: 
        RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
  version: 8
