"""Dual-user training: two consoles coupled with an authority factor (docs/training.md), the
emulated operators' hands and the scenarios that script them (:mod:`.hands`, :mod:`.scenario`)."""
