"""``ground-station probe``: an experiment's mocap and links opened and watched, nothing armed, no
setpoint sent, and for a silent link the reason in the operator's terms."""

from __future__ import annotations

import json
import os
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from linkkit import free_port, write_key

from ground_station.cli import main
from ground_station.messages import Heartbeat, LinkCommand, Telemetry
from sim_backends.vehicle_links import make_vehicle_port

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_case1_hil.yaml"


class Fleet:
    """Vehicle ends pumped by a thread: heartbeats at 20 Hz (or noise), commands collected."""

    def __init__(self) -> None:
        self.ports: dict[str, tuple[Any, str]] = {}
        self.commands: list[LinkCommand] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def add(self, name: str, url: str, kind: str, index: int, behaviour: str = "heartbeat") -> None:
        self.ports[name] = (make_vehicle_port(url, name, kind, index), behaviour)

    def _run(self) -> None:
        noise = bytes(b for b in os.urandom(4096) if b not in (0xFD, 0xFE))[:64]
        while not self._stop.wait(0.05):
            for name, (port, behaviour) in self.ports.items():
                self.commands += port.receive()
                if behaviour == "noise":
                    port.send_raw(noise)
                else:
                    port.send(Heartbeat(name, 0.0, 1))
                if behaviour.startswith("battery="):  # and its battery voltage, as telemetry
                    port.send(Telemetry(name, 0.0, (("battery_v", float(behaviour.split("=")[1])),)))

    def __enter__(self) -> Fleet:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        for port, _ in self.ports.values():
            port.close()


@pytest.fixture
def urls(tmp_path: Path) -> Iterator[dict[str, str]]:
    key = write_key(tmp_path / "leader.key")
    yield {
        "leader": f"mavlink+tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}?sysid=1&key_file={key}",
        "f1": f"mavlink+serial://{tmp_path / 'ttyF1'}?baud=115200&sysid=2",
        "f2": f"mavlink+udpin://127.0.0.1:{free_port()}?sysid=3",
    }


def _args(urls: dict[str, str], *extra: str) -> list[str]:
    names = ("leader", "f1", "f2")
    sets = [x for i, name in enumerate(names) for x in ("--set", f"vehicles[{i}].transport={urls[name]}")]
    return ["probe", str(EXP), "--seconds", "1.5", *sets, *extra]


def _line(table: str, subject: str) -> str:
    """The row of ``subject`` in a probe table (columns: check, subject, go?, detail)."""
    (row,) = [x for x in table.splitlines() if x.split()[1:2] == [subject]]
    return row


def _rows(out: str) -> dict[str, dict[str, Any]]:
    return {r["subject"]: r for r in json.loads(out) if r["check"] == "link"}


@pytest.mark.network
def test_probe_says_which_links_work_and_why_the_others_do_not(
    urls: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    with Fleet() as fleet:
        fleet.add("leader", urls["leader"], "uav", 0)  # a working, signed link
        fleet.add("f1", urls["f1"], "ugv", 1, "noise")  # a serial line at the wrong speed: bytes, no packet
        # f2 answers as system 7 where the config says 3
        fleet.add("f2", urls["f2"].replace("sysid=3", "sysid=7"), "ugv", 2)
        rc = main(_args(urls, "--json", "--no-mocap"))
    rows = _rows(capsys.readouterr().out)
    assert rc == 1
    assert rows["leader"]["ok"] and rows["leader"]["detail"].startswith("mavlink+tcp: heard (")
    assert "signed" in rows["leader"]["detail"]
    assert not rows["f1"]["ok"] and "nothing heard in 1.5 s" in rows["f1"]["detail"]
    assert "bytes of noise (a wrong baud rate" in rows["f1"]["detail"]
    assert not rows["f2"]["ok"] and "packet from sysid 7, expected 3 (check the URL's sysid=)" in rows["f2"]["detail"]
    assert rows["f2"]["stats"]["decode_errors"] > 0 and rows["leader"]["stats"]["received"] > 0
    # nothing but heartbeats went to the vehicles: no setpoint, no arm request, no stop
    assert fleet.commands == []


@pytest.mark.network
def test_probe_of_working_links_exits_0_and_a_missing_vehicle_is_named(
    urls: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    with Fleet() as fleet:
        fleet.add("leader", urls["leader"], "uav", 0)
        rc = main(_args(urls, "--vehicle", "leader", "--no-mocap"))
        out = capsys.readouterr().out
        assert rc == 0, out
        assert _line(out, "leader").split()[2:5] == ["GO", "mavlink+tcp:", "heard"]
        assert out.rstrip().endswith("PROBE: GO")
        # f1's serial device does not exist (nothing made it): a clear error, the others still probed
        assert main(_args(urls, "--vehicle", "leader", "--vehicle", "f1", "--no-mocap")) == 1
        out = capsys.readouterr().out
        assert _line(out, "leader").split()[2] == "GO"
        assert _line(out, "f1").split()[2:6] == ["NO-GO", "cannot", "open:", "mavlink[f1]"] and "No such file" in out
        assert out.rstrip().endswith("PROBE: NO-GO")
    assert main(_args(urls, "--vehicle", "nobody")) == 2
    assert "no enabled vehicle named nobody" in capsys.readouterr().err


@pytest.mark.network
def test_probe_watches_the_mocap_rigid_bodies_too(urls: dict[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    """Motive streams the leader's rigid body but not f1's: the leader's row gives its rate, f1's says
    it is not seen."""
    from sim_backends.natnet_server import NatNetServerEmulator, ServedBody

    bodies = [ServedBody(1, "leader", (0.0, 0.0, 0.5))]
    with (
        NatNetServerEmulator("4.1", lambda t: bodies, multicast=False, rate_hz=120) as emu,
        Fleet() as fleet,
    ):
        fleet.add("leader", urls["leader"], "uav", 0)
        source = f"mocap.source=natnet://127.0.0.1:{emu.command_port}?mode=unicast&version=auto"
        rc = main(_args(urls, "--vehicle", "leader", "--vehicle", "f1", "--json", "--set", source))
    rows = {(r["check"], r["subject"]): r for r in json.loads(capsys.readouterr().out)}
    assert rc == 1
    assert rows[("mocap", "leader")]["ok"], rows
    rate = float(rows[("mocap", "leader")]["detail"].split(" at ")[1].split(" Hz")[0])
    assert 80 < rate < 140
    assert not rows[("mocap", "f1")]["ok"] and rows[("mocap", "f1")]["detail"] == "rigid body 2 not seen"
    assert ("mocap", "f2") not in rows  # only the vehicles asked for
    # where the leader stands: inside the lab's fence, but not on its mark (the path starts from there)
    assert rows[("fence", "leader")] == {**rows[("fence", "leader")], "ok": True}
    assert rows[("fence", "leader")]["detail"] == "at (0.00, 0.00, 0.50) m, inside"
    start = rows[("start", "leader")]
    assert not start["ok"] and start["detail"].startswith("0.72 m from its initial_pose (-0.5652, 0.4467) m (> 0.3 m)")
    assert ("start", "f1") not in rows and ("fence", "f1") not in rows  # not seen: nothing to say where


@pytest.mark.network
def test_probe_reads_each_watched_battery(urls: dict[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    limits = "{warn_v: 11.1, critical_v: 10.5}"
    with Fleet() as fleet:
        fleet.add("leader", urls["leader"], "uav", 0, "battery=10.9")  # below its warning
        fleet.add("f2", urls["f2"], "ugv", 2)  # says nothing of its battery
        watch = ["--set", f"vehicles.leader.battery={limits}", "--set", f"vehicles.f2.battery={limits}"]
        rc = main(_args(urls, "--vehicle", "leader", "--vehicle", "f2", "--no-mocap", "--json", *watch))
    rows = {(r["check"], r["subject"]): r for r in json.loads(capsys.readouterr().out)}
    assert rc == 1
    assert rows[("link", "leader")]["ok"] and rows[("link", "f2")]["ok"]
    assert rows[("battery", "leader")]["detail"] == "10.90 V, below its warning 11.1 V: charge it"
    assert not rows[("battery", "leader")]["ok"]
    assert rows[("battery", "f2")] == {**rows[("battery", "f2")], "ok": False, "detail": "no voltage reported in 1.5 s"}
    # charged: GO
    with Fleet() as fleet:
        fleet.add("leader", urls["leader"], "uav", 0, "battery=12.3")
        rc = main(_args(urls, "--vehicle", "leader", "--no-mocap", "--json", *watch[:2]))
    rows = {(r["check"], r["subject"]): r for r in json.loads(capsys.readouterr().out)}
    assert rc == 0 and rows[("battery", "leader")]["detail"] == "12.30 V (warning 11.1 V, critical 10.5 V)"


def test_a_lockstep_experiment_has_nothing_to_probe(capsys: pytest.CaptureFixture[str]) -> None:
    paper = EXP.parent / "paper_case1_severe.yaml"  # sim:// mocap, loopback:// links
    assert main(["probe", str(paper), "--seconds", "0.1"]) == 0
    out = capsys.readouterr().out
    assert out.count("loopback: simulated in the run's process, nothing to probe") == 3
    assert "mocap " not in out and out.rstrip().endswith("PROBE: GO")
