"""NatNetRecorder / read_recording: pcapng files that round-trip (and that Wireshark can open)."""

from __future__ import annotations

import struct
import threading
from pathlib import Path

from drivers.natnet import NatNetRecorder, StreamDecoder, read_recording
from drivers.natnet.messages import FrameOfData, ServerInfo
from sim_backends.natnet_server import EncRigidBody, NatNetEncoder, SceneFrame


def test_recording_round_trip_with_addresses_and_clock_times(tmp_path: Path) -> None:
    enc = NatNetEncoder("4.1")
    info = enc.server_info(data_port=1511)
    frames = [enc.frame(SceneFrame(i, (EncRigidBody(1, (0.1 * i, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),))) for i in range(5)]
    path = tmp_path / "sub" / "rec.pcapng"
    with NatNetRecorder(path) as rec:
        rec.record(0.5, info, ("127.0.0.1", 1510), ("127.0.0.1", 50000))
        for i, f in enumerate(frames):
            rec.record(1.0 + i / 120, f, ("127.0.0.1", 40000), ("239.255.42.99", 1511))
        rec.record(2.0, b"\x00" * 70000, ("127.0.0.1", 1), ("127.0.0.1", 2))  # too big for UDP: skipped
        assert (rec.count, rec.skipped) == (6, 1)
    dgs = read_recording(path)
    assert [d.payload for d in dgs] == [info, *frames]
    assert dgs[0].t_s == 0.5 and abs(dgs[3].t_s - (1.0 + 2 / 120)) < 1e-9
    assert (dgs[1].src, dgs[1].sport, dgs[1].dst, dgs[1].dport) == ("127.0.0.1", 40000, "239.255.42.99", 1511)
    sd = StreamDecoder()
    msgs = [sd.decode(d.payload) for d in dgs]
    assert isinstance(msgs[0], ServerInfo)
    assert [m.frame_number for m in msgs[1:] if isinstance(m, FrameOfData)] == [0, 1, 2, 3, 4]
    # pcapng section header block with the byte-order magic, then an IPv4 (228) interface
    raw = path.read_bytes()
    assert struct.unpack_from("<II", raw, 0)[0] == 0x0A0D0D0A and struct.unpack_from("<I", raw, 8)[0] == 0x1A2B3C4D
    assert b"ground-station clock seconds" in raw


def test_recorder_is_thread_safe_and_ignores_writes_after_close(tmp_path: Path) -> None:
    path = tmp_path / "r.pcapng"
    rec = NatNetRecorder(path)

    def writer(k: int) -> None:
        for i in range(200):
            rec.record(float(i), bytes([k]) * 10, ("127.0.0.1", 1000 + k), ("127.0.0.1", 2000))

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec.close()
    rec.record(0.0, b"late", ("127.0.0.1", 1), ("127.0.0.1", 2))
    dgs = read_recording(path)
    assert len(dgs) == 800 and {d.payload[0] for d in dgs} == {0, 1, 2, 3}
