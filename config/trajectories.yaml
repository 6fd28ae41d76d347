# Reference trajectories of the papers (docs/spec/mechanism.md, "Reference trajectories").
# SI units; joint order [phi, psi, d].
# kind: sinusoid  ->  q_i(t) = offset_i + amplitude_i * sin(omega_i * t + phase_i)
# kind: fourier   ->  q_i(t) = q0_i + sum_l (a_il/(l wf)) sin(l wf t) - (b_il/(l wf)) cos(l wf t),
#                     wf = 2 pi / period (coefficients are chosen by us: not published)

format_version: 1

trajectories:
  validation:
    # Model validation, paper Sec. IV-D. Offline only: it exceeds the console's speed and torque
    # limits, and a controller asked to run it on the console must refuse.
    kind: sinusoid
    duration: 1.0                                      # s, t in [0, 1]
    amplitude: [0.7853981633974483, 0.7853981633974483, 0.015]   # 45 deg, 45 deg, 15 mm
    omega: [12.566370614359172, 9.42477796076938, 12.566370614359172]  # 4 pi, 3 pi, 4 pi rad/s
    phase: [0.0, 0.0, 0.0]
    offset: [0.0, 0.2617993877991494, 0.0]            # psi + 15 deg

  tracking:
    # Paper Sec. V-B (IDC on the prototype: 223 um max tip error), omega = 0.5 rad/s.
    kind: sinusoid
    amplitude: [0.6981317007977318, 0.6981317007977318, 0.013]   # 40 deg, 40 deg, 13 mm
    omega: [0.5, 0.5, 0.5]
    phase: [0.0, 0.0, 0.0]
    offset: [0.0, 0.2617993877991494, 0.0]            # psi + 15 deg

  cross_validation:
    # Follow-up calibration study: phi = 35deg sin(w t), psi = 40deg cos(w t) + 15deg,
    # d = -18mm sin(w t) - 4mm, w in {0.3, 0.5, 0.7, 0.9} rad/s (parameter w, default 0.5).
    kind: sinusoid
    amplitude: [0.6108652381980153, 0.6981317007977318, -0.018]
    omega: [0.5, 0.5, 0.5]
    omega_choices: [0.3, 0.5, 0.7, 0.9]
    phase: [0.0, 1.5707963267948966, 0.0]             # cos(w t) = sin(w t + pi/2)
    offset: [0.0, 0.2617993877991494, -0.004]

  excitation:
    # For identification: 5 harmonics per joint, period 15 s, inside these limits (the
    # follow-up paper's -14..27 mm for d lies outside the workspace; its d sign differs).
    kind: fourier
    period: 15.0
    harmonics: 5
    lower: [-0.7417649320975901, -0.4363323129985824, -0.027]    # -42.5 deg, -25 deg, -27 mm
    upper: [0.7417649320975901, 0.9599310885968813, 0.014]       #  42.5 deg,  55 deg,  14 mm
    # Chosen by us (coefficients are not published): 5 harmonics per joint with sum_l a_il = 0,
    # sum_l b_il/l = 0 and sum_l l b_il = 0, so q(0) = q0 at rest (zero velocity and acceleration);
    # random search then hill climbing on the condition number of the stacked regressor (rigid
    # body + friction + elasticity, rows weighted by the effort limits, identified model), each
    # joint scaled to span the limits above less 5 % of the range on each side. Peak speeds
    # 1.17, 0.74 rad/s, 35 mm/s; peak effort 27 % of the rated limits (identified model).
    # Units: q0 rad, rad, m; a and b rad/s (phi, psi), m/s (d).
    q0: [-0.070056937, 0.306899276, -0.00629313027]
    a:
      phi: [-0.043588166, 0.311182195, 0.230431619, 0.177040442, -0.675066091]
      psi: [-0.00204561532, 0.129533212, -0.141181473, -0.0511071748, 0.0648010507]
      d: [0.00119586892, 0.00245434506, 0.00131975973, -0.00149814099, -0.00347183273]
    b:
      phi: [-0.0224423762, -0.0370242956, 0.293492834, -0.283521327, 0.070019554]
      psi: [0.132973551, -0.234698756, -0.154607123, 0.0433524609, 0.125367097]
      d: [-0.000767076744, -0.00246319721, -0.00034139311, 0.0204863004, -0.0150455102]
