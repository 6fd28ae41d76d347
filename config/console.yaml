# Console drive train calibration, rated limits, and the emulated console (docs/spec/console.md).
# SI units. Axis order: [phi, psi, d]. The torque constants and the capstan are assumptions of the
# spec (the paper gives motor families and ratios, not windings): put a real console's datasheet
# values here.

format_version: 1

calibration:
  # Encoder counts per motor revolution (quadrature x4): HEDL 5540 500 CPT, HEDL 5540 500 CPT, MR 512 CPT.
  counts_per_motor_rev: [2000, 2000, 2048]
  # Joint travel per motor revolution: rad for phi, psi (2 pi / n, n = 5); m for d (n = 20 on a
  # 10 mm capstan radius: 3.14159 mm of d per motor revolution, as the spec prints it).
  joint_per_motor_rev: [1.2566370614359172, 1.2566370614359172, 0.00314159]
  torque_constant: [0.0255, 0.0255, 0.0190]   # N m/A, motor side
  full_scale_current: [4.0, 4.0, 2.0]         # A at DAC code +-32767
  dac_full_scale_code: 32767

limits:
  effort: [0.5, 0.5, 5.0]                                   # |tau_phi|, |tau_psi| N m; |f_d| N (rated, haptic safety)
  velocity: [3.490658503988659, 3.490658503988659, 0.1]     # 200 deg/s, 200 deg/s, 100 mm/s
  # Joint travel is the workspace of config/mechanism.yaml.

emulator:
  port: 7701
  initial_pose: [0.0, 0.2617993877991494, 0.0]   # rad, rad, m: (0, 15 deg, 0)
  period: 0.001                                  # s, one STATE per tick
  substeps: 10                                   # integration sub-steps per tick (>= 10)
  # Mechanical end stops outside the workspace, acting only past the stop.
  end_stop_margin: [0.08726646259971647, 0.08726646259971647, 0.003]   # 5 deg, 5 deg, 3 mm
  end_stop_stiffness: [50.0, 50.0, 5000.0]       # N m/rad, N m/rad, N/m
  end_stop_damping: [0.5, 0.5, 50.0]             # N m s/rad, N m s/rad, N s/m
  truth_params: identified                       # rigid-body truth of the emulated mechanism
  # A console that is not its model (emulator --perturb SEED, simulate --robustness): the truth's
  # body masses (inertias with them) and its joint losses (viscous, Coulomb, elasticity, per
  # joint), each times a seeded factor uniform in 1 +- the fraction (issue 22's ranges; the
  # identification fixture's truth uses 0.10 and 0.25).
  perturbation:
    mass_fraction: 0.08
    loss_fraction: 0.20
  watchdog_ticks: 20                             # board: trip on the 20th tick without a new COMMAND
  host: 127.0.0.1                                # UDP listen address of the emulated board
  lockstep_timeout: 2.0                          # s of wall time a lock-step tick waits for its answer
  log_flush_period: 0.1                          # s of wall time between flushes of the truth and event logs
  progress_period: 5.0                           # s of wall time between progress lines on stderr
  event_echo_period: 1.0                         # s: at most one stderr line per event name per period
  # The tick thread's SCHED_FIFO priority and CPU (a CPU of its own: it stands in for the
  # dedicated board) are the CPU plan's: config/realtime.yaml.
  # Real-time figures (freshness, latency, trips) hold only for runs in which the emulator stalled
  # on at most this fraction of its ticks (console.md: 0.1 %); the exit line flags runs above it.
  max_stalled_fraction: 0.001
  # A tick that starts later than this fraction of the period is a stall: the tick timeline
  # restarts from now instead of the next tick following at once (a catch-up burst would give the
  # host far less than a tick to answer). 1.0 = only whole missed ticks.
  resync_late: 0.25
