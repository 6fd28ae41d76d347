# Reference trajectories of the papers (shared/spec/mechanism.md, "Reference trajectories").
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
