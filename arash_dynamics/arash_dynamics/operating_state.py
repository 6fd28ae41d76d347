"""The console's operating states (CRTK names), one home for every package and test.

The driver publishes them in ``operating_state`` (``crtk_msgs/OperatingState``.state); the native core's
``OperatingState`` (``arash_driver/native/driver/operating_state.hpp``) has the same names. No rclpy
here, so the library cores (the controller, the simulation) may import it.
"""

from __future__ import annotations

STATE_DISABLED = "DISABLED"
#: The state in which the console takes commands.
STATE_ENABLED = "ENABLED"
STATE_FAULT = "FAULT"
#: All three, as the driver can report them.
OPERATING_STATES = (STATE_DISABLED, STATE_ENABLED, STATE_FAULT)
