"""ORACLE selection: the native controller or its Python twin, for tests and offline tools.

:func:`make_controller` builds the controller the console runs (``native``,
:class:`~arash_control.control.controller.NativeController`) or the Python oracle of its 1 kHz rules
(``python``, :class:`~arash_control.reference.controller.ControllerCore`) from the same keyword
arguments, so that a closed loop (``simulate``, the tests) can run either. No node imports this
module: a running console cannot switch the oracle on.
"""

from __future__ import annotations

from typing import Any

from ..control.controller import NativeController
from ..control.controller_config import ControllerError
from .controller import ControllerCore

#: Controller implementations that :func:`make_controller` builds: ``native`` (what the console
#: runs) and ``python`` (ControllerCore, the oracle).
ENGINES: tuple[str, ...] = ("native", "python")


def make_controller(engine: str = "native", **kwargs: Any) -> "NativeController | ControllerCore":
    """A controller of ``engine`` (:data:`ENGINES`) built with ControllerCore's keyword arguments.

    Raises:
        ControllerError: unknown engine (and what the constructors raise).
    """
    if engine == "native":
        return NativeController(**kwargs)
    if engine == "python":
        kwargs.pop("coupling_authority", None)
        if kwargs.pop("coupling_role", "none") != "none":
            raise ControllerError(
                "dual-user coupling runs only in the native controller (engine native)"
            )
        return ControllerCore(**kwargs)
    raise ControllerError(f"unknown controller engine {engine!r}: use one of {', '.join(ENGINES)}")
