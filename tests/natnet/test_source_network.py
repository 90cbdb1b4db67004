"""End to end on real sockets on 127.0.0.1: NatNetServerEmulator → UDP → NatNetSource.

The emulator and the client share one MonotonicClock, so the receive-side latency (client arrival −
emulator send) is measured directly and printed (pytest -s).
"""

from __future__ import annotations

import itertools
import logging
import math
import socket
import statistics
import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from drivers.base import DriverContext
from drivers.natnet import commands
from drivers.natnet.decoder import StreamDecoder, decode_packet
from drivers.natnet.messages import FrameOfData, Response
from drivers.natnet.recording import read_recording
from drivers.natnet.source import NatNetSource, yup_to_zup
from drivers.registry import make_mocap_source
from drivers.url import DriverUrl
from ground_station.clock import MonotonicClock
from ground_station.messages import MocapFrame
from sim_backends.natnet_server import NatNetServerEmulator, ServedBody, free_udp_port, world_to_yup

pytestmark = pytest.mark.network


def moving_scene(t: float) -> list[ServedBody]:
    """A quadrotor on a circle, yawing, and a ground robot driving along x."""
    yaw = 0.8 * t
    return [
        ServedBody(1, "leader", (math.cos(t), math.sin(t), 1.2), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))),
        ServedBody(2, "follower1", (0.3 * t, -0.5, 0.0), (0.0, 0.0, 0.0, 1.0), tracking_valid=int(t * 10) % 7 != 0),
    ]


@contextmanager
def session(
    version: str,
    mode: str,
    bodies: Callable[[float], list[ServedBody]] = moving_scene,
    rate_hz: float = 200.0,
    extra: str = "",
    up_axis: str = "z",
    rate_min_hz: float = 10.0,
    run_dir: Path | None = None,
    **emu_kwargs: object,
) -> Iterator[tuple[NatNetServerEmulator, NatNetSource, MonotonicClock]]:
    clock = MonotonicClock()
    data_port = free_udp_port()
    emu = NatNetServerEmulator(
        version=version,
        bodies=bodies,
        data_port=data_port,
        multicast=(mode == "multicast"),
        rate_hz=rate_hz,
        clock=clock,
        up_axis=up_axis,  # type: ignore[arg-type]
        **emu_kwargs,  # type: ignore[arg-type]
    )
    with emu:
        url = (
            f"natnet://127.0.0.1:{emu.command_port}?mode={mode}&data_port={data_port}&iface=127.0.0.1"
            f"&retry_s=0.2&rate_min_hz={rate_min_hz}&rate_max_hz=1000{extra}"
        )
        src = make_mocap_source(url, DriverContext(clock=clock, run_dir=run_dir))
        assert isinstance(src, NatNetSource)
        with src:
            yield emu, src, clock


def collect(src: NatNetSource, n: int, timeout_s: float = 5.0, named: bool = True) -> list[MocapFrame]:
    frames: list[MocapFrame] = []
    deadline = time.monotonic() + timeout_s
    while len(frames) < n and time.monotonic() < deadline:
        f = src.latest()
        if f is not None and (not named or all(b.name for b in f.bodies)):
            frames.append(f)
        time.sleep(0.002)
    assert len(frames) >= n, f"only {len(frames)} frames in {timeout_s} s; stats {src.natnet_stats()}"
    return frames


def check_poses(emu: NatNetServerEmulator, frames: list[MocapFrame], up_y: bool = False) -> list[float]:
    """Every received pose equals what the emulator served in that frame; returns receive latencies."""
    latencies = []
    for f in frames:
        served = emu.served(f.frame_number)
        assert served is not None
        sent_t, bodies = served
        latencies.append(f.t_s - sent_t)
        assert [b.body_id for b in f.bodies] == [b.id for b in bodies]
        for got, want in zip(f.bodies, bodies, strict=True):
            assert got.name == want.name
            assert got.pos_m == pytest.approx(want.pos_m, abs=2e-6 if not up_y else 5e-6)
            # q and -q are the same rotation
            sign = 1.0 if sum(a * b for a, b in zip(got.quat_xyzw, want.quat_xyzw, strict=True)) >= 0 else -1.0
            assert tuple(sign * c for c in got.quat_xyzw) == pytest.approx(want.quat_xyzw, abs=5e-6)
            assert got.tracking_valid is want.tracking_valid
            assert got.mean_error_m == pytest.approx(want.mean_error_m, rel=1e-6)
    return latencies


MATRIX = [(v, m) for v in ("3.0", "3.1", "4.0", "4.1", "4.2") for m in ("unicast", "multicast")]


@pytest.mark.parametrize(("version", "mode"), MATRIX)
def test_emulator_to_client_poses_match(version: str, mode: str) -> None:
    with session(version, mode) as (emu, src, _clock):
        frames = collect(src, 40)
        latencies = check_poses(emu, frames)
        st = src.natnet_stats()
        assert st.version == f"{version}.0.0"
        assert st.server_app == "Motive" and st.clock_frequency_hz == 10_000_000
        assert src.body_names == {1: "leader", 2: "follower1"}
        assert st.decode_errors == 0 and st.frame_gaps == 0
        assert all(f.latency_s == pytest.approx(0.004, abs=1e-6) for f in frames)  # from the timestamps
        assert emu.stats.connects >= 1 and emu.stats.modeldef_requests >= 1
        if mode == "unicast":
            assert emu.clients and emu.clients[0][0] == "127.0.0.1"
        assert ("Bitstream" in emu.stats.requests) is (version >= "4.0")
        ms = sorted(x * 1e3 for x in latencies)
        print(f"\n{version} {mode}: receive latency median {statistics.median(ms):.3f} ms, max {ms[-1]:.3f} ms")
        assert statistics.median(ms) < 50


def test_unicast_keepalives_keep_the_stream_alive() -> None:
    with session("4.1", "unicast", extra="&keepalive_s=0.1", client_timeout_s=0.5) as (emu, src, _clock):
        collect(src, 5)
        time.sleep(1.2)  # longer than the emulator's client timeout: only keep-alives keep us subscribed
        assert emu.stats.keepalives >= 5
        frames = collect(src, 10)
        check_poses(emu, frames)
        assert src.natnet_stats().keepalives_sent >= 5


def test_unicast_reconnects_after_the_server_forgets_the_client() -> None:
    with session("3.1", "unicast", extra="&keepalive_s=100&reconnect_s=0.3", client_timeout_s=0.3) as (
        emu,
        src,
        _clock,
    ):
        collect(src, 5)
        connects = emu.stats.connects
        time.sleep(1.0)  # no keep-alives: the emulator drops us; the client sees the stream stop
        frames = collect(src, 10)
        assert emu.stats.connects > connects
        check_poses(emu, frames)


def test_y_up_stream_is_converted_to_the_world_frame() -> None:
    with session("4.2", "multicast", extra="&up=y", up_axis="y") as (emu, src, _clock):
        frames = collect(src, 20)
        check_poses(emu, frames, up_y=True)


def test_yup_conversion_matches_the_emulators_independent_rotation() -> None:
    pos, quat = (0.4, -1.2, 2.5), (0.1, -0.3, 0.5, math.sqrt(1 - 0.01 - 0.09 - 0.25))
    p_yup, q_yup = world_to_yup(pos, quat)  # quaternion sandwich in the emulator
    p, q = yup_to_zup(p_yup, q_yup)  # component shuffle in the client
    assert p == pytest.approx(pos) and q == pytest.approx(quat)
    assert world_to_yup((0, 0, 1), (0, 0, 0, 1))[0] == pytest.approx((0, 1, 0))  # z up → Motive's y up


def test_bitstream_answer_overrides_the_server_info_version() -> None:
    """A NatNet 4.2 server switched (by another unicast client) to stream bitstream 3.1: its server
    info still says 4.2, only the answer to "Bitstream" tells the 3.1 layout."""
    emu = NatNetServerEmulator("4.2", moving_scene, multicast=False, rate_hz=200)
    with emu:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.settimeout(2.0)
            other.sendto(commands.request("Bitstream,3.1"), ("127.0.0.1", emu.command_port))
            answer = decode_packet(other.recv(1000))
        assert isinstance(answer, Response) and answer.int_value == 0
        url = f"natnet://127.0.0.1:{emu.command_port}?mode=unicast&iface=127.0.0.1&retry_s=0.2"
        with NatNetSource(DriverUrl.parse(url), DriverContext(clock=MonotonicClock())) as src:
            frames = collect(src, 10)
            assert src.server_info is not None and str(src.server_info.version) == "4.2.0.0"
            assert str(src.version) == "3.1.0.0"
            check_poses(emu, frames)
            assert src.stats.decode_errors == 0


def test_malformed_datagram_is_counted_and_dropped() -> None:
    with session("4.1", "multicast") as (emu, src, _clock):
        collect(src, 5)
        good = src.stats.received
        emu.inject(b"\x07\x00\x10\x00" + b"\xff" * 16)  # a frame whose counts are garbage
        emu.inject(b"\x07\x00")  # shorter than a header
        emu.inject(struct.pack("<HH", 7, 4) + b"\x01\x02\x03\x04")  # truncated frame
        deadline = time.monotonic() + 3
        while src.stats.decode_errors < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        frames = collect(src, 10)
        check_poses(emu, frames)  # the stream goes on
        st = src.natnet_stats()
        assert st.decode_errors == 3
        assert "truncated" in st.last_error or "count" in st.last_error
        assert src.stats.received > good


def test_a_tracked_body_with_a_nan_or_non_unit_pose_is_delivered_as_not_tracked_and_counted() -> None:
    """A frame that decodes but holds a NaN position (leader) or a quaternion of norm 2 (follower1), both
    flagged as tracked by the server: delivered as not tracked (the tracker ignores them), counted."""

    def broken(t: float) -> list[ServedBody]:
        good = moving_scene(t)
        return [
            ServedBody(1, "leader", (math.nan, 0.0, 1.2), good[0].quat_xyzw),
            ServedBody(2, "follower1", (0.3 * t, -0.5, 0.0), (0.0, 0.0, 0.0, 2.0)),
            ServedBody(3, "follower2", (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
        ]

    with session("4.1", "multicast", bodies=broken) as (_emu, src, _clock):
        frames = collect(src, 5)
        for f in frames:
            assert [b.tracking_valid for b in f.bodies] == [False, False, True]
        st = src.natnet_stats()
        assert st.bad_poses >= 2 * len(frames) and st.decode_errors == 0
        assert "not finite or not a unit quaternion" in st.last_error
        assert src.quality_counters()["bad_poses"] == st.bad_poses


def test_an_implausible_system_latency_is_taken_as_zero_and_counted() -> None:
    """Server timestamps with mid-exposure 2 s after transmit (a negative latency): the frame's poses are
    delivered, its latency is 0 (capture time = arrival), and it is counted."""
    with session("4.1", "multicast", latency_s=-2.0) as (emu, src, _clock):
        frames = collect(src, 5)
        check_poses(emu, frames)
        assert all(f.latency_s == 0.0 for f in frames)
        st = src.natnet_stats()
        assert st.bad_latencies >= len(frames) and st.last_latency_s is None
        assert "system latency" in st.last_error
    with session("4.1", "multicast") as (_emu, src, _clock):  # the emulator's own 4 ms: taken
        frames = collect(src, 5)
        assert all(f.latency_s == pytest.approx(0.004, abs=1e-6) for f in frames)
        assert src.natnet_stats().bad_latencies == 0


def test_models_changed_triggers_a_new_model_request_and_new_names() -> None:
    scene: dict[str, list[ServedBody]] = {"bodies": moving_scene(0.0)}
    with session("4.0", "unicast", bodies=lambda t: scene["bodies"]) as (emu, src, _clock):
        collect(src, 5)
        before = emu.stats.modeldef_requests
        scene["bodies"] = [*moving_scene(0.0), ServedBody(3, "follower2", (2.0, 2.0, 0.0))]
        t0 = time.monotonic()
        while src.body_names.get(3) != "follower2" and time.monotonic() < t0 + 3:
            src.latest()
            time.sleep(0.005)
        assert src.body_names[3] == "follower2"
        assert time.monotonic() - t0 < 0.5  # by the models-changed bit, not the 2 s unnamed-body fallback
        assert emu.stats.modeldef_requests > before
        assert src.natnet_stats().model_updates >= 2
        f = collect(src, 1)[0]
        assert [b.name for b in f.bodies] == ["leader", "follower1", "follower2"]


def test_latest_only_delivery_counts_overwritten_frames_and_ages() -> None:
    with session("3.1", "multicast", rate_hz=200.0) as (_emu, src, clock):
        collect(src, 3)
        time.sleep(0.3)  # ~60 frames arrive, only the newest is kept
        f = src.latest()
        assert f is not None and src.latest() is None
        st = src.natnet_stats()
        assert st.dropped >= 30
        assert st.frames >= st.dropped
        assert 100 < st.rate_hz < 300
        assert f.t_s <= clock.now()
        age = src.body_age_s(1)
        assert age is not None and 0 <= age < 0.5
        assert {b.body_id: b.name for b in st.bodies} == {1: "leader", 2: "follower1"}


def test_wait_frame_after_a_time_waits_for_a_newer_frame_and_keeps_the_waiting_one() -> None:
    """The real-time loop's wait: ``wait_frame`` gives the waiting frame's arrival; with ``after_s`` it
    waits for the next frame (the receive thread's), and ``latest`` still delivers the newest one."""
    with session("3.1", "unicast", rate_hz=100.0) as (_emu, src, _clock):
        collect(src, 2)
        a = src.wait_frame(1.0)
        assert a is not None and src.wait_frame(0.0) == a  # not consumed by waiting
        b = src.wait_frame(1.0, after_s=a)
        assert b is not None and b > a
        f = src.latest()
        assert f is not None and f.t_s >= b


def test_rate_warning_when_the_stream_leaves_the_window(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="drivers.natnet.source")
    with session("3.0", "multicast", rate_hz=30.0, rate_min_hz=80, extra="&rate_window_s=0.25") as (_e, src, _c):
        collect(src, 3)
        deadline = time.monotonic() + 3
        while "outside" not in caplog.text and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "frame rate" in caplog.text and "outside [80, 1000] Hz" in caplog.text
        assert not src.natnet_stats().rate_in_window


def test_version_auto_drops_frames_until_server_info_then_decodes() -> None:
    clock = MonotonicClock()
    port = free_udp_port()
    emu = NatNetServerEmulator("4.1", moving_scene, data_port=port, multicast=True, rate_hz=200, clock=clock)
    with emu:
        # a client pointed at a wrong command port gets frames but never server info
        url = f"natnet://127.0.0.1:{free_udp_port()}?mode=multicast&data_port={port}&iface=127.0.0.1"
        with NatNetSource(DriverUrl.parse(url), DriverContext(clock=clock)) as lost:
            time.sleep(0.3)
            assert lost.latest() is None and lost.frames_without_version > 10
        # with an explicit version it decodes without server info (names unknown)
        with NatNetSource(DriverUrl.parse(url + "&version=4.1"), DriverContext(clock=clock)) as fixed:
            frames = collect(fixed, 5, named=False)
            check_poses_names_unknown = [b.name for b in frames[-1].bodies]
            assert check_poses_names_unknown == ["", ""]


def test_recording_writes_a_pcapng_that_decodes_back(tmp_path: Path) -> None:
    with session("4.2", "multicast", extra="&record=natnet/run.pcapng", run_dir=tmp_path) as (emu, src, _clock):
        collect(src, 10)
    dgs = read_recording(tmp_path / "natnet" / "run.pcapng")  # relative to the run directory
    sd = StreamDecoder()
    frames = [m for m in (sd.decode(d.payload) for d in dgs) if isinstance(m, FrameOfData)]
    assert len(frames) >= 10 and str(sd.version) == "4.2.0.0"
    assert {d.dst for d in dgs if d.dport == emu.data_port} == {"239.255.42.99"}
    assert all(a.t_s <= b.t_s for a, b in itertools.pairwise(dgs))
