# Parameters of the console driver node (arash_driver.driver_node), a ROS 2 --params-file:
#   python -m arash_driver.driver_node --ros-args -r __ns:=/arash --params-file config/driver.yaml
# SI units; vectors are [phi, psi, d]. The driver reads this file for its defaults too
# (arash_driver.driver_core.default_parameters). Not listed here, so that their defaults come
# from the single sources (add them here, or -p on the command line, to override):
#   counts_per_motor_rev, joint_per_motor_rev, torque_constant, full_scale_current,
#   dac_full_scale_code, effort_limit, velocity_limit   <- config/console.yaml
#   joint_lower, joint_upper                            <- workspace of config/mechanism.yaml
#   core_priority, dds_priority                         <- priorities of config/realtime.yaml
# Limits may be set lower than those, never higher (the driver refuses to start).
/**:
  ros__parameters:
    board_host: "127.0.0.1"      # the board's address; STATEs from any other address/port are dropped (foreign)
    board_port: 7701             # the board's UDP port (protocol.md)
    local_host: "127.0.0.1"      # the local interface that reaches the board (its IPv4 address or name)
    local_port: 0                # the driver's UDP port, 0 = any free port
    encoder_scale: 1             # multiplies counts_per_motor_rev (pairs with the emulator's --encoder-scale)
    period: 0.001                # s, the board's tick (1 kHz)
    # Joint-limit guard: within this distance of joint_lower/joint_upper (or past it), effort
    # pushing further out is set to zero on that joint.
    guard_margin: [0.017453292519943295, 0.017453292519943295, 0.001]   # 1 deg, 1 deg, 1 mm
    command_timeout: 0.010       # s: no servo_jf for this long while enabled -> zero current (lock-step: 10 ticks)
    max_command_age: 3           # samples: a servo_jf is used while computed from a STATE at most this old
    link_timeout: 0.1            # s without a STATE -> FAULT (link lost)
    lockstep_link_timeout: 5.0   # s (wall), lock-step: the board waits for the host, so a host pause is no link loss
    keepalive_period: 0.1        # s: hello/keepalive period (10 Hz) while nobody commands and disabled
    enable_timeout: 0.05         # s (lock-step: 50 ticks): the board must show its amplifiers on after enable
    silence_disable: 1.0         # s (lock-step: ticks): a controller that commanded and went silent this long -> DISABLED (enable again)
    # Two hosts on one board (protocol.md rule 7 and transport; docs/driver.md, "two drivers"):
    # while no host holds it the board sends STATEs to the most recent COMMAND's source.
    contention_window: 1.0       # s: a STATE stream that has flowed this long is this driver's
    reclaim_after: 0.02          # s (< link_timeout): such a stream paused this long while not enabled -> a keepalive takes it back
    contention_backoff: 2.0      # s: a younger stream lost while not enabled (another host's board): a hello this often, enable refused
    lockstep: false              # answer every STATE (pairs with the emulator's --lockstep)
    external_wait: 0.0005        # s (wall): real time, wait this long after a STATE for the external controller's effort computed from it
    control_stream: true         # separate arrangement: measured_js also on control/measured_js, for the controller alone (docs/design/realtime.md)
    peer_topic: ""               # dual-user training across processes: the peer console's measured_js (e.g. /trainee/measured_js) the in-core coupling follows; "" = none
    lockstep_wait: 0.5           # s (wall): lock-step wait for a commanding controller's answer, then zero
    autostart: true              # configure and activate at start (there is no ros2 lifecycle CLI here)
    # Velocity estimate: 2nd-order tracking observer (alpha-beta) with natural frequency f_n and
    # damping zeta; at 1 kHz: -3 dB at 50 Hz, lag 4.0 ms, noise 0.019 rad/s (phi, psi), 46 um/s (d).
    velocity_filter_frequency: [50.0, 50.0, 50.0]   # Hz
    velocity_filter_damping: 0.7071067811865476
    clock_window: 1.0            # s of board time: offset = min(receive - tick) over this window
    stamp_history: 256           # recent measured_js stamps kept to map a servo_jf stamp to its STATE
    # measured_js messages the (reliable, KEEP_LAST) publisher keeps for a reader that missed
    # some: a reader further behind than this loses them for good. 1000 = 1 s at 1 kHz; lock-step
    # runs as fast as the host answers (3-5 kHz here), so 1000 is only 0.2-0.3 s there.
    measured_js_history: 1000
    diagnostics_period: 1.0      # s between /diagnostics and periodic buttons messages
    log_throttle: 1.0            # s: at most one log line per reason in this time
    # The real-time core thread (the whole 1 kHz path, no Python) and the control path's DDS
    # threads: their SCHED_FIFO priorities (core_priority, dds_priority) and CPUs are the CPU
    # plan's, config/realtime.yaml (-p core_priority:=N, dds_priority:=N, core_cpu:=N override it
    # for one run). core_cpu -1: where the plan puts the core (the first CPU) when the process
    # placed itself at start, else not pinned. lock_memory: mlockall of the process's current
    # memory. Without the privilege (root, CAP_SYS_NICE or an rtprio/memlock limit) the driver
    # logs what was refused and runs with normal scheduling.
    core_cpu: -1
    lock_memory: true
    slow_answer_threshold: 0.0005  # s: a core answer (STATE in to COMMAND out) slower than this is traced with its phases (stats.json "slow_answers")
    # The CRTK face (docs/crtk.md). A CRTK client's servo_jf (no names) or servo_cf is taken by
    # arrival, not by its stamp: it stands for crtk_command_timeout after it arrived (a Python
    # client at 200 Hz sends every 5 ms), when its stamp lies within crtk_stamp_window of the
    # newest sample's.
    crtk_command_timeout: 0.1    # s (lock-step: 100 ticks)
    crtk_stamp_window: 1.0       # s
    crtk_rate: 250.0             # Hz: measured_cp, measured_cv, measured_cf from the newest sample (0: none)
    model_params: "cad"          # the model of measured_cp/cv/cf and servo_cf/cp: cad, identified or a file
    eye_task: ""                 # the virtual eye (docs/eye.md): a task of config/tasks.yaml rendered in the core (its fixtures on or off), "" = off
    # move_jp/move_cp (carried out by the controller's follow mode): done, not busy, with the
    # joints within this of the goal and at rest; a move not done within the timeout ends.
    crtk_move_tolerance: [0.002, 0.002, 0.0002]   # rad, rad, m
    crtk_move_timeout: 10.0      # s
