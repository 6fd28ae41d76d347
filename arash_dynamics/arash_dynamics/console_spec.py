"""The hardware contract's numbers, transcribed from docs/spec/console.md and protocol.md: the
independent bounds every configuration is checked against. No rclpy.

``config/console.yaml`` is where the software reads the console's calibration and ratings; this
module is not a second copy of that file but the spec's own values, the ones a configuration
may not exceed (ratings) or contradict (the calibration the spec fixes by part number). A test
(test/unit/test_config.py) reads console.md and protocol.md and checks every number here against
their text, so the transcription cannot drift from the spec.

Which calibration values the spec fixes and which it only assumes (console.md: "The torque
constants and the capstan radius are assumptions ... keep them in configuration so a real
console's datasheet values drop in"):

* fixed: encoder counts per motor revolution (HEDL 5540 500 CPT, MR 512 CPT, x4), the gear ratio
  ``n = 5`` of phi and psi, the full-scale currents, the DAC's full-scale code (protocol.md);
* assumed: the torque constants (force only: bounded by :func:`rated_dac_codes`) and the d axis's
  capstan (it scales every d position and speed the guards see as well as the force, so no bound
  independent of it exists: console.yaml must hold the spec's value; a real console's capstan
  goes into console.md and here together).
"""

from __future__ import annotations

import math

import numpy as np

# ---------------------------------------------------------------- protocol.md
#: s: the board's tick ("talks to the host over UDP at 1 kHz", "Every 1000 us tick").
TICK_PERIOD = 0.001
#: Board rule 4: the watchdog trips on the 20th consecutive tick without a new valid COMMAND.
WATCHDOG_TICKS = 20
#: s: "a hello/keepalive, 10 per second until STATEs arrive".
KEEPALIVE_PERIOD = 0.1
#: COMMAND ``dac``: "-32767..32767 = -full scale..+full scale current of that axis".
DAC_FULL_SCALE_CODE = 32767

# ---------------------------------------------------------------- console.md, drive train
#: Encoder counts per motor revolution, quadrature x4: HEDL 5540 500 CPT (phi, psi), MR 512 CPT (d).
COUNTS_PER_MOTOR_REV = (2000.0, 2000.0, 2048.0)
#: Transmission of phi and psi (``phi = counts * 2 pi / (2000 * 5)``).
GEAR_RATIO = 5.0
#: m of d per motor revolution: n = 20 on a 10 mm capstan radius, "3.14159 mm" as printed.
CAPSTAN_LEAD = 0.00314159
#: Joint travel per motor revolution: rad, rad, m.
JOINT_PER_MOTOR_REV = (2.0 * math.pi / GEAR_RATIO, 2.0 * math.pi / GEAR_RATIO, CAPSTAN_LEAD)
#: N m/A, motor side: "(assumed)" in console.md.
TORQUE_CONSTANT = (0.0255, 0.0255, 0.0190)
#: A at the full-scale DAC code.
FULL_SCALE_CURRENT = (4.0, 4.0, 2.0)

# ---------------------------------------------------------------- console.md, rated limits
#: "|tau_phi|, |tau_psi| <= 0.5 N m, |f_d| <= 5 N" (configurable, lower is allowed).
RATED_EFFORT = (0.5, 0.5, 5.0)
#: "joint speed <= 200 deg/s (phi, psi), 100 mm/s (d)": rad/s, rad/s, m/s.
RATED_VELOCITY = (math.radians(200.0), math.radians(200.0), 0.1)

#: Calibration fields console.yaml must hold exactly as the spec prints them (see the module
#: docstring): name -> value.
FIXED_CALIBRATION: dict[str, tuple[float, ...]] = {
    "counts_per_motor_rev": COUNTS_PER_MOTOR_REV,
    "joint_per_motor_rev": JOINT_PER_MOTOR_REV,
    "full_scale_current": FULL_SCALE_CURRENT,
}


def effort_per_dac_code(torque_constant=TORQUE_CONSTANT) -> np.ndarray:
    """Joint effort of one DAC code with the spec's calibration (console.md's formula inverted):
    ``current = full scale / 32767``, ``motor torque = current * k_t``, joint effort = motor torque
    times ``n`` (phi, psi) or ``2 pi / lead`` (d) [N m, N m, N]."""
    torque = np.asarray(FULL_SCALE_CURRENT) / DAC_FULL_SCALE_CODE * np.asarray(torque_constant)
    return torque * 2.0 * math.pi / np.asarray(JOINT_PER_MOTOR_REV)


def rated_dac_codes() -> np.ndarray:
    """The largest DAC code per axis whose effort, with the spec's calibration, is within the
    spec's rated effort: the most current the board may ever be asked for, whatever a
    configuration says (3,) int."""
    codes = np.floor(np.asarray(RATED_EFFORT) / effort_per_dac_code() + 1e-9)
    return np.minimum(codes, DAC_FULL_SCALE_CODE).astype(int)
