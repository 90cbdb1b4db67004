"""``natnet`` command line: decode captures, watch a live stream, run the emulator.

::

    natnet decode [--version X.Y] [--clock-hz HZ] FILE...     one JSON object per datagram
    natnet listen URL [--duration S] [--json]                 live rate / bodies / latency, once a second
    natnet serve [--version 3.1] [--unicast] [--bodies N] …   NatNet server emulator on 127.0.0.1

``decode`` reads ``.bin`` files (one datagram each) and ``.pcap``/``.pcapng`` captures (their UDP
payloads), in the order given. The version comes from a NAT_SERVERINFO unless ``--version`` is given:
within a capture from the capture's own server info; across consecutive ``.bin`` files from the last
one seen (so ``frame-000.bin frame-001.bin …`` works); a frame met before any server info is decoded with
every known layout and the newest that consumes it exactly is used (``version_guessed`` lists the
candidates). A datagram that does not decode prints ``{"message": "error", "reason": …}``. Exit code
0 when every datagram decoded, 1 otherwise, 2 on usage errors.

Entry point: :func:`main` (hooked into ``ground-station natnet …``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

from drivers.natnet.decoder import NatNetDecodeError, StreamDecoder, decode_frame, guess_frame_versions
from drivers.natnet.messages import (
    NAT_FRAMEOFDATA,
    Connect,
    EchoRequest,
    EchoResponse,
    EmptyMessage,
    FrameOfData,
    MessageString,
    ModelDefinitions,
    NatNetMessage,
    NatNetVersion,
    OpaqueMessage,
    Request,
    Response,
    ServerInfo,
    message_name,
)
from drivers.natnet.pcap import CaptureError, is_capture, read_capture

# ------------------------------------------------------------------------------------------ JSON views


def _clean(x: Any) -> Any:
    """JSON-safe: non-finite floats become strings, tuples lists."""
    if isinstance(x, float):
        return x if math.isfinite(x) else repr(x)
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def _v(t: tuple[int, ...]) -> str:
    return ".".join(str(p) for p in t)


def frame_json(f: FrameOfData) -> dict[str, Any]:
    return {
        "message": "frame",
        "frame_number": f.frame_number,
        "timestamp_s": f.timestamp_s,
        "rigid_bodies": [
            {
                "id": rb.id,
                "position_m": list(rb.pos_m),
                "quaternion_xyzw": list(rb.quat_xyzw),
                "mean_error_m": rb.mean_error_m,
                "tracking_valid": rb.tracking_valid,
            }
            for rb in f.rigid_bodies
        ],
        "version": f"{f.version.major}.{f.version.minor}",
        "marker_sets": [m.name for m in f.marker_sets],
        "other_markers": len(f.other_markers_raw) // 12,
        "labeled_markers": len(f.labeled_marker_rows),
        "skeletons": len(f.skeletons),
        "assets": len(f.assets),
        "params": f.params,
        "models_changed": f.tracked_models_changed,
        "system_latency_s": f.system_latency_s,
    }


def message_json(msg: NatNetMessage) -> dict[str, Any]:
    if isinstance(msg, FrameOfData):
        return frame_json(msg)
    if isinstance(msg, ServerInfo):
        return {
            "message": "server_info",
            "app_name": msg.app_name,
            "app_version": _v(msg.sender.app_version),
            "natnet_version": _v(msg.sender.natnet_version),
            "clock_frequency_hz": msg.clock_frequency_hz,
            "data_port": msg.data_port,
            "multicast": msg.multicast,
            "multicast_group": msg.multicast_group,
        }
    if isinstance(msg, ModelDefinitions):
        return {
            "message": "modeldef",
            "rigid_bodies": [
                {"id": d.id, "name": d.name, "parent_id": d.parent_id, "markers": len(d.marker_positions_m)}
                for d in msg.rigid_bodies
            ],
            "marker_sets": [d.name for d in msg.marker_sets],
            "skeletons": [{"id": d.id, "name": d.name, "bones": len(d.bones)} for d in msg.skeletons],
            "assets": [{"id": d.id, "name": d.name} for d in msg.assets],
            "descriptions": len(msg.descriptions),
        }
    if isinstance(msg, Connect):
        return {
            "message": message_name(msg.msg_id),
            "name": msg.sender.name,
            "app_version": _v(msg.sender.app_version),
            "natnet_version": _v(msg.sender.natnet_version),
            "requested_version": _v(msg.requested_version) if msg.requested_version else None,
        }
    if isinstance(msg, Request):
        return {"message": "request", "command": msg.command}
    if isinstance(msg, Response):
        return {"message": "response", "int": msg.int_value, "float": msg.float_value, "text": msg.text}
    if isinstance(msg, MessageString):
        return {"message": "message_string", "text": msg.text}
    if isinstance(msg, EchoRequest):
        return {"message": "echo_request", "client_timestamp": msg.client_timestamp}
    if isinstance(msg, EchoResponse):
        return {
            "message": "echo_response",
            "client_timestamp": msg.client_timestamp,
            "server_received_ticks": msg.server_received_ticks,
        }
    if isinstance(msg, EmptyMessage):
        return {"message": message_name(msg.msg_id)}
    assert isinstance(msg, OpaqueMessage)
    return {"message": message_name(msg.msg_id), "msg_id": msg.msg_id, "bytes": len(msg.payload)}


# ------------------------------------------------------------------------------------------ decode


def _datagrams(path: Path) -> Iterator[tuple[int, bytes, dict[str, Any]]]:
    if is_capture(path):
        for i, dg in enumerate(read_capture(path)):
            yield i, dg.payload, {"src": f"{dg.src}:{dg.sport}", "dst": f"{dg.dst}:{dg.dport}", "t_s": dg.t_s}
    else:
        yield 0, path.read_bytes(), {}


def cmd_decode(args: argparse.Namespace, out: TextIO) -> int:
    sd = StreamDecoder(args.version, args.clock_hz)
    ok = errors = 0
    for name in args.files:
        path = Path(name)
        try:
            capture = path.is_file() and is_capture(path)
            if capture:  # a capture is self-contained: its own server info decides its version
                sd = StreamDecoder(args.version, args.clock_hz)
            for index, payload, where in _datagrams(path):
                record: dict[str, Any] = {"file": name, "index": index, **where}
                try:
                    if sd.version is None and len(payload) >= 2 and payload[0] == NAT_FRAMEOFDATA and payload[1] == 0:
                        candidates = guess_frame_versions(payload)
                        if not candidates:
                            raise NatNetDecodeError("frame decodes under no known NatNet version (give --version)")
                        msg: NatNetMessage = decode_frame(payload, candidates[0], sd.clock_frequency_hz)
                        record |= message_json(msg)
                        record["version_guessed"] = [f"{v.major}.{v.minor}" for v in candidates]
                    else:
                        record |= message_json(sd.decode(payload))
                    ok += 1
                except NatNetDecodeError as exc:
                    errors += 1
                    record |= {"message": "error", "reason": str(exc), "msg_id": exc.msg_id}
                out.write(json.dumps(_clean(record)) + "\n")
            if capture:
                sd = StreamDecoder(args.version, args.clock_hz)
        except (OSError, CaptureError) as exc:
            errors += 1
            out.write(json.dumps({"file": name, "message": "error", "reason": str(exc)}) + "\n")
    print(f"natnet decode: {ok} decoded, {errors} errors", file=sys.stderr)
    return 0 if errors == 0 else 1


# ------------------------------------------------------------------------------------------ listen


def cmd_listen(args: argparse.Namespace, out: TextIO) -> int:
    from drivers.base import DriverContext, DriverError
    from drivers.natnet.source import NatNetSource
    from drivers.url import DriverUrl, DriverUrlError
    from ground_station.clock import MonotonicClock

    clock = MonotonicClock()
    try:
        src = NatNetSource(DriverUrl.parse(args.url), DriverContext(clock=clock))
    except DriverUrlError as exc:
        print(f"natnet listen: {exc}", file=sys.stderr)
        return 2
    try:
        src.open()
    except DriverError as exc:
        print(f"natnet listen: {exc}", file=sys.stderr)
        return 1
    last = None
    next_print = clock.now() + args.interval
    end = clock.now() + args.duration if args.duration else math.inf
    try:
        while clock.now() < end:
            f = src.latest()
            if f is not None:
                last = f
            now = clock.now()
            if now >= next_print:
                next_print += args.interval
                _print_status(src, last, now, out, args.json)
            time.sleep(0.002)
    except KeyboardInterrupt:
        pass
    finally:
        src.close()
    return 0


def _print_status(src: Any, frame: Any, now: float, out: TextIO, as_json: bool) -> None:
    st = src.natnet_stats()
    ages = {b.body_id: b.age_s for b in st.bodies}
    bodies = []
    if frame is not None:
        for b in frame.bodies:
            bodies.append(
                {
                    "id": b.body_id,
                    "name": b.name,
                    "position_m": list(b.pos_m),
                    "quaternion_xyzw": list(b.quat_xyzw),
                    "tracking_valid": b.tracking_valid,
                    "age_s": ages.get(b.body_id),
                }
            )
    if as_json:
        rec = {
            "t_s": round(now, 3),
            "rate_hz": st.rate_hz,
            "frames": st.frames,
            "dropped": st.dropped,
            "frame_gaps": st.frame_gaps,
            "decode_errors": st.decode_errors,
            "latency_s": st.last_latency_s,
            "version": st.version,
            "bodies": bodies,
        }
        out.write(json.dumps(_clean(rec)) + "\n")
    else:
        lat = f"{st.last_latency_s * 1e3:.2f} ms" if st.last_latency_s is not None else "n/a"
        head = (
            f"[{now:7.1f} s] {st.rate_hz:6.1f} Hz  frames {st.frames}  dropped {st.dropped}  gaps {st.frame_gaps}"
            f"  errors {st.decode_errors}  latency {lat}  NatNet {st.version or '?'}"
        )
        parts = [head]
        for b in bodies:
            x, y, z = b["position_m"]
            age = f"{b['age_s'] * 1e3:.0f} ms" if b["age_s"] is not None else "never"
            flag = "" if b["tracking_valid"] else " (lost)"
            parts.append(f"{b['id']} {b['name'] or '?'} ({x:+.3f}, {y:+.3f}, {z:+.3f}) age {age}{flag}")
        out.write("  |  ".join(parts) + "\n")
    out.flush()


# ------------------------------------------------------------------------------------------ serve


def cmd_serve(args: argparse.Namespace, out: TextIO) -> int:
    from sim_backends.natnet_server import NatNetServerEmulator, ServedBody

    def bodies(t: float) -> list[ServedBody]:
        out_: list[ServedBody] = []
        for i in range(args.bodies):
            phase = t + i * 2 * math.pi / max(1, args.bodies)
            yaw = phase / 2
            out_.append(
                ServedBody(
                    i + 1,
                    f"body{i + 1}",
                    (math.cos(phase), math.sin(phase), 0.5 + 0.1 * i),
                    (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
                )
            )
        return out_

    try:
        emu = NatNetServerEmulator(
            version=args.version,
            bodies=bodies,
            command_port=args.port,
            data_port=args.data_port,
            multicast=not args.unicast,
            rate_hz=args.rate,
        )
    except ValueError as exc:
        print(f"natnet serve: {exc}", file=sys.stderr)
        return 2
    with emu:
        out.write(
            f"NatNet {args.version} emulator on 127.0.0.1:{emu.command_port} "
            f"({'unicast' if args.unicast else f'multicast {emu.group}:{emu.data_port} on loopback'}), "
            f"{args.bodies} bodies at {args.rate:g} Hz\n"
        )
        out.flush()
        try:
            if args.duration:
                time.sleep(args.duration)
            else:
                while True:
                    time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    out.write(f"sent {emu.stats.frames_sent} frames\n")
    return 0


# ------------------------------------------------------------------------------------------ main


def _version_arg(text: str) -> NatNetVersion:
    try:
        return NatNetVersion.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def build_parser(prog: str = "natnet") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="OptiTrack NatNet tools")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("decode", help="decode .bin datagrams and .pcap/.pcapng captures to JSON lines")
    d.add_argument("files", nargs="+", metavar="FILE")
    d.add_argument("--version", type=_version_arg, default=None, help="NatNet version (default: from server info)")
    d.add_argument("--clock-hz", type=float, default=None, help="server clock frequency (default: from server info)")
    li = sub.add_parser("listen", help="show a live NatNet stream (rate, bodies, latency)")
    li.add_argument("url", help="natnet://SERVER:1510?mode=multicast&iface=…")
    li.add_argument("--duration", type=float, default=0.0, help="seconds to run (default: until Ctrl-C)")
    li.add_argument("--interval", type=float, default=1.0, help="seconds between status lines")
    li.add_argument("--json", action="store_true", help="JSON lines instead of text")
    s = sub.add_parser("serve", help="run the NatNet server emulator on 127.0.0.1")
    s.add_argument("--version", default="3.1")
    s.add_argument("--unicast", action="store_true")
    s.add_argument("--port", type=int, default=1510)
    s.add_argument("--data-port", type=int, default=1511)
    s.add_argument("--rate", type=float, default=120.0)
    s.add_argument("--bodies", type=int, default=2)
    s.add_argument("--duration", type=float, default=0.0)
    return p


def main(argv: list[str] | None = None, out: TextIO | None = None) -> int:
    stream = out if out is not None else sys.stdout
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else 2
    if args.command == "decode":
        return cmd_decode(args, stream)
    if args.command == "listen":
        return cmd_listen(args, stream)
    return cmd_serve(args, stream)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
