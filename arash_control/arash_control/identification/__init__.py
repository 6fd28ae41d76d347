"""Identification from session bags: :mod:`.identify` (bags -> samples -> the identified
parameter file, ``python -m arash_control.identification.identify``), :mod:`.report` (its plots),
the excitation trajectory (:mod:`.excitation_design`, :mod:`.excitation_condition`), emulated
excitation sessions (:mod:`.excitation_bag`) and the whole chain's benchmark (:mod:`.benchmark`).
The estimator itself (regressor, least squares, consistency) is :mod:`arash_dynamics.identification`.
"""
