"""MAVLink over byte streams (TCP, serial): framing, resynchronisation, reconnection, locking, slow lines.

The contract (``test_contract.py``) runs against ``mavlink-tcp`` and ``mavlink-serial`` too; these
are what only a stream has: packets cut anywhere, noise between them, a connection that goes away and
comes back, a line slower than the commands, a port another program holds.
"""

from __future__ import annotations

import os
import random
import socket
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from linkkit import VEHICLE, build_link, free_port, wait_until, write_key
from pymavlink.generator.mavcrc import x25crc

from drivers.base import DriverContext, DriverError, LinkStats
from drivers.codec import CodecContext
from drivers.mavlink_codec import MavlinkCodec, load_dialect
from drivers.mavlink_stream import MavlinkFramer, PtyLink, SerialLink, dialect_crc_extra, x25_crc
from drivers.registry import make_transport
from drivers.url import DriverUrlError
from ground_station.clock import SimClock
from ground_station.messages import FaultReport, Heartbeat, StopCommand, Telemetry, WheelSpeedCommand
from sim_backends.vehicle_links import make_vehicle_port

CRC_EXTRA = dialect_crc_extra(load_dialect("common"))


def _packets(n: int, kind: str = "ugv", signed: bool = False) -> list[bytes]:
    """``n`` distinct ground-station packets (wheel commands, stops and heartbeats mixed)."""
    from drivers.mavlink_codec import SigningConfig

    signing = SigningConfig(os.urandom(32), 0) if signed else None
    codec = MavlinkCodec(CodecContext(VEHICLE, kind, 0), signing=signing)
    out: list[bytes] = []
    for i in range(n):
        if i % 7 == 3:
            out.append(codec.encode_command(StopCommand(VEHICLE, 0.01 * i, "hold")))
        elif i % 5 == 4:
            out.append(codec.gcs_heartbeat())
        else:
            out.append(codec.encode_command(WheelSpeedCommand(VEHICLE, 0.01 * i, 0.1 * i, -0.1 * i, i)))
    return out


# ------------------------------------------------------------------------------------------ framer


def test_the_crc_is_mavlinks_x25() -> None:
    rng = random.Random(4)
    for n in (0, 1, 2, 17, 255, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert x25_crc(data) == x25crc(data).crc


@pytest.mark.parametrize("signed", [False, True])
def test_packets_cut_at_every_byte_come_out_whole_and_in_order(signed: bool) -> None:
    pkts = _packets(40, signed=signed)
    stream = b"".join(pkts)
    for size in (1, 2, 3, 7, 13, 64, len(stream)):
        framer = MavlinkFramer(CRC_EXTRA)
        got: list[bytes] = []
        for i in range(0, len(stream), size):
            out, errors = framer.feed(stream[i : i + size])
            assert errors == []
            got += out
        assert got == pkts, f"chunks of {size} bytes"
        assert framer.pending == 0 and framer.skipped_bytes == 0


def test_noise_and_false_starts_are_skipped_without_losing_a_packet() -> None:
    pkts = _packets(30)
    rng = random.Random(7)
    stream = bytearray()
    noise_bytes = 0
    for p in pkts:
        # noise full of start bytes (0xFD/0xFE with plausible lengths): each must cost one byte only
        noise = bytes(rng.choice((0xFD, 0xFE, rng.randrange(256))) for _ in range(rng.randrange(0, 40)))
        stream += noise + p
        noise_bytes += len(noise)
    # a false start waits for the length it announces (at most 280 bytes) before its CRC fails, as
    # in the MAVLink C library: traffic that follows (here heartbeats) completes it
    tail = _packets(10)[4::5] * 6
    stream += b"".join(tail)
    framer = MavlinkFramer(CRC_EXTRA)
    got: list[bytes] = []
    errors: list[str] = []
    for i in range(0, len(stream), 11):
        out, errs = framer.feed(bytes(stream[i : i + 11]))
        got += out
        errors += errs
        assert framer.pending <= 280 + 11
    # every packet is found, in order, and every noise byte is counted as skipped
    assert got[: len(pkts)] == pkts
    assert got[len(pkts) :] == tail
    assert framer.skipped_bytes == noise_bytes
    assert errors and all("skipped" in e for e in errors)


def test_a_cut_packet_does_not_take_the_next_one_with_it() -> None:
    a, b, c = _packets(3)
    framer = MavlinkFramer(CRC_EXTRA)
    # the first packet loses its tail (a reset line, a dropped radio byte run): its announced length
    # runs into the next packet; the CRC does not match, the search restarts one byte on
    got, errors = framer.feed(a[: len(a) - 5] + b + c)
    assert got == [b, c]
    assert framer.skipped_bytes == len(a) - 5 and len(errors) == 1


def test_unknown_message_ids_and_flags_are_noise_not_packets() -> None:
    (good,) = _packets(1)
    unknown = bytearray(good)
    unknown[7:10] = (0xFF, 0xFF, 0xFF)  # msgid 16777215: no dialect has it, its CRC cannot be checked
    flags = bytearray(good)
    flags[2] = 0x04  # an incompatibility flag we do not know
    framer = MavlinkFramer(CRC_EXTRA)
    got, _ = framer.feed(bytes(unknown) + bytes(flags) + good)
    assert got == [good]
    assert framer.skipped_bytes == 2 * len(good)


def test_mavlink_1_packets_are_framed_too() -> None:
    mod = load_dialect("common")
    mav = mod.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mod.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav, force_mavlink1=True)
    assert hb[0] == 0xFE
    framer = MavlinkFramer(CRC_EXTRA)
    got = [p for b in hb + hb for p in framer.feed(bytes([b]))[0]]
    assert got == [hb, hb]


# ------------------------------------------------------------------------------------------ links


def _ground(url: str, kind: str = "ugv", run_dir: Path | None = None) -> Any:
    ctx = DriverContext(clock=SimClock(0.001), run_dir=run_dir, codec=CodecContext(VEHICLE, kind, 0))
    return make_transport(url, VEHICLE, ctx)


@pytest.mark.network
def test_tcp_signed_round_trip(tmp_path: Path) -> None:
    key = write_key(tmp_path / "link.key")
    lk = build_link("mavlink-tcp", "ugv", tmp_path, query=f"key_file={key}")
    try:
        lk.handshake()
        assert lk.ground.signed  # type: ignore[attr-defined]
        lk.ground.send(WheelSpeedCommand(VEHICLE, 1.0, 2.0, -2.0, 1))
        (cmd,) = lk.wait_commands(1)
        assert isinstance(cmd, WheelSpeedCommand) and abs(cmd.right_radps - 2.0) < 1e-3
        lk.vehicle.send(FaultReport(VEHICLE, 1.5, (1.0, 0.4)))
        (rep,) = lk.wait_reports(1)
        assert isinstance(rep, FaultReport) and abs(rep.gamma[1] - 0.4) < 1e-6
        assert lk.ground.stats.decode_errors == 0 and lk.vehicle.stats.decode_errors == 0
    finally:
        lk.close()


def test_a_vehicle_that_is_not_there_is_an_error_at_open(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)  # nothing listens
    (tmp_path / "plain").write_bytes(b"")
    cases = [
        (f"mavlink+tcp://127.0.0.1:{port}?connect_timeout_s=0.5", r"mavlink\[v1\] tcp 127\.0\.0\.1:\d+: Conn"),
        (f"mavlink+serial://{tmp_path / 'ttyNone'}", "ttyNone at 57600 baud: No such file"),
        (f"mavlink+serial://{tmp_path / 'plain'}", "plain is not a serial device"),
    ]
    for url, why in cases:
        tr = _ground(url)
        with pytest.raises(DriverError, match=why):
            tr.open()
        tr.close()


def test_bad_serial_urls_are_refused_with_the_reason() -> None:
    with pytest.raises(DriverUrlError, match="baud rate 12345"):
        _ground("mavlink+serial:///dev/ttyUSB0?baud=12345")
    with pytest.raises(DriverUrlError, match="names a device"):
        _ground("mavlink+serial://ttyUSB0")
    with pytest.raises(DriverUrlError, match="needs a port"):
        _ground("mavlink+tcp://127.0.0.1")


def test_a_serial_port_held_by_another_program_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "ttyV"
    end = PtyLink("vehicle", LinkStats(), str(path))
    end.open()
    first = SerialLink("first", LinkStats(), str(path), 57600)
    first.open()
    try:
        with pytest.raises(DriverError, match="in use by another program"):
            SerialLink("second", LinkStats(), str(path), 57600).open()
    finally:
        first.close()
        end.close()
    assert not path.exists() and not path.is_symlink()  # the vehicle end removes its link


@pytest.mark.parametrize("rtscts", [False, True])
def test_the_serial_port_is_raw_at_its_baud_rate(tmp_path: Path, rtscts: bool) -> None:
    import termios

    path = tmp_path / "ttyV"
    end = PtyLink("vehicle", LinkStats(), str(path))
    end.open()
    link = SerialLink("gs", LinkStats(), str(path), 921600, rtscts=rtscts)
    link.open()
    try:
        iflag, _oflag, cflag, lflag, ispeed, ospeed, cc = termios.tcgetattr(link._fd)  # type: ignore[arg-type]
        assert ispeed == ospeed == termios.B921600
        assert not lflag & (termios.ECHO | termios.ICANON) and not iflag & (termios.IXON | termios.IXOFF)
        assert cflag & termios.CS8 and bool(cflag & termios.CRTSCTS) == rtscts
        assert cc[termios.VMIN] == 1 and cc[termios.VTIME] == 0
    finally:
        link.close()
        end.close()


def test_a_simulated_vehicle_never_replaces_a_real_device(tmp_path: Path) -> None:
    real = tmp_path / "ttyUSB0"
    real.write_bytes(b"")
    with pytest.raises(DriverError, match="exists and is not a link"):
        make_vehicle_port(f"mavlink+serial://{real}", VEHICLE, "ugv", 0)
    assert real.read_bytes() == b""


def _poll_both(ground: Any, vehicle: Any, got_cmds: list[Any], got_reps: list[Any]) -> None:
    got_cmds += vehicle.receive()
    got_reps += ground.poll()


@pytest.mark.parametrize(
    "name",
    [
        pytest.param("mavlink-tcp", marks=pytest.mark.network),
        pytest.param("mavlink-tcpin", marks=pytest.mark.network),
        "mavlink-serial",
    ],
)
def test_a_lost_connection_is_reported_never_blocks_and_comes_back(name: str, tmp_path: Path) -> None:
    """The vehicle end goes away (its program exits, the USB adapter is pulled) and comes back at the
    same address: the ground end reports it lost at once, drops (and counts) what it cannot send
    without waiting, reconnects by itself, and traffic flows again; nothing queued during the loss is
    delivered late."""
    lk = build_link(name, "ugv", tmp_path, query="reconnect_s=0.1")
    vehicle: Any = lk.vehicle
    tr: Any = lk.ground
    events: list[tuple[float, str, str, dict[str, Any]]] = []
    tr.ctx = replace(tr.ctx, events=lambda t, typ, v, level=2, **kw: events.append((t, typ, v, kw)))
    try:
        lk.handshake()
        assert tr.stats.connected
        vehicle.close()
        # TCP: the close is seen on the next read; serial: the terminal's end is gone (EIO/hang-up)
        assert wait_until(lambda: not tr.stats.connected, timeout=3.0, each=tr.poll)
        assert tr.stats.disconnects == 1
        assert tr.lost and not tr.link_alive(lk.clock.now())  # at once, not after 3 missed heartbeats
        took = []
        dropped0 = tr.stats.dropped
        for i in range(30):
            t0 = time.perf_counter()
            tr.send(WheelSpeedCommand(VEHICLE, 0.0, 9.0, 9.0, i))  # must never arrive
            tr.poll()
            took.append(time.perf_counter() - t0)
        took.sort()
        assert took[15] < 0.005, f"median send+poll {took[15] * 1e3:.1f} ms while the vehicle was away"
        assert tr.stats.dropped - dropped0 >= 30
        # the vehicle comes back at the same address
        lk.vehicle = vehicle = make_vehicle_port(lk.url, VEHICLE, "ugv", 0, clock=lk.clock)

        def both() -> None:  # (tcpin: the vehicle end dials in from its own polls)
            tr.poll()
            vehicle.receive()

        assert wait_until(lambda: tr.stats.connected, timeout=5.0, step=0.01, each=both)
        assert tr.stats.reconnects == 1
        kinds = [e[1] for e in events]
        if name == "mavlink-tcpin":  # the vehicle dialled in during the handshake
            assert kinds[0] == "link_connected"
            kinds = kinds[1:]
        assert kinds == ["link_lost", "link_reconnected"]
        lost = next(e for e in events if e[1] == "link_lost")
        assert lost[3]["transport"] == f"mavlink+{name.split('-')[1]}" and lost[3]["cause"]
        got_cmds: list[Any] = []
        got_reps: list[Any] = []
        tr.send(StopCommand(VEHICLE, 0.0, "hold"))

        def pump() -> None:
            vehicle.send(Heartbeat(VEHICLE, 0.0, 5))  # until the vehicle end has its new connection
            _poll_both(tr, vehicle, got_cmds, got_reps)

        assert wait_until(lambda: got_cmds and got_reps, timeout=3.0, step=0.01, each=pump)
        assert all(not (isinstance(c, WheelSpeedCommand) and c.right_radps == 9.0) for c in got_cmds)
        assert any(isinstance(c, StopCommand) for c in got_cmds)
        assert any(isinstance(r, Heartbeat) for r in got_reps)
        assert vehicle.stats.decode_errors == 0
    finally:
        lk.close()


def test_a_slow_line_drops_whole_packets_and_stays_framed(tmp_path: Path) -> None:
    """A vehicle that does not read (a 57600-baud radio behind a 200 Hz command stream): the ground
    end's writes never block; once the OS buffer and the queue are full, new packets are dropped and
    counted, never half of one, so what the vehicle reads later decodes without a single error."""
    lk = build_link("mavlink-serial", "ugv", tmp_path)
    tr: Any = lk.ground
    vehicle: Any = lk.vehicle
    try:
        lk.handshake()
        took = []
        for i in range(3000):  # 3000 × 55 bytes: far more than a terminal's buffer and the queue
            t0 = time.perf_counter()
            tr.send(WheelSpeedCommand(VEHICLE, 0.001 * i, 0.001 * i, 0.0, i))
            took.append(time.perf_counter() - t0)
        took.sort()
        assert took[-10] < 0.005, f"a send took {took[-10] * 1e3:.1f} ms on a full line"
        assert tr.stats.dropped > 0 and "queue full" in tr.stats.last_error
        got: list[Any] = []

        def drained() -> bool:
            got.extend(vehicle.receive())
            tr.poll()
            ep = tr.endpoint
            return ep is not None and ep.link is not None and ep.link.queued_bytes == 0

        assert wait_until(drained, timeout=5.0)
        lk.settle(0.05)
        got += lk.got_commands
        wheels = [c for c in got if isinstance(c, WheelSpeedCommand)]
        assert len(wheels) + tr.stats.dropped >= 3000 and len(wheels) > 50
        seqs = [round(c.right_radps * 1000) for c in wheels]
        assert seqs == sorted(seqs)  # in order, none duplicated
        assert vehicle.stats.decode_errors == 0 and vehicle.endpoint.noise_bytes == 0
    finally:
        lk.close()


def test_telemetry_and_fault_reports_keep_their_order_in_one_read(tmp_path: Path) -> None:
    lk = build_link("mavlink-serial", "uav", tmp_path)
    try:
        lk.handshake()
        sent = [
            Telemetry(VEHICLE, 1.0, (("battery_v", 11.5), ("rssi", -60.0))),
            FaultReport(VEHICLE, 1.0, (1.0, 1.0, 0.5, 1.0)),
            Telemetry(VEHICLE, 1.1, (("battery_v", 11.4),)),
            Heartbeat(VEHICLE, 1.2, 3),
        ]
        for m in sent:
            lk.vehicle.send(m)
        time.sleep(0.05)  # all four in the terminal's buffer: one read gets them together
        got = lk.wait_reports(4)
        assert [type(m).__name__ for m in got] == [type(m).__name__ for m in sent]
        assert got[0].values == (("battery_v", 11.5), ("rssi", -60.0))  # type: ignore[attr-defined]
    finally:
        lk.close()


@pytest.mark.network
def test_a_flooding_vehicle_cannot_hold_a_poll(tmp_path: Path) -> None:
    """One poll reads at most MAX_READ_PER_POLL bytes; the rest waits in the OS for the next polls,
    and nothing is lost."""
    from drivers import mavlink_stream

    lk = build_link("mavlink-tcp", "ugv", tmp_path)
    try:
        lk.handshake()
        beat = MavlinkCodec(CodecContext(VEHICLE, "ugv", 0)).encode_report(Heartbeat(VEHICLE, 0.0, 1))
        n = 3 * mavlink_stream.MAX_READ_PER_POLL // len(beat) + 100
        sent = 0
        while sent < n:  # straight into the socket: the OS takes it (loopback buffers are large)
            lk.vehicle.endpoint.link._sock.sendall(beat * min(1000, n - sent))  # type: ignore[attr-defined]
            sent += min(1000, n - sent)
        time.sleep(0.2)
        per_poll = []
        for _ in range(50):
            per_poll.append(len(lk.ground.poll()))
            if sum(per_poll) >= n:
                break
        assert max(per_poll) <= mavlink_stream.MAX_READ_PER_POLL // len(beat) + 1
        assert sum(per_poll) == n and len([p for p in per_poll if p]) >= 4
        assert lk.ground.stats.decode_errors == 0
    finally:
        lk.close()
