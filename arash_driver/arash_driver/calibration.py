"""Drive-train conversions of docs/spec/console.md: encoder counts <-> joints, effort <-> DAC.

The numbers come from ``config/console.yaml`` (:class:`arash_dynamics.ConsoleConfig`). No rclpy.
"""

from __future__ import annotations

import numpy as np

from arash_dynamics.config import Calibration, ConsoleConfig

from .protocol import DAC_MAX


class DriveTrain:
    """Conversions for one console's calibration.

    * joint from counts: ``q = counts * joint_per_motor_rev / counts_per_motor_rev``;
    * counts from the true joint (what the encoder shows): ``floor(q / joint_per_count)``;
    * set-point: ``motor torque = effort * joint_per_motor_rev / (2 pi)``,
      ``current = motor torque / k_t``, ``dac = round(32767 * current / full_scale)``,
      saturated to +-32767.
    """

    def __init__(self, calibration: Calibration):
        self.calibration = calibration
        self.joint_per_count = calibration.joint_per_count.copy()
        self.effort_per_code = calibration.effort_per_dac_code.copy()
        self.dac_max = int(calibration.dac_full_scale_code)

    @classmethod
    def load(cls, console: ConsoleConfig | None = None) -> "DriveTrain":
        """From ``config/console.yaml`` (or an already loaded :class:`ConsoleConfig`)."""
        return cls((console or ConsoleConfig.load()).calibration)

    @property
    def max_effort(self) -> np.ndarray:
        """Joint effort at full-scale current (N m, N m, N): the DAC's saturation."""
        return self.effort_per_code * self.dac_max

    def counts_to_joint(self, counts) -> np.ndarray:
        """Joint positions [rad, rad, m] of encoder counts (3,)."""
        return np.asarray(counts, dtype=float) * self.joint_per_count

    def joint_to_counts(self, q) -> tuple[int, int, int]:
        """Encoder counts of true joint positions: truncation toward -inf of the motor side."""
        counts = np.floor(np.asarray(q, dtype=float) / self.joint_per_count)
        return (int(counts[0]), int(counts[1]), int(counts[2]))

    def effort_to_dac(self, effort) -> tuple[int, int, int]:
        """DAC codes of joint efforts (3,), rounded and saturated to +-dac_full_scale_code."""
        codes = np.clip(
            np.rint(np.asarray(effort, dtype=float) / self.effort_per_code),
            -self.dac_max,
            self.dac_max,
        )
        return (int(codes[0]), int(codes[1]), int(codes[2]))

    def dac_to_effort(self, dac) -> np.ndarray:
        """Joint efforts a board applies for DAC codes (-32768 is applied as -32767)."""
        codes = np.clip(
            np.asarray(dac, dtype=float), -min(self.dac_max, DAC_MAX), min(self.dac_max, DAC_MAX)
        )
        return codes * self.effort_per_code
