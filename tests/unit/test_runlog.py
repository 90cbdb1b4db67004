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
