"""Benchmarks and load tools of the session code (not tests: their figures depend on the machine).

- :mod:`.bag_benchmark`: the recorder under load (``python -m arash_control.session.tools.bag_benchmark``),
  and the numbered load publisher the recorder tests use;
- :mod:`.stall_benchmark`: what a stalled reliable reader loses, and why.
"""
