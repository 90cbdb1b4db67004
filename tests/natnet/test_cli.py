"""``natnet decode`` / ``listen`` / ``serve`` (tools.natnet_cli.main)."""

from __future__ import annotations

import io
import json
import threading
from pathlib import Path
from typing import Any

import pytest
from natnet_helpers import DATA_DIR, needs_data

from sim_backends.natnet_server import NatNetEncoder, NatNetServerEmulator, SceneFrame, ServedBody, free_udp_port
from tools.natnet_cli import main


def run(argv: list[str]) -> tuple[int, list[dict[str, Any]]]:
    out = io.StringIO()
    rc = main(argv, out=out)
    return rc, [json.loads(line) for line in out.getvalue().splitlines()]


@needs_data
def test_decode_2x_bins_detects_the_version_from_the_sender_file() -> None:
    files = [str(DATA_DIR / f"natnet-decode/frame-motive-1.9.0-00{i}.bin") for i in range(3)]
    rc, recs = run(["decode", *files])
    assert rc == 0
    assert [r["message"] for r in recs] == ["server_info", "frame", "frame"]
    assert recs[0]["natnet_version"] == "2.9.0.0"
    assert [r["frame_number"] for r in recs[1:]] == [11823217, 11823218]
    rb = recs[1]["rigid_bodies"][0]
    assert set(rb) == {"id", "position_m", "quaternion_xyzw", "mean_error_m", "tracking_valid"}
    assert rb["id"] == 2 and rb["tracking_valid"] is True and len(rb["position_m"]) == 3
    assert recs[1]["timestamp_s"] == pytest.approx(98526.80833333333)


@needs_data
def test_decode_pcapng_session_version_from_its_server_info() -> None:
    rc, recs = run(["decode", str(DATA_DIR / "python_natnet/raw/traffic.pcapng")])
    assert rc == 0 and len(recs) == 550
    frames = [r for r in recs if r["message"] == "frame"]
    assert len(frames) == 518 and {r["version"] for r in frames} == {"3.0"}
    first = frames[0]
    assert first["frame_number"] == 162734 and first["timestamp_s"] == pytest.approx(1356.1166666666666)
    assert first["rigid_bodies"][0]["position_m"] == pytest.approx([0.1744466, 1.4471314, -0.734304], abs=1e-7)
    assert first["system_latency_s"] == pytest.approx(0.005495071, abs=1e-9)
    assert {r["message"] for r in recs} >= {"discovery", "server_info", "connect", "request", "response"}
    assert {r["message"] for r in recs} >= {"echo_request", "echo_response", "modeldef", "unrecognized_request"}


@needs_data
def test_decode_frame_without_server_info_guesses_and_version_flag_overrides() -> None:
    blob = str(DATA_DIR / "python_natnet/mocapframe_packet_v3.bin")
    rc, (rec,) = run(["decode", blob])
    assert rc == 0 and rec["frame_number"] == 162734
    assert rec["version_guessed"] == ["4.0", "3.1", "3.0"]
    rc, (rec,) = run(["decode", "--version", "4.1", blob])
    assert rc == 1 and rec["message"] == "error" and rec["reason"]


def test_malformed_datagrams_are_reported_and_counted(tmp_path: Path) -> None:
    good = tmp_path / "good.bin"
    good.write_bytes(NatNetEncoder("4.1").frame(SceneFrame(7)))
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\x07\x00\x20\x00" + b"\x00" * 8)
    missing = tmp_path / "missing.bin"
    rc, recs = run(["decode", "--version", "4.1", str(good), str(bad), str(missing)])
    assert rc == 1
    assert [r["message"] for r in recs] == ["frame", "error", "error"]
    assert "header says" in recs[1]["reason"] and recs[1]["msg_id"] == 7
    rc, recs = run(["decode", "--version", "4.1", str(good)])
    assert rc == 0


def test_usage_errors() -> None:
    assert main(["decode"], out=io.StringIO()) == 2
    assert main(["decode", "--version", "x.y", "f"], out=io.StringIO()) == 2
    assert main(["nope"], out=io.StringIO()) == 2


@pytest.mark.network
@pytest.mark.parametrize("mode", ["multicast", "unicast"])
def test_listen_prints_rate_bodies_and_latency(mode: str) -> None:
    port = free_udp_port()
    bodies = [ServedBody(1, "leader", (1.0, 2.0, 3.0)), ServedBody(2, "follower1", (0.0, 0.0, 0.0))]
    with NatNetServerEmulator(
        "4.1", lambda t: bodies, data_port=port, multicast=mode == "multicast", rate_hz=100
    ) as emu:
        url = f"natnet://127.0.0.1:{emu.command_port}?mode={mode}&data_port={port}&iface=127.0.0.1&retry_s=0.2"
        rc, recs = run(["listen", url, "--duration", "1.3", "--interval", "0.4", "--json"])
        out = io.StringIO()
        assert main(["listen", url, "--duration", "0.5", "--interval", "0.45"], out=out) == 0
    assert rc == 0 and len(recs) >= 2
    last = recs[-1]
    assert 60 < last["rate_hz"] < 140 and last["version"] == "4.1.0.0"
    assert last["latency_s"] == pytest.approx(0.004, abs=1e-6)
    assert [(b["id"], b["name"]) for b in last["bodies"]] == [(1, "leader"), (2, "follower1")]
    assert last["bodies"][0]["position_m"] == [1.0, 2.0, 3.0]
    assert "Hz" in out.getvalue() and "leader (+1.000, +2.000, +3.000)" in out.getvalue()


@pytest.mark.network
def test_serve_runs_the_emulator_for_a_duration() -> None:
    out = io.StringIO()
    t = threading.Thread(
        target=lambda: main(["serve", "--port", "0", "--data-port", str(free_udp_port()), "--duration", "0.3"], out=out)
    )
    t.start()
    t.join(5)
    assert "emulator on 127.0.0.1" in out.getvalue() and "sent" in out.getvalue()


@needs_data
def test_output_into_a_reader_that_stops_early_ends_quietly() -> None:
    """``ground-station natnet decode … | head -1``: the reader closes the pipe after one line; the command
    ends with 141 (a broken pipe) and no traceback on stderr."""
    import subprocess
    import sys

    capture = str(DATA_DIR / "python_natnet/raw/traffic.pcapng")
    code = "import sys; from ground_station.cli import main; sys.exit(main())"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "natnet", "decode", capture],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()  # what `head -1` does after its line
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=60)
    assert json.loads(first)["message"] == "discovery"  # the capture starts with a client's discovery request
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert rc == 141
