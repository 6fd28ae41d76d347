"""The virtual eye the console trains on (issue 24, phase 1). No rclpy.

- :mod:`arash_dynamics.eye_config`: ``config/eye.yaml`` and ``config/tasks.yaml`` as typed,
  checked views (in arash_dynamics, so the driver reads them without arash_control);
- :mod:`.geometry`: the globe, the retina, the lens in the base frame (signed distance, normal,
  penetration, regions);
- :mod:`.forces`: the tissue force law, the virtual fixtures, the rendered force and its joint
  efforts: the oracle of the native rendering (phase 2 renders the same law at 1 kHz in the core);
- :mod:`.scoring`: a task's scores from a tip path and the tissue forces, and from a session bag;
- :mod:`.index`: the session index (SQLite), written from bags and rebuilt from them;
- :mod:`.progress`: a trainee's record over sessions (text table, plot); ``ros_ws/progress.sh``.
- :mod:`.task_hands`: the emulated hands doing each task (phase 2: ``--task`` of the launchers);
- :mod:`.contact`: the retina contact in closed loop, lock-step, and its settled figures (the
  stability verdict's and the contact benchmark's harness).

docs/eye.md has the frame, the law, the tasks and the score definitions.
"""
