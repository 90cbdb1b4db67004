"""Config refusal tests: one per kind of error, each naming the exact path."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ground_station.cli import main
from ground_station.config import ConfigError, apply_overrides, load_config, load_config_dict

PAPER = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_nominal.yaml"


def raw() -> dict:
    return yaml.safe_load(PAPER.read_text())


def issues_of(overrides: list[str]) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as ei:
        load_config(PAPER, overrides)
    return ei.value.issues


def test_every_shipped_experiment_validates() -> None:
    for f in sorted(PAPER.parent.glob("*.yaml")):
        load_config(f)


def test_layering_defaults_types_vehicles() -> None:
    r = raw()
    r["defaults"] = {"ugv": {"limits": {"wheel_speed_radps": 9.0, "safety_radius_m": 0.3}}}
    r["vehicle_types"]["qgv"]["limits"] = {"wheel_speed_radps": 10.0}
    r["vehicles"][2]["limits"] = {"wheel_speed_radps": 11.0}
    cfg = load_config_dict(r)
    f1, f2 = cfg.vehicle("f1"), cfg.vehicle("f2")
    assert f1.limits.wheel_speed_radps == 10.0  # type beats defaults
    assert f2.limits.wheel_speed_radps == 11.0  # vehicle beats type
    assert f1.limits.safety_radius_m == 0.3  # defaults fill what the type leaves out


def test_out_of_range_names_path() -> None:
    assert ("vehicles[2].limits.wheel_speed_radps", "must be > 0") in issues_of(
        ["vehicles[2].limits.wheel_speed_radps=0"]
    )


def test_unknown_key_is_refused() -> None:
    assert ("vehicles[1].wheelbase", "unknown key") in issues_of(["vehicles.f1.wheelbase=0.3"])
    assert ("trajectory.path.radius", "unknown key") in issues_of(["trajectory.path.radius=1"])


def test_wrong_type_is_refused() -> None:
    ((path, msg),) = issues_of(["duration_s=soon"])
    assert path == "duration_s" and msg == "must be a number (got 'soon')"


def test_no_value_is_coerced_into_another_type() -> None:
    """YAML ``true`` is not a 1 s run nor seed 1, text is not a body id, 1 is not a flag; an integer is a
    number, and a pair may be the list YAML writes."""
    found = dict(
        issues_of(
            ["duration_s=true", "seed=true", 'vehicles.f1.rigid_body_id="3"', "vehicles.f1.enabled=1", "seed=1.5"]
        )
    )
    assert found == {
        "duration_s": "must be a number (got True)",
        "seed": "must be an integer (got 1.5)",
        "vehicles[1].rigid_body_id": "must be an integer (got '3')",
        "vehicles[1].enabled": "must be true or false (got 1)",
    }
    cfg = load_config(
        PAPER,
        [
            "duration_s=30",
            "trajectory.path.center_m=[0, 1]",
            "formation.shapes.2=[{distance_m: 1, angle_deg: 90}, {distance_m: 1, angle_deg: 270}]",
        ],
    )
    assert cfg.duration_s == 30.0 and cfg.trajectory.path.center_m == (0.0, 1.0)  # type: ignore[union-attr]
    assert len(cfg.formation.shapes[2]) == 2  # the count named in a --set path is a number


def test_a_key_given_twice_and_text_that_is_not_utf8_are_refused(tmp_path: Path) -> None:
    dup = tmp_path / "dup.yaml"
    dup.write_text(PAPER.read_text().replace("formation:\n", "formation:\n  leader: leader\n", 1))
    with pytest.raises(ConfigError, match="duplicate key 'leader'"):
        load_config(dup)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"# 90\xb0\n" + PAPER.read_bytes())
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_config(latin)
    with pytest.raises(ConfigError, match=r"duration_s: value '\[unclosed' is not valid YAML"):
        load_config(PAPER, ["duration_s=[unclosed"])


def test_the_team_and_its_links_are_checked() -> None:
    found = dict(issues_of(["vehicles.leader.enabled=false"]))
    assert "'leader' is disabled" in found["formation.leader"]
    found = dict(issues_of(["formation.followers.f2={distance_m: 0.75, angle_deg: -240}"]))  # f1's 120°
    assert found["formation.followers.f2"] == "the same slot as 'f1'"
    found = dict(issues_of(["vehicles.f2.transport=loopback://f1"]))
    assert found["vehicles[2].transport"] == "loopback channel 'f1' is vehicles[1]'s already"
    found = dict(issues_of(["controller.mpc={dt_s: abc}"]))
    assert found["controller.mpc.dt_s"] == "must be a number (got 'abc')"


def test_settings_that_may_be_null_take_their_own_type() -> None:
    """``ftcc.supervisor.leader`` is text or null, ``obstacle_clearance_m`` a number or null."""
    cfg = load_config(PAPER, ["ftcc.supervisor.leader=leader", "ftcc.supervisor.obstacle_clearance_m=null"])
    assert cfg.ftcc.supervisor == {"leader": "leader", "obstacle_clearance_m": None}
    found = dict(issues_of(["ftcc.supervisor.leader=3", "ftcc.supervisor.obstacle_clearance_m=near"]))
    assert found["ftcc.supervisor.leader"] == "must be text or null (got 3)"
    assert found["ftcc.supervisor.obstacle_clearance_m"] == "must be a number (got 'near')"


def test_what_a_run_would_never_see_is_a_warning() -> None:
    from ground_station.config import config_warnings

    cfg = load_config(PAPER, ["simulation.faults=[{t_s: 70, vehicle: f2, gamma: [1, 0]}]"])
    assert config_warnings(cfg) == [
        ("simulation.faults[0].t_s", "at 70 s, not before the end of the run (duration_s = 60 s): it never happens")
    ]
    assert config_warnings(load_config(PAPER)) == []
    ((path, why),) = config_warnings(load_config(PAPER, ["simulation.mocap.latency_s=0.1"]))
    assert path == "simulation.mocap.latency_s" and "not below ftcc.supervisor.mocap_hold_s (0.1 s)" in why


def test_inconsistent_rates_are_refused() -> None:
    paths = [p for p, _ in issues_of(["simulation.physics_rate_hz=700"])]
    assert "simulation.physics_rate_hz" in paths
    paths = [p for p, _ in issues_of(["simulation.mocap.rate_hz=30"])]
    assert "simulation.mocap.rate_hz" in paths


def test_cross_references_are_checked() -> None:
    found = dict(issues_of(["formation.leader=f1", "vehicles[2].rigid_body_id=2"]))
    assert "leader must be a uav" in found["formation.leader"]
    assert "already used" in found["vehicles[2].rigid_body_id"]


def test_unknown_transport_scheme_is_refused() -> None:
    found = dict(issues_of(["vehicles.f1.transport=carrier-pigeon://f1"]))
    assert "unknown transport scheme 'carrier-pigeon'" in found["vehicles[1].transport"]


def test_controller_sections_are_validated_by_the_controllers() -> None:
    found = dict(issues_of(["controller.mpc.horizon=0", "controller.uav.lqr_qq=1"]))
    assert "controller.uav.lqr_qq" in found
    found = dict(issues_of(["controller.mpc.control_horizon=99"]))
    assert "control_horizon" in found["controller.mpc"]


def test_ftcc_sections_are_validated_by_their_settings_at_load() -> None:
    """The supervisor's, the impedance scheme's and the CBF filter's settings are refused by the loader
    (so by ``validate``), not only when a run builds its coordinator."""
    found = dict(
        issues_of(
            [
                "ftcc.supervisor.bogus=1",
                "ftcc.supervisor.confirm_s=fast",
                "ftcc.collision.impedance_settings.q=1",
                "ftcc.collision.cbf_settings.margin_m=.inf",
            ]
        )
    )
    assert found["ftcc.supervisor.bogus"].startswith("unknown key (known: ")
    assert "confirm_s" in found["ftcc.supervisor.bogus"]
    assert found["ftcc.supervisor.confirm_s"] == "must be a number (got 'fast')"
    assert found["ftcc.collision.impedance_settings.q"].startswith("unknown key")
    assert found["ftcc.collision.cbf_settings.margin_m"] == "must be finite"


def test_validate_refuses_an_unknown_supervisor_key(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(PAPER), "--set", "ftcc.supervisor.confrm_s=1"]) == 2
    assert "ftcc.supervisor.confrm_s: unknown key" in capsys.readouterr().err


HIL = PAPER.parent / "paper_case1_hil.yaml"


def _hil_issues(overrides: list[str]) -> dict[str, str]:
    with pytest.raises(ConfigError) as ei:
        load_config(HIL, overrides)
    return dict(ei.value.issues)


def test_driver_urls_are_checked_by_their_drivers_at_load() -> None:
    """What making a driver would refuse in its URL is refused by the loader (so by ``validate``), not by
    a traceback once the run has made its directory: each driver's options, and parameters it does not
    read (misspelt)."""
    found = _hil_issues(
        [
            "mocap.source=natnet://127.0.0.1:15661?mode=bogus",
            "vehicles.leader.transport=mavlink+udpout://127.0.0.1:14661?sysid=0",
            "vehicles.f1.transport=can+socketcand://127.0.0.1:29661?channel=vcan0&node=99",
            "vehicles.f2.transport=zenoh://127.0.0.1:7661?mode=peer&listn=tcp/127.0.0.1:7661",
        ]
    )
    assert "mode must be multicast or unicast, not 'bogus'" in found["mocap.source"]
    assert "sysid 0 for leader must be in 1..254" in found["vehicles[0].transport"]
    assert "CAN node id 99 for f1 must be in 1..15" in found["vehicles[1].transport"]
    assert "parameter(s) listn not used by zenoh://" in found["vehicles[2].transport"]
    found = _hil_issues(["mocap.source=replay:///nonexistent/capture.pcapng"])
    assert "no capture file /nonexistent/capture.pcapng" in found["mocap.source"]
    found = dict(issues_of(["vehicles.f1.transport=loopback://f1?codec=bogus"]))
    assert "unknown codec scheme 'bogus'" in found["vehicles[1].transport"]


def test_the_shipped_urls_pass_with_every_parameter_read() -> None:
    """The shipped configs' URLs (signing keys, the vehicle end's Zenoh options) are not refused as unknown."""
    from drivers.codec import CodecContext
    from drivers.registry import check_url

    for f in sorted(PAPER.parent.glob("*.yaml")):
        cfg = load_config(f)
        for i, v in enumerate(cfg.vehicles):
            assert check_url("transport", v.transport, CodecContext(v.name, v.kind, i)).unread() == []
        check_url("mocap", cfg.mocap.source)


def test_fault_schedule_is_checked() -> None:
    found = dict(issues_of(["simulation.faults=[{t_s: 1, vehicle: f9, gamma: [0.5, 0]}]"]))
    assert "no vehicle named 'f9'" in found["simulation.faults[0].vehicle"]
    found = dict(issues_of(["simulation.faults=[{t_s: 1, vehicle: f2, gamma: [0.5]}]"]))
    assert "2 actuators" in found["simulation.faults[0].gamma"]
    found = dict(issues_of(["simulation.faults=[{t_s: 1, vehicle: f2, gamma: [1.5, 0]}]"]))
    assert found["simulation.faults[0].gamma[0]"] == "must be <= 1"


def test_phases_must_be_ordered() -> None:
    found = dict(issues_of(["trajectory.path_start_s=2"]))
    assert "path_start_s" in found["trajectory"]


def test_overrides_by_index_and_name() -> None:
    r = apply_overrides(raw(), ["vehicles[1].rigid_body_id=7", "vehicles.f2.rigid_body_id=8", "seed=3"])
    assert r["vehicles"][1]["rigid_body_id"] == 7
    assert r["vehicles"][2]["rigid_body_id"] == 8
    assert r["seed"] == 3
    with pytest.raises(ConfigError):
        apply_overrides(raw(), ["vehicles.nobody.rigid_body_id=1"])
    with pytest.raises(ConfigError):
        apply_overrides(raw(), ["no_equals_sign"])


def test_config_objects_are_frozen() -> None:
    cfg = load_config(PAPER)
    with pytest.raises(Exception):  # noqa: B017 - pydantic raises ValidationError on assignment
        cfg.duration_s = 3  # type: ignore[misc]


def test_validate_cli_exit_codes(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["validate", str(PAPER)]) == 0
    assert main(["validate", str(PAPER), "--set", "vehicles[2].limits.wheel_speed_radps=-1"]) == 2
    err = capsys.readouterr().err
    assert "vehicles[2].limits.wheel_speed_radps: must be > 0" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiment: [unclosed\n")
    assert main(["validate", str(bad)]) == 2
    assert main(["validate", str(tmp_path / "missing.yaml")]) == 2


def test_a_serial_line_too_slow_for_the_commands_is_refused() -> None:
    """The leader's PWM goes at the UAV inner rate (200 Hz): ≈ 1.9 × what 57600 baud carries."""
    issues = issues_of(["vehicles[0].transport=mavlink+serial:///dev/ttyUSB0?baud=57600"])
    (_, why), *_ = [x for x in issues if x[0] == "vehicles[0].transport"]
    assert "serial line is too slow" in why and "200 Hz" in why and "baud=" in why
    assert int(why.split(" need ")[1].split(" %")[0]) > 150
    # a follower's 50 Hz setpoints fit in 57600 baud, the leader's 200 Hz in 921600
    cfg = load_config(
        PAPER,
        [
            "vehicles[0].transport=mavlink+serial:///dev/ttyUSB0?baud=921600",
            "vehicles[1].transport=mavlink+serial:///dev/ttyUSB1?baud=57600",
        ],
    )
    assert cfg.vehicles[0].transport.endswith("baud=921600")
    bad = issues_of(["vehicles[1].transport=mavlink+serial:///dev/ttyUSB1?baud=12345"])
    assert any(p == "vehicles[1].transport" and "baud rate 12345" in w for p, w in bad)


def test_vehicles_behind_one_mavlink_endpoint_are_checked_together(tmp_path: Path) -> None:
    """Several vehicles may share a MAVLink endpoint (a router's port, one radio), with distinct
    system ids, one way of opening it, one signing key, and no message that names no target."""
    ep = "mavlink+udpin://127.0.0.1:14550"
    ok = load_config(PAPER, [f"vehicles[1].transport={ep}?sysid=2", f"vehicles[2].transport={ep}?sysid=3"])
    assert ok.vehicles[1].transport.endswith("sysid=2")
    key = tmp_path / "k.key"
    cases = {
        "sysid": ([f"vehicles[2].transport={ep}?sysid=2"], "vehicles[2].transport",
                  "sysid 2 is also f1's on udpin:127.0.0.1:14550 (shared by f1, f2)"),
        "dialect": ([f"vehicles[2].transport={ep}?sysid=3&dialect=ardupilotmega"], "vehicles[2].transport",
                    "udpin:127.0.0.1:14550 is shared by f1, f2: they must agree on dialect="),
        "key": ([f"vehicles[2].transport={ep}?sysid=3&key_file={key}"], "vehicles[2].transport",
                "they must agree on one signing key (key_file= or key=)"),
        "bridge": ([f"vehicles[2].transport={ep}?sysid=3&profile=bridge"], "vehicles[2].transport",
                   "profile=bridge (HIL_ACTUATOR_CONTROLS) names no target system: not on udpin:127.0.0.1:14550"),
        "poses": (["vehicles[2].forward_mocap=true", f"vehicles[2].transport={ep}?sysid=3"],
                  "vehicles[2].forward_mocap",
                  "ATT_POS_MOCAP names no target system: on udpin:127.0.0.1:14550, shared by f1, f2, every vehicle "
                  "would take f2's pose; give f2 a link of its own"),
    }  # fmt: skip
    for name, (sets, path, why) in cases.items():
        issues = issues_of([f"vehicles[1].transport={ep}?sysid=2", *sets])
        assert any(p == path and why in w for p, w in issues), (name, issues)
    # the fleet's end of the endpoint is one socket: one fleet process (udpin's vehicles each dial in)
    udpout = "mavlink+udpout://127.0.0.1:14551"
    apart = "realtime.fleet_groups=[[f1], [f2]]"
    issues = issues_of([f"vehicles[1].transport={udpout}?sysid=2", f"vehicles[2].transport={udpout}?sysid=3", apart])
    assert any("share one end: put them in the same realtime.fleet_groups entry" in w for _, w in issues), issues
    load_config(PAPER, [f"vehicles[1].transport={ep}?sysid=2", f"vehicles[2].transport={ep}?sysid=3", apart])
    # a bad MAVLink URL is named at once (not only a serial one's)
    issues = issues_of(["vehicles[1].transport=mavlink+udpin://127.0.0.1"])
    assert any(p == "vehicles[1].transport" and "needs a port" in w for p, w in issues), issues
