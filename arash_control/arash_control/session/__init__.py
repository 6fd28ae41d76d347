"""Trainee sessions: bags (write, read, check, recover), the recorder, the player and the report.

Imports nothing from the controller, the laws or the trajectories; only the recorder and the
player need rclpy.

Bag library (no rclpy; import each name from the module that defines it):

- :mod:`.bag_metadata`: the bag format, storage choices, the session's custom-data keys, the
  errors, QoS and CDR helpers;
- :mod:`.bag_writer`: :class:`~.bag_writer.BagWriter` (periodic flushes, the recovery sidecar)
  and the CRC-checked mcap storage under it;
- :mod:`.threaded_writer`: :class:`~.threaded_writer.ThreadedBagWriter`, the writer on its own
  thread that a recorder feeds from its callbacks;
- :mod:`.bag_reader`: :func:`~.bag_reader.bag_info`, :func:`~.bag_reader.iter_raw`,
  :func:`~.bag_reader.ordered_messages` (receive or header-stamp order);
- :mod:`.mcap_scan`: the record-by-record scan of an mcap file that finds and places damage;
- :mod:`.bag_recovery`: :func:`~.bag_recovery.check_bag`, :func:`~.bag_recovery.recover_bag`.

Entry points (``python -m arash_control.session.X``; the ``ros_ws/*.sh`` scripts call them):
:mod:`.bag_recorder` (``record.sh``), :mod:`.bag_player` (``play.sh``), :mod:`.session_report`
(``report.sh``), :mod:`.bag_recovery` (``recover_bag.sh``). Load tools: :mod:`.tools`.

This file imports nothing, so that ``python -m`` of a module here runs it only once.
"""
