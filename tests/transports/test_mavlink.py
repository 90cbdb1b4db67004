"""MAVLink specifics: profiles, signing (forged, unsigned, replayed, restarts), the tlog, mocap."""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from linkkit import VEHICLE, Link, build_link, same_command, wait_until, write_key

import drivers.mavlink_codec as mc
from drivers.codec import CodecContext, DecodeError
from drivers.mavlink import MavlinkTransport
from drivers.mavlink_codec import UAV_PROFILES, UGV_PROFILES, MavlinkCodec, SigningConfig, load_key
from ground_station.messages import (
    FaultReport,
    Heartbeat,
    MotorPwmCommand,
    RigidBodyPose,
    StopAck,
    StopCommand,
    Telemetry,
    WheelSpeedCommand,
)
from sim_backends.vehicle_links import MavlinkVehiclePort

# ------------------------------------------------------------------------------------------ codec


@pytest.mark.parametrize(("kind", "profile"), [("uav", p) for p in UAV_PROFILES] + [("ugv", p) for p in UGV_PROFILES])
def test_every_profile_round_trips(kind: str, profile: str) -> None:
    codec = MavlinkCodec(CodecContext(VEHICLE, kind, 0), profile=profile)
    if kind == "uav":
        cmd: MotorPwmCommand | WheelSpeedCommand = MotorPwmCommand(VEHICLE, 1.0, (0.0, 0.0125, 0.0286, 0.05))
    else:
        cmd = WheelSpeedCommand(VEHICLE, 1.0, 11.0, -3.5)
    got = codec.decode_command(codec.encode_command(cmd))
    tol_ok = same_command(cmd, got) or (
        profile == "rc_override"  # 1 µs steps of a 1000 µs range
        and isinstance(got, MotorPwmCommand)
        and isinstance(cmd, MotorPwmCommand)
        and all(math.isclose(a, b, abs_tol=codec.pwm_max / 1000) for a, b in zip(cmd.pwm, got.pwm, strict=True))
    )
    assert tol_ok, (cmd, got)


@pytest.mark.parametrize("alias", ["px4", "ardupilot", "quanser"])
def test_profile_aliases(alias: str) -> None:
    assert MavlinkCodec(CodecContext(VEHICLE, "uav", 0), profile=alias).profile in UAV_PROFILES
    assert MavlinkCodec(CodecContext(VEHICLE, "ugv", 0), profile=alias).profile in UGV_PROFILES
    with pytest.raises(ValueError, match="profile"):
        MavlinkCodec(CodecContext(VEHICLE, "ugv", 0), profile="rc_override")


def test_setpoints_are_clamped_to_the_message_range() -> None:
    codec = MavlinkCodec(CodecContext(VEHICLE, "ugv", 0))  # actuator_target, max 12 rad/s
    got = codec.decode_command(codec.encode_command(WheelSpeedCommand(VEHICLE, 0.0, 40.0, -math.inf)))
    assert isinstance(got, WheelSpeedCommand)
    assert (got.right_radps, got.left_radps) == (pytest.approx(12.0), pytest.approx(-12.0))


def test_stop_maps_to_a_defined_autopilot_command() -> None:
    uav = MavlinkCodec(CodecContext(VEHICLE, "uav", 0))
    ugv = MavlinkCodec(CodecContext(VEHICLE, "ugv", 0))
    m = uav.mod

    def command_of(codec: MavlinkCodec, reason: Any) -> tuple[int, float]:
        msg = codec.command_messages(StopCommand(VEHICLE, 0.0, reason))[0]
        return msg.command, msg.param2

    assert command_of(uav, "exit")[0] == m.MAV_CMD_NAV_LAND
    assert command_of(uav, "estop") == (m.MAV_CMD_COMPONENT_ARM_DISARM, 21196.0)
    assert command_of(uav, "hold")[0] == m.MAV_CMD_DO_PAUSE_CONTINUE
    assert command_of(ugv, "exit") == (m.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)



@pytest.mark.parametrize(("kind", "reason"), [("uav", "exit"), ("uav", "estop"), ("uav", "hold"), ("ugv", "fault")])
def test_a_repeated_stop_counts_its_retransmissions_in_confirmation(kind: str, reason: Any) -> None:
    codec = MavlinkCodec(CodecContext(VEHICLE, kind, 0))
    msgs = [codec.command_messages(StopCommand(VEHICLE, 0.0, reason, 5, r))[0] for r in (0, 1, 13)]
    assert [msg.confirmation for msg in msgs] == [0, 1, 13]
    assert codec.command_messages(StopCommand(VEHICLE, 0.0, reason, 5, 999))[0].confirmation == 255  # a uint8
    # and the vehicle still reads it as the same stop
    got = codec.decode_command(codec.encode_command(StopCommand(VEHICLE, 0.0, reason, 5, 3)))
    assert isinstance(got, StopCommand) and got.reason == reason


def test_fault_reports_as_named_values_are_assembled() -> None:
    codec = MavlinkCodec(CodecContext(VEHICLE, "uav", 0), fault_format="named_value")
    data = codec.encode_report(FaultReport(VEHICLE, 3.0, (0.1, 0.2, 0.3, 0.4)))
    (report,) = codec.decode_uplink(data).reports
    assert isinstance(report, FaultReport)
    assert report.gamma == pytest.approx((0.1, 0.2, 0.3, 0.4))
    # split over datagrams, it is assembled too
    parts = [codec.pack_vehicle(x) for x in codec.report_messages(FaultReport(VEHICLE, 4.0, (0.5, 0.5, 0.5, 0.5)))]
    got = [r for p in parts for r in codec.decode_uplink(p).reports]
    assert len(got) == 1 and isinstance(got[0], FaultReport)


def test_hostile_bytes_raise_decode_error_only() -> None:
    codec = MavlinkCodec(CodecContext(VEHICLE, "uav", 0))
    good = codec.encode_command(StopCommand(VEHICLE, 0.0, "exit"))
    rng = __import__("random").Random(7)
    for _ in range(300):
        data = bytearray(good)
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        blob = bytes(data[: rng.randint(0, len(data))])
        with contextlib.suppress(DecodeError):
            codec.decode_command(blob)


# ------------------------------------------------------------------------------------------ signing


@pytest.fixture
def signed(tmp_path: Path) -> Iterator[Link]:
    lk = build_link("mavlink-signed", "uav", tmp_path)
    try:
        lk.handshake()
        yield lk
    finally:
        lk.close()


def _other_codec(link: Link, key: bytes | None) -> MavlinkCodec:
    signing = SigningConfig(key, link_id=0) if key is not None else None
    return MavlinkCodec(CodecContext(VEHICLE, link.kind, 0), signing=signing)


@pytest.mark.network
def test_signing_key_is_really_in_use(signed: Link) -> None:
    ground: Any = signed.ground
    vehicle: Any = signed.vehicle
    assert ground.signed and ground.codec._rx.signing.secret_key is not None
    assert vehicle.codec._rx.signing.secret_key == ground.codec._rx.signing.secret_key
    # on the wire: the signed flag is set and the 13-byte signature block is there
    pkt = ground.codec.pack_gcs(ground.codec.command_messages(StopCommand(VEHICLE, 0.0))[0])
    assert pkt[0] == 0xFD and pkt[2] & 0x01


@pytest.mark.network
def test_forged_unsigned_and_replayed_reports_are_refused(signed: Link) -> None:
    ground: Any = signed.ground
    vehicle: Any = signed.vehicle
    report = FaultReport(VEHICLE, 1.0, (0.9, 0.0, 0.0, 0.0), 5)
    # genuine, captured for a replay
    genuine = vehicle.codec.encode_report(report)
    vehicle.send_raw(genuine)
    assert len(signed.wait_reports(1)) == 1
    refused0 = ground.signature_refusals
    vehicle.send_raw(_other_codec(signed, None).encode_report(report))  # unsigned
    vehicle.send_raw(_other_codec(signed, os.urandom(32)).encode_report(report))  # wrong key
    vehicle.send_raw(genuine)  # replayed
    v1 = _other_codec(signed, None)
    hb = v1.report_messages(Heartbeat(VEHICLE, 0.0))[0]
    vehicle.send_raw(hb.pack(v1._veh, force_mavlink1=True))  # MAVLink 1 cannot be signed: refused
    signed.settle(0.05)
    assert not signed.got_reports
    assert ground.signature_refusals - refused0 >= 3
    assert ground.stats.decode_errors >= 4
    # still works for genuine traffic
    vehicle.send(Heartbeat(VEHICLE, 0.0, 1))
    assert signed.wait_reports(1)


@pytest.mark.network
def test_forged_unsigned_and_replayed_commands_are_refused(signed: Link) -> None:
    ground: Any = signed.ground
    vehicle: Any = signed.vehicle
    cmd = StopCommand(VEHICLE, 0.0, "estop")
    genuine = ground.codec.encode_command(cmd)
    ground.send_raw(genuine)
    assert len(signed.wait_commands(1)) == 1
    e0 = vehicle.stats.decode_errors
    ground.send_raw(_other_codec(signed, None).encode_command(cmd))
    ground.send_raw(_other_codec(signed, os.urandom(32)).encode_command(cmd))
    ground.send_raw(genuine)
    signed.settle(0.05)
    assert not signed.got_commands
    assert vehicle.stats.decode_errors - e0 == 3


@pytest.mark.network
def test_a_forged_future_timestamp_cannot_lock_out_the_genuine_sender(signed: Link) -> None:
    """pymavlink moves the replay window before checking the signature; our parser does not."""
    ground: Any = signed.ground
    vehicle: Any = signed.vehicle
    forger = _other_codec(signed, os.urandom(32))
    forger._rx.signing.timestamp = vehicle.codec.signing_timestamp + 10**12  # far future
    forger._rx.signing.link_id = vehicle.codec._rx.signing.link_id
    orig = mc.wall_signing_timestamp
    try:
        mc.wall_signing_timestamp = lambda: 0  # let the forged timestamp stand
        forged = forger.encode_report(Heartbeat(VEHICLE, 0.0))
    finally:
        mc.wall_signing_timestamp = orig
    vehicle.send_raw(forged)
    signed.settle(0.02)
    assert ground.signature_refusals >= 1
    vehicle.send(FaultReport(VEHICLE, 0.0, (0.2, 0.0, 0.0, 0.0)))
    assert [type(r) for r in signed.wait_reports(1)] == [FaultReport]


@pytest.mark.network
def test_signing_timestamps_stay_monotonic_across_restarts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lk = build_link("mavlink-signed", "ugv", tmp_path)
    try:
        lk.handshake()
        ground: Any = lk.ground
        for i in range(20):
            ground.send(WheelSpeedCommand(VEHICLE, 0.0, 0.1 * i, 0.0))
        lk.wait_commands(20)
        last = ground.codec.signing_timestamp
        url = lk.url
        lk.ground.close()
        state = Path(ground.options.signing_state)
        assert int(state.read_text()) == last
        # the wall clock steps back by an hour (RTC reset, NTP): the restarted link must not go back
        wall = mc.wall_signing_timestamp()
        monkeypatch.setattr(mc, "wall_signing_timestamp", lambda: wall - 3600 * 100_000)
        ctx = ground.ctx
        again = MavlinkTransport(lk.ground.url, VEHICLE, ctx)
        assert again.codec.signing_timestamp > last
        again.open()
        lk.ground = again
        again.send(StopCommand(VEHICLE, 0.0, "hold"))
        # the vehicle, which remembers the old stream's newest timestamp, accepts the new packets
        got = lk.wait_commands(1)
        assert isinstance(got[-1], StopCommand)
        assert lk.vehicle.stats.decode_errors == 0
        assert url == again.url.raw
    finally:
        lk.close()


def test_keys_load_from_files_and_hex(tmp_path: Path) -> None:
    raw = os.urandom(32)
    assert load_key(str(write_key(tmp_path / "raw.key", raw))) == raw
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    assert load_key(str(tmp_path / "hex.key")) == raw
    assert load_key(raw.hex()) == raw
    (tmp_path / "short.key").write_bytes(b"x" * 16)
    with pytest.raises(ValueError, match="32 raw bytes"):
        load_key(str(tmp_path / "short.key"))


# ------------------------------------------------------------------------------------------ tlog


@pytest.mark.network
def test_tlog_records_every_packet_and_mavutil_reads_it(tmp_path: Path) -> None:
    from pymavlink import mavutil

    lk = build_link("mavlink-udpout", "uav", tmp_path)
    try:
        lk.handshake()
        lk.clock.advance(1500)
        for cmd in (MotorPwmCommand(VEHICLE, 1.5, (0.01, 0.02, 0.03, 0.04)), StopCommand(VEHICLE, 1.5, "exit")):
            lk.ground.send(cmd)
        lk.wait_commands(2)
        for rep in (
            FaultReport(VEHICLE, 1.5, (0.0, 0.5, 0.0, 0.0), 3),
            Telemetry(VEHICLE, 1.5, (("battery_v", 11.1),)),
            StopAck(VEHICLE, 1.5, "hold"),  # the vehicle confirms the handshake's stop and the exit stop
            StopAck(VEHICLE, 1.5, "exit"),
        ):
            lk.vehicle.send(rep)
        got = lk.wait_reports(4)
        assert [r.reason for r in got if isinstance(r, StopAck)] == ["hold", "exit"]  # COMMAND_ACKs
    finally:
        lk.close()
    tlog = lk.run_dir / "mavlink.tlog"
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    seen: Counter[str] = Counter()
    stamps = []
    try:
        while (msg := conn.recv_match()) is not None:
            seen[msg.get_type()] += 1
            stamps.append(msg._timestamp)
    finally:
        conn.close()
    assert seen["BAD_DATA"] == 0
    assert seen["SET_ACTUATOR_CONTROL_TARGET"] == 1
    assert seen["COMMAND_LONG"] >= 2  # the handshake's hold and the exit stop
    assert seen["DEBUG_FLOAT_ARRAY"] == 1 and seen["NAMED_VALUE_FLOAT"] == 1
    assert seen["HEARTBEAT"] >= 2 and seen["COMMAND_ACK"] >= 2
    assert stamps == sorted(stamps) and stamps[-1] == pytest.approx(1.5)
    # pymavlink's own command-line tool decodes the whole file
    out = subprocess.run(
        [sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--dialect", "common", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    assert len(lines) == sum(seen.values())
    assert "BAD_DATA" not in out.stdout


# ------------------------------------------------------------------------------------------ misc


@pytest.mark.network
def test_mocap_pose_is_forwarded_as_att_pos_mocap(tmp_path: Path) -> None:
    lk = build_link("mavlink-udpout", "uav", tmp_path)
    try:
        lk.handshake()
        s = math.sqrt(0.5)
        pose = RigidBodyPose(1, (1.0, 2.0, 3.0), (0.0, 0.0, s, s))  # 90° yaw (left) in FLU
        ground: Any = lk.ground
        ground.send_pose(0.75, pose)
        vehicle: Any = lk.vehicle
        assert wait_until(lambda: vehicle.latest_pose is not None, each=vehicle.receive)
        t_s, got = vehicle.latest_pose
        assert t_s == pytest.approx(0.75)
        assert got.pos_m == pytest.approx(pose.pos_m) and got.quat_xyzw == pytest.approx(pose.quat_xyzw)
        raw = ground.codec.pose_message(0.75, pose)
        assert (raw.x, raw.y, raw.z) == (1.0, -2.0, -3.0)  # NED
        assert math.isnan(raw.covariance[0])
    finally:
        lk.close()


@pytest.mark.network
def test_udpin_does_not_answer_until_the_vehicle_spoke(tmp_path: Path) -> None:
    lk = build_link("mavlink-udpin", "ugv", tmp_path)
    try:
        lk.ground.send(StopCommand(VEHICLE, 0.0))
        assert lk.ground.stats.dropped >= 1
        lk.handshake()
        assert isinstance(lk.vehicle, MavlinkVehiclePort)
        lk.ground.send(StopCommand(VEHICLE, 0.0, "operator"))
        assert [c.reason for c in lk.wait_commands(1) if isinstance(c, StopCommand)] == ["operator"]
    finally:
        lk.close()
