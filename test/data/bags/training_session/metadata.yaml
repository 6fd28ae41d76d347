rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    arash_format: '1'
    controller_config: "authority: 1.0\nauthority_ramp_time: 1.0\ncontrol_law: idc\n\
      control_stream: true\ncontroller_engine: native\ncoupling_role: trainee\nfriction_feedforward:
      true\ngain_set: ''\nmeasured_best_effort: true\nmode: couple\nmodel_params:
      identified\nnative_loop: true\nstart_type_description_service: true\nsubscribe_measured:
      true\ntrajectory: tracking\ntrajectory_omega: 0.0\nuse_sim_time: false\n"
    end_time: '2026-12-17T00:03:46.695500+00:00'
    messages_received: "/training/authority: 403\n/training/tip_distance: 403\n/training/trainer_force:
      403\n/training/trainee_force: 402\n/trainee/controller_config: 3\n/trainer/measured_js:
      3966\n/trainer/servo_jf: 3945\n/trainer/setpoint_js: 3939\n/trainer/operating_state:
      2\n/trainer/buttons: 5\n/trainee/measured_js: 3945\n/trainee/servo_jf: 3928\n\
      /trainee/setpoint_js: 3921\n/trainee/operating_state: 2\n/trainee/buttons: 5"
    messages_written: "/training/authority: 403\n/training/tip_distance: 403\n/training/trainer_force:
      403\n/training/trainee_force: 402\n/trainee/controller_config: 3\n/trainer/measured_js:
      3966\n/trainer/servo_jf: 3945\n/trainer/setpoint_js: 3939\n/trainer/operating_state:
      2\n/trainer/buttons: 5\n/trainee/measured_js: 3945\n/trainee/servo_jf: 3928\n\
      /trainee/setpoint_js: 3921\n/trainee/operating_state: 2\n/trainee/buttons: 5"
    namespace: /trainee
    note: ''
    publisher_sequence_gaps: '{}'
    software_version: c864239
    start_time: '2026-12-17T00:03:41.799149+00:00'
    start_time_ns: '1797465821799149239'
    stop_reason: SIGINT
    topics_requested: "- /trainer/measured_js\n- /trainer/servo_jf\n- /trainer/setpoint_js\n\
      - /trainer/operating_state\n- /trainer/buttons\n- /trainee/measured_js\n- /trainee/servo_jf\n\
      - /trainee/setpoint_js\n- /trainee/operating_state\n- /trainee/buttons\n- /training/authority\n\
      - /training/tip_distance\n- /training/trainer_force\n- /training/trainee_force"
    trainee: fixture-trainee
    trainer: fixture-trainer
    training: "trainer: fixture-trainer\ntrainee: fixture-trainee\nscenario:\n  name:
      handover\n  duration: 30.0\n  trainer:\n    stiffness: 300.0\n    damping: 3.0\n\
      \    path: tracking\n    lag: 0.0\n    offset_um:\n    - 0.0\n    - 0.0\n  \
      \  - 0.0\n    tremor_band:\n    - 8.0\n    - 12.0\n    tremor_amplitude_um:
      0.0\n    skill: 1.0\n    seed: 1\n  trainee:\n    stiffness: 300.0\n    damping:
      3.0\n    path: tracking\n    lag: 0.2\n    offset_um:\n    - 300.0\n    - -200.0\n\
      \    - 200.0\n    tremor_band:\n    - 8.0\n    - 12.0\n    tremor_amplitude_um:
      50.0\n    skill: 0.5\n    seed: 2\n  authority:\n  - t: 0.0\n    a: 1.0\n  -
      t: 10.0\n    a: 0.5\n  - t: 20.0\n    a: 0.0\nauthority_schedule:\n- - 0.0\n\
      \  - 1.0\n- - 1.5\n  - 0.5\n- - 3.0\n  - 0.0\narrangement: one_process\ncoupling:\n\
      \  stiffness:\n  - 10.0\n  - 10.0\n  - 1500.0\n  damping:\n  - 0.1\n  - 0.1\n\
      \  - 6.0\n  force_limit:\n  - 0.3\n  - 0.2\n  - 2.5\n  catch_up_speed:\n  -
      0.5\n  - 0.5\n  - 0.02\n  peer_timeout: 0.02\n  feedforward:\n    velocity_epsilon:\n\
      \    - 0.05\n    - 0.05\n    - 0.002\n    viscous: 0.5\n    coulomb: 1.0\n \
      \   elasticity: 1.0\nnamespaces:\n  trainer: /trainer\n  trainee: /trainee"
  duration:
    nanoseconds: 4032517494
  files:
  - duration:
      nanoseconds: 4032517494
    message_count: 25272
    path: session_bag.mcap
    starting_time:
      nanoseconds_since_epoch: 1797465822246623542
  message_count: 25272
  relative_file_paths:
  - session_bag.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1797465822246623542
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 403
    topic_metadata:
      name: /training/authority
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 403
    topic_metadata:
      name: /training/tip_distance
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 403
    topic_metadata:
      name: /training/trainer_force
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: geometry_msgs/msg/WrenchStamped
      type_description_hash: 
        RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
  - message_count: 402
    topic_metadata:
      name: /training/trainee_force
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: geometry_msgs/msg/WrenchStamped
      type_description_hash: 
        RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
  - message_count: 3
    topic_metadata:
      name: /trainee/controller_config
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 0, sec: 0}\n  depth: 1\n  durability: 1\n  history: 1\n  lifespan:
        {nsec: 0, sec: 0}\n  liveliness: 0\n  liveliness_lease_duration: {nsec: 0,
        sec: 0}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 3966
    topic_metadata:
      name: /trainer/measured_js
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3945
    topic_metadata:
      name: /trainer/servo_jf
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3939
    topic_metadata:
      name: /trainer/setpoint_js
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
      name: /trainer/operating_state
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 1\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 5
    topic_metadata:
      name: /trainer/buttons
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 1\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/Joy
      type_description_hash: 
        RIHS01_0d356c79cad3401e35ffeb75a96a96e08be3ef896b8b83841d73e890989372c5
  - message_count: 3945
    topic_metadata:
      name: /trainee/measured_js
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3928
    topic_metadata:
      name: /trainee/servo_jf
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 2\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3921
    topic_metadata:
      name: /trainee/setpoint_js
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
      name: /trainee/operating_state
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 1\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 5
    topic_metadata:
      name: /trainee/buttons
      offered_qos_profiles: "- avoid_ros_namespace_conventions: false\n  deadline:
        {nsec: 854775807, sec: 9223372036}\n  depth: 0\n  durability: 1\n  history:
        3\n  lifespan: {nsec: 854775807, sec: 9223372036}\n  liveliness: 1\n  liveliness_lease_duration:
        {nsec: 854775807, sec: 9223372036}\n  reliability: 1"
      serialization_format: cdr
      type: sensor_msgs/msg/Joy
      type_description_hash: 
        RIHS01_0d356c79cad3401e35ffeb75a96a96e08be3ef896b8b83841d73e890989372c5
  version: 8
