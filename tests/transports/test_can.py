"""CAN specifics: the DBC, clamping, can.log, the socketcand broker (also as its own process)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from linkkit import VEHICLE, build_link, free_port, wait_until

from drivers.base import DriverContext
from drivers.can_bus import SocketcandClient
from drivers.can_codec import DBC_PATH, FUNCTION_MASK, CanCodec
from drivers.can_link import CanTransport
from drivers.codec import CodecContext
from drivers.url import DriverUrl
from ground_station.clock import SimClock
from ground_station.messages import FaultReport, Heartbeat, StopCommand, Telemetry, WheelSpeedCommand
from sim_backends.socketcand_broker import SocketcandBroker
from sim_backends.vehicle_links import CanVehiclePort

REPO = Path(__file__).resolve().parents[2]


def test_dbc_defines_every_frame_and_cantools_accepts_it() -> None:
    db = cantools.database.load_file(str(DBC_PATH), frame_id_mask=FUNCTION_MASK)
    assert isinstance(db, cantools.database.can.Database)
    names = {m.name for m in db.messages}
    assert names == {
        "FTCC_Stop",
        "FTCC_Arm",
        "FTCC_ArmAck",
        "FTCC_StopAck",
        "FTCC_FaultReport",
        "FTCC_WheelSetpoint",
        "FTCC_MotorPwm",
        "FTCC_Telemetry",
        "FTCC_Heartbeat",
        "FTCC_GsHeartbeat",
    }
    assert all(m.frame_id & 0xF == 0 and m.length <= 8 for m in db.messages)
    # node 3's fault report is found through the mask
    assert db.get_message_by_frame_id(0x103).name == "FTCC_FaultReport"


def test_out_of_range_values_are_clamped_and_counted() -> None:
    codec = CanCodec(CodecContext(VEHICLE, "ugv", 0))
    got = codec.decode_command(codec.encode_command(WheelSpeedCommand(VEHICLE, 0.0, 100.0, float("nan"), 300)))
    assert isinstance(got, WheelSpeedCommand)
    assert got.right_radps == pytest.approx(32.767) and got.left_radps == pytest.approx(-32.767)
    assert codec.clamped == 2
    rep = codec.decode_report(codec.encode_report(FaultReport(VEHICLE, 0.0, (1.7, -0.2))))
    assert isinstance(rep, FaultReport) and rep.gamma == (1.0, 0.0)


def test_telemetry_records_span_frames_and_unknown_keys_are_skipped() -> None:
    codec = CanCodec(CodecContext(VEHICLE, "ugv", 0))
    msg = Telemetry(VEHICLE, 0.0, (("battery_v", 11.5), ("colour", 3.0), ("right_radps", 4.25), ("left_radps", -1.0)))
    frames = codec.report_frames(msg)
    assert len(frames) == 3 and codec.skipped_keys == 1
    got = [codec.report_from_frame(f, 0.0) for f in frames]
    assert got[:2] == [None, None]
    assert isinstance(got[2], Telemetry)
    assert got[2].values == (("battery_v", 11.5), ("right_radps", 4.25), ("left_radps", -1.0))
    # a lost middle frame drops the record, it does not merge two records
    frames2 = codec.report_frames(msg)
    assert codec.report_from_frame(frames2[0], 0.0) is None
    assert codec.report_from_frame(frames2[2], 0.0) is None


def test_node_ids_and_broadcast_stop() -> None:
    a = CanCodec(CodecContext("a", "ugv", 0))
    b = CanCodec(CodecContext("b", "ugv", 1))
    assert (a.node, b.node) == (1, 2)
    wheel = a.command_frames(WheelSpeedCommand("a", 0.0, 1.0, 1.0))[0]
    assert a.is_downlink_for_me(wheel) and not b.is_downlink_for_me(wheel)
    stop = a.broadcast_stop_frame("estop")
    assert stop.arbitration_id == 0x080 and a.is_downlink_for_me(stop) and b.is_downlink_for_me(stop)
    cmd = b.command_from_frame(stop, 0.0)
    assert isinstance(cmd, StopCommand) and cmd.reason == "estop" and cmd.vehicle == "b"


@pytest.mark.network
def test_can_log_is_candump_format_read_by_logreader_and_cantools(tmp_path: Path, broker: SocketcandBroker) -> None:
    lk = build_link("can-socketcand", "ugv", tmp_path, broker)
    try:
        lk.handshake()
        lk.clock.advance(250)
        lk.ground.send(WheelSpeedCommand(VEHICLE, 0.25, 3.0, -1.5, 4))
        lk.wait_commands(1)
        lk.vehicle.send(FaultReport(VEHICLE, 0.25, (0.0, 0.75), 5))
        lk.vehicle.send(Telemetry(VEHICLE, 0.25, (("battery_v", 12.0), ("right_radps", 2.9))))
        lk.wait_reports(2)
    finally:
        lk.close()
    log_path = lk.run_dir / "can.log"
    db = cantools.database.load_file(str(DBC_PATH), frame_id_mask=FUNCTION_MASK)
    assert isinstance(db, cantools.database.can.Database)
    frames = list(can.LogReader(str(log_path)))
    assert frames, "empty can.log"
    # decode_message() ignores the mask: look the frame up first (masked), then decode
    decoded: list[tuple[str, Any]] = [
        (m.name, m.decode(bytes(f.data))) for f in frames for m in [db.get_message_by_frame_id(f.arbitration_id)]
    ]
    names = [n for n, _ in decoded]
    assert "FTCC_WheelSetpoint" in names and "FTCC_FaultReport" in names and "FTCC_GsHeartbeat" in names
    assert names.count("FTCC_Telemetry") == 2
    wheel = next(v for n, v in decoded if n == "FTCC_WheelSetpoint" and v["Seq"] == 4)
    assert isinstance(wheel, dict) and wheel["RightRadps"] == pytest.approx(3.0)
    fault = next(v for n, v in decoded if n == "FTCC_FaultReport")
    assert isinstance(fault, dict) and fault["Gamma1"] == pytest.approx(0.75)
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps) and stamps[-1] == pytest.approx(0.25)  # run-clock time
    assert {f.channel for f in frames} == {"vcan0"}
    # and cantools' command line decodes the file with the repo's DBC
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "-m", hex(FUNCTION_MASK), str(DBC_PATH)],
        input=log_path.read_text(),
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert "FTCC_WheelSetpoint(" in out.stdout and "Unknown frame" not in out.stdout


@pytest.mark.network
def test_two_vehicles_share_one_bus(tmp_path: Path, broker: SocketcandBroker) -> None:
    clock = SimClock(0.001)
    url = f"can+socketcand://127.0.0.1:{broker.port}?channel=vcan0"
    grounds = []
    vehicles = []
    try:
        for i, name in enumerate(("a", "b")):
            ctx = DriverContext(clock=clock, run_dir=tmp_path, codec=CodecContext(name, "ugv", i))
            g = CanTransport(DriverUrl.parse(url), name, ctx)
            g.open()
            grounds.append(g)
            vehicles.append(CanVehiclePort(DriverUrl.parse(url), name, "ugv", i, clock))
        # no wait: the broker holds frames for a new client until its handshake is surely read
        grounds[0].send(WheelSpeedCommand("a", 0.0, 1.0, 1.0))
        grounds[1].send(WheelSpeedCommand("b", 0.0, 2.0, 2.0))
        got: dict[str, list[Any]] = {"a": [], "b": []}

        def receive_all() -> None:
            for v in vehicles:
                got[v.vehicle].extend(v.receive())

        assert wait_until(lambda: all(got.values()), each=receive_all)
        time.sleep(0.02)
        for v in vehicles:
            got[v.vehicle].extend(v.receive())
        assert [c.right_radps for c in got["a"]] == [1.0] and [c.right_radps for c in got["b"]] == [2.0]
        vehicles[1].send(Heartbeat("b", 0.0, 1))
        reports: dict[str, list[Any]] = {"a": [], "b": []}

        def poll_all() -> None:
            for g in grounds:
                reports[g.vehicle].extend(g.poll())

        assert wait_until(lambda: reports["b"], each=poll_all)
        assert reports["a"] == [] and grounds[0].ignored >= 1  # b's frame, ignored by a
    finally:
        for v in vehicles:
            v.close()
        for g in grounds:
            g.close()
    # both links wrote the same can.log
    assert len(list(can.LogReader(str(tmp_path / "can.log")))) >= 5


@pytest.mark.network
def test_broker_refuses_unknown_commands_and_survives_garbage(broker: SocketcandBroker) -> None:
    with socket.create_connection(("127.0.0.1", broker.port), timeout=2) as s:
        assert s.recv(64) == b"< hi >"
        s.sendall(b"< bcmmode >")
        assert s.recv(64).startswith(b"< error")
        s.sendall(b"< open vcan0 >")
        assert s.recv(64) == b"< ok >"
        s.sendall(b"< rawmode >")
        assert s.recv(64) == b"< ok >"
        s.sendall(b"garbage without brackets < send zz 1 00 > < send 123 9 1 2 3 4 5 6 7 8 9 >")
        s.sendall(b"< echo >")
        data = b""
        deadline = time.monotonic() + 2
        while b"< echo >" not in data and time.monotonic() < deadline:
            data += s.recv(256)
        assert b"< echo >" in data
    assert broker.stats.errors >= 2
    assert wait_until(lambda: broker.client_count == 0)


@pytest.mark.network
def test_broker_process_relays_between_processes(tmp_path: Path) -> None:
    """The broker as ``python -m sim_backends.socketcand_broker`` and a simulated vehicle in its own
    process: the ground station's CAN code talks to it through python-can's socketcand client."""
    port = free_port(socket.SOCK_STREAM)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    broker = subprocess.Popen(
        [sys.executable, "-m", "sim_backends.socketcand_broker", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    url = f"can+socketcand://127.0.0.1:{port}?channel=vcan0&node=3"
    vehicle_code = textwrap.dedent(
        f"""
        import time
        from sim_backends.vehicle_links import make_vehicle_port
        from ground_station.messages import Telemetry, StopCommand, WheelSpeedCommand
        port = make_vehicle_port({url!r}, "echo", "ugv", 0)
        try:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                for cmd in port.receive():
                    if isinstance(cmd, StopCommand):
                        raise SystemExit(0)
                    if isinstance(cmd, WheelSpeedCommand):
                        port.send(Telemetry("echo", 0.0, (("right_radps", cmd.right_radps),)))
                time.sleep(0.001)
            raise SystemExit(2)
        finally:
            port.close()
        """
    )
    vehicle = None
    tr = None
    try:
        assert wait_until(lambda: _can_connect(port), timeout=10), "broker did not start"
        vehicle = subprocess.Popen([sys.executable, "-c", vehicle_code], cwd=REPO, env=env, stderr=subprocess.PIPE)
        ctx = DriverContext(clock=SimClock(0.001), codec=CodecContext("echo", "ugv", 0))
        tr = CanTransport(DriverUrl.parse(url), "echo", ctx)
        tr.open()
        got: list[Any] = []
        deadline = time.monotonic() + 15
        while not got and time.monotonic() < deadline:
            tr.send(WheelSpeedCommand("echo", 0.0, 7.25, 0.0))
            time.sleep(0.02)
            got = [r for r in tr.poll() if isinstance(r, Telemetry)]
        assert got and got[0].values == (("right_radps", pytest.approx(7.25)),)
        tr.send(StopCommand("echo", 0.0, "exit"))
        assert vehicle.wait(timeout=10) == 0
    finally:
        if tr is not None:
            tr.close()
        for p in (vehicle, broker):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
        for p in (vehicle, broker):
            if p is not None and p.stderr is not None:
                p.stderr.close()
    assert broker.returncode == 0  # SIGTERM: clean shutdown


def _can_connect(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


@pytest.fixture
def virtual_pair(tmp_path: Path) -> Iterator[Any]:
    lk = build_link("can-virtual", "uav", tmp_path)
    try:
        yield lk
    finally:
        lk.close()


def test_uav_pwm_over_can(virtual_pair: Any) -> None:
    from ground_station.messages import MotorPwmCommand

    lk = virtual_pair
    lk.ground.send(MotorPwmCommand(VEHICLE, 0.0, (0.01, 0.02, 0.0286, 0.05)))
    (cmd,) = lk.wait_commands(1)
    assert isinstance(cmd, MotorPwmCommand) and cmd.pwm == pytest.approx((0.01, 0.02, 0.0286, 0.05), abs=1e-6)


@pytest.mark.network
def test_broker_process_killed_and_restarted_both_ends_reconnect(tmp_path: Path) -> None:
    """The broker process dies (SIGKILL) mid-run and is started again on the same port: the ground
    station records ``link_lost`` then ``link_reconnected``, retries with backoff meanwhile, and
    commands and reports flow again."""
    port = free_port(socket.SOCK_STREAM)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "sim_backends.socketcand_broker", "--port", str(port)]
    url = f"can+socketcand://127.0.0.1:{port}?channel=vcan0"
    clock = SimClock(0.001)
    events: list[tuple[float, str, str, dict[str, Any]]] = []

    def record(t_s: float, type_: str, vehicle: str = "", level: int = 2, **fields: Any) -> None:
        events.append((t_s, type_, vehicle, fields))

    procs: list[subprocess.Popen[bytes]] = []
    tr = vehicle = None
    try:
        procs.append(subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.DEVNULL))
        assert wait_until(lambda: _can_connect(port), timeout=10), "broker did not start"
        ctx = DriverContext(clock=clock, run_dir=tmp_path, codec=CodecContext(VEHICLE, "ugv", 0), events=record)
        tr = CanTransport(DriverUrl.parse(url), VEHICLE, ctx)
        tr.open()
        vehicle = CanVehiclePort(DriverUrl.parse(url), VEHICLE, "ugv", 0, clock)
        got: list[Any] = []

        def pump() -> None:
            assert tr is not None and vehicle is not None
            got.extend(vehicle.receive())
            got.extend(tr.poll())

        tr.send(WheelSpeedCommand(VEHICLE, 0.0, 1.0, 1.0, 1))
        assert wait_until(lambda: any(isinstance(m, WheelSpeedCommand) for m in got), each=pump)
        procs[0].kill()
        procs[0].wait(timeout=10)
        clock.advance(100)
        assert wait_until(lambda: not tr.stats.connected and not vehicle.stats.connected, each=pump)
        (lost,) = [e for e in events if e[1] == "link_lost"]
        assert lost[0] == pytest.approx(0.1) and lost[2] == VEHICLE and lost[3]["transport"] == "can"
        time.sleep(1.0)  # retries meanwhile (backoff from 0.1 s): none succeeds, nothing blocks
        pump()
        assert not tr.stats.connected and tr.port.last_attempt_error
        clock.advance(1000)
        procs.append(subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.DEVNULL))
        assert wait_until(lambda: tr.stats.connected and vehicle.stats.connected, timeout=10, each=pump)
        (back,) = [e for e in events if e[1] == "link_reconnected"]
        assert back[0] == pytest.approx(1.1) and back[3]["attempts"] >= 2 and back[3]["down_s"] == pytest.approx(1.0)
        got.clear()
        assert wait_until(  # the broker holds a new client's frames until it has surely read its handshake
            lambda: any(isinstance(m, Telemetry) for m in got),
            each=lambda: (vehicle.send(Telemetry(VEHICLE, 0.0, (("battery_v", 12.0),))), pump()),
        )
        tr.send(StopCommand(VEHICLE, 0.0, "estop", 2))
        assert wait_until(lambda: any(isinstance(m, StopCommand) for m in got), each=pump)
        assert tr.stats.disconnects == tr.stats.reconnects == 1
    finally:
        for end in (vehicle, tr):
            if end is not None:
                end.close()
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=10)


class _SilentDaemon:
    """A TCP server on 127.0.0.1 that accepts and then does nothing (or only the handshake)."""

    def __init__(self, handshake: bool) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.handshake = handshake
        self.conns: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        self.conns.append(conn)
        if self.handshake:
            conn.sendall(b"< hi >")
            for reply in (b"< ok >", b"< ok >"):
                conn.recv(256)
                conn.sendall(reply)

    def close(self) -> None:
        self.listener.close()
        self.thread.join(timeout=5)
        for c in self.conns:
            c.close()


@pytest.mark.network
def test_a_daemon_that_never_answers_fails_the_open_within_the_timeout() -> None:
    daemon = _SilentDaemon(handshake=False)
    try:
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            SocketcandClient("vcan0", "127.0.0.1", daemon.port, timeout_s=0.3)
        assert time.monotonic() - t0 < 1.0
    finally:
        daemon.close()


@pytest.mark.network
def test_a_daemon_that_stops_reading_is_a_lost_connection_and_sends_never_block() -> None:
    daemon = _SilentDaemon(handshake=True)
    try:
        clock = SimClock(0.001)
        ctx = DriverContext(clock=clock, codec=CodecContext(VEHICLE, "ugv", 0))
        tr = CanTransport(DriverUrl.parse(f"can+socketcand://127.0.0.1:{daemon.port}?channel=vcan0"), VEHICLE, ctx)
        tr.open()
        try:
            worst_s = 0.0
            n = 0
            while tr.stats.connected and n < 500_000:  # the kernel buffers fill, then our bounded queue
                t0 = time.perf_counter()
                tr.send(WheelSpeedCommand(VEHICLE, 0.0, 1.0, 1.0, n))
                worst_s = max(worst_s, time.perf_counter() - t0)
                n += 1
            assert not tr.stats.connected, f"{n} frames sent to a daemon that reads nothing"
            # whichever comes first: our bounded queue overflows, or the kernel's TCP_USER_TIMEOUT (3 s)
            assert tr.stats.disconnects == 1
            assert "stopped reading" in tr.stats.last_error or "timed out" in tr.stats.last_error
            assert worst_s < 0.05, f"a send took {worst_s * 1e3:.1f} ms"
        finally:
            tr.close()
    finally:
        daemon.close()
