# Controllers of the console (arash_control): gains, mode defaults, joint-loss feed-forward,
# start-up moves and the limits of the trajectory checks. SI units; axis order [phi, psi, d].
# Read by arash_control.control.controller_config.ControllerSettings.load (the node's parameters override the
# defaults named here).

format_version: 1

laws:
  # Eq. 13: tau = M (qdd_d + Kv e_dot + Kp e + Ki z) + C qd + g, e = q_d - q, z = integral of e.
  # Kp 1/s^2, Kv 1/s, Ki 1/s^3; integral_limit bounds |z| [rad s, rad s, m s].
  idc:
    default_gain_set: paper
    gain_sets:
      paper:            # the paper's Sec. V-B gains (no integral term)
        kp: [500.0, 750.0, 325.0]
        kv: [3.0, 2.0, 0.125]
      stiff_pd:         # tuned PD: as stiff as the delay (1 tick + the velocity filter's lag) allows
        kp: [5000.0, 5000.0, 10000.0]
        kv: [100.0, 100.0, 140.0]
      tuned:            # stiff_pd plus integral action (removes the CAD-vs-identified gravity error)
        kp: [5000.0, 5000.0, 10000.0]
        kv: [100.0, 100.0, 140.0]
        ki: [60000.0, 60000.0, 400000.0]
        integral_limit: [0.001, 0.001, 0.00005]
  # Slotine-Li: tau = M qdd_r + C qd_r + g - Kd s + Ki z, e = q - q_d, qd_r = qd_d - L e,
  # qdd_r = qdd_d - L e_dot, s = e_dot + L e. L 1/s, Kd N m s/rad (N s/m), Ki N m/(rad s) (N/(m s)).
  slotine_li:
    default_gain_set: paper
    gain_sets:
      paper:            # the follow-up study's gains
        kd: [0.4, 0.4, 10.0]
        lambda: [10.0, 10.0, 220.0]
      tuned:            # critically damped at 70, 70, 100 rad/s (cad masses), plus integral action
        kd: [0.35, 0.26, 6.9]
        lambda: [70.0, 70.0, 100.0]
        ki: [300.0, 220.0, 27600.0]
        integral_limit: [0.001, 0.001, 0.00005]

# Joint-loss feed-forward on the desired state: Fv qd_d + Fc tanh(qd_d / velocity_epsilon) + Ke q_d,
# with Fv, Fc, Ke the identified joint_losses of config/mechanism.yaml, each term times its factor.
friction_feedforward:
  enabled: false                           # default of the node parameter friction_feedforward
  velocity_epsilon: [0.0005, 0.0005, 0.00002] # rad/s, rad/s, m/s: tanh reaches 76 % of Fc there
  viscous: 1.0
  coulomb: 1.0
  elasticity: 1.0
  # The Coulomb level learned at each reversal of the desired velocity (hold, track, follow; not
  # gravity or couple; docs/control.md "Coulomb adaptation"). Across a reversal the feed-forward's
  # sign flips and a Coulomb error dFc of the model becomes a step of 2 dFc that the integral
  # must take up; `window` s later the integral's change is read as that step, `gain` of it moves
  # from the integral into the feed-forward's Fc (bumpless: the effort is the same before and
  # after), and the next reversal flips it with the sign instead of waiting for the integral.
  coulomb_adaptation:
    enabled: true
    window: 0.5        # s after the reversal (the stick-slip transient is over by 0.35 s)
    gain: 1.0          # share of the estimate taken per reversal, in (0, 2)
    limit: 0.5         # |learned correction| <= 0.5 Fc of the model
    slope_span: 0.1    # s: the integral's trend over the window's end, taken back to the reversal
    sign_speed: 3.0    # |qd_d| >= 3 velocity_epsilon is a sign (tanh(3) = 99.5 %)
  # In gravity mode (no desired state) the feed-forward acts on the measured state: the cable
  # elasticity fully, a fraction of the Coulomb friction (on the filtered velocity, with a wider
  # smooth sign), no viscous term (that would be positive velocity feedback).
  gravity_mode:
    velocity_epsilon: [0.05, 0.05, 0.002]
    viscous: 0.0
    coulomb: 0.5
    elasticity: 1.0

controller:
  default_mode: disabled        # disabled | gravity | hold | track | follow
  default_law: idc              # idc | slotine_li
  default_trajectory: tracking  # tracking | validation | cross_validation | excitation
  crossfade_time: 0.2           # s: a mode, law or trajectory change blends old and new efforts
  enable_fade_time: 0.01        # s: fade-in from zero when commanding starts (enable, after a bad sample)
  fallback_mode: hold           # where a refused start (e.g. from outside the workspace) goes
  max_sample_gap: 0.1           # s: a longer gap between samples restarts the mode from the console's state
  # s: a measured_js stamped more than this after this host's clock (on arrival) is from the
  # future: dropped, counted and logged, never the newest stamp (one +1 h stamp would make the
  # controller skip every later sample). Two hosts: their clocks must agree within it. Off in
  # lock-step (the node's parameter lockstep): a lock-step board's time runs ahead of the wall.
  future_stamp_tolerance: 0.005
  # The encoders truncate toward -inf (docs/spec/console.md): a joint read as q lies in
  # [q, q + 1 count). count_centre: the controller uses q + half a count (halves the worst
  # quantisation error); count_edge: q as measured. measured_js itself is as the spec converts.
  position_estimate: count_centre   # count_centre | count_edge
  move:                         # start-up move to a trajectory's start state (quintic)
    velocity_fraction: 0.25     # of the rated joint speed of config/console.yaml
    acceleration: [2.0, 2.0, 0.1]   # rad/s^2, rad/s^2, m/s^2
    min_duration: 1.0           # s
  hold:                         # entering hold: brake to rest (quintic) and hold there
    deceleration: [2.0, 2.0, 0.1]
    min_duration: 0.2
  follow:                       # servo_jp stream: a rate-limited 2nd-order reference filter
    timeout: 0.05               # s without a new setpoint: stale -> hold
    frequency: 10.0             # Hz, natural frequency of the reference filter (critically damped)
    velocity_fraction: 0.5      # of the rated joint speed
    acceleration: [5.0, 5.0, 0.2]
    workspace_margin: [0.01, 0.01, 0.0005]   # targets are clamped this far inside the workspace

# Before a trajectory starts it is sampled and checked (and refused with a reason if it fails).
trajectory_check:
  sample_period: 0.005          # s
  max_horizon: 60.0             # s checked of a trajectory with no period and no end
  workspace_margin: [0.0, 0.0, 0.0]
  velocity_fraction: 1.0        # of the rated joint speed
  effort_fraction: 0.8          # of the rated effort: room for the feedback
