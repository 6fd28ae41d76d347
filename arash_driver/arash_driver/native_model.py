"""The console's model as the native core's ``Model`` (C++ Pinocchio). No rclpy.

One constructor for every user of the core's model: the in-core controller
(:mod:`arash_control.control.controller`), the eye's renderer (:mod:`.eye_settings`) and the
tests. It lives in the driver package because the driver builds the renderer itself at configure
and imports nothing of arash_control.
"""

from __future__ import annotations

from arash_dynamics.model import ConsoleModel
from arash_dynamics.urdf import BASE_FRAME, TIP_FRAME

from ._native import Model as NativeModel


def native_model(model: ConsoleModel) -> NativeModel:
    """The C++ Pinocchio model of the same URDF and gravity as ``model`` (tip and base frames
    of :mod:`arash_dynamics.urdf`)."""
    return NativeModel(model.urdf_xml, float(model.mechanism.gravity), TIP_FRAME, BASE_FRAME)
