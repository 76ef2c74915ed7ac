"""A Foxglove WebSocket client that watches a live view: for ``egm-dmp bench-loop --live``
and the tests.

It speaks the Foxglove WebSocket protocol (subprotocols ``foxglove.sdk.v1`` and
``foxglove.websocket.v1``, offered as the Foxglove app offers them), reads the
server info and channel advertisements, subscribes, and counts the message-data
frames per topic; for the topics it is asked to keep, it also keeps every message with
its log time. Needs the ``websockets`` package (test extra).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Collection
from typing import Any

__all__ = ["SUBPROTOCOLS", "LiveProbe"]

#: What the Foxglove app offers; foxglove-sdk 0.30 answers with the first.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
_MESSAGE_DATA = 0x01
_SERVICE_RESPONSE = 0x03
_FETCH_ASSET_RESPONSE = 0x04


class LiveProbe:
    """One WebSocket client of a live view.

    Args:
        url: ``ws://HOST:PORT``.
        read: Read frames in a thread (False: a client that never reads; its socket
            and the server's queue for it fill up).
        timeout: Connect timeout [s].
        keep: Topics whose messages are kept in :attr:`received`, each as ``(log time
            [ns], payload)`` in arrival order (the others are only counted).
    """

    def __init__(
        self,
        url: str,
        *,
        read: bool = True,
        timeout: float = 10.0,
        keep: Collection[str] = (),
    ) -> None:
        from websockets.sync.client import connect

        # Entered as a context manager (closed in close()): newer websockets
        # deprecate a connection opened without one.
        self.ws = connect(
            url,
            subprotocols=list(SUBPROTOCOLS),  # type: ignore[arg-type]
            compression=None,
            max_size=None,
            max_queue=1 if not read else 64,
            open_timeout=timeout,
        ).__enter__()
        self.subprotocol = self.ws.subprotocol
        self.server_info: dict[str, Any] = json.loads(self.ws.recv(timeout=timeout))
        self.channels: dict[int, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.counts: dict[str, int] = {}
        self.first: dict[str, bytes] = {}
        self.last: dict[str, bytes] = {}
        self.keep = frozenset(keep)
        self.received: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in self.keep}
        self.assets: dict[int, tuple[int, bytes]] = {}
        self.answers: dict[int, bytes] = {}
        self._subscriptions: dict[int, str] = {}
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        if read:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                frame = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:
                return
            self.handle(frame)

    def handle(self, frame: str | bytes) -> None:
        """Account for one frame of the server."""
        with self._lock:
            if isinstance(frame, str):
                message = json.loads(frame)
                if message.get("op") == "advertise":
                    for channel in message["channels"]:
                        self.channels[int(channel["id"])] = channel
                elif message.get("op") == "advertiseServices":
                    for service in message["services"]:
                        self.services[service["name"]] = service
                return
            opcode = frame[0]
            if opcode == _MESSAGE_DATA:
                # Opcode, subscription id (uint32), log time (uint64, ns), payload.
                subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = self._subscriptions.get(subscription, "?")
                payload = bytes(frame[13:])
                self.counts[topic] = self.counts.get(topic, 0) + 1
                self.first.setdefault(topic, payload)
                self.last[topic] = payload
                if topic in self.keep:
                    self.received[topic].append((log_time, payload))
            elif opcode == _SERVICE_RESPONSE:
                _service, call_id, n = struct.unpack_from("<III", frame, 1)
                self.answers[call_id] = bytes(frame[13 + n :])
            elif opcode == _FETCH_ASSET_RESPONSE:
                request_id, status, n = struct.unpack_from("<IBI", frame, 1)
                self.assets[request_id] = (status, bytes(frame[10 + n :]))

    def pump(self, seconds: float) -> None:
        """Read frames for this long [s] (a client without a reading thread)."""
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                self.handle(self.ws.recv(timeout=remaining))
            except TimeoutError:
                return

    def wait_for(self, predicate: Any, timeout: float) -> bool:
        """Poll ``predicate()`` until it is true or ``timeout`` [s] passes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if predicate():
                    return True
            time.sleep(0.02)
        return False

    def topics(self) -> dict[str, int]:
        """Advertised topic -> channel id."""
        with self._lock:
            return {c["topic"]: cid for cid, c in self.channels.items()}

    def subscribe(self, topics: list[str] | None = None) -> list[str]:
        """Subscribe to these topics (None: every advertised one); returns them."""
        with self._lock:
            chosen = [
                (cid, c["topic"])
                for cid, c in self.channels.items()
                if topics is None or c["topic"] in topics
            ]
            subscriptions = []
            for cid, topic in chosen:
                sub = len(self._subscriptions) + 1
                self._subscriptions[sub] = topic
                subscriptions.append({"id": sub, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        return [topic for _, topic in chosen]

    def fetch_asset(self, uri: str, request_id: int = 1) -> None:
        self.ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request_id}))

    def call_service(self, name: str, request: dict[str, Any], call_id: int = 1) -> None:
        service = self.services[name]
        payload = json.dumps(request).encode()
        header = struct.pack("<BIII", 0x02, int(service["id"]), call_id, 4) + b"json"
        self.ws.send(header + payload)

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.ws.close()
