"""Dual-user training (issue 12): the coupling law's oracle, its stability model; no rclpy."""
