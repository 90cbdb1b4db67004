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
