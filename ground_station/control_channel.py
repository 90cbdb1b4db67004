"""The operator's control channel: e-stop, land, pause/resume, fault injection from a second terminal.

A running ground station listens on a UDP socket on 127.0.0.1 (never another interface) and writes
``control.json`` (port, pid, and a fresh random 32-byte key, file mode 0600) into its run directory.
``ground-station ctl estop`` (or ``land``, ``pause``, ``resume``, ``inject VEHICLE G1,G2``) reads that
file and sends one datagram ``{"cmd", "args", "t_ns", "nonce", "mac"}`` authenticated with
HMAC-SHA256 over the rest; the ground station refuses (and counts) datagrams with a bad MAC, a
replayed nonce or a timestamp more than 5 s away from its own, and answers each accepted command
with ``{"ok": true, "cmd": ...}``. (The timestamp is ``CLOCK_MONOTONIC``, shared by the processes of one
machine: the channel is local by design.) The channel is independent of the visualisation link: e-stop never
depends on the live view.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import secrets
import socket
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

COMMANDS = ("estop", "land", "pause", "resume", "inject", "rejoin")
MAX_SKEW_NS = 5_000_000_000


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    cmd: str
    args: tuple[str, ...] = ()


def _mac(key: bytes, body: dict[str, Any]) -> str:
    data = json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    return hmac.new(key, data, hashlib.sha256).hexdigest()


class ControlServer:
    """The ground station's end. :meth:`poll` never blocks; call it every tick."""

    def __init__(self, run_dir: Path, port: int = 0) -> None:
        self.key = secrets.token_bytes(32)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.path = run_dir / "control.json"
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            json.dump({"host": "127.0.0.1", "port": self.port, "pid": os.getpid(), "key": self.key.hex()}, fh)
        self._nonces: deque[str] = deque(maxlen=1024)
        self.refused = 0

    def poll(self) -> list[OperatorCommand]:
        out: list[OperatorCommand] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except BlockingIOError:
                return out
            except OSError:
                return out
            cmd = self._check(data)
            if cmd is None:
                self.refused += 1
                reply = {"ok": False, "error": "refused"}
            else:
                out.append(cmd)
                reply = {"ok": True, "cmd": cmd.cmd}
            with contextlib.suppress(OSError):
                self.sock.sendto(json.dumps(reply).encode(), addr)

    def _check(self, data: bytes) -> OperatorCommand | None:
        try:
            msg = json.loads(data)
            mac = msg.pop("mac")
            if not hmac.compare_digest(mac, _mac(self.key, msg)):
                return None
            if abs(time.monotonic_ns() - int(msg["t_ns"])) > MAX_SKEW_NS:
                return None
            nonce = str(msg["nonce"])
            if nonce in self._nonces:
                return None
            self._nonces.append(nonce)
            if msg["cmd"] not in COMMANDS:
                return None
            return OperatorCommand(str(msg["cmd"]), tuple(str(a) for a in msg.get("args", ())))
        except (ValueError, KeyError, TypeError, AttributeError):
            return None

    def close(self) -> None:
        self.sock.close()
        with contextlib.suppress(OSError):
            self.path.unlink()


def find_run(runs_dir: Path) -> Path:
    """The most recent run directory under ``runs_dir`` whose ground station is still running."""
    candidates = sorted(runs_dir.glob("*/control.json"), key=lambda p: p.stat().st_mtime, reverse=True)
    for c in candidates:
        try:
            pid = json.loads(c.read_text())["pid"]
            os.kill(pid, 0)
        except (OSError, ValueError, KeyError):
            continue
        return c.parent
    raise FileNotFoundError(f"no running ground station found under {runs_dir} (no live control.json)")


def send(run_dir: Path, cmd: str, args: tuple[str, ...] = (), timeout_s: float = 2.0) -> dict[str, Any]:
    """Send one authenticated command to the ground station of ``run_dir``; returns its answer."""
    if cmd not in COMMANDS:
        raise ValueError(f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})")
    info = json.loads((run_dir / "control.json").read_text())
    key = bytes.fromhex(info["key"])
    body: dict[str, Any] = {"cmd": cmd, "args": list(args), "t_ns": time.monotonic_ns(), "nonce": secrets.token_hex(8)}
    body["mac"] = _mac(key, {k: v for k, v in body.items()})
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(json.dumps(body).encode(), (info["host"], int(info["port"])))
        try:
            data, _ = s.recvfrom(4096)
        except TimeoutError:
            return {"ok": False, "error": f"no answer within {timeout_s} s"}
    answer: dict[str, Any] = json.loads(data)
    return answer
