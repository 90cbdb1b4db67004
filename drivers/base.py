"""The two driver families and their small base classes.

* :class:`MocapSource` delivers :class:`~ground_station.messages.MocapFrame` objects, latest-only.
* :class:`Transport` carries commands to one vehicle and brings back its reports.

Subclasses implement two or three methods; the base owns statistics, context management and the
"closed" guard. Drivers are picked by URL through :mod:`drivers.registry`.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, Self

from ground_station.messages import ArmAck, ArmCommand, Command, LinkCommand, LinkReport, MocapFrame, VehicleMessage

from .url import DriverUrl

if TYPE_CHECKING:
    from ground_station.clock import Clock

    from .codec import CodecContext


log = logging.getLogger(__name__)


class DriverError(RuntimeError):
    """A driver could not be opened or failed while running."""


@dataclass(frozen=True)
class DriverContext:
    """What the run gives every driver besides its URL."""

    clock: Clock
    run_dir: Path | None = None
    medium: Any = None  # drivers.loopback.LoopbackMedium in lockstep
    world: Any = None  # a pose provider for sim:// mocap (sim_backends.world.SimWorld)
    codec: CodecContext | None = None
    # where a driver records run events (ground_station.runlog.RunLog.event's signature:
    # ``events(t_s, type, vehicle, level=2, **fields)``); None: python logging only
    events: Callable[..., object] | None = None


@dataclass(slots=True)
class LinkStats:
    """Counters every driver keeps (mutable, owned by the driver; read them, never write)."""

    sent: int = 0
    received: int = 0
    dropped: int = 0
    decode_errors: int = 0
    last_error: str = ""
    # connection-oriented links (CAN over socketcand): is the connection up, how often it was lost
    # and reopened; connectionless links keep the defaults
    connected: bool = True
    disconnects: int = 0
    reconnects: int = 0

    def as_dict(self) -> dict[str, int | str | bool]:
        return {
            "sent": self.sent,
            "received": self.received,
            "dropped": self.dropped,
            "decode_errors": self.decode_errors,
            "last_error": self.last_error,
            "connected": self.connected,
            "disconnects": self.disconnects,
            "reconnects": self.reconnects,
        }


@dataclass(slots=True)
class Liveness:
    """Heartbeat bookkeeping shared by the network transports: a peer is lost after ``lost_after``
    missed heartbeats of ``period_s`` (or at once when its presence, e.g. a liveliness token, goes)."""

    name: str
    period_s: float = 1.0
    lost_after: int = 3
    last_heartbeat_s: float = 0.0
    lost: bool = False
    lost_count: int = 0
    recovered_count: int = 0

    def start(self, now_s: float) -> None:
        self.last_heartbeat_s = now_s  # a grace period from the moment the link opens

    def alive(self, now_s: float) -> bool:
        return now_s - self.last_heartbeat_s <= self.lost_after * self.period_s

    def beat(self, now_s: float) -> None:
        self.last_heartbeat_s = max(self.last_heartbeat_s, now_s)
        if self.lost:
            self.lost = False
            self.recovered_count += 1
            log.warning("%s: heartbeats are back, link restored", self.name)

    def update(self, now_s: float, present: bool = True) -> bool:
        """Record a transition to lost; returns True exactly when the link has just been lost."""
        if not self.lost and (not present or not self.alive(now_s)):
            self.lost = True
            self.lost_count += 1
            why = "presence gone" if not present else f"no heartbeat for {now_s - self.last_heartbeat_s:.2f} s"
            log.warning("%s: link lost (%s, limit %d × %.2f s)", self.name, why, self.lost_after, self.period_s)
            return True
        return False


class _Lifetime:
    _opened: bool = False
    _closed: bool = False

    def open(self) -> None:
        if self._closed:
            raise DriverError(f"{type(self).__name__}: cannot reopen a closed driver")
        if not self._opened:
            self._open()
            self._opened = True

    def close(self) -> None:
        if self._opened and not self._closed:
            try:
                self._close()
            finally:
                self._closed = True
        self._closed = True

    @property
    def is_open(self) -> bool:
        return self._opened and not self._closed

    def _open(self) -> None:
        """Acquire sockets/sessions. Default: nothing to do."""

    def _close(self) -> None:
        """Release everything ``_open`` acquired. Default: nothing to do."""

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class MocapSource(_Lifetime, ABC):
    """A motion-capture source. Implement :meth:`_poll` (and ``_open``/``_close`` if needed).

    Delivery policy: latest-only. :meth:`latest` returns the newest frame received since the last
    call, or ``None`` when nothing new arrived; older undelivered frames are counted in
    ``stats.dropped`` by the subclass.
    """

    scheme: ClassVar[str] = ""

    def __init__(self, url: DriverUrl, ctx: DriverContext) -> None:
        self.url = url
        self.ctx = ctx
        self.stats = LinkStats()

    @classmethod
    def check_url(cls, url: DriverUrl) -> None:
        """Refuse (:class:`~drivers.url.DriverUrlError`) what making or opening this source from ``url``
        would refuse in the URL itself, without making it (no socket opened, no file written): the
        config's validation calls it, so that a bad URL is refused before anything starts."""

    def latest(self) -> MocapFrame | None:
        if not self.is_open:
            raise DriverError(f"{type(self).__name__}: latest() on a driver that is not open")
        return self._poll()

    @abstractmethod
    def _poll(self) -> MocapFrame | None:
        """Return the newest frame not yet delivered, or None. Never blocks."""

    #: True for sources whose frames are pushed by a receive thread, so that :meth:`wait_frame` can
    #: block until one arrives (the real-time loop then runs each tick on the frame, not on a timer).
    pushes_frames: ClassVar[bool] = False

    def wait_frame(self, timeout_s: float, after_s: float = -math.inf) -> float | None:
        """Wait up to ``timeout_s`` for a frame not yet delivered that arrived after ``after_s``; its
        arrival time (s, driver clock) or None. (A frame waiting since ``after_s`` or before stays the
        one :meth:`latest` returns until a newer one replaces it.)

        Sources that do not push frames (``pushes_frames`` False) return None at once.
        """
        return None

    def receive_thread_ids(self) -> list[int]:
        """Native ids (``threading.get_native_id()``) of the threads that receive this source's frames,
        so that a real-time run can schedule them with its loop (``ground_station.rt_priority``)."""
        return []

    def quality_counters(self) -> dict[str, int]:
        """The source's own counts of what it found wrong in the stream beyond ``stats`` (e.g. poses it
        refused), for the run's summary (``mocap``); none by default."""
        return {}


class Transport(_Lifetime, ABC):
    """A command link to one vehicle. Implement :meth:`_send` and :meth:`_poll`.

    Queue policy: commands are sent immediately (no queueing in the ground station); received
    reports are drained FIFO by :meth:`poll`. A transport never raises on a malformed incoming
    packet: it counts it in ``stats.decode_errors`` and drops it.

    Arming: :meth:`arm` sends an :class:`~ground_station.messages.ArmCommand` through the same
    :meth:`_send` (each codec maps it to its protocol's arm message); the vehicle's
    :class:`~ground_station.messages.ArmAck` comes back among the reports, and :meth:`poll` keeps it
    in :attr:`arm_ack` instead of returning it (the loop never sees acks).
    """

    scheme: ClassVar[str] = ""

    @classmethod
    def check_url(cls, url: DriverUrl, codec: CodecContext) -> None:
        """Refuse (:class:`~drivers.url.DriverUrlError`) what making this link from ``url`` for the vehicle
        ``codec`` describes would refuse in the URL itself, without making it (no socket, no file): the
        config's validation calls it, so that a bad URL is refused before anything starts."""

    def __init__(self, url: DriverUrl, vehicle: str, ctx: DriverContext) -> None:
        self.url = url
        self.vehicle = vehicle
        self.ctx = ctx
        self.stats = LinkStats()
        self.arm_requested: bool | None = None  # the last arm request sent (None: never asked)
        self.arm_ack: ArmAck | None = None  # the vehicle's answer to that request (None: none yet)

    def send(self, command: Command) -> None:
        if not self.is_open:
            raise DriverError(f"{type(self).__name__}[{self.vehicle}]: send() on a link that is not open")
        self._send(command)
        self.stats.sent += 1

    def hold_writes(self) -> None:
        """The sends until :meth:`release_writes` may be written out together, at the release (a
        tick's commands to several vehicles behind one connection: one write, one wake-up of the
        daemon). Calls nest. Default: nothing is held (every send is written at once)."""

    def release_writes(self) -> None:
        """End of :meth:`hold_writes`: what was held is written now (always call it, in a ``finally``)."""

    def arm(self, armed: bool, t_s: float | None = None, seq: int = 0) -> None:
        """Ask the vehicle to arm (``armed=True``) or disarm; its answer shows in :attr:`arm_ack`
        (and :attr:`armed`) after a later :meth:`poll`. A new request forgets the previous answer."""
        if not self.is_open:
            raise DriverError(f"{type(self).__name__}[{self.vehicle}]: arm() on a link that is not open")
        self.arm_requested = armed
        self.arm_ack = None
        self._send(ArmCommand(self.vehicle, self.ctx.clock.now() if t_s is None else t_s, armed, seq))
        self.stats.sent += 1

    @property
    def armed(self) -> bool:
        """The vehicle's arm state in its answer to the last request (False before any answer);
        ``arm_ack.accepted`` tells whether it did what was asked."""
        return self.arm_ack is not None and self.arm_ack.armed

    def poll(self) -> list[VehicleMessage]:
        if not self.is_open:
            raise DriverError(f"{type(self).__name__}[{self.vehicle}]: poll() on a link that is not open")
        msgs = self._poll()
        if not msgs:
            return []
        out: list[VehicleMessage] = [m for m in msgs if not isinstance(m, ArmAck)]
        if len(out) != len(msgs) and self.arm_requested is not None:  # an ack nobody asked for is dropped
            self.arm_ack = next(m for m in reversed(msgs) if isinstance(m, ArmAck))
        self.stats.received += len(msgs)
        return out

    @abstractmethod
    def _send(self, command: LinkCommand) -> None:
        """Encode and send one command (an :class:`~ground_station.messages.ArmCommand` too)."""

    @abstractmethod
    def _poll(self) -> Sequence[LinkReport]:
        """Return every report received since the last call (decoded, valid ones only; arm acks
        included). Never blocks."""
