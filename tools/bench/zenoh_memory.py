"""Does a zenoh session's memory grow? The ground station's zenoh traffic alone, in one process.

The real-time run's resident memory grows while its Python heap does not (docs/benchmarks-history.md), so the
growth is in native code; zenoh (Rust) is one candidate. This probe opens the two ends of three
vehicles' links in one process, as :mod:`drivers.zenoh_link` declares them (a publisher per command
and pose key, a ring-buffer subscriber per vehicle, liveliness tokens and subscribers), and runs the
traffic of a 1 + 6 run's zenoh half: commands and poses at 50 Hz, fault reports at 10 Hz, heartbeats
at 1 Hz, every subscriber drained every 5 ms. It prints the resident memory every ``--every-s``.

    python -m tools.bench.zenoh_memory --duration-s 480

Everything stays on 127.0.0.1 (explicit TCP endpoints, scouting off).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import zenoh


def rss_mib() -> float:
    """Resident set size of this process [MiB] (Linux ``/proc``)."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _config(listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    c.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def run(duration_s: float, port: int, every_s: float) -> list[tuple[float, float]]:
    """The probe; returns ``(elapsed s, RSS MiB)`` samples."""
    endpoint = f"tcp/127.0.0.1:{port}"
    gs = zenoh.open(_config(listen=endpoint))
    veh = zenoh.open(_config(connect=endpoint))
    samples: list[tuple[float, float]] = []
    try:
        names = ["f4", "f5", "f6"]
        pubs = [(gs.declare_publisher(f"ftcc/{v}/cmd"), gs.declare_publisher(f"ftcc/{v}/pose")) for v in names]
        subs = [gs.declare_subscriber(f"ftcc/{v}/*", zenoh.handlers.RingChannel(256)) for v in names]
        lives = [
            gs.liveliness().declare_subscriber(f"ftcc/{v}/alive", zenoh.handlers.RingChannel(64), history=True)
            for v in names
        ]
        gs_tokens = [gs.liveliness().declare_token(f"ftcc/{v}/gs") for v in names]
        vpubs = [
            (veh.declare_publisher(f"ftcc/{v}/fault"), veh.declare_publisher(f"ftcc/{v}/heartbeat")) for v in names
        ]
        vsubs = [veh.declare_subscriber(f"ftcc/{v}/cmd", zenoh.handlers.RingChannel(256)) for v in names]
        tokens = [veh.liveliness().declare_token(f"ftcc/{v}/alive") for v in names]
        payload = b"x" * 40
        t0 = time.monotonic()
        next_sample = 0.0
        k = 0
        while (now := time.monotonic() - t0) < duration_s:
            k += 1
            for i in range(len(names)):
                if k % 4 == 0:  # 50 Hz
                    pubs[i][0].put(payload)
                    pubs[i][1].put(payload)
                if k % 20 == 0:  # 10 Hz
                    vpubs[i][0].put(payload)
                if k % 200 == 0:  # 1 Hz
                    vpubs[i][1].put(payload)
                for handler in (subs[i], lives[i], vsubs[i]):
                    while handler.try_recv() is not None:
                        pass
            if now >= next_sample:
                samples.append((round(now, 1), round(rss_mib(), 2)))
                print(f"{samples[-1][0]:8.1f} s  RSS {samples[-1][1]:8.2f} MiB", flush=True)
                next_sample += every_s
            time.sleep(0.005)
        del gs_tokens, tokens
    finally:
        veh.close()
        gs.close()
    return samples


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--duration-s", type=float, default=300.0)
    ap.add_argument("--port", type=int, default=17991, help="TCP port on 127.0.0.1")
    ap.add_argument("--every-s", type=float, default=30.0)
    args = ap.parse_args(argv)
    samples = run(args.duration_s, args.port, args.every_s)
    if len(samples) >= 3:
        (t1, m1), (t2, m2) = samples[1], samples[-1]
        rate = (m2 - m1) / max((t2 - t1) / 60.0, 1e-9)
        print(f"growth after the first sample: {rate:.3f} MiB/min over {t2 - t1:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
