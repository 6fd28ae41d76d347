# Training tasks on the virtual eye (arash_control.eye.tasks and .scoring; docs/eye.md#tasks).
# In the spirit of the validated simulator modules (docs/spec/eye.md, "What trainees are scored
# on": navigation, forceps, vitrector, membrane peeling; task time, path length, retina contact,
# tremor, an overall score). SI units.
#
# A target is placed in the eye's own frame (docs/eye.md#the-frame): `polar` [rad] from the
# posterior pole, `azimuth` [rad] about the posterior axis from the port's side, `height` [m]
# above the retina (0: on it). The loader turns it into the base frame with config/eye.yaml.

format_version: 1

# Shared by every task's score.
scoring:
  tremor_band: [8.0, 12.0]         # Hz: physiological tremor (spec: about 8-12 Hz)
  tremor_filter_order: 4           # Butterworth band-pass order (arash_control.training.metrics)
  tremor_settle: 0.5               # s left out at both ends of the task window (filter settling)
  # The overall score: 100 x completion x exp(-sum_i x_i / scale_i) over the metrics listed in a
  # task's `scales` (x_i the metric, scale_i the value that alone costs a factor e).

tasks:
  navigation:
    description: touch the targets in order with the tip within `radius`, without retina contact
    fixtures: {lens: true, no_fly: false}   # contact is what is scored here, so no guard against it
    radius: 0.0003                 # m (chosen: 300 um, a few tremor amplitudes)
    targets:                       # 1 mm above the retina, around the posterior pole
      - {polar: 0.3490658503988659, azimuth: 0.0, height: 0.001}                  # 20 deg, 0
      - {polar: 0.3490658503988659, azimuth: 1.5707963267948966, height: 0.001}   # 20 deg, 90 deg
      - {polar: 0.3490658503988659, azimuth: 3.141592653589793, height: 0.001}    # 20 deg, 180 deg
      - {polar: 0.3490658503988659, azimuth: -1.5707963267948966, height: 0.001}  # 20 deg, -90 deg
    force_band: [0.0, 0.0]         # N: any tissue force is out of band
    scales: {time_s: 60.0, path_length_m: 0.1, retina_contacts: 2.0, integrated_force_ns: 0.01, tremor_m: 2.0e-5}

  anti_tremor:
    description: hold the tip within `radius` of the target for `hold` seconds
    fixtures: {lens: true, no_fly: true}
    radius: 0.0001                 # m (chosen: 100 um, ten times the 10 um the surgery asks for)
    hold: 5.0                      # s
    targets:
      - {polar: 0.0, azimuth: 0.0, height: 0.001}   # 1 mm above the posterior pole
    force_band: [0.0, 0.0]
    scales: {time_s: 30.0, retina_contacts: 2.0, integrated_force_ns: 0.01, tremor_m: 1.0e-5}

  peel:
    description: move along the path on the retina, within `radius` of it, the tissue force in the band
    fixtures: {lens: true, no_fly: false}   # the task is contact
    radius: 0.0003                 # m: the corridor about the path, and the start and end zones
    targets:                       # the path's waypoints, on the retina, an arc 15 deg from the pole
      - {polar: 0.2617993877991494, azimuth: -0.5235987755982988, height: 0.0}   # 15 deg, -30 deg
      - {polar: 0.2617993877991494, azimuth: 0.0, height: 0.0}                   # 15 deg, 0
      - {polar: 0.2617993877991494, azimuth: 0.5235987755982988, height: 0.0}    # 15 deg, 30 deg
    # N. Spec: peeling forces kept below about 7 mN where possible, delamination a few to about
    # 20 mN. Chosen: 5-15 mN (0.1-0.3 mm of indentation at retina.stiffness 50 N/m).
    force_band: [0.005, 0.015]
    scales: {time_s: 60.0, out_of_band_s: 5.0, peak_force_n: 0.03, tremor_m: 2.0e-5}

# The emulated hands doing each task (arash_control.eye.task_hands; docs/eye.md#the-emulated-hands),
# so that every task runs without people. A task's nominal tip path: the insertion (a
# minimum-jerk move in joint space from the emulator's initial pose, the tip at the port, to the
# task's first point, training.yaml's hands.approach_time long), then minimum-jerk legs in the
# base frame. The role's hand of training.yaml (stiffness, damping, grip, and its impairments
# lag, offset, tremor scaled by 1 - skill) plays it, with the grip below. All chosen: paced like
# a careful surgeon (a few mm/s inside the eye), short enough for a lock-step test.
hands:
  # The grip of every (non-passive) hand doing a task, instead of training.yaml's relaxed 300 N/m:
  # a co-contracted precision grip. The emulated hand sees nothing (it plays a table; a surgeon
  # corrects by eye), so its stiffness stands in for the correction: the console's friction moves
  # the tip from where the hand aims by about Fc_d / K along the instrument (the d axis' 0.28 N
  # Coulomb friction). Chosen from lock-step runs of the trainer's hand: at 300 N/m it missed every
  # navigation target by 0.5-1.9 mm; at 3000 N/m it held the anti-tremor target 54 um off (the
  # radius is 100 um); at 8000 N/m 31 um, with no oscillation (tremor index 0.4 um).
  stiffness: 8000.0                # N/m
  damping: 20.0                    # N s/m
  navigation:
    move_time: 1.5                 # s per leg from target to target (5.3 mm apart: 6.6 mm/s peak)
    dwell: 0.5                     # s at each target
  anti_tremor:
    hold_margin: 1.0               # s held beyond the task's `hold` (the hold starts once inside the radius)
  peel:
    above: 0.001                   # m above the first waypoint, where the insertion ends, and lifted back to
    depth: 0.0002                  # m the tip rests in the retina along the path: 10 mN at retina.stiffness 50 N/m, the band's
                                   # middle (the hand aims deeper, depth (1 + g k / K) = 0.325 mm, against the rendered retina)
    press_time: 1.0                # s to press in (and to lift out at the end)
    move_time: 2.0                 # s per leg along the path (~1.6 mm: ~1.5 mm/s peak)
    dwell: 0.3                     # s pressed before moving off, and at the end zone
