"""The MAVLink codec's fast packer (drivers.mavlink_codec.fast_pack) against pymavlink's own pack.

Two codecs with the same state, key and signing timestamps, one forced to pymavlink
(``pymavlink_pack=True``), send the same random commands: the bytes, the signing timestamp and the
sequence number must stay identical packet after packet, and the fast bytes must parse (signature
accepted) to the fields sent.
"""

from __future__ import annotations

import inspect
import math
import random
import re
import struct
from collections.abc import Callable, Iterator
from typing import Any

import pytest

import drivers.mavlink_codec as mc
from drivers.codec import CodecContext
from drivers.mavlink_codec import UAV_PROFILES, UGV_PROFILES, MavlinkCodec, SigningConfig
from ground_station.messages import (
    STOP_REASONS,
    ArmAck,
    ArmCommand,
    FaultReport,
    Heartbeat,
    LinkCommand,
    LinkReport,
    MotorPwmCommand,
    RigidBodyPose,
    StopAck,
    StopCommand,
    Telemetry,
    WheelSpeedCommand,
)

VEHICLE = "f1"
KEY = bytes(range(7, 39))
PROFILES = [("uav", p) for p in UAV_PROFILES] + [("ugv", p) for p in UGV_PROFILES]
T0 = 36_000_000_012_345  # a signing timestamp of 2026 (10 µs units since 2015): 6 bytes
SPECIAL = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 3.5e38, -3.5e38, 1e-320, 5e-324, 2.0**64)


class FakeWall:
    """The signing wall clock (drivers.mavlink_codec.wall_signing_timestamp), set by the test."""

    def __init__(self, now: int) -> None:
        self.now = now

    def __call__(self) -> int:
        return self.now


@pytest.fixture
def wall(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeWall]:
    clock = FakeWall(T0)
    monkeypatch.setattr(mc, "wall_signing_timestamp", clock)
    yield clock


def pair(kind: str, profile: str, signing: SigningConfig | None) -> tuple[MavlinkCodec, MavlinkCodec]:
    """(fast, pymavlink) codecs in the same state."""
    ctx = CodecContext(VEHICLE, kind, 0)
    fast = MavlinkCodec(ctx, profile=profile, signing=signing)
    ref = MavlinkCodec(ctx, profile=profile, signing=signing, pymavlink_pack=True)
    return fast, ref


def signings(rng: random.Random) -> list[SigningConfig | None]:
    return [None, SigningConfig(KEY, rng.randrange(256), T0 + rng.randrange(10**6))]


def rand_float(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.3:
        return rng.choice(SPECIAL)
    if r < 0.5:
        return rng.uniform(-1e6, 1e6)
    if r < 0.7:
        return rng.uniform(0.0, 0.05)  # the PWM range (pwm_max 0.05)
    return rng.uniform(-20.0, 20.0)


def rand_t(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.1:
        return rng.choice((math.nan, math.inf, -math.inf, 1e30, 1.9e13))
    if r < 0.3:
        return -rng.uniform(0.0, 1e6)
    return rng.uniform(0.0, 1e5)


def rand_command(rng: random.Random, kind: str) -> LinkCommand:
    r = rng.random()
    t = rand_t(rng)
    if r < 0.1:
        return ArmCommand(VEHICLE, t, rng.random() < 0.5)
    if r < 0.25:
        repeat = rng.choice((0, 1, 2, -5, 999, rng.randrange(300)))
        return StopCommand(VEHICLE, t, rng.choice(STOP_REASONS), 0, repeat)
    if kind == "uav":
        pwm = (rand_float(rng), rand_float(rng), rand_float(rng), rand_float(rng))
        return MotorPwmCommand(VEHICLE, t, pwm)
    return WheelSpeedCommand(VEHICLE, t, rand_float(rng), rand_float(rng))


def outcome(send: Callable[[], bytes]) -> bytes | tuple[str, str]:
    """The bytes sent, or the exception raised (pymavlink refuses some values: the same refusal)."""
    try:
        return send()
    except Exception as exc:  # compared between the two codecs, not judged
        return type(exc).__name__, str(exc)


def same_state(fast: MavlinkCodec, ref: MavlinkCodec) -> None:
    assert fast.signing_timestamp == ref.signing_timestamp
    assert (fast._gcs.seq, fast._veh.seq) == (ref._gcs.seq, ref._veh.seq)


def step_wall(rng: random.Random, wall: FakeWall) -> None:
    """The wall clock moves on by a little (the signing timestamp then leads it), a lot, or not at all."""
    wall.now += rng.choice((0, 0, 1, 3, 250, 100_000))


def f32(x: float) -> float:
    try:
        out: float = struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.nan  # never sent: pymavlink refuses it
    return out


def same_value(sent: Any, got: Any, is_float: bool) -> bool:
    if is_float:
        a, b = f32(float(sent)), float(got)
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))
    return bool(sent == got)


def assert_decodes_to(rx: MavlinkCodec, data: bytes, msgs: list[Any], signed: bool) -> None:
    parsed = rx.parse(data)
    assert parsed.errors == [] and parsed.signature_refusals == 0
    assert [m.get_type() for m in parsed.messages] == [m.get_type() for m in msgs]
    for got, sent in zip(parsed.messages, msgs, strict=True):
        assert got.get_signed() == signed
        types = dict(zip(sent.fieldnames, sent.fieldtypes, strict=True))
        for name in sent.fieldnames:
            is_float = types[name] in ("float", "double")
            a, b = getattr(sent, name), getattr(got, name)
            if isinstance(a, list | tuple):
                assert len(b) == len(a) and all(same_value(x, y, is_float) for x, y in zip(a, b, strict=True)), name
            else:
                assert same_value(a, b, is_float), (name, a, b)


# ------------------------------------------------------------------------------------------ commands


@pytest.mark.parametrize(("kind", "profile"), PROFILES)
def test_every_command_packs_to_pymavlinks_bytes(kind: str, profile: str, wall: FakeWall) -> None:
    rng = random.Random(f"{kind}/{profile}")
    refused = 0
    for signing in signings(rng):
        fast, ref = pair(kind, profile, signing)
        rx = MavlinkCodec(CodecContext(VEHICLE, kind, 0), profile=profile, signing=signing)
        for _ in range(1500):
            step_wall(rng, wall)
            cmd = rand_command(rng, kind)
            got = outcome(lambda: fast.encode_command(cmd))  # noqa: B023 (called at once)
            want = outcome(lambda: ref.encode_command(cmd))  # noqa: B023
            assert got == want, cmd
            same_state(fast, ref)
            if isinstance(got, bytes):
                assert_decodes_to(rx, got, fast.command_messages(cmd), signing is not None)
            else:
                refused += 1
        assert fast._gcs.seq == ref._gcs.seq and fast.signing_timestamp == ref.signing_timestamp
    assert refused < 1500  # most values are sendable: the comparison is mostly of bytes


@pytest.mark.parametrize("signed", [False, True])
def test_heartbeat_and_mocap_pack_to_pymavlinks_bytes(signed: bool, wall: FakeWall) -> None:
    rng = random.Random(f"heartbeat/{signed}")
    signing = SigningConfig(KEY, 9, T0) if signed else None
    fast, ref = pair("uav", "actuator_target", signing)
    rx = MavlinkCodec(CodecContext(VEHICLE, "uav", 0), signing=signing)
    sent_packets = 0
    for _ in range(600):
        step_wall(rng, wall)
        hb = fast.gcs_heartbeat()
        assert hb == ref.gcs_heartbeat()
        m = fast.mod
        sent = m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE, 3)
        assert_decodes_to(rx, hb, [sent], signed)
        pose = RigidBodyPose(1, (rand_float(rng), rand_float(rng), rand_float(rng)), (0.0, 0.0, rand_float(rng), 1.0))
        t = rand_t(rng)
        got = outcome(lambda: fast.pack_gcs(fast.pose_message(t, pose)))  # noqa: B023
        assert got == outcome(lambda: ref.pack_gcs(ref.pose_message(t, pose)))  # noqa: B023
        same_state(fast, ref)
        sent_packets += 2 if isinstance(got, bytes) else 1  # a refused pack does not advance seq
    assert fast._gcs.seq == sent_packets % 256 and sent_packets > 768  # three wraps


@pytest.mark.parametrize("signed", [False, True])
def test_vehicle_reports_pack_to_pymavlinks_bytes(signed: bool, wall: FakeWall) -> None:
    """pack_vehicle goes through the same packer (NAMED_VALUE_FLOAT and DEBUG_FLOAT_ARRAY, with a char[]
    name, through pymavlink's pack)."""
    rng = random.Random(f"reports/{signed}")
    signing = SigningConfig(KEY, 1, T0) if signed else None
    fast, ref = pair("uav", "actuator_target", signing)
    for i in range(400):
        step_wall(rng, wall)
        reports: list[LinkReport] = [
            ArmAck(VEHICLE, 0.0, True, rng.random() < 0.5),
            StopAck(VEHICLE, 0.0, rng.choice(STOP_REASONS)),
            FaultReport(VEHICLE, rand_t(rng), tuple(rand_float(rng) for _ in range(4)), i),
            Heartbeat(VEHICLE, 0.0, i),
            Telemetry(VEHICLE, rand_t(rng), (("battery_v", rand_float(rng)), ("z", rand_float(rng)))),
        ]
        for report in reports:
            got = outcome(lambda: fast.encode_report(report))  # noqa: B023
            assert got == outcome(lambda: ref.encode_report(report)), report  # noqa: B023
            same_state(fast, ref)


def test_the_reference_codec_packs_with_pymavlink(wall: FakeWall) -> None:
    """pymavlink's pack leaves its frame on the message; the fast path leaves the message as it was."""
    fast, ref = pair("uav", "actuator_target", SigningConfig(KEY))
    cmd = MotorPwmCommand(VEHICLE, 1.0, (0.01, 0.02, 0.03, 0.04))
    (m_fast,), (m_ref,) = fast.command_messages(cmd), ref.command_messages(cmd)
    data = ref.pack_gcs(m_ref)
    assert bytes(m_ref.get_msgbuf()) == data
    assert fast.pack_gcs(m_fast) == data and len(m_fast.get_msgbuf()) == 0


def test_signing_timestamp_leads_a_stalled_wall_clock(wall: FakeWall) -> None:
    fast, ref = pair("uav", "actuator_target", SigningConfig(KEY, 0, 5))
    wall.now = 1000
    for codec in (fast, ref):
        for _ in range(10):
            codec.gcs_heartbeat()
    assert fast.signing_timestamp == ref.signing_timestamp == 1010  # max(1000, ts) then + 1 per packet
    wall.now = 2000
    assert fast.gcs_heartbeat() == ref.gcs_heartbeat()
    assert fast.signing_timestamp == 2001


# ------------------------------------------------------------------------------------------ the classes


def dialect_classes() -> Iterator[tuple[str, type]]:
    for dialect in mc.DIALECTS:
        mod = mc.load_dialect(dialect)
        for name in sorted(vars(mod)):
            cls = getattr(mod, name)
            if (
                isinstance(cls, type)
                and issubclass(cls, mod.MAVLink_message)
                and cls is not mod.MAVLink_message
                and "pack" in vars(cls)
                and cls.__module__ == mod.__name__
            ):
                yield dialect, cls


def test_fast_specs_pass_pymavlinks_own_arguments() -> None:
    """For every message class of both dialects: the fast payload evaluates the expressions pymavlink's
    generated pack passes to ``unpacker.pack``, in its order; a class left to pymavlink has a char field."""
    checked = left = 0
    for dialect, cls in dialect_classes():
        source = inspect.getsource(cls.pack)  # type: ignore[attr-defined]
        match = re.search(r"self\.unpacker\.pack\((.*)\), force_mavlink1", source)
        assert match is not None, (dialect, cls.__name__)
        spec = mc.fast_pack_spec(cls)
        has_char = "c" in bytes(cls.native_format).decode()  # type: ignore[attr-defined]
        if spec is None:
            assert has_char, (dialect, cls.__name__)
            left += 1
            continue
        assert not has_char
        assert match.group(1) == ", ".join(f"self.{e}" for e in spec.fields), (dialect, cls.__name__)
        assert spec.msgid == cls.id and spec.crc_extra == bytes([cls.crc_extra])  # type: ignore[attr-defined]
        checked += 1
    assert checked > 300 and left > 50


def test_every_fast_class_packs_zeros_and_random_values_as_pymavlink(wall: FakeWall) -> None:
    """Every class with a fast spec, all-zero fields (the one byte kept) and random in-range values."""
    rng = random.Random("classes")
    ranges = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1)}
    ranges |= {"i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}
    fast, ref = pair("uav", "actuator_target", SigningConfig(KEY, 2, T0))
    for dialect, cls in dialect_classes():
        base = mc.load_dialect(dialect).MAVLink_message
        if mc.fast_pack_spec(cls) is None:
            continue
        names = list(cls.ordered_fieldnames)  # type: ignore[attr-defined]
        types = bytes(cls.native_format).decode()[1:]  # type: ignore[attr-defined]
        lengths = list(cls.array_lengths)  # type: ignore[attr-defined]
        for zero in (True, False):
            values: dict[str, Any] = {}
            for name, t, n in zip(names, types, lengths, strict=True):

                def value(t: str = t, zero: bool = zero) -> Any:
                    if t in "fd":
                        return 0.0 if zero else rand_float(rng) if t == "d" else f32(rng.uniform(-1e9, 1e9))
                    lo, hi = ranges[t]
                    return 0 if zero else rng.randint(lo, hi)

                values[name] = [value() for _ in range(n)] if n else value()
            m_fast, m_ref = cls.__new__(cls), cls.__new__(cls)
            for m in (m_fast, m_ref):
                base.__init__(m, cls.id, cls.msgname)  # type: ignore[attr-defined]
                for name, v in values.items():
                    setattr(m, name, list(v) if isinstance(v, list) else v)
            got = outcome(lambda: fast.pack_gcs(m_fast))  # noqa: B023
            want = outcome(lambda: ref.pack_gcs(m_ref))  # noqa: B023
            assert isinstance(want, bytes) and got == want, cls.__name__
            if zero:
                assert want[1] == 1  # payload length: one byte kept
        same_state(fast, ref)


def test_unsendable_values_fall_back_to_pymavlinks_refusal(wall: FakeWall) -> None:
    fast, ref = pair("uav", "bridge", None)
    msg_args = (2**64, [0.0] * 16, 0, 0)  # time_usec past uint64
    errors = []
    for codec in (fast, ref):
        with pytest.raises(struct.error) as exc:
            codec.pack_gcs(codec.mod.MAVLink_hil_actuator_controls_message(*msg_args))
        errors.append(str(exc.value))
    assert errors[0] == errors[1]
    short = fast.mod.MAVLink_hil_actuator_controls_message(0, [1.0] * 3, 0, 0)  # pymavlink: IndexError
    with pytest.raises(IndexError):
        fast.pack_gcs(short)
    same_state(fast, ref)


def test_a_subclass_is_packed_by_its_own_pack(wall: FakeWall) -> None:
    """A class that is not the dialect's generated one (here: a subclass packing otherwise) goes to its pack."""
    fast, _ = pair("uav", "actuator_target", None)
    base = fast.mod.MAVLink_heartbeat_message

    class Custom(base):  # type: ignore[misc, valid-type]
        def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
            return b"custom"

    assert mc.fast_pack_spec(Custom) is None and mc.fast_pack_spec(base) is not None
    assert fast.pack_gcs(Custom(6, 8, 0, 0, 4, 3)) == b"custom"
