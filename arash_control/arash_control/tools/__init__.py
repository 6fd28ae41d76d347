"""Offline tools, run by hand or by the launcher scripts, never on the 1 kHz path: the closed-loop
simulation (:mod:`.simulate`) and the robustness table (:mod:`.robustness`), the controller and
real-time benchmarks (:mod:`.controller_benchmark`, :mod:`.realtime_benchmark`), a console run's
summary (:mod:`.run_summary`) and a stand-in for ``ros2 topic echo`` (:mod:`.topic_echo`).
"""
