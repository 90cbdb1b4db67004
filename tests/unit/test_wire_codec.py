"""The ground station's wire codec (loopback and Zenoh payloads): round trips and refusals."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.codec import CodecContext, DecodeError, WireCodec
from ground_station.messages import (
    FaultReport,
    Heartbeat,
    MotorPwmCommand,
    StopCommand,
    Telemetry,
    WheelSpeedCommand,
)

CODEC = WireCodec(CodecContext("f1", "ugv"))


@pytest.mark.parametrize(
    "cmd",
    [
        MotorPwmCommand("f1", 1.5, (0.01, 0.02, 0.03, 0.04), 7),
        WheelSpeedCommand("f1", 2.25, 3.5, -4.0, 8),
        StopCommand("f1", 3.0, "estop", 9),
    ],
)
def test_commands_round_trip(cmd: object) -> None:
    out = CODEC.decode_command(CODEC.encode_command(cmd))  # type: ignore[arg-type]
    assert type(out) is type(cmd)
    assert out.t_s == cmd.t_s and out.seq == cmd.seq  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    "cmd",
    [MotorPwmCommand("f1", 1.5, (0.0625, 0.5, -0.25, 3.0), 2**32 - 1), WheelSpeedCommand("f1", -2.25, 3.5, -4.0, 0)],
)
def test_setpoints_decode_to_equal_messages(cmd: MotorPwmCommand | WheelSpeedCommand) -> None:
    """The setpoints' one-unpack path (built by slot setters) gives the message itself (f32-exact values)."""
    out = CODEC.decode_command(CODEC.encode_command(cmd))
    assert type(out) is type(cmd) and out == cmd and repr(out) == repr(cmd) and hash(out) == hash(cmd)
    data = CODEC.encode_command(cmd)
    for bad in (data[:-1], data + b"\0", data[:3] + bytes([3]) + data[4:]):  # the general path refuses these
        with pytest.raises(DecodeError):
            CODEC.decode_command(bad)


@pytest.mark.parametrize(
    "msg",
    [FaultReport("f1", 1.0, (0.0, 0.375), 3), Heartbeat("f1", 2.0, 4), Telemetry("f1", 3.0, (("battery_v", 11.1),))],
)
def test_reports_round_trip(msg: object) -> None:
    assert CODEC.decode_report(CODEC.encode_report(msg)) == msg  # type: ignore[arg-type]


def test_wrong_version_and_magic_are_refused() -> None:
    data = bytearray(CODEC.encode_command(StopCommand("f1", 0.0)))
    data[2] = 9
    with pytest.raises(DecodeError, match="version 9"):
        CODEC.decode_command(bytes(data))
    with pytest.raises(DecodeError, match="magic"):
        CODEC.decode_command(b"XX" + bytes(data[2:]))


@given(st.binary(max_size=64))
def test_garbage_never_raises_anything_but_decode_error(data: bytes) -> None:
    for fn in (CODEC.decode_command, CODEC.decode_report):
        with contextlib.suppress(DecodeError):
            fn(data)
