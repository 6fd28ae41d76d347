"""The bag API of session bags, re-exported: the code lives in :mod:`arash_control.session`.

``from arash_control import bagio`` keeps working for the names it always had (tests, scripts,
lab notebooks); new code inside ``arash_control`` imports from the module that defines a name:

- :mod:`arash_control.session.bag_metadata`: format constants (:data:`TYPESTORE`,
  :data:`CUSTOM_DATA_KEYS`, ...), :class:`BagError`, :class:`BagWriteError`, QoS, YAML and
  CDR helpers;
- :mod:`arash_control.session.bag_writer`: :class:`BagWriter`;
- :mod:`arash_control.session.threaded_writer`: :class:`ThreadedBagWriter`, :class:`WriterStats`;
- :mod:`arash_control.session.bag_reader`: :func:`bag_info`, :func:`iter_raw`,
  :func:`deserialize`, :func:`ordered_messages`, ...;
- :mod:`arash_control.session.mcap_scan`: :class:`Damage` (the scan of an mcap file);
- :mod:`arash_control.session.bag_recovery`: :func:`check_bag`, :func:`recover_bag`,
  :func:`main_recover` (``python -m arash_control.session.bag_recovery DIR``, i.e.
  ``ros_ws/recover_bag.sh``).

The rosbags QoS types (:class:`Qos` and its policy enums) are re-exported too.
"""

from __future__ import annotations

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from .session.bag_metadata import (
    ARASH_FORMAT,
    BAG_FORMAT_VERSION,
    CONTROLLER_CONFIG_TOPIC,
    CUSTOM_DATA_KEYS,
    DEFAULT_FLUSH_PERIOD,
    DEFAULT_STORAGE,
    ROS_DISTRO,
    SIDECAR_NAME,
    STORAGE_CHOICES,
    STRING_TYPE,
    TYPESTORE,
    BagError,
    BagWriteError,
    make_qos,
    qos_from_profile,
    ros_message_class,
    serialize_string,
    session_folder_name,
    software_version,
    to_yaml,
    utc_iso,
)
from .session.bag_reader import (
    BagInfo,
    OrderedMessage,
    RawMessage,
    TopicSummary,
    bag_info,
    deserialize,
    has_header,
    header_stamp_ns,
    iter_raw,
    ordered_messages,
)
from .session.bag_recovery import (
    EXIT_CORRUPT,
    EXIT_ERROR,
    EXIT_RECOVERED,
    BagCheck,
    BagCorruptError,
    RecoveryReport,
    check_bag,
    main_recover,
    recover_bag,
)
from .session.bag_writer import BagWriter
from .session.mcap_scan import MCAP_MAGIC, Damage
from .session.threaded_writer import ThreadedBagWriter, WriterStats

__all__ = [
    "ARASH_FORMAT",
    "BAG_FORMAT_VERSION",
    "CONTROLLER_CONFIG_TOPIC",
    "CUSTOM_DATA_KEYS",
    "DEFAULT_FLUSH_PERIOD",
    "DEFAULT_STORAGE",
    "EXIT_CORRUPT",
    "EXIT_ERROR",
    "EXIT_RECOVERED",
    "MCAP_MAGIC",
    "ROS_DISTRO",
    "SIDECAR_NAME",
    "STORAGE_CHOICES",
    "STRING_TYPE",
    "TYPESTORE",
    "BagCheck",
    "BagCorruptError",
    "BagError",
    "BagInfo",
    "BagWriteError",
    "BagWriter",
    "Damage",
    "OrderedMessage",
    "Qos",
    "QosDurability",
    "QosHistory",
    "QosLiveliness",
    "QosReliability",
    "QosTime",
    "RawMessage",
    "RecoveryReport",
    "ThreadedBagWriter",
    "TopicSummary",
    "WriterStats",
    "bag_info",
    "check_bag",
    "deserialize",
    "has_header",
    "header_stamp_ns",
    "iter_raw",
    "main_recover",
    "make_qos",
    "ordered_messages",
    "qos_from_profile",
    "recover_bag",
    "ros_message_class",
    "serialize_string",
    "session_folder_name",
    "software_version",
    "to_yaml",
    "utc_iso",
]
