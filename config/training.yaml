# Dual-user training (arash_control.training): two consoles, /trainer and /trainee, coupled in
# their cores with an authority factor a in [0, 1]; the emulated operators' hands; scenarios.
# SI units; joint order [phi, psi, d]; tip positions in the base frame [m].
# docs/training.md explains every block.

format_version: 1

# ---------------------------------------------------------------- coupling (in each console's core)
# Console i with peer j (the other console's latest measured state):
#   tau_i = g(q_i) + f_v Fv (1 - w_i) qd_i + f_e Ke q_i
#           + w_i * clip(K (r_i - q_i) + B (rd_i - qd_i) + f_v Fv qd_j + f_c Fc tanh(qd_j / v_eps), +-force_limit)
#   r_i: the anchor, q_j reached at no more than catch_up_speed (rd_i its velocity: qd_j once
#   caught up); in steady following r_i = q_j
#   w_trainer = 1 - a, w_trainee = a (the viscous terms together: f_v Fv qd_v,
#   qd_v = a qd_trainer + (1 - a) qd_trainee). All the peer drives is inside the clip: whatever a
#   peer says, it moves console i's effort by at most w_i * force_limit per joint.
# (the dominance-factor scheme: both consoles are drawn toward x_v = a x_trainer + (1 - a) x_trainee).
coupling:
  # Gains (docs/training.md, sections coupling and stability): chosen in closed loop on the
  # emulator's physics with the encoder's quantisation (test/native/test_native_coupling.py) and checked
  # by the linear model's delay margin (python -m arash_control.training.stability).
  stiffness: [10.0, 10.0, 1500.0]   # K: N m/rad, N m/rad, N/m
  damping: [0.1, 0.1, 6.0]           # B: N m s/rad, N m s/rad, N s/m (phi, psi: more damping pumps the encoder's quantisation noise)
  force_limit: [0.3, 0.2, 2.5]       # bound of all the peer drives (spring-damper + feed-forward on qd_j) per joint: N m, N m, N (+ max g + own losses <= rated)
  catch_up_speed: [0.5, 0.5, 0.02]   # rad/s, rad/s, m/s: a large disagreement closes this fast (engage, a peer back)
  peer_timeout: 0.02                 # s: an older peer state drops the coupling term (gravity only)
  # s: a peer state stamped more than this after this console's sample is from the future and
  # rejected (counted, reported), as are non-finite ones and speeds beyond console.yaml's rated
  # velocity: a future stamp would keep a silent peer "fresh". On two hosts: their clocks'
  # disagreement must stay below it (the other console may also tick up to one period later).
  peer_future_tolerance: 0.005
  feedforward:                       # joint losses compensated on qd_v (elasticity on q_i)
    velocity_epsilon: [0.05, 0.05, 0.002]
    viscous: 0.5                     # < 1: a free leading console keeps half its own damping
    coulomb: 1.0                     # the follower's Coulomb friction, fed forward on the peer's velocity x w (none on its own)
    elasticity: 1.0

authority:
  initial: 1.0                       # the trainer leads
  ramp_time: 1.0                     # s: any change of a is a linear ramp this long (no step in force)
  automatic:                         # optional online adjustment (ref. 14): deviation raises a
    enabled: false
    deviation_start: 0.0005          # m of tip distance where a starts to rise
    deviation_full: 0.002            # m of tip distance where a reaches 1
    force_start: 0.5                 # N of coupling force at the trainer's tip (the trainer resists) where a starts to rise
    force_full: 2.0                  # N where a reaches 1: a trainer who grips firmly takes over
    period: 0.02                     # s between adjustments

# ---------------------------------------------------------------- emulated operators' hands
# Each emulator's hand is a spring-damper between the instrument, where the hand holds it, and a
# target that follows a scripted path: F = K (x_target - x) + B (xd_target - xd), applied through
# the grip point's Jacobian (arash_control.training.hands builds the target table; the emulator
# plays it). The grip point is `grip` m back from the tip along the instrument, outside the RCM
# (0: the tip itself, whose lever about the RCM is only |d|). A hand entry:
#   stiffness [N/m], damping [N s/m] (isotropic; stiffness 0: a passive damper on the instrument)
#   path: tracking | tasks | passive
#   lag [s], offset_um [x, y, z um, base frame, of the hand], tremor_band [low, high Hz],
#   tremor_amplitude_um [um, of the hand: per axis the amplitude of one sinusoid of equal power],
#   skill in [0, 1]: lag, offset and tremor are scaled by (1 - skill); seed: the tremor's.
hands:
  table_period: 0.001          # s between the rows of a hand table (the emulator interpolates)
  approach_time: 2.0           # s: minimum-jerk approach from the initial tip to the path's start
  tremor_components: 3         # sinusoids per axis (seeded frequencies in the band, seeded phases)
  grip: 0.1                    # m from the tip back along the instrument to the hand (the handle)
  trainer:
    stiffness: 300.0           # N/m: a relaxed human grip, a few hundred N/m
    damping: 3.0               # N s/m
    path: tracking
    lag: 0.0
    offset_um: [0.0, 0.0, 0.0]
    tremor_band: [8.0, 12.0]
    tremor_amplitude_um: 0.0
    skill: 1.0
    seed: 1
  trainee:
    stiffness: 300.0
    damping: 3.0
    path: tracking
    lag: 0.2                   # s at skill 0 (0.1 s at the default skill 0.5)
    offset_um: [300.0, -200.0, 200.0]
    tremor_band: [8.0, 12.0]   # Hz: physiological tremor
    tremor_amplitude_um: 50.0
    skill: 0.5
    seed: 2
  passive:                     # a hand resting on the instrument: no spring, only damping
    stiffness: 0.0
    damping: 3.0
    path: passive
    lag: 0.0
    offset_um: [0.0, 0.0, 0.0]
    tremor_band: [8.0, 12.0]
    tremor_amplitude_um: 0.0
    skill: 1.0
    seed: 3

# ---------------------------------------------------------------- surgical-like tasks
# The `tasks` path: segments one after the other, from the end of the approach. Points are joint
# vectors [phi rad, psi rad, d m]: the tip's spherical coordinates about the RCM (d: its distance
# from the RCM along the instrument), all inside the workspace.
#   reach:  {kind: reach, to: [phi, psi, d], duration: s}   minimum-jerk move in joint space
#   hold:   {kind: hold, duration: s}                       stay at the current point
#   circle: {kind: circle, axis: [phi, psi], turns: n, duration: s}
#           the instrument turns about the axis through the RCM along the instrument direction
#           (phi, psi), at its current depth d: the tip circles the axis; the angle follows a
#           minimum-jerk profile (starts and ends at rest)
tasks:
  - {kind: reach, to: [0.0, 0.2617993877991494, 0.010], duration: 2.0}     # insert 10 mm
  - {kind: hold, duration: 1.0}
  - {kind: reach, to: [0.25, 0.40, 0.012], duration: 2.5}                  # a point off-axis
  - {kind: hold, duration: 1.5}
  - {kind: reach, to: [-0.25, 0.15, 0.008], duration: 3.0}                 # across the RCM axis
  - {kind: hold, duration: 1.0}
  - {kind: reach, to: [0.0, 0.50, 0.010], duration: 2.0}
  - {kind: circle, axis: [0.0, 0.2617993877991494], turns: 1.0, duration: 8.0}   # slow circle
  - {kind: hold, duration: 1.0}
  - {kind: reach, to: [0.0, 0.2617993877991494, 0.0], duration: 2.0}       # back to the RCM

# ---------------------------------------------------------------- scenarios
# A scenario scripts both hands and the authority over time (arash_control.training.scenario):
#   duration [s]
#   trainer, trainee: a hand name of `hands:` (e.g. passive), or a mapping of overrides of the
#     role's hand (`hands.trainer` / `hands.trainee`; `hand: NAME` starts from another entry)
#   authority: [{t: s, a: value}, ...], t from 0 and increasing, a in [0, 1]; the coupling node
#     applies each with the configured ramp (authority.ramp_time)
# A YAML file with one such mapping (and an optional `name:`) is a scenario too.
scenarios:
  follow_trainer:              # the trainer leads, the trainee's hand rests on its console
    duration: 30.0
    trainer: {path: tracking}
    trainee: passive
    authority: [{t: 0.0, a: 1.0}]
  follow_trainee:              # the trainee leads with its impairments, the trainer feels it
    duration: 30.0
    trainer: passive
    trainee: {path: tracking}
    authority: [{t: 0.0, a: 0.0}]
  shared:
    duration: 30.0
    trainer: {path: tracking}
    trainee: {path: tracking}
    authority: [{t: 0.0, a: 0.5}]
  handover:                    # authority passes from trainer to trainee during motion
    duration: 30.0
    trainer: {path: tracking}
    trainee: {path: tracking}
    authority: [{t: 0.0, a: 1.0}, {t: 10.0, a: 0.5}, {t: 20.0, a: 0.0}]
  tasks:
    duration: 30.0
    trainer: {path: tasks}
    trainee: {path: tasks}
    authority: [{t: 0.0, a: 1.0}, {t: 15.0, a: 0.5}]

# ---------------------------------------------------------------- the session report
# arash_control.training.report (ros_ws/training_report.sh); docs/training.md#the-session-report.
report:
  tremor_band: [8.0, 12.0]           # Hz: the tremor index band-passes the tip position here
  filter_order: 4                    # Butterworth order of each filter edge (zero phase, FFT)
  filter_settle: 0.5                 # s at each end of a recording left out of the tremor RMS
  speed_cutoff: 3.0                  # Hz: the tip is low-passed here before its speed is taken
  speed_threshold: 0.001             # m/s: "on task" while the low-passed tip moves faster
  max_lag: 1.0                       # s: the trainee's lag behind the trainer is sought in +-max_lag
  shape_spacing: 5.0e-6              # m: the trainer's path resampled by arc length for the
                                     #    shape deviation (chord error <= spacing^2 / (8 radius))
  shape_max_points: 20000            # the trainee points (evenly in time) the shape deviation uses
  progress_period: 2.0               # s between progress lines on a long bag
