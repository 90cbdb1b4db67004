"""Client → server NatNet requests (NAT_CONNECT, keep-alive, model request, command strings)."""

from __future__ import annotations

import struct

from .messages import (
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_KEEPALIVE,
    NAT_REQUEST,
    NAT_REQUEST_MODELDEF,
    Version4,
)

CLIENT_NAME = "ftcc-ground-station"
CLIENT_VERSION: Version4 = (0, 1, 0, 0)


def _packet(msg_id: int, payload: bytes = b"") -> bytes:
    return struct.pack("<HH", msg_id, len(payload)) + payload


def sender_block(name: str, app_version: Version4, natnet_version: Version4) -> bytes:
    """The 264-byte sSender: NUL-padded 256-byte name, application version, NatNet version."""
    raw = name.encode("utf-8")[:255]
    return raw.ljust(256, b"\0") + bytes(app_version) + bytes(natnet_version)


def connect(requested_version: Version4 = (0, 0, 0, 0), subscribed_only: bool = False) -> bytes:
    """NAT_CONNECT with the 4.x connection options (as the SDK's C++ sample: 273 bytes, zero-filled).

    A requested version of 0.0.0.0 asks for the server's current bitstream.
    """
    payload = sender_block(CLIENT_NAME, CLIENT_VERSION, requested_version)
    payload += bytes([1 if subscribed_only else 0]) + bytes(requested_version) + b"\0\0\0\0"
    return _packet(NAT_CONNECT, payload)


def keepalive() -> bytes:
    return _packet(NAT_KEEPALIVE)


def request_modeldef() -> bytes:
    return _packet(NAT_REQUEST_MODELDEF)


def disconnect() -> bytes:
    return _packet(NAT_DISCONNECT)


def request(command: str) -> bytes:
    """NAT_REQUEST with a command string, e.g. ``"FrameRate"`` or ``"Bitstream,4.1"``."""
    return _packet(NAT_REQUEST, command.encode("utf-8") + b"\0")
