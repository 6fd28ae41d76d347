"""ORACLES: the Python twins of native rules of arash_driver, kept to test the native code
against. No node and no emulator imports them.

- :mod:`.board`: ``Board``, the twin of the native board (native/emulator/board.cpp, protocol.md's
  board rules 1-7);
- :mod:`.plant`: ``ConsolePlant``, the twin of the native plant (native/emulator/plant.cpp), the
  emulated console's physics.

The driver's per-STATE logic has its oracle under test/ (test/oracles/driver_oracle.py).
"""
