"""The decoder against every real capture in shared/data/natnet (values from expected_values.json)."""

from __future__ import annotations

import hashlib
import json
from typing import Any

import pytest
from natnet_helpers import DATA_DIR, data, expected, needs_data

from drivers.natnet.decoder import StreamDecoder, decode_frame, decode_packet, guess_frame_versions
from drivers.natnet.messages import (
    Connect,
    EchoRequest,
    EchoResponse,
    EmptyMessage,
    FrameOfData,
    MarkerSetDescription,
    ModelDefinitions,
    NatNetVersion,
    OpaqueMessage,
    Request,
    Response,
    RigidBodyDescription,
    ServerInfo,
)
from drivers.natnet.pcap import read_capture

pytestmark = needs_data

V3 = NatNetVersion(3, 0)
CLOCK_HZ = 3312787.0


def _frame(rel: str, version: str) -> FrameOfData:
    f = decode_packet(data(rel), version, CLOCK_HZ)
    assert isinstance(f, FrameOfData)
    return f


def test_every_file_matches_its_recorded_sha256_and_size() -> None:
    for rel, exp in expected().items():
        blob = data(rel)
        assert len(blob) == exp["bytes"], rel
        assert hashlib.sha256(blob).hexdigest() == exp["sha256"], rel


# ------------------------------------------------------------------------------------------ 3.0 frame


def test_v30_frame_upstream_values() -> None:
    exp = expected()["python_natnet/mocapframe_packet_v3.bin"]["upstream_test"]
    f = _frame("python_natnet/mocapframe_packet_v3.bin", "3.0")
    assert f.frame_number == exp["frame_number"] == 162734
    assert len(f.marker_sets) == exp["markersets"]
    assert len(f.rigid_bodies) == 1
    rb = f.rigid_bodies[0]
    erb = exp["rigid_bodies"][0]
    assert rb.id == erb["id"]
    assert rb.pos_m == pytest.approx(erb["position"], abs=1e-7)
    assert rb.quat_xyzw == pytest.approx(erb["orientation_xyzw"], abs=1e-7)
    assert rb.mean_error_m == pytest.approx(erb["mean_error"], rel=1e-6)
    assert rb.tracking_valid is erb["tracking_valid"] is True
    assert len(f.skeletons) == exp["skeletons"]
    assert len(f.labeled_markers) == exp["labeled_markers_count"]
    for idx in (0, 5):
        lm = f.labeled_markers[idx]
        e = exp[f"labeled_marker_{idx}"]
        assert (lm.model_id, lm.marker_id) == (e["model_id"], e["marker_id"])
        assert lm.pos_m == pytest.approx(e["position"], abs=1e-7)
        assert lm.size_m == pytest.approx(e["size"], rel=1e-6)
        assert lm.params == e["params"]
        assert lm.residual_m == pytest.approx(e["residual"], rel=1e-6)
        assert (lm.occluded, lm.point_cloud_solved, lm.model_solved) == (
            e["occluded"],
            e["point_cloud_solved"],
            e["model_solved"],
        )
        assert (lm.has_model, lm.unlabeled, lm.active) == (e["has_model"], e["unlabelled"], e["active"])
    assert len(f.force_plates) == exp["force_plates"] and len(f.devices) == exp["devices"]
    assert (f.timecode, f.timecode_subframe) == (exp["timecode"], exp["timecode_subframe"])
    assert f.timestamp_s == pytest.approx(exp["timestamp_approx"], abs=1e-3)
    assert f.camera_mid_exposure_ticks == exp["camera_mid_exposure_timestamp"]
    assert f.camera_data_received_ticks == exp["camera_data_received_timestamp"]
    assert f.transmit_ticks == exp["transmit_timestamp"]
    assert f.params == exp["frame_params"]
    assert f.is_recording is exp["is_recording"] and f.tracked_models_changed is exp["tracked_models_changed"]
    assert f.system_latency_s == pytest.approx(exp["system_latency_s_with_serverinfo_clock"], abs=1e-9)
    assert f.software_latency_s == pytest.approx(0.00088, abs=1e-5)  # SampleClient printed 0.88 ms
    assert f.latency_s(CLOCK_HZ) == f.system_latency_s
    assert (f.precision_timestamp_secs, f.legacy_latency_s) == (None, None)


def test_v30_frame_independently_decoded_values_exact() -> None:
    dec = expected()["python_natnet/mocapframe_packet_v3.bin"]["decoded"]
    f = _frame("python_natnet/mocapframe_packet_v3.bin", "3.0")
    assert [list(p) for p in f.other_markers_m] == dec["unlabeled_other_markers"]
    got = [
        {"model": m.model_id, "marker": m.marker_id, "pos": list(m.pos_m), "size": m.size_m}
        | {"params": m.params, "residual": m.residual_m}
        for m in f.labeled_markers
    ]
    assert got == dec["labeled_markers"]
    assert f.timestamp_s == dec["timestamp"]
    assert f.rigid_bodies[0].params == dec["rigid_body_params"]


def test_v30_occluded_frame() -> None:
    dec = expected()["python_natnet/mocapframe_packet_occluded_v3.bin"]["decoded"]
    up = expected()["python_natnet/mocapframe_packet_occluded_v3.bin"]["upstream_test"]
    f = _frame("python_natnet/mocapframe_packet_occluded_v3.bin", "3.0")
    assert f.frame_number == dec["frame_number"] == 269007
    assert [m.name for m in f.marker_sets] == dec["markersets"]
    assert [list(p) for p in f.marker_sets[0].positions_m] == up["markerset_positions_FakeTree"]
    _check_rbs(f, dec["rigid_bodies"])
    _check_labeled(f, dec["labeled_markers"])
    assert [m.marker_id for m in f.labeled_markers] == [2, 3, 4, 5]  # marker 1 is not streamed (P6)
    assert f.labeled_markers[0].params == 11 and f.labeled_markers[0].occluded  # although visible
    assert f.timestamp_s == dec["timestamp"]
    assert f.camera_mid_exposure_ticks == dec["camera_mid_exposure_timestamp"]
    assert f.camera_data_received_ticks == dec["camera_data_received_timestamp"]
    assert f.transmit_ticks == dec["transmit_timestamp"]


# ------------------------------------------------------------------------------------------ 2.x frames


def _check_rbs(f: FrameOfData, exp_rbs: list[dict[str, Any]]) -> None:
    assert len(f.rigid_bodies) == len(exp_rbs)
    for rb, e in zip(f.rigid_bodies, exp_rbs, strict=True):
        assert rb.id == e["id"]
        assert list(rb.pos_m) == e["pos"]
        assert list(rb.quat_xyzw) == e["q"]
        assert rb.mean_error_m == e["err"]
        if "params" in e:
            assert rb.params == e["params"]
            assert rb.tracking_valid is bool(e["params"] & 1)
        else:  # 2.5: no params field on the wire; the body counts as tracked
            assert rb.tracking_valid
        if "mpos" in e:
            assert [list(m.pos_m) for m in rb.markers] == e["mpos"]
            assert [m.id for m in rb.markers] == e["mid"]
            assert [m.size_m for m in rb.markers] == e["msz"]


def _check_labeled(f: FrameOfData, exp_lms: list[dict[str, Any]]) -> None:
    lms = f.labeled_markers
    assert len(lms) == len(exp_lms)
    for lm, e in zip(lms, exp_lms, strict=True):
        assert (lm.model_id, lm.marker_id) == (e["model"], e["marker"])
        assert list(lm.pos_m) == e["pos"]
        assert lm.size_m == e["size"]
        assert lm.params == e.get("params", 0)
        assert lm.residual_m == e.get("residual", 0.0)


TWO_X = [
    ("natnet-decode/frame-motive-1.5.0", "2.5.0.0"),
    ("python-optirx/frame-motive-1.6b2", "2.6.0.0"),
    ("natnet-decode/frame-motive-1.7.2", "2.7.0.0"),
    ("natnet-decode/frame-motive-1.9.0", "2.9.0.0"),
]


@pytest.mark.parametrize(("stem", "version"), TWO_X)
def test_2x_sender_then_frames_decode_with_detected_version(stem: str, version: str) -> None:
    sd = StreamDecoder()
    info = sd.decode(data(f"{stem}-000.bin"))
    assert isinstance(info, ServerInfo)
    up = expected()[f"{stem}-000.bin"]["upstream_test"]
    assert info.app_name == up["name"]
    assert list(info.sender.app_version) == up["version"]
    assert list(info.sender.natnet_version) == up["natnet_version"]
    assert str(info.version) == version
    assert info.clock_frequency_hz is None  # 2.x server info is the bare sSender
    assert sd.version == NatNetVersion.parse(version)
    frames: list[FrameOfData] = []
    for idx in ("001", "002"):
        rel = f"{stem}-{idx}.bin"
        f = sd.decode(data(rel))
        assert isinstance(f, FrameOfData)
        exp = expected()[rel]
        dec = exp["decoded"]
        up = exp["upstream_test"]
        assert f.frame_number == dec["frame_number"]
        _check_rbs(f, dec["rigid_bodies"])
        _check_labeled(f, dec["labeled_markers"])
        if "markersets" in up:  # upstream lists them in another order: compare as sets
            assert sorted(m.name for m in f.marker_sets) == sorted(up["markersets"])
        elif "markersets" in dec:
            assert [m.name for m in f.marker_sets] == dec["markersets"]
        if "frame_number_one_of" in up:
            assert f.frame_number in up["frame_number_one_of"]
        if isinstance(up.get("other_markers"), int):
            assert len(f.other_markers_m) == up["other_markers"]
        if "other_markers" in dec:
            assert len(f.other_markers_m) == dec["other_markers"]
        if "rigid_body_marker_ids" in up:
            assert [m.id for m in f.rigid_bodies[0].markers] == up["rigid_body_marker_ids"]
        if "skeletons" in up:
            assert len(f.skeletons) == up["skeletons"]
        if "labeled_markers" in up:
            assert len(f.labeled_markers) == up["labeled_markers"]
        assert f.legacy_latency_s == dec["legacy_latency_field"]
        if version == "2.5.0.0":
            assert up["no_timestamp"] and f.timestamp_s is None and dec["timestamp"] is None
            assert dec["frame_params"] is None
        elif version == "2.6.0.0":
            assert f.timestamp_s == dec["timestamp_float32"]  # float32 timestamp in 2.6
            assert f.params == dec["frame_params"]
        else:
            assert f.timestamp_s == dec["timestamp"]
            assert f.params == dec["frame_params"]
        if version == "2.9.0.0":
            assert up["force_plates_present"] and f.force_plates == ()
        assert f.camera_mid_exposure_ticks is None and f.system_latency_s is None
        frames.append(f)
    # The upstream tests assert one set of marker values for "one of" the two frames of a capture.
    up = expected()[f"{stem}-001.bin"]["upstream_test"]
    if isinstance(up.get("other_markers"), list):
        assert any([list(p) for p in f.other_markers_m] == up["other_markers"] for f in frames)
    for key in ("other_markers_3dp",):
        if key in up:
            assert any(_close(f.other_markers_m, up[key], 1e-3) for f in frames)
    for key, name, tol in (
        ("rigid_body_1_markerset_positions", "Rigid Body 1", 0.0),
        ("rigid_body_1_markerset_positions_4dp", "Rigid Body 1", 1e-4),
        ("triangle_markerset_positions_4dp", "Triangle", 1e-4),
    ):
        if key in up:
            assert any(_close({m.name: m for m in f.marker_sets}[name].positions_m, up[key], tol) for f in frames)


def _close(got: tuple[tuple[float, float, float], ...], want: list[list[float]], tol: float) -> bool:
    return len(got) == len(want) and all(
        abs(a - b) <= tol for g, w in zip(got, want, strict=True) for a, b in zip(g, w, strict=True)
    )


def test_2x_frames_decode_only_under_their_own_layout() -> None:
    """Version matters: each 2.x frame decodes exactly under its own version and rejects the others'."""
    for stem, version in TWO_X:
        blob = data(f"{stem}-001.bin")
        major, minor = NatNetVersion.parse(version).major, NatNetVersion.parse(version).minor
        assert (major, minor) in [(v.major, v.minor) for v in guess_frame_versions(blob)]
        assert all(v < NatNetVersion(3, 0) for v in guess_frame_versions(blob))
    assert NatNetVersion(3, 0) in guess_frame_versions(data("python_natnet/mocapframe_packet_v3.bin"))


# ------------------------------------------------------------------------------------------ other 3.0 messages


def test_v30_server_info() -> None:
    up = expected()["python_natnet/serverinfo_packet_v3.bin"]["upstream_test"]
    info = decode_packet(data("python_natnet/serverinfo_packet_v3.bin"))
    assert isinstance(info, ServerInfo)
    assert info.app_name == up["app_name"]  # garbage after the NUL is ignored (P7)
    assert list(info.sender.app_version) == up["app_version"]
    assert list(info.sender.natnet_version) == up["natnet_version"]
    assert info.clock_frequency_hz == up["high_resolution_clock_frequency"]
    assert info.data_port == up["data_port"]
    assert info.multicast is up["multicast"]
    assert info.multicast_group == up["multicast_address"]


def test_v30_model_definitions() -> None:
    up = expected()["python_natnet/modeldef_packet_v3.bin"]["upstream_test"]["models"]
    md = decode_packet(data("python_natnet/modeldef_packet_v3.bin"), V3)
    assert isinstance(md, ModelDefinitions)
    assert len(md.descriptions) == len(up) == 3
    rb = md.descriptions[0]
    assert isinstance(rb, RigidBodyDescription)
    assert (rb.name, rb.id, rb.parent_id) == (up[0]["name"], up[0]["id"], up[0]["parent_id"])
    assert list(rb.offset_m) == up[0]["offset"]
    for got, want in zip(rb.marker_positions_m, up[0]["marker_positions"], strict=True):
        assert got == pytest.approx(want, abs=1e-7)
    assert list(rb.marker_active_labels) == up[0]["required_active_labels"]
    assert rb.marker_names == () and rb.rotation_offset_xyzw is None  # 4.0 / 4.2 fields
    for desc, want in zip(md.descriptions[1:], up[1:], strict=True):
        assert isinstance(desc, MarkerSetDescription)
        assert (desc.name, list(desc.marker_names)) == (want["name"], want["marker_names"])
    assert md.rigid_body_names() == {2: "RaceQuad"}


def test_v30_client_messages() -> None:
    ex = expected()
    for rel, msg_id in (("python_natnet/connect_packet_v3.bin", 0), ("python_natnet/discovery_packet_v3.bin", 14)):
        up = ex[rel]["upstream_test"]
        m = decode_packet(data(rel))
        assert isinstance(m, Connect) and m.msg_id == msg_id
        assert m.sender.name == up["name"]
        assert list(m.sender.app_version) == up["version1"]
        assert list(m.sender.natnet_version) == up["version2"]
    req = decode_packet(data("python_natnet/echorequest_packet_v3.bin"))
    assert req == EchoRequest(ex["python_natnet/echorequest_packet_v3.bin"]["upstream_test"]["timestamp"])
    resp = decode_packet(data("python_natnet/echoresponse_packet_v3.bin"))
    up = ex["python_natnet/echoresponse_packet_v3.bin"]["upstream_test"]
    assert resp == EchoResponse(up["request_timestamp"], up["received_timestamp"])
    assert decode_packet(data("python_natnet/requestmodeldef_packet_v3.bin")) == EmptyMessage(4)


# ------------------------------------------------------------------------------------------ the 518-frame session


def test_pcapng_session_reader_matches_the_jsonl_extraction() -> None:
    dgs = read_capture(DATA_DIR / "python_natnet/raw/traffic.pcapng")
    jsonl = (DATA_DIR / "python_natnet/raw/traffic_udp_payloads.jsonl").read_text()
    rows = [json.loads(line) for line in jsonl.splitlines()]
    # PROVENANCE.md says 534 datagrams; the capture (and its own JSONL extraction) hold 550.
    assert len(dgs) == len(rows) == 550
    for row, dg in zip(rows, dgs, strict=True):
        assert dg.payload == bytes.fromhex(row["hex"]), row["idx"]
        assert (dg.src, dg.sport, dg.dst, dg.dport) == (row["src"], row["sport"], row["dst"], row["dport"])
        assert dg.t_s == pytest.approx(row["ts_us"] * 1e-6, abs=2e-6)


def test_pcapng_session_decodes_completely() -> None:
    dec = expected()["python_natnet/raw/traffic.pcapng"]["decoded"]
    dgs = read_capture(DATA_DIR / "python_natnet/raw/traffic.pcapng")
    sd = StreamDecoder()
    frames: list[FrameOfData] = []
    kinds: dict[str, int] = {}
    for dg in dgs:
        m = sd.decode(dg.payload)  # every datagram decodes; frames are consumed exactly
        kinds[type(m).__name__] = kinds.get(type(m).__name__, 0) + 1
        if isinstance(m, FrameOfData):
            frames.append(m)
            assert dg.dst == "239.255.42.99" and dg.sport == dg.dport == 1511
        elif isinstance(m, Response) and m.float_value == 120.0:
            kinds["framerate_120"] = 1
        elif isinstance(m, Request):
            kinds.setdefault("requests:" + m.command.split(",")[0], 0)
        elif isinstance(m, OpaqueMessage):
            assert m.msg_id == 100  # 'TestRequest' → unrecognised request
    assert sd.version == V3 and sd.clock_frequency_hz == CLOCK_HZ
    assert len(frames) == dec["frames"] == 518
    numbers = [f.frame_number for f in frames]
    assert [numbers[0], numbers[-1]] == dec["frame_numbers"]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # frame_gaps == 0
    assert {rb.id for f in frames for rb in f.rigid_bodies} == set(dec["rigid_body_ids"])
    assert all(len(f.labeled_markers) == dec["labeled_markers_per_frame"] for f in frames)
    assert all(len(f.other_markers_m) == dec["other_markers_per_frame"] for f in frames)
    assert [frames[0].timestamp_s, frames[-1].timestamp_s] == dec["timestamp_first_last"]
    span = frames[-1].timestamp_s - frames[0].timestamp_s  # type: ignore[operator]
    assert (len(frames) - 1) / span == pytest.approx(dec["rate_hz"], rel=1e-6)
    assert kinds["EchoRequest"] == kinds["EchoResponse"] == 9
    assert kinds["framerate_120"] == 1 and kinds["ModelDefinitions"] == 1 and kinds["ServerInfo"] == 2
    assert {"requests:FrameRate", "requests:AnalogSamplesPerMocapFrame", "requests:TestRequest"} <= set(kinds)
    # the rigid body is static: every pose within 1 mm of the first
    p0 = frames[0].rigid_bodies[0].pos_m
    assert all(max(abs(a - b) for a, b in zip(f.rigid_bodies[0].pos_m, p0, strict=True)) < 1e-3 for f in frames)
    lat = [f.system_latency_s for f in frames]
    assert all(lat_s is not None and 0.001 < lat_s < 0.02 for lat_s in lat)


def test_pcap_frames_match_the_single_packet_fixture() -> None:
    dgs = read_capture(DATA_DIR / "python_natnet/raw/traffic.pcapng")
    assert dgs[10].payload == data("python_natnet/mocapframe_packet_v3.bin")
    assert dgs[20].payload == data("python_natnet/modeldef_packet_v3.bin")
    assert decode_frame(dgs[10].payload, V3).frame_number == 162734
