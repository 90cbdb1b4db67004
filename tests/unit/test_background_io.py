"""Background writers: everything written reaches the file, in order; writes never wait for the disk."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from drivers.background_io import BackgroundSaver, BackgroundWriter


def test_all_writes_arrive_in_order(tmp_path: Path) -> None:
    w = BackgroundWriter(tmp_path / "f.bin")
    for i in range(10_000):
        w.write(i.to_bytes(4, "little"))
    w.close()
    data = (tmp_path / "f.bin").read_bytes()
    assert [int.from_bytes(data[i : i + 4], "little") for i in range(0, len(data), 4)] == list(range(10_000))


def test_data_is_on_disk_shortly_without_close(tmp_path: Path) -> None:
    w = BackgroundWriter(tmp_path / "t.txt", text=True, flush_s=0.02)
    w.write("line\n")
    deadline = time.monotonic() + 2.0
    while (tmp_path / "t.txt").read_text() != "line\n" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert (tmp_path / "t.txt").read_text() == "line\n"
    w.close()


def test_a_slow_disk_does_not_block_the_writer(tmp_path: Path) -> None:
    w = BackgroundWriter(tmp_path / "slow.bin")
    gate = threading.Event()
    real_write = w._file.write

    def stalled(data: bytes) -> int:
        gate.wait(5.0)  # the disk is stuck
        return real_write(data)

    w._file.write = stalled  # type: ignore[method-assign]
    t0 = time.monotonic()
    for _ in range(1000):
        w.write(b"x" * 100)
    assert time.monotonic() - t0 < 0.5  # the caller never waited for the stuck disk
    gate.set()
    w.close()
    assert (tmp_path / "slow.bin").stat().st_size == 100_000


def _gated_saver() -> tuple[BackgroundSaver, list[int], threading.Event]:
    """A saver whose saves wait for the gate (up to 2 s); the values saved, in order."""
    saved: list[int] = []
    gate = threading.Event()

    def save(v: int) -> None:
        gate.wait(2.0)
        saved.append(v)

    return BackgroundSaver(save), saved, gate


def test_saver_keeps_only_the_latest_pending_value() -> None:
    s, saved, gate = _gated_saver()
    for v in range(5):
        s.submit(v)
    gate.set()
    deadline = time.monotonic() + 2.0
    while len(saved) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert saved == [0, 4]


def test_saver_uses_one_worker_thread_and_close_finishes_the_pending_saves() -> None:
    s, saved, gate = _gated_saver()
    before = threading.active_count()
    s.submit(1)
    s.submit(2)
    s.submit(3)
    assert threading.active_count() == before  # submitting never starts a thread
    threading.Timer(0.1, gate.set).start()
    s.close()
    assert saved == [1, 3]
    s.submit(7)  # after close: saved at once, in the caller's thread
    assert saved == [1, 3, 7]


def test_direct_writer_hands_every_write_to_the_os_at_once(tmp_path: Path) -> None:
    import pytest

    from drivers.background_io import DirectWriter, open_writer

    w = open_writer(tmp_path / "d.bin", background=False)
    assert isinstance(w, DirectWriter)
    w.write(b"chunk-1|")
    assert (tmp_path / "d.bin").read_bytes() == b"chunk-1|"  # before any flush or close: a crash keeps it
    w.write(bytearray(b"chunk-2|"))
    w.write("événement\n")  # text is UTF-8
    assert (tmp_path / "d.bin").read_bytes() == b"chunk-1|chunk-2|" + "événement\n".encode()
    assert w.bytes_written == len((tmp_path / "d.bin").read_bytes())
    w.close()
    w.close()  # twice is fine
    with pytest.raises(ValueError, match="closed"):
        w.write(b"late")
    background = open_writer(tmp_path / "b.bin")
    assert isinstance(background, BackgroundWriter)
    background.close()
