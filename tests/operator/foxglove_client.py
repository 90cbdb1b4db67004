"""A minimal Foxglove WebSocket protocol client for tests (the protocol of ws-protocol's spec, spoken by
foxglove-sdk as subprotocol ``foxglove.sdk.v1``; older servers and clients call it ``foxglove.websocket.v1``).

It reads ``serverInfo``/``advertise``/``unadvertise``/``status`` (text) and message-data/time (binary)
frames, subscribes by topic and decodes protobuf payloads with the schema the server advertised.
"""

from __future__ import annotations

import base64
import json
import struct
import threading
import time
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02


@dataclass
class Received:
    """One message-data frame: the channel's topic, its log time (ns) and the raw payload."""

    topic: str
    log_time_ns: int
    payload: bytes


@dataclass
class FoxgloveClient:
    url: str
    ws: ClientConnection | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    advertised: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic → channel, kept after unadvertise
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id → channel id
    messages: list[Received] = field(default_factory=list)
    statuses: list[dict[str, Any]] = field(default_factory=list)
    times_ns: list[int] = field(default_factory=list)
    auto_subscribe: tuple[str, ...] = ()  # topic prefixes subscribed to as soon as they are advertised
    _decoders: dict[str, Any] = field(default_factory=dict)

    _stack: ExitStack = field(default_factory=ExitStack)

    def __enter__(self) -> FoxgloveClient:
        # proxy=None: never route a loopback test through an environment proxy
        cm = connect(self.url, subprotocols=list(SUBPROTOCOLS), proxy=None, open_timeout=5, compression=None)  # type: ignore[arg-type]
        self.ws = self._stack.enter_context(cm)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    @property
    def subprotocol(self) -> str | None:
        assert self.ws is not None
        return self.ws.subprotocol

    def channel(self, topic: str) -> dict[str, Any] | None:
        return next((c for c in self.channels.values() if c["topic"] == topic), None)

    def pump(self, until: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        """Read frames until ``until()`` holds or the time is up; returns ``until()``."""
        assert self.ws is not None
        deadline = time.monotonic() + timeout_s
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                frame = self.ws.recv(timeout=min(left, 0.2))
            except TimeoutError:
                continue
            self._handle(frame)
        return until()

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            op = msg.get("op")
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for c in msg["channels"]:
                    self.channels[c["id"]] = c
                    self.advertised[c["topic"]] = c
                new = [c["topic"] for c in msg["channels"] if c["topic"].startswith(self.auto_subscribe)]
                if self.auto_subscribe and new:
                    self.subscribe(new)
            elif op == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            elif op == "status":
                self.statuses.append(msg)
            return
        op = frame[0]
        if op == OP_MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            ch = self.channels.get(self.subscriptions.get(sub_id, -1))
            if ch is not None:
                self.messages.append(Received(ch["topic"], log_time, bytes(frame[13:])))
        elif op == OP_TIME:
            self.times_ns.append(struct.unpack_from("<Q", frame, 1)[0])

    def subscribe(self, topics: Iterable[str]) -> list[str]:
        """Subscribe to every advertised channel among ``topics``; returns the topics subscribed."""
        assert self.ws is not None
        subs, done = [], []
        for topic in topics:
            ch = self.channel(topic)
            if ch is None or ch["id"] in self.subscriptions.values():
                continue
            sid = len(self.subscriptions) + 1
            self.subscriptions[sid] = ch["id"]
            subs.append({"id": sid, "channelId": ch["id"]})
            done.append(topic)
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return done

    def of(self, topic: str) -> list[Received]:
        return [m for m in self.messages if m.topic == topic]

    def decode(self, msg: Received) -> Any:
        """JSON payloads → dict; protobuf payloads → a message built from the advertised schema."""
        ch = self.advertised.get(msg.topic)  # also after the server unadvertised it
        assert ch is not None, msg.topic
        if ch["encoding"] == "json":
            return json.loads(msg.payload)
        assert ch["encoding"] == "protobuf", ch["encoding"]
        cls = self._decoders.get(ch["schemaName"])
        if cls is None:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for f in fds.file:
                pool.Add(f)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
            self._decoders[ch["schemaName"]] = cls
        return cls.FromString(msg.payload)


class Pump:
    """Reads a client's frames on a thread until stopped."""

    def __init__(self, client: FoxgloveClient) -> None:
        self.client = client
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fg-test-client", daemon=True)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.client.pump(self._stop.is_set, 0.2)
        except ConnectionClosed:  # the server went away first: nothing more to read
            pass

    def __enter__(self) -> Pump:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
