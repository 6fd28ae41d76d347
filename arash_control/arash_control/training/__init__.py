"""Dual-user training: two consoles coupled with an authority factor (docs/training.md)."""
