"""A minimal Foxglove WebSocket client (``foxglove.sdk.v1``), written from the protocol: test side.

What the Foxglove app does on "Open connection": open the socket with the subprotocol, read
``serverInfo`` and ``advertise`` (JSON text frames), send ``subscribe``, then read binary
``MessageData`` frames: opcode 0x01, u32 subscription id, u64 log time [ns], payload (here the
CDR bytes of a ROS 2 message). Uses the ``websockets`` package's synchronous client.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass, field

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


@dataclass
class Received:
    log_time_ns: int
    payload: bytes


@dataclass
class FoxgloveClient:
    url: str
    server_info: dict = field(default_factory=dict)
    channels: dict[str, dict] = field(default_factory=dict)  # topic -> advertised channel
    messages: dict[str, list[Received]] = field(default_factory=dict)  # topic -> received
    _subscriptions: dict[int, str] = field(default_factory=dict)  # subscription id -> topic

    def __post_init__(self) -> None:
        self.socket = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=20, legacy=True)
        assert self.socket.subprotocol == SUBPROTOCOL, self.socket.subprotocol

    def close(self) -> None:
        self.socket.close()

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            if frame[0] == MESSAGE_DATA:
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = self._subscriptions.get(sid)
                if topic is not None:
                    self.messages.setdefault(topic, []).append(Received(log_time, frame[13:]))
            return
        message = json.loads(frame)
        if message.get("op") == "serverInfo":
            self.server_info = message
        elif message.get("op") == "advertise":
            for channel in message["channels"]:
                self.channels[channel["topic"]] = channel
        elif message.get("op") == "unadvertise":
            gone = set(message["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}

    def pump(self, seconds: float) -> None:
        """Read frames for ``seconds``."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.socket.recv(timeout=left)
            except TimeoutError:
                return
            self._handle(frame)

    def wait_for(self, condition, timeout: float) -> bool:
        """Read frames until ``condition()`` holds (True) or ``timeout`` s pass (False)."""
        deadline = time.monotonic() + timeout
        while not condition():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                frame = self.socket.recv(timeout=min(left, 0.2))
            except TimeoutError:
                continue
            self._handle(frame)
        return True

    def subscribe(self, *topics: str) -> None:
        subscriptions = []
        for topic in topics:
            sid = len(self._subscriptions) + 1
            self._subscriptions[sid] = topic
            subscriptions.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.socket.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
