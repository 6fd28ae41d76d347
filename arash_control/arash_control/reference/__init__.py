"""ORACLES: the Python twins of native rules, kept to test the native code against. No node
imports them; the console cannot switch one on.

- :mod:`.controller`: ``ControllerCore``, the twin of the native controller's 1 kHz rules
  (arash_driver/native/control/controller.cpp);
- :mod:`.coupling`: the dual-user coupling law, the twin of the native controller's mode
  ``couple`` (its configuration is :mod:`arash_control.training.coupling`);
- :mod:`.engines`: ``make_controller(engine)``, the native controller or that twin, for the
  tests and the offline closed-loop tools that compare the two.
"""
