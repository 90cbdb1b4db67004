"""The leader's motor command packed by pymavlink against the codec's fast packer, side by side.

::

    python -m tools.bench.mavlink_pack_ab                             # actuator_target and bridge, signed
    python -m tools.bench.mavlink_pack_ab --profile do_set_actuator --blocks 40 --block 1000

What the real-time loop does per command on a MAVLink link (``MavlinkTransport._send`` without the
socket): ``MavlinkCodec.command_messages`` of a leader ``MotorPwmCommand`` and ``pack_gcs`` of each
message, signed. Two codecs with the same key, one forced to pymavlink's ``pack``
(``pymavlink_pack=True``, the reference) and one with the fast packer
(:func:`drivers.mavlink_codec.fast_pack`), run in alternating blocks in one process (the order swapped
every block, the first block of each not counted), so that a load change hits both alike. It prints
the median and p99 µs per command, for the whole command (``command``) and for the packing of messages
built beforehand (``pack``), and the ratios fast / pymavlink. One thread, no socket.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Final, TextIO

from drivers.codec import CodecContext
from drivers.mavlink_codec import UAV_PROFILES, MavlinkCodec, SigningConfig
from ground_station.messages import MotorPwmCommand

DEFAULT_PROFILES: Final = ("actuator_target", "bridge")
KEY: Final = bytes(range(32))
LEADER: Final = "leader"


def commands(n: int, seed: int) -> list[MotorPwmCommand]:
    """``n`` leader commands at 100 Hz with hover-ish PWM values (pwm_max 0.05)."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        a, b, c, d = (rng.uniform(0.02, 0.04) for _ in range(4))
        out.append(MotorPwmCommand(LEADER, 0.01 * i, (a, b, c, d)))
    return out


def time_block(codec: MavlinkCodec, cmds: Sequence[MotorPwmCommand], pack_only: bool) -> list[float]:
    """µs per command over ``cmds``."""
    clock = time.perf_counter_ns
    pack = codec.pack_gcs
    out: list[float] = []
    if pack_only:
        for msgs in [codec.command_messages(c) for c in cmds]:
            t0 = clock()
            for m in msgs:
                pack(m)
            out.append((clock() - t0) * 1e-3)
    else:
        to_messages = codec.command_messages
        for c in cmds:
            t0 = clock()
            for m in to_messages(c):
                pack(m)
            out.append((clock() - t0) * 1e-3)
    return out


def p99(xs: Sequence[float]) -> float:
    return statistics.quantiles(xs, n=100, method="inclusive")[98]


def run_profile(profile: str, blocks: int, block: int, signed: bool, out: TextIO) -> dict[str, tuple[float, float]]:
    """Both ways for one profile; prints and returns {"command"|"pack": (median ratio, p99 ratio)}."""
    signing = SigningConfig(KEY, 0) if signed else None
    ctx = CodecContext(LEADER, "uav", 0)
    codecs = {
        "pymavlink": MavlinkCodec(ctx, profile=profile, signing=signing, pymavlink_pack=True),
        "fast": MavlinkCodec(ctx, profile=profile, signing=signing),
    }
    cmds = commands(block, seed=len(profile))
    times: dict[tuple[str, str], list[float]] = {(w, v): [] for w in ("command", "pack") for v in codecs}
    for b in range(blocks + 1):
        order = list(codecs) if b % 2 == 0 else list(codecs)[::-1]
        for what in ("command", "pack"):
            for name in order:
                xs = time_block(codecs[name], cmds, what == "pack")
                if b > 0:  # the first block warms both up
                    times[what, name] += xs
    ratios: dict[str, tuple[float, float]] = {}
    for what in ("command", "pack"):
        ref, fast = times[what, "pymavlink"], times[what, "fast"]
        for name, xs in (("pymavlink", ref), ("fast", fast)):
            label = f"{profile} {what} {name}:"
            print(f"  {label:<42} median {statistics.median(xs):7.2f}  p99 {p99(xs):7.2f}", file=out)
        ratios[what] = (statistics.median(fast) / statistics.median(ref), p99(fast) / p99(ref))
        label = f"{profile} {what} fast / pymavlink:"
        print(f"  {label:<42} median {ratios[what][0]:7.3f}  p99 {ratios[what][1]:7.3f}", file=out)
    return ratios


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.mavlink_pack_ab", description=__doc__.split("\n", 1)[0])
    p.add_argument(
        "--profile", action="append", choices=UAV_PROFILES, help="repeatable; default actuator_target, bridge"
    )
    p.add_argument("--blocks", type=int, default=20, help="blocks each way, after one warm-up block")
    p.add_argument("--block", type=int, default=500, help="commands a block")
    p.add_argument("--unsigned", action="store_true", help="without a signing key")
    args = p.parse_args(argv)
    if args.blocks < 1 or args.block < 1:
        p.error("--blocks and --block must be >= 1")
    profiles = args.profile or list(DEFAULT_PROFILES)
    signed = "unsigned" if args.unsigned else "signed"
    print(
        f"leader MotorPwmCommand, {signed}: {args.blocks} blocks x {args.block} commands each way, alternating "
        "(µs per command)",
        file=out,
    )
    for profile in profiles:
        run_profile(profile, args.blocks, args.block, not args.unsigned, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
