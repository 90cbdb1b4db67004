"""MAVLink carriers side by side: UDP, signed UDP, TCP and a serial line (a pseudo-terminal).

One round trip is what a control tick and a report need from a link: the ground station sends a wheel
command, the vehicle end receives it and sends a fault report, the ground station polls until it has
it. The carriers run in alternating blocks in one process (both ends; 127.0.0.1, the pseudo-terminal
in a temporary directory), so the ratios against UDP are measured under the same load.

    python -m tools.bench.mavlink_links --trips 400
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext
from drivers.codec import CodecContext
from drivers.registry import make_transport
from ground_station.clock import MonotonicClock
from ground_station.messages import FaultReport, WheelSpeedCommand
from sim_backends.natnet_server import free_port
from sim_backends.vehicle_links import make_vehicle_port

VEHICLE = "f1"
KEY = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"
TIMEOUT_S = 1.0


def carriers(tmp: Path) -> dict[str, str]:
    """Label -> the ground station's URL (fresh ports and device path)."""
    return {
        "UDP": f"mavlink+udpout://127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
        "UDP signed": f"mavlink+udpout://127.0.0.1:{free_port(socket.SOCK_DGRAM)}?key={KEY}",
        "TCP": f"mavlink+tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}",
        "serial (pty)": f"mavlink+serial://{tmp / 'ttyBench'}?baud=921600",
    }


@dataclass
class Carrier:
    label: str
    url: str
    ground: Any
    vehicle: Any
    trips_us: list[float] = field(default_factory=list)
    lost: int = 0


def _open(label: str, url: str) -> Carrier:
    ctx = DriverContext(clock=MonotonicClock(), codec=CodecContext(VEHICLE, "ugv", 0))
    ground = make_transport(url, VEHICLE, ctx)
    stream = url.startswith(("mavlink+tcp", "mavlink+serial"))
    vehicle = make_vehicle_port(url, VEHICLE, "ugv", 0) if stream else None
    ground.open()
    if vehicle is None:
        vehicle = make_vehicle_port(url, VEHICLE, "ugv", 0)
    c = Carrier(label, url, ground, vehicle)
    for _ in range(200):  # until both ends know each other (udpout: the vehicle learns our address)
        if _trip(c, 0) is not None:
            break
    return c


def _trip(c: Carrier, seq: int) -> float | None:
    """One round trip [µs]; None if it did not complete within TIMEOUT_S."""
    t0 = time.perf_counter()
    c.ground.send(WheelSpeedCommand(VEHICLE, 0.0, 1.0, -1.0, seq))
    deadline = t0 + TIMEOUT_S
    got_cmd = False
    while time.perf_counter() < deadline:
        if not got_cmd and c.vehicle.receive():
            got_cmd = True
            c.vehicle.send(FaultReport(VEHICLE, 0.0, (1.0, 0.5), seq))
        if got_cmd and any(isinstance(r, FaultReport) for r in c.ground.poll()):
            return (time.perf_counter() - t0) * 1e6
    return None


def run(trips: int = 400, blocks: int = 8) -> list[Carrier]:
    with tempfile.TemporaryDirectory() as d:
        cs = [_open(label, url) for label, url in carriers(Path(d)).items()]
        try:
            per_block = max(1, trips // blocks)
            for b in range(blocks):
                for c in cs if b % 2 == 0 else reversed(cs):
                    for i in range(per_block):
                        t = _trip(c, b * per_block + i + 1)
                        if t is None:
                            c.lost += 1
                        else:
                            c.trips_us.append(t)
        finally:
            for c in cs:
                c.vehicle.close()
                c.ground.close()
    return cs


def render(cs: list[Carrier], cmd: str) -> str:
    base = float(np.median(cs[0].trips_us))
    lines = [
        f"`{cmd}` (one process, both ends, alternating blocks)",
        "",
        "| carrier | round trips | median [µs] | p99 [µs] | lost | median vs UDP |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for c in cs:
        a = np.asarray(c.trips_us)
        lines.append(
            f"| {c.label} | {len(a)} | {np.median(a):.0f} | {np.percentile(a, 99):.0f} | {c.lost} "
            f"| {np.median(a) / base:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.mavlink_links", description=__doc__.split("\n")[0])
    ap.add_argument("--trips", type=int, default=400, help="round trips per carrier")
    a = ap.parse_args(argv)
    print(render(run(a.trips), f"python -m tools.bench.mavlink_links --trips {a.trips}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
