"""Run log encoding: :func:`json_bytes` writes the JSON ``json.dumps`` means, numbers exactly."""

from __future__ import annotations


def test_json_bytes_reads_back_as_json_dumps_does() -> None:
    import json
    import math as _math
    import random

    from ground_station.runlog import json_bytes

    rng = random.Random(3)
    for _ in range(300):
        t, d, a, e = (rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-12, 12) for _ in range(4))
        payload = {"t_s": t, "distance_m": d, "pos_m": (a, e, 0.0), "k": rng.randint(-(10**12), 10**12), "ok": True}
        back = json.loads(json_bytes(payload))
        assert back == json.loads(json.dumps(payload))
        # every float bit for bit (shortest round-trip digits), tuples as arrays
        assert [back["t_s"], back["distance_m"], *back["pos_m"]] == [t, d, a, e, 0.0]
    # NaN, infinities and None: the standard library's spelling, read back as the same values
    special = {"t_s": 1.0, "distance_m": _math.nan, "angle_deg": -_math.inf, "slot_error_m": None}
    text = json_bytes(special)
    assert text == json.dumps(special).encode() and b"NaN" in text and b"-Infinity" in text
    back = json.loads(text)
    assert _math.isnan(back["distance_m"]) and back["angle_deg"] == -_math.inf and back["slot_error_m"] is None
    # non-ASCII names and escapes
    assert json.loads(json_bytes({"name": 'body "3" é\n'})) == {"name": 'body "3" é\n'}


def test_json_bytes_takes_numpy_scalars_and_refuses_objects() -> None:
    import dataclasses
    import json

    import numpy as np
    import pytest

    from ground_station.runlog import json_bytes

    # numpy scalars are floats / ints to the standard library: the same here
    assert json.loads(json_bytes({"x": np.float64(0.25), "n": [1, 2]})) == {"x": 0.25, "n": [1, 2]}

    @dataclasses.dataclass
    class Thing:
        a: float = 1.0

    with pytest.raises(TypeError, match="Thing"):
        json_bytes({"thing": Thing()})
    with pytest.raises(TypeError, match="object"):
        json_bytes({"x": object()})


def test_mocap_record_holds_the_frame_exactly() -> None:
    import json
    import math as _math
    import random

    from ground_station.messages import MocapFrame, RigidBodyPose
    from ground_station.runlog import json_bytes
    from ground_station.runner import mocap_payload

    rng = random.Random(5)

    def body(i: int, bad: bool = False) -> RigidBodyPose:
        p = tuple(rng.uniform(-5, 5) * 10 ** rng.randint(-6, 2) for _ in range(3))
        q = tuple(rng.uniform(-1, 1) for _ in range(4))
        if bad:
            p = (_math.nan, p[1], p[2])
        return RigidBodyPose(i, p, q, rng.random() < 0.8, rng.uniform(0, 1e-3), f'body "{i}" é')  # type: ignore[arg-type]

    for n in (0, 1, 3, 20):
        frame = MocapFrame(rng.uniform(0, 100), rng.randint(0, 10**6), tuple(body(i) for i in range(n)), 0.004)
        back = json.loads(json_bytes(mocap_payload(frame)))
        assert back["t_s"] == frame.t_s and back["frame_number"] == frame.frame_number
        for rec, b in zip(back["bodies"], frame.bodies, strict=True):
            assert (rec["id"], tuple(rec["pos_m"]), tuple(rec["quat_xyzw"])) == (b.body_id, b.pos_m, b.quat_xyzw)
            assert (rec["valid"], rec["mean_error_m"], rec["name"]) == (b.tracking_valid, b.mean_error_m, b.name)
    nan_frame = MocapFrame(1.0, 7, (body(1), body(2, bad=True)), 0.004)
    text = json_bytes(mocap_payload(nan_frame))
    assert b"NaN" in text and _math.isnan(json.loads(text)["bodies"][1]["pos_m"][0])


def _write_log(path, n_messages: int, **kw):  # type: ignore[no-untyped-def]
    """A log of ``n_messages`` messages on 12 channels in 512-byte chunks; returns its bytes and the writer."""
    from ground_station.runlog import McapWriter

    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=512, **kw)
        w.start(profile="", library="test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        chans = [w.register_channel(f"/t{i}", "json", sid) for i in range(12)]
        biggest = 0
        for k in range(n_messages):
            ns = 1_000_000 * k
            w.add_message(chans[k % 12], ns, b'{"k": %d}' % k, ns)
            biggest = max(biggest, len(w._chunk_index))
        w.finish()
    return path.read_bytes(), biggest


def test_chunk_index_spill_writes_the_same_file_with_bounded_memory(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The summary's chunk indexes handed to a spill file during the run give the same bytes as kept in
    memory; the writer keeps at most one batch; the spill file is gone afterwards; a reader finds every
    message through the summary."""
    from mcap.reader import make_reader

    plain, grown = _write_log(tmp_path / "plain.mcap", 3000)
    spill = tmp_path / "spill.idx"
    spilled, bounded = _write_log(tmp_path / "spilled.mcap", 3000, index_spill=spill, spill_entries=200)
    assert spilled == plain
    assert not spill.exists()
    assert grown > 2000 and bounded < 200 + 7 + 2 * 12  # one batch and at most one more chunk's entries
    with open(tmp_path / "spilled.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) > 100
        ks = [int(m.data[6:-1]) for _, _, m in reader.iter_messages(log_time_order=True)]
    assert ks == list(range(3000))


def test_chunk_times_and_counts_come_from_its_messages_in_any_order(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A chunk's start and end are its messages' earliest and latest log times, whatever their order;
    the statistics count every channel's messages (kept per chunk, not per message)."""
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    from ground_station.runlog import McapWriter

    times = [50, 20, 90, 10, 70, 30, 95, 5, 60, 40, 80]
    with open(tmp_path / "t.mcap", "wb") as f:
        w = McapWriter(f, chunk_size=4 * 40)  # ≈ 4 messages a chunk
        w.start(profile="", library="test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        chans = [w.register_channel(f"/t{i}", "json", sid) for i in range(3)]
        for k, ns in enumerate(times):
            w.add_message(chans[k % 2], ns, b'{"k": %d}' % k, ns)  # /t2: no message
        w.finish()
    with open(tmp_path / "t.mcap", "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 2
    seen = []
    for c in chunks:
        inner = [r for r in breakup_chunk(c, validate_crc=True) if isinstance(r, Message)]
        ts = [m.log_time for m in inner]
        assert (c.message_start_time, c.message_end_time) == (min(ts), max(ts))
        seen += ts
    assert seen == times
    with open(tmp_path / "t.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    assert [(c.message_start_time, c.message_end_time) for c in summary.chunk_indexes] == [
        (c.message_start_time, c.message_end_time) for c in chunks
    ]
    stats = summary.statistics
    assert stats.message_count == len(times) and stats.chunk_count == len(chunks)
    assert stats.channel_message_counts == {chans[0]: 6, chans[1]: 5}
    assert (stats.message_start_time, stats.message_end_time) == (min(times), max(times))


def test_channel_ids_are_looked_up_once_and_write_logs_what_log_does(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``RunLog.channel`` gives a topic's id (registered the first time, ids as ``log.mcap`` numbers
    them, also without it); ``write`` / ``write_poses`` on declared channels write the bytes ``log`` /
    ``pose`` write."""
    from ground_station.runlog import RunLog

    def run(d, by_channel: bool) -> bytes:  # type: ignore[no-untyped-def]
        d.mkdir()
        log = RunLog(d, background=False)
        log.declare(
            [("/formation/f1", "gs.Formation")] + [(f"/pose/{v}", "foxglove.PoseInFrame") for v in ("f1", "f2")]
        )
        for k in range(400):
            t = 0.005 * k
            payload = {"t_s": t, "distance_m": 0.1 * k, "angle_deg": float(k), "slot_error_m": 1e-7 * k}
            if by_channel:
                log.write(log.channel("/formation/f1", "gs.Formation"), t, payload)
                f1, f2 = (log.channel(f"/pose/{v}", "foxglove.PoseInFrame") for v in ("f1", "f2"))
                log.write_poses(
                    t, [(f1, (t, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)), (f2, (-t, 2.0, 0.0), (0.0, 0.0, 0.6, 0.8))]
                )
            else:
                log.log("/formation/f1", "gs.Formation", t, payload)
                log.pose("f1", t, (t, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
                log.pose("f2", t, (-t, 2.0, 0.0), (0.0, 0.0, 0.6, 0.8))
        log.close()
        return (d / "log.mcap").read_bytes()

    assert run(tmp_path / "a", True) == run(tmp_path / "b", False)
    log = RunLog(tmp_path, mcap=False, background=False)
    ids = [log.channel(t, "gs.Tick") for t in ("/a", "/b", "/a")]
    assert ids == [1, 2, 1]
    log.write(ids[0], 1.0, {"k": 1, "t_s": 1.0})  # nothing to write to: ignored
    log.close()


def test_write_many_writes_what_write_and_write_bytes_write_and_what_came_before_an_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``RunLog.write_many`` writes the bytes one ``write`` / ``write_bytes`` per record writes (equal
    times in a row, a negative time, a NaN payload, an encoded one); records from a generator that
    raises half-way are logged up to the error."""
    import math
    from typing import Any

    import pytest
    from mcap.reader import make_reader

    from ground_station.runlog import RunLog

    times = [0.0, 0.005, 0.005, 0.005, -1.0, 0.01, 0.01, 0.015]
    payloads = [{"k": k, "t_s": t, "x": math.nan if k == 3 else 0.1 * k} for k, t in enumerate(times)]

    def run(d, many: bool) -> bytes:  # type: ignore[no-untyped-def]
        d.mkdir()
        log = RunLog(d, background=False, chunk_size=128)  # small chunks: several completed on the way
        a, b = log.channel("/a", "gs.Tick"), log.channel("/b", "gs.Tick")
        for _ in range(20):
            records: list[tuple[int, float, Any]] = [
                (a if k % 3 else b, t, p) for k, (t, p) in enumerate(zip(times, payloads, strict=True))
            ]
            records.append((b, 0.02, b'{"k":99}'))
            if many:
                log.write_many(records)
            else:
                for ch, t, p in records:
                    if isinstance(p, bytes):
                        log.write_bytes(ch, t, p)
                    else:
                        log.write(ch, t, p)
        assert log.messages == 20 * len(records)
        log.close()
        return (d / "log.mcap").read_bytes()

    assert run(tmp_path / "many", True) == run(tmp_path / "one", False)

    def cut():  # type: ignore[no-untyped-def]
        yield ch, 1.0, {"k": 1, "t_s": 1.0}
        yield ch, 1.005, {"k": 2, "t_s": 1.005}
        raise KeyboardInterrupt

    d = tmp_path / "cut"
    d.mkdir()
    log = RunLog(d, background=False)
    ch = log.channel("/tick", "gs.Tick")
    with pytest.raises(KeyboardInterrupt):
        log.write_many(cut())
    assert log.messages == 2
    log.close()
    with open(d / "log.mcap", "rb") as fh:
        got = [(m.log_time, m.data) for _, _, m in make_reader(fh).iter_messages()]
    assert got == [(1_000_000_000, b'{"k":1,"t_s":1.0}'), (1_005_000_000, b'{"k":2,"t_s":1.005}')]
