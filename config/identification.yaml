# Dynamic identification from session bags (arash_control.identification, ros_ws/identify.sh).
# SI units; joint order [phi, psi, d]. Read by IdentificationSettings.load; every number of the
# identification lives here.

format_version: 1

# Base-parameter reduction of the closed chain's regressor (80 standard parameters: 8 bodies x
# [m, m c (3), I about the body frame's origin (6)]).
base_parameters:
  samples: 250                 # random states stacked for the QR with column pivoting
  seed: 20261216
  acceleration: [10.0, 10.0, 0.5]   # rad/s^2, rad/s^2, m/s^2: |qdd| of the random states (|qd| up to the rated speed)
  # Columns scaled to unit norm; a pivot |R_kk| below tolerance * |R_00| is a dependent column.
  # Measured gap on this mechanism: the last independent pivot ~1e-5, the first dependent ~1e-15.
  qr_tolerance: 1.0e-10
  # A column whose norm is below this fraction of the largest is rounding noise: a parameter that
  # does not act at all (measured: 1e-14 against 8.9 for the smallest acting one).
  column_tolerance: 1.0e-10

# Offline, zero-phase estimation of qd, qdd from the recorded (encoder-quantised) positions.
filter:
  # Symmetric FIR low-pass (windowed sinc, Blackman window), applied once: zero phase by symmetry.
  # The same filter is applied to the efforts (parallel filtering), so the equation of motion
  # holds between the filtered quantities. Then central differences for qd, qdd.
  cutoff: 3.0                  # Hz (the excitation's 5th harmonic is 0.33 Hz)
  taps: 1501                   # odd; transition width about 5.5 / (taps * period) = 3.7 Hz at 1 kHz
  decimation: 20               # keep every 20th filtered sample for the least squares (50 Hz rows)

# Least squares: weights 1/sigma_j per joint (Gautier), rows with a joint speed below min_speed
# dropped for that joint (stiction and the Coulomb sign), outliers beyond outlier_sigma rejected.
least_squares:
  min_speed: [0.02, 0.02, 0.0005]        # rad/s, rad/s, m/s
  outlier_sigma: 3.0
  max_iterations: 10
  # Relative floor of sigma_j (noise-free data would otherwise give infinite weights).
  sigma_floor: 1.0e-9

# Input checks: what makes a session unusable (IdentificationError names it).
checks:
  min_duration: 8.0            # s of samples after the filter's edges are dropped
  max_gap_periods: 1.5         # a step between samples above this many nominal periods is a gap
  min_range: [0.17453292519943295, 0.17453292519943295, 0.005]   # 10 deg, 10 deg, 5 mm of travel
  min_effort_rms: 1.0e-4       # N m / N: below it nothing was actuated
  max_condition: 1.0e+5        # of the column-normalised base regressor of the data (the excitation: ~2e4)

# Physical consistency: the full per-body parameters written to the file are the ones closest to
# the prior (CAD) whose base parameters equal the identified ones; lengths scale the first and
# second moments in that distance (kg, kg m, kg m^2 made comparable).
consistency:
  prior: cad
  length_scale: 0.05           # m
  # If the closest set is not physical (a mass <= 0 or an inertia not positive definite), the
  # spatial inertia of every body is constrained positive definite (log-det barrier, Newton).
  barrier_start: 1.0
  barrier_end: 1.0e-9
  barrier_factor: 0.2
  prior_weight: 1.0e-6         # relative weight of the distance to the prior in the constrained fit

# The excitation trajectory's regressor condition number is reported on this sampling.
excitation_report:
  sample_period: 0.05          # s
