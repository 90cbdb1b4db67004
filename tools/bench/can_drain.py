"""CAN links sharing one socketcand bus: the cost of a report tick's drain, with and without id filters.

Three followers on one socketcand bus, each ground link with a connection of its own (``share=false``;
by default they share one, see ``tools.bench.can_path_ab``), and every connection gets
every frame on it: the other nodes' reports and the other connections' commands. Each ground-station
link now hands python-can ``can_filters`` with its node's uplink ids to its connection
(:meth:`drivers.can_link.CanOptions.open_bus`), which refuses other nodes' frames from their id text
before converting them; each simulated vehicle takes only its downlink ids. This probe times both
ends, side by side in one run (alternating blocks), with the filters (the program) and without them
(every frame converted, then refused by the node's predicate, as before):

* a report tick: every vehicle sends a fault report, then every ground-station link is polled;
* a control tick: every ground-station link sends a wheel command, then every vehicle receives.

    python -m tools.bench.can_drain --ticks 400

Everything runs on 127.0.0.1 (a socketcand broker on a free port, in a thread of this process).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Collection, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext
from drivers.can_link import CanOptions, CanTransport
from drivers.codec import CodecContext
from drivers.url import DriverUrl
from ground_station.clock import MonotonicClock
from ground_station.messages import FaultReport, WheelSpeedCommand
from sim_backends.socketcand_broker import SocketcandBroker
from sim_backends.vehicle_links import CanVehiclePort

NAMES = ("f1", "f2", "f3")
SETTLE_S = 0.003  # the broker forwards the frames meanwhile (not timed)


@dataclass
class Side:
    """Per-call times [µs] of one variant: a ground-station link's poll, a vehicle's receive."""

    label: str
    poll_us: list[float]
    receive_us: list[float]
    reports: int = 0
    commands: int = 0


@contextmanager
def _unfiltered() -> Iterator[None]:
    """Open buses without filters (the behaviour before them): every frame is converted."""
    original = CanOptions.open_bus

    def open_all(self: CanOptions, accept_ids: Collection[int] = (), shared: bool = False) -> Any:
        return original(self, (), shared)

    CanOptions.open_bus = open_all  # type: ignore[method-assign]
    try:
        yield
    finally:
        CanOptions.open_bus = original  # type: ignore[method-assign]


def _links(port: int, run_dir: Path, share: bool = False) -> tuple[list[CanTransport], list[CanVehiclePort]]:
    """Three ground links and their vehicle ends on one bus; the ground links each with a connection
    of its own (``share=False``: what the filters act on) or sharing one."""
    clock = MonotonicClock()
    url = f"can+socketcand://127.0.0.1:{port}?channel=vcan0&heartbeat_s=1000&share={str(share).lower()}"
    grounds, vehicles = [], []
    for i, name in enumerate(NAMES):
        g = CanTransport(DriverUrl.parse(url), name, DriverContext(clock, run_dir, codec=CodecContext(name, "ugv", i)))
        g.open()
        grounds.append(g)
        vehicles.append(CanVehiclePort(DriverUrl.parse(url), name, "ugv", i, clock))
    return grounds, vehicles


def _block(side: Side, grounds: list[CanTransport], vehicles: list[CanVehiclePort], ticks: int, seq0: int) -> None:
    clock = time.perf_counter_ns
    for k in range(ticks):
        for v in vehicles:
            v.send(FaultReport(v.vehicle, 0.0, (0.1, 0.2), seq0 + k))
        time.sleep(SETTLE_S)
        for g in grounds:
            t0 = clock()
            side.reports += len(g.poll())
            side.poll_us.append((clock() - t0) * 1e-3)
        for g in grounds:
            g.send(WheelSpeedCommand(g.vehicle, 0.0, 1.0, 1.0, seq0 + k))
        time.sleep(SETTLE_S)
        for v in vehicles:
            t0 = clock()
            side.commands += len(v.receive())
            side.receive_us.append((clock() - t0) * 1e-3)


def run(ticks: int = 400, blocks: int = 4) -> tuple[Side, Side]:
    """Both variants, ``blocks`` alternating blocks of ``ticks / blocks`` ticks each (the first tick of
    every block is warm-up and not kept); returns (filtered, unfiltered)."""
    sides = (Side("filters (program)", [], []), Side("no filters (before)", [], []))
    per = max(2, ticks // blocks)
    with SocketcandBroker(port=0) as broker, tempfile.TemporaryDirectory() as d:
        for b in range(blocks):
            for j, side in enumerate(sides):
                ctx: AbstractContextManager[None] = _unfiltered() if j == 1 else nullcontext()
                with ctx:
                    grounds, vehicles = _links(broker.port, Path(d))
                try:
                    time.sleep(0.05)
                    warm = Side("", [], [])
                    _block(warm, grounds, vehicles, 1, 0)
                    _block(side, grounds, vehicles, per, b * per)
                finally:
                    close_links(grounds, vehicles)
    return sides


def close_links(grounds: Sequence[CanTransport], vehicles: Sequence[CanVehiclePort]) -> None:
    """Close :func:`_links`' links: the vehicle ends, then the ground links."""
    for v in vehicles:
        v.close()
    for g in grounds:
        g.close()


def stats(a: Sequence[float], width: int = 7) -> str:
    """``p50 / p99`` of ``a``, each ``width`` characters wide."""
    x = np.asarray(a)
    return f"{np.median(x):{width}.1f} / {np.percentile(x, 99):{width}.1f}"


def render(sides: tuple[Side, Side], command: str) -> str:
    f, u = sides
    lines = [
        f"`{command}` ({len(f.poll_us) // len(NAMES)} report ticks per variant, 3 nodes on one socketcand bus)",
        "",
        "| variant | ground link poll p50 / p99 [µs] | vehicle receive p50 / p99 [µs] | reports / commands decoded |",
        "|---|---:|---:|---:|",
    ]
    for s in sides:
        lines.append(f"| {s.label} | {stats(s.poll_us)} | {stats(s.receive_us)} | {s.reports} / {s.commands} |")
    lines += [
        "",
        f"Ratios (no filters ÷ filters, p50): ground link poll {np.median(u.poll_us) / np.median(f.poll_us):.2f}×, "
        f"vehicle receive {np.median(u.receive_us) / np.median(f.receive_us):.2f}×.",
    ]
    return "\n".join(lines)


def ticks_main(argv: Sequence[str] | None, module: str, doc: str | None, run: Any, render: Any) -> int:
    """The command line of a CAN probe: ``--ticks N``, ``run(N)``'s sides printed by ``render``."""
    ap = argparse.ArgumentParser(prog=f"python -m {module}", description=(doc or "").split("\n", 1)[0])
    ap.add_argument("--ticks", type=int, default=400, help="report ticks per variant")
    args = ap.parse_args(argv)
    print(render(run(args.ticks), f"python -m {module} --ticks {args.ticks}"))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return ticks_main(argv, "tools.bench.can_drain", __doc__, run, render)


if __name__ == "__main__":
    raise SystemExit(main())
