"""Safety behaviour of the loop: clamping, stop on error, bad reports counted and never acted on."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from drivers.codec import CodecContext, WireCodec
from ground_station.config import load_config
from ground_station.messages import FaultReport, MotorPwmCommand, StopCommand, WheelSpeedCommand
from ground_station.runner import ExperimentRunner, clamp_command, command_limits

PAPER = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_nominal.yaml"
SHORT = ["duration_s=3", "outputs.figures=false", "outputs.mcap=false"]


def test_clamp_command_enforces_limits_and_removes_nan() -> None:
    lim = command_limits(load_config(PAPER))
    pwm = clamp_command(MotorPwmCommand("leader", 0.0, (math.nan, -1.0, 0.03, 7.0)), lim)
    assert isinstance(pwm, MotorPwmCommand) and pwm.pwm == (0.0, 0.0, 0.03, 0.05)
    w = clamp_command(WheelSpeedCommand("f1", 0.0, 99.0, math.inf), lim)
    assert isinstance(w, WheelSpeedCommand) and (w.right_radps, w.left_radps) == (12.0, 0.0)


def test_every_vehicle_is_stopped_when_the_loop_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    runner = ExperimentRunner(load_config(PAPER, SHORT), tmp_path)
    calls = {"n": 0}
    real = runner._outer_tick

    def failing(now: float, k: int):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 20:
            raise RuntimeError("controller blew up")
        return real(now, k)

    monkeypatch.setattr(runner, "_outer_tick", failing)
    sent: list[object] = []
    for tr in runner.transports.values():
        orig = tr._send
        monkeypatch.setattr(tr, "_send", lambda c, orig=orig: (sent.append(c), orig(c)))
    with pytest.raises(RuntimeError, match="blew up"):
        runner.run()
    stops = {c.vehicle: c.reason for c in sent if isinstance(c, StopCommand)}
    assert stops == {"leader": "error", "f1": "error", "f2": "error"}
    # the simulated vehicles obeyed: the robots are stopped
    assert runner.world is not None and runner.world.ground is not None
    assert abs(runner.world.ground.v_mps).max() == 0.0
    # and the run's records survived
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    types = [e["type"] for e in events]
    i = types.index("error")
    assert types[i : i + 2] == ["error", "stop_all"]
    # then only the vehicles' confirmations of those stops, one each
    assert types[i + 2 :] == ["stop_confirmed"] * 3
    confirmed = sorted((e["vehicle"], e["reason"]) for e in events[i + 2 :])
    assert confirmed == [("f1", "error"), ("f2", "error"), ("leader", "error")]
    assert json.loads((tmp_path / "summary.json").read_text())["vehicles"]["f1"]["status"] == "active"


def test_malformed_and_out_of_range_reports_are_counted_not_acted_on(tmp_path: Path) -> None:
    runner = ExperimentRunner(load_config(PAPER, SHORT), tmp_path)
    codec = WireCodec(CodecContext("f2", "ugv"))
    medium = runner.medium
    assert runner.world is not None
    orig_advance = runner.world.advance

    def advance(n: int) -> None:
        orig_advance(n)
        t = runner.clock.now()
        if 1.0 <= t < 1.05:
            medium.push_up("f2", b"\x00garbage")  # undecodable
            medium.push_up("f2", codec.encode_report(FaultReport("f2", t, (0.0, 1.7), 999)))  # γ out of range
            medium.push_up("f2", codec.encode_report(FaultReport("f2", t, (0.9,), 998)))  # wrong actuator count
            medium.push_up("f2", codec.encode_report(FaultReport("f2", t - 5.0, (0.9, 0.9), 997)))  # stale

    runner.world.advance = advance  # type: ignore[method-assign]
    summary = runner.run()
    assert summary["links"]["f2"]["decode_errors"] >= 1
    rejected = summary["ftcc"]["reports_rejected"]
    assert rejected.get("gamma_out_of_range", 0) >= 1
    assert rejected.get("wrong_actuator_count", 0) >= 1
    assert rejected.get("stale", 0) >= 1
    assert [e for e in summary["events"] if e["type"] == "decision"] == []
    assert summary["vehicles"]["f2"]["status"] == "active"


def test_rigid_bodies_can_be_mapped_by_name(tmp_path: Path) -> None:
    from ground_station.messages import MocapFrame, RigidBodyPose

    cfg = load_config(PAPER, [*SHORT, "vehicles.f1.rigid_body_name=QGV_7"])
    runner = ExperimentRunner(cfg, tmp_path)
    q = (0.0, 0.0, 0.0, 1.0)
    frame = MocapFrame(
        1.0,
        5,
        (
            RigidBodyPose(41, (1.0, 2.0, 0.0), q, True, 0.0, "QGV_7"),  # Motive's id 41, named as configured
            RigidBodyPose(2, (9.0, 9.0, 0.0), q, True, 0.0, "other"),  # an unrelated body that has f1's id
            RigidBodyPose(1, (0.0, 0.0, 1.0), q, True, 0.0, "leader"),
        ),
    )
    out = runner._map_by_name(frame)
    f1 = out.body(cfg.vehicle("f1").rigid_body_id)
    assert f1 is not None and f1.pos_m == (1.0, 2.0, 0.0)
    assert [b.body_id for b in out.bodies] == [2, 1]
    assert frame.bodies[0].body_id == 41  # the original frame is untouched
