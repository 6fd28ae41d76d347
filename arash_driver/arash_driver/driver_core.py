"""Old home of the driver's names, kept while the packages move to their new modules.

The per-STATE logic is native (``arash_driver._native``, native/driver.cpp); the parameters are
in :mod:`arash_driver.settings`, the velocity observer in :mod:`arash_driver.velocity`.
"""

from .settings import DriverCoreError, DriverSettings, default_parameters, driver_parameters_path, load_parameters_file
from .velocity import VelocityFilter

__all__ = ["DriverCoreError", "DriverSettings", "VelocityFilter", "default_parameters", "driver_parameters_path",
           "load_parameters_file"]
