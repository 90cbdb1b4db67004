"""replay:// mocap source over the real 518-frame capture."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.base import DriverContext, DriverError
from drivers.registry import make_mocap_source
from ground_station.clock import SimClock

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "natnet"
PCAP = DATA / "python_natnet" / "raw" / "traffic.pcapng"

pytestmark = pytest.mark.skipif(not PCAP.exists(), reason=f"shared NatNet captures not found at {DATA}")


def test_replays_the_capture_in_time_and_in_order() -> None:
    clock = SimClock(0.001)
    src = make_mocap_source(f"replay://{PCAP}?rate=2", DriverContext(clock))
    with src:
        assert src.latest() is not None  # frame 0 is released at once
        frames = []
        for _ in range(3000):  # 3 s of clock time at 2× = 6 s of capture (the capture holds ~4.3 s)
            clock.advance(1)
            f = src.latest()
            if f is not None:
                frames.append(f)
    numbers = [f.frame_number for f in frames]
    assert numbers == sorted(numbers) and numbers[-1] == 163251
    assert src.stats.received == 518 and src.stats.dropped == 0  # 120 Hz at 2× = 240 Hz < 1 kHz polling
    body = frames[0].body(2)
    assert body is not None and body.tracking_valid
    assert body.pos_m[0] == pytest.approx(0.1744466, abs=1e-5)
    # the 3.0 capture carries the server's clock: latency from the high-resolution timestamps
    assert 0.004 < frames[0].latency_s < 0.007


def test_latest_only_counts_dropped_frames() -> None:
    clock = SimClock(0.001)
    with make_mocap_source(f"replay://{PCAP}?rate=10", DriverContext(clock)) as src:
        src.latest()
        clock.advance(100)  # 0.1 s of clock = 1 s of capture = 120 frames
        f = src.latest()
        assert f is not None
        assert 110 <= src.stats.dropped <= 125


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    src = make_mocap_source(f"replay://{tmp_path}/nothing.pcapng", DriverContext(SimClock(0.001)))
    with pytest.raises(DriverError, match="cannot read"):
        src.open()
