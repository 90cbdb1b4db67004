"""Run log encoding: the float templates write exactly what the JSON encoder writes."""

from __future__ import annotations


def test_json_floats_templates_write_what_json_writes() -> None:
    import math as _math
    import random

    from ground_station.runlog import FORMATION_TEMPLATE, REFERENCE_SLOT_TEMPLATE, json_bytes, json_floats

    rng = random.Random(3)
    for _ in range(200):
        t, d, a, e = (rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-8, 8) for _ in range(4))
        payload = {"t_s": t, "distance_m": d, "angle_deg": a, "slot_error_m": e}
        assert json_floats(FORMATION_TEMPLATE, (t, d, a, e), lambda p=payload: p) == json_bytes(payload)
        ref = {"t_s": t, "pos_m": [d, a, 0.0], "vel_mps": [0.0, 0.0, 0.0]}
        assert json_floats(REFERENCE_SLOT_TEMPLATE, (t, d, a), lambda r=ref: r) == json_bytes(ref)
    # non-finite values and non-floats take the general encoder (JSON's NaN / Infinity spelling)
    nan = {"t_s": 1.0, "distance_m": _math.nan, "angle_deg": 1.0, "slot_error_m": _math.inf}
    assert json_floats(FORMATION_TEMPLATE, (1.0, _math.nan, 1.0, _math.inf), lambda: nan) == json_bytes(nan)
    assert b"NaN" in json_bytes(nan)
    ints = {"t_s": 1, "distance_m": 2.0, "angle_deg": 3.0, "slot_error_m": 4.0}
    assert json_floats(FORMATION_TEMPLATE, (1, 2.0, 3.0, 4.0), lambda: ints) == json_bytes(ints)


def test_mocap_json_writes_what_json_writes() -> None:
    import math as _math
    import random

    from ground_station.messages import MocapFrame, RigidBodyPose
    from ground_station.runlog import json_bytes
    from ground_station.runner import mocap_json, mocap_payload

    rng = random.Random(5)

    def body(i: int, bad: bool = False) -> RigidBodyPose:
        p = tuple(rng.uniform(-5, 5) * 10 ** rng.randint(-6, 2) for _ in range(3))
        q = tuple(rng.uniform(-1, 1) for _ in range(4))
        if bad:
            p = (_math.nan, p[1], p[2])
        return RigidBodyPose(i, p, q, rng.random() < 0.8, rng.uniform(0, 1e-3), f'body "{i}" é')  # type: ignore[arg-type]

    for n in (0, 1, 3, 20):
        frame = MocapFrame(rng.uniform(0, 100), rng.randint(0, 10**6), tuple(body(i) for i in range(n)), 0.004)
        assert mocap_json(frame) == json_bytes(mocap_payload(frame))
    nan_frame = MocapFrame(1.0, 7, (body(1), body(2, bad=True)), 0.004)
    assert mocap_json(nan_frame) == json_bytes(mocap_payload(nan_frame)) and b"NaN" in mocap_json(nan_frame)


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
