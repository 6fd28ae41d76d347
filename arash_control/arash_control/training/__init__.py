"""Dual-user training (issue 12): the emulated operators' hands and the scenarios that script
them (:mod:`.hands`, :mod:`.scenario`). No rclpy here."""
