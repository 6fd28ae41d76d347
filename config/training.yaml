# Dual-user training (arash_control.training): two consoles, /trainer and /trainee, coupled in
# their cores with an authority factor a in [0, 1]; the emulated operators' hands; scenarios.
# SI units; joint order [phi, psi, d]; tip positions in the base frame [m].
# docs/training.md explains every block.

format_version: 1

# ---------------------------------------------------------------- coupling (in each console's core)
# Console i with peer j (the other console's latest measured state):
#   tau_i = g(q_i) + losses(q_i, qd_v) + w_i * clip(K (q_j - q_i) + B (qd_j - qd_i), +-force_limit)
#   w_trainer = 1 - a, w_trainee = a, qd_v = a qd_trainer + (1 - a) qd_trainee
# (the dominance-factor scheme: both consoles are drawn toward x_v = a x_trainer + (1 - a) x_trainee).
coupling:
  # Gains (docs/training.md, section stability; python -m arash_control.training.stability):
  # stable to 13 extra ticks of peer delay at a = 0.5 (any delay at a = 0 and 1), still to 8 with
  # a quarter less viscous friction on the console than identified; d as stiff as that allows, so
  # that the trainee's tip follows within 100 um RMS at a = 1 (test/test_coupling_stability.py).
  stiffness: [25.0, 20.0, 1000.0]    # K: N m/rad, N m/rad, N/m
  damping: [0.5, 0.4, 4.0]           # B: N m s/rad, N m s/rad, N s/m (the velocity filter's lag bounds B)
  force_limit: [0.3, 0.2, 2.5]       # |K e + B e_dot| bound per joint: N m, N m, N (+ max g + losses <= rated)
  peer_timeout: 0.02                 # s: an older peer state drops the coupling term (gravity only)
  feedforward:                       # joint losses compensated on qd_v (elasticity on q_i)
    velocity_epsilon: [0.05, 0.05, 0.002]
    viscous: 0.5                     # < 1: a free leading console keeps half its own damping
    coulomb: 1.0                     # the follower's whole Coulomb friction, fed forward on qd_v
    elasticity: 1.0

authority:
  initial: 1.0                       # the trainer leads
  ramp_time: 1.0                     # s: any change of a is a linear ramp this long (no step in force)
  automatic:                         # optional online adjustment (ref. 14): deviation raises a
    enabled: false
    deviation_start: 0.0005          # m of tip distance where a starts to rise
    deviation_full: 0.002            # m of tip distance where a reaches 1
    period: 0.02                     # s between adjustments

# ---------------------------------------------------------------- emulated operators' hands
hands: {}

# ---------------------------------------------------------------- scenarios
scenarios: {}
