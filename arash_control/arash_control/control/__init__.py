"""Control: the laws and their gain sets (:mod:`.laws`), the reference trajectories
(:mod:`.trajectories`), the controller's configuration and whole-trajectory checks
(:mod:`.controller_config`) and the console's controller, the native one (:mod:`.controller`).
No rclpy. The Python oracle of the controller's rules is :mod:`arash_control.reference`.
"""
