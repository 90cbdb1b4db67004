"""CAN links over socketcand: a command's send and a report tick's poll, direct against python-can's conversions.

A real-time tick sends each CAN robot its wheel command and logs the frame to ``can.log``; a report
tick drains every link. The socketcand client now writes a frame's ``< send … >`` element and parses a
``< frame … >`` element without a ``can.Message`` (:meth:`drivers.can_bus.SocketcandClient.send_frame`,
:meth:`~drivers.can_bus.SocketcandClient.take_frames`), and the candump line is formatted from the
frame (:meth:`drivers.can_link.CanLog.write_frame`); tests hold each to python-can's own output.
The three links of one bus also share one connection to the daemon
(:class:`drivers.can_bus.SharedSocketcand`: read once a tick, and a control tick's commands, held by
the runner, written in one go: one wake-up of the daemon instead of three). The sends below are held
and released as the runner does (on connections of their own each is still a write of its own).
This times the three ways side by side in one run (alternating blocks; three followers on one bus,
the run's ``can.log`` written, as in the 1 + 6 rehearsal):

* the program: one shared connection, the direct paths;
* a connection per link (``share=false``), the direct paths;
* a connection per link, python-can's conversions (before): ``to_message`` →
  ``convert_can_message_to_ascii_message``, ``convert_ascii_message_to_can_message`` →
  ``from_message``, ``CanutilsLogWriter``.

    python -m tools.bench.can_path_ab --ticks 400

Everything runs on 127.0.0.1 (a socketcand broker on a free port, in a thread of this process).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.can_bus import SocketcandClient, to_message
from drivers.can_codec import CanFrame
from drivers.can_link import CanLog, CanTransport
from ground_station.messages import FaultReport, WheelSpeedCommand
from sim_backends.socketcand_broker import SocketcandBroker
from sim_backends.vehicle_links import CanVehiclePort
from tools.bench.can_drain import SETTLE_S, _links, close_links, stats, ticks_main


@dataclass
class Side:
    """Per-tick times [µs] of one variant: the three links' command sends of a control tick, their
    polls of a report tick (with a shared connection the first poll reads for all three)."""

    label: str
    send_us: list[float] = field(default_factory=list)
    poll_us: list[float] = field(default_factory=list)
    reports: int = 0
    commands: int = 0


@contextmanager
def python_can_conversions() -> Iterator[None]:
    """Inside: the client has no direct paths (``CanPort`` falls back to ``send``/``recv`` with
    ``can.Message`` objects) and the log writes every frame through ``CanutilsLogWriter``."""
    saved: dict[str, Any] = {n: SocketcandClient.__dict__[n] for n in ("send_frame", "take_frames")}
    saved_write = CanLog.__dict__["write_frame"]

    def write_frame(self: CanLog, frame: CanFrame, t_s: float, is_rx: bool) -> None:
        self.write(to_message(frame, t_s, str(self.writer.channel), is_rx=is_rx))

    for n in saved:
        delattr(SocketcandClient, n)
    CanLog.write_frame = write_frame  # type: ignore[method-assign]
    try:
        yield
    finally:
        for n, f in saved.items():
            setattr(SocketcandClient, n, f)
        CanLog.write_frame = saved_write  # type: ignore[method-assign]


def _block(side: Side, grounds: list[CanTransport], vehicles: list[CanVehiclePort], ticks: int, seq0: int) -> None:
    clock = time.perf_counter_ns
    for k in range(ticks):
        for v in vehicles:
            v.send(FaultReport(v.vehicle, 0.0, (0.1, 0.2), seq0 + k))
        time.sleep(SETTLE_S)
        t0 = clock()
        for g in grounds:
            side.reports += len(g.poll())
        side.poll_us.append((clock() - t0) * 1e-3)
        cmds = [WheelSpeedCommand(g.vehicle, 0.0, 1.0, -1.0, seq0 + k) for g in grounds]
        t0 = clock()
        for g in grounds:  # as the runner does around a control tick's follower commands
            g.hold_writes()
        for g, cmd in zip(grounds, cmds, strict=True):
            g.send(cmd)
        for g in grounds:
            g.release_writes()
        side.send_us.append((clock() - t0) * 1e-3)
        time.sleep(SETTLE_S)
        for v in vehicles:
            side.commands += len(v.receive())


def run(ticks: int = 400, blocks: int = 4) -> tuple[Side, Side, Side]:
    """The three variants in ``blocks`` rounds, their order alternating (each block's first tick is
    warm-up, not kept); returns (shared, own connections, python-can)."""
    sides = (
        Side("shared connection, direct (program)"),
        Side("a connection per link, direct"),
        Side("a connection per link, python-can's conversions (before)"),
    )
    per = max(2, ticks // blocks)
    with SocketcandBroker(port=0) as broker, tempfile.TemporaryDirectory() as d:
        for b in range(blocks):
            for j in (0, 1, 2) if b % 2 == 0 else (2, 1, 0):
                side = sides[j]
                ctx: AbstractContextManager[None] = python_can_conversions() if j == 2 else nullcontext()
                with ctx:
                    grounds, vehicles = _links(broker.port, Path(d), share=j == 0)
                    try:
                        time.sleep(0.05)
                        _block(Side(""), grounds, vehicles, 1, 0)
                        _block(side, grounds, vehicles, per, b * per)
                    finally:
                        close_links(grounds, vehicles)
    return sides


def render(sides: tuple[Side, Side, Side], command: str) -> str:
    sh, d, p = sides
    lines = [
        f"`{command}` ({len(d.poll_us)} ticks per variant, 3 nodes on one socketcand bus, can.log on)",
        "",
        "| variant | 3 command sends p50 / p99 [µs] | 3 polls of a report tick p50 / p99 [µs] "
        "| reports / commands through |",
        "|---|---:|---:|---:|",
    ]
    for s in sides:
        lines.append(f"| {s.label} | {stats(s.send_us, 6)} | {stats(s.poll_us, 6)} | {s.reports} / {s.commands} |")
    lines += [
        "",
        "Ratios of the p50s: "
        f"python-can ÷ direct (own connections): command send {np.median(p.send_us) / np.median(d.send_us):.2f}×, "
        f"report-tick poll {np.median(p.poll_us) / np.median(d.poll_us):.2f}×; "
        f"own connections ÷ shared (direct): command send {np.median(d.send_us) / np.median(sh.send_us):.2f}×, "
        f"report-tick poll {np.median(d.poll_us) / np.median(sh.poll_us):.2f}×; "
        f"python-can (before) ÷ the program: command send {np.median(p.send_us) / np.median(sh.send_us):.2f}×, "
        f"report-tick poll {np.median(p.poll_us) / np.median(sh.poll_us):.2f}×.",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    return ticks_main(argv, "tools.bench.can_path_ab", __doc__, run, render)


if __name__ == "__main__":
    raise SystemExit(main())
