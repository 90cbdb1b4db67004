"""``replay://PATH`` — a capture (.pcap/.pcapng) or a recording of NatNet datagrams as the mocap source.

URL parameters: ``rate`` (playback speed, 1 = real time, 10 = ten times faster; default 1),
``version`` (NatNet bitstream ``X.Y`` when the file holds no NAT_SERVERINFO), ``up`` (``y`` for
Motive's Y-up streaming, converted to the world's Z-up; default ``z``), ``loop`` (``true`` to start
again at the end), ``port`` (only datagrams to this UDP port; default all).

The whole file is decoded when the source opens; malformed datagrams are counted in
``stats.decode_errors`` and skipped. Frame *i* is released when ``clock.now() − t_open ≥
(t_i − t_0) / rate``; :meth:`latest` hands out the newest released frame (latest-only; older ones
released in the same call count as dropped). ``MocapFrame.t_s`` is the clock time of release.
"""

from __future__ import annotations

from pathlib import Path

from ground_station.clock import SimClock
from ground_station.messages import MocapFrame, RigidBodyPose

from .base import DriverContext, DriverError, MocapSource
from .natnet.decoder import NatNetDecodeError, StreamDecoder
from .natnet.messages import FrameOfData
from .natnet.pcap import CaptureError, read_capture
from .natnet.source import yup_to_zup
from .url import DriverUrl, DriverUrlError


class ReplaySource(MocapSource):
    scheme = "replay"

    @classmethod
    def check_url(cls, url: DriverUrl) -> None:
        path = cls._path(url)
        if not path.is_file():
            raise DriverUrlError(f"{url.raw!r}: no capture file {path}")
        cls(url, DriverContext(clock=SimClock(1.0)))  # its options (made, not opened: nothing is read)

    @staticmethod
    def _path(url: DriverUrl) -> Path:
        return Path((url.host or "") + url.path) if url.host else Path(url.path)

    def __init__(self, url: DriverUrl, ctx: DriverContext) -> None:
        super().__init__(url, ctx)
        self.path = self._path(url)
        self.rate = url.param_float("rate", 1.0)
        if not self.rate > 0:
            raise DriverUrlError(f"{url.raw!r}: rate must be > 0")
        self.version = url.param("version")
        self.up = (url.param("up", "z") or "z").lower()
        if self.up not in ("y", "z"):
            raise DriverUrlError(f"{url.raw!r}: up must be y or z")
        self.loop = url.param_bool("loop", False)
        port = url.param_int("port", 0)
        self.port = port or None
        self.frames: list[tuple[float, FrameOfData]] = []
        self._next = 0
        self._t_open = 0.0
        self._offset_s = 0.0

    def _open(self) -> None:
        try:
            datagrams = read_capture(self.path)
        except (OSError, CaptureError) as exc:
            raise DriverError(f"replay: cannot read {self.path}: {exc}") from exc
        dec = StreamDecoder(self.version)
        for d in datagrams:
            if self.port is not None and d.dport != self.port:
                continue
            try:
                msg = dec.decode(d.payload)
            except NatNetDecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
                continue
            if isinstance(msg, FrameOfData):
                self.frames.append((d.t_s, msg))
        if not self.frames:
            raise DriverError(f"replay: {self.path} holds no NatNet frames ({self.stats.decode_errors} undecodable)")
        self._t_open = self.ctx.clock.now()

    @property
    def duration_s(self) -> float:
        """Playback duration of one pass, in clock seconds."""
        return (self.frames[-1][0] - self.frames[0][0]) / self.rate

    def _to_frame(self, f: FrameOfData, now: float) -> MocapFrame:
        bodies = []
        for rb in f.rigid_bodies:
            pos, quat = yup_to_zup(rb.pos_m, rb.quat_xyzw) if self.up == "y" else (rb.pos_m, rb.quat_xyzw)
            bodies.append(RigidBodyPose(rb.id, pos, quat, rb.tracking_valid, rb.mean_error_m))
        lat = f.system_latency_s
        return MocapFrame(now, f.frame_number, tuple(bodies), lat if lat is not None else 0.0)

    def _poll(self) -> MocapFrame | None:
        now = self.ctx.clock.now()
        elapsed = (now - self._t_open) * self.rate
        t0 = self.frames[0][0]
        newest: FrameOfData | None = None
        released = 0
        while True:
            if self._next >= len(self.frames):
                if not self.loop:
                    break
                self._next = 0
                self._offset_s += self.frames[-1][0] - t0 + 1e-3
            t_i, f = self.frames[self._next]
            if t_i - t0 + self._offset_s > elapsed + 1e-12:
                break
            newest = f
            released += 1
            self._next += 1
        if newest is None:
            return None
        self.stats.received += released
        self.stats.dropped += released - 1
        return self._to_frame(newest, now)
