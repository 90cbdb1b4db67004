"""SYNTHETIC packets (no real capture exists for 3.1, 4.0, 4.1, 4.2).

Two independent sources, both written from shared/reference/natnet-wire-format.md:

* the emulator's :class:`~sim_backends.natnet_server.NatNetEncoder` (its own code, no shared tables);
* packets assembled by hand below, field by field, as hex.
"""

from __future__ import annotations

import struct

import pytest

from drivers.natnet.decoder import (
    NatNetDecodeError,
    StreamDecoder,
    decode_frame,
    decode_modeldef,
    decode_packet,
    frame_layout,
    guess_frame_versions,
)
from drivers.natnet.messages import (
    AssetDescription,
    CameraDescription,
    DeviceDescription,
    EchoResponse,
    ForcePlateDescription,
    FrameOfData,
    MarkerSetDescription,
    MessageString,
    ModelDefinitions,
    NatNetVersion,
    OpaqueMessage,
    Response,
    RigidBodyDescription,
    ServerInfo,
    SkeletonDescription,
    UnknownDescription,
)
from sim_backends.natnet_server import (
    EncAsset,
    EncAssetDef,
    EncCameraDef,
    EncDeviceDef,
    EncForcePlateDef,
    EncLabeledMarker,
    EncMarkerSetDef,
    EncRigidBody,
    EncRigidBodyDef,
    EncSkeletonDef,
    NatNetEncoder,
    SceneFrame,
)


def f32(x: float) -> float:
    """x rounded to float32, as it comes back from the wire."""
    v: float = struct.unpack("<f", struct.pack("<f", x))[0]
    return v


def v3(a: float, b: float, c: float) -> tuple[float, float, float]:
    return (f32(a), f32(b), f32(c))


def q4(a: float, b: float, c: float, d: float) -> tuple[float, float, float, float]:
    return (f32(a), f32(b), f32(c), f32(d))


def full_scene(version: str, precision: bool = False) -> SceneFrame:
    """A frame with something in every section the version has."""
    legacy = NatNetVersion.parse(version) < NatNetVersion(3, 0)
    markers = ((v3(0.1, 0.2, 0.3), 1, f32(0.014)), (v3(-0.1, 0.25, 0.3), 2, f32(0.015))) if legacy else ()
    rbs = (
        EncRigidBody(1, v3(1.1, 2.2, 0.7), q4(0.0, 0.0, 0.3826834, 0.9238795), f32(0.0004), True, markers),
        EncRigidBody(7, v3(-0.5, 0.25, 1.0), q4(0.1, 0.2, 0.3, 0.9273618), f32(0.001), False, markers),
        EncRigidBody(65000, v3(3.0, -3.0, 0.0), q4(0.0, 0.0, 0.0, 1.0), 0.0, True, markers),
    )
    bones = (
        EncRigidBody(1, v3(0.0, 1.0, 0.0), q4(0, 0, 0, 1), f32(0.0002), True, markers),
        EncRigidBody(2, v3(0.0, 1.3, 0.1), q4(0, 0.7071068, 0, 0.7071068), f32(0.0003), True, markers),
    )
    return SceneFrame(
        frame_number=123456,
        marker_sets=(("quad", (v3(1, 2, 3), v3(4, 5, 6))), ("all", (v3(1, 2, 3), v3(4, 5, 6), v3(7, 8, 9)))),
        other_markers=(v3(0.5, 0.5, 0.5), v3(-1.25, 0.0, 2.0), v3(9.0, 8.0, 7.0)),
        rigid_bodies=rbs,
        skeletons=((3, bones),),
        assets=(
            EncAsset(
                11,
                (EncRigidBody(21, v3(0.3, 0.2, 0.1), q4(0, 0, 0, 1), f32(0.0001)),),
                ((1, v3(0.1, 0.1, 0.1), f32(0.01), 0x22, f32(0.0002)), (2, v3(0.2, 0.1, 0.1), f32(0.012), 0, 0.0)),
            ),
        ),
        labeled_markers=(
            EncLabeledMarker(1, 1, v3(0.1, 0.2, 0.3), f32(0.014), 0x0A, f32(0.0002)),
            EncLabeledMarker(1, 2, v3(0.2, 0.2, 0.3), f32(0.014), 0x0B, f32(0.0003)),
            EncLabeledMarker(0, 50007, v3(2.0, 0.0, 1.0), f32(0.02), 0x12, f32(0.0005)),
        ),
        force_plates=((1, ((f32(1.5), f32(2.5), f32(3.5)), (f32(-1.0),))),),
        devices=((2, ((f32(0.25), f32(0.5)),)), (3, ())),
        legacy_latency=f32(12.5),
        timecode=(1 << 24) | (2 << 16) | (3 << 8) | 4,
        timecode_subframe=5,
        timestamp=f32(1234.5) if version.startswith("2.6") else 1234.5678,
        mid_exposure_ticks=10_000_000_000,
        data_received_ticks=10_000_030_000,
        transmit_ticks=10_000_040_000,
        precision_timestamp=(1_700_000_000, 0x80000000) if precision else None,
        recording=True,
        models_changed=True,
    )


VERSIONS = ["2.5", "2.6", "2.7", "2.9", "2.11", "3.0", "3.1", "4.0", "4.1", "4.2"]


def _check_rb(got: object, want: EncRigidBody, version: NatNetVersion) -> None:
    from drivers.natnet.messages import RigidBody

    assert isinstance(got, RigidBody)
    assert (got.id, got.pos_m, got.quat_xyzw, got.mean_error_m) == (want.id, want.pos, want.quat, want.mean_error)
    if version >= NatNetVersion(2, 6):
        assert got.tracking_valid is want.valid
    else:
        assert got.tracking_valid  # no params before 2.6
    if version < NatNetVersion(3, 0):
        assert [(m.pos_m, m.id, m.size_m) for m in got.markers] == list(want.markers)
    else:
        assert got.markers == ()


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("precision", [False, True])
def test_synthetic_full_frame_round_trip(version: str, precision: bool) -> None:
    ver = NatNetVersion.parse(version)
    scene = full_scene(version, precision)
    blob = NatNetEncoder(version).frame(scene)
    f = decode_frame(blob, version, clock_frequency_hz=10_000_000)
    assert f.frame_number == 123456
    assert [(m.name, m.positions_m) for m in f.marker_sets] == list(scene.marker_sets)
    assert f.other_markers_m == scene.other_markers
    assert len(f.rigid_bodies) == 3
    for got, want in zip(f.rigid_bodies, scene.rigid_bodies, strict=True):
        _check_rb(got, want, ver)
    if ver >= NatNetVersion(2, 1):
        assert [s.id for s in f.skeletons] == [3]
        for got, want in zip(f.skeletons[0].bones, scene.skeletons[0][1], strict=True):
            _check_rb(got, want, ver)
    if ver >= NatNetVersion(4, 1):
        (asset,) = f.assets
        assert asset.id == 11
        assert [(b.id, b.pos_m, b.mean_error_m, b.tracking_valid) for b in asset.rigid_bodies] == [
            (21, v3(0.3, 0.2, 0.1), f32(0.0001), True)
        ]
        assert [(m.id, m.pos_m, m.size_m, m.params, m.residual_m) for m in asset.markers] == list(
            scene.assets[0].markers
        )
    else:
        assert f.assets == ()
    lms = f.labeled_markers
    assert [(m.model_id, m.marker_id, m.pos_m, m.size_m) for m in lms] == [
        (w.model_id, w.marker_id, w.pos, w.size) for w in scene.labeled_markers
    ]
    assert [m.params for m in lms] == (
        [w.params for w in scene.labeled_markers] if ver >= NatNetVersion(2, 6) else [0] * 3
    )
    if ver >= NatNetVersion(3, 0):
        assert [m.residual_m for m in lms] == [w.residual for w in scene.labeled_markers]
    if ver >= NatNetVersion(2, 6):
        assert lms[2].unlabeled and not lms[2].has_model and lms[1].occluded
    if ver >= NatNetVersion(2, 9):
        assert [(p.id, p.channels) for p in f.force_plates] == list(scene.force_plates)
    if ver >= NatNetVersion(2, 11):
        assert [(d.id, d.channels) for d in f.devices] == list(scene.devices)
    else:
        assert f.devices == ()
    assert f.timecode_hmsf == (1, 2, 3, 4) and f.timecode_subframe == 5
    if ver < NatNetVersion(2, 6):
        assert f.timestamp_s is None and f.params == 0
    else:
        assert f.timestamp_s == scene.timestamp
        assert f.is_recording and f.tracked_models_changed
    if ver < NatNetVersion(3, 0):
        assert f.legacy_latency_s == scene.legacy_latency
        assert f.system_latency_s is None and f.transmit_ticks is None
    else:
        assert f.legacy_latency_s is None
        assert (f.camera_mid_exposure_ticks, f.camera_data_received_ticks, f.transmit_ticks) == (
            10_000_000_000,
            10_000_030_000,
            10_000_040_000,
        )
        assert f.system_latency_s == pytest.approx(0.004)
        assert f.software_latency_s == pytest.approx(0.001)
    if precision and ver >= NatNetVersion(4, 1):
        assert (f.precision_timestamp_secs, f.precision_timestamp_frac) == (1_700_000_000, 0x80000000)
    else:
        assert f.precision_timestamp_secs is None and f.precision_timestamp_frac is None
    assert f.version == NatNetVersion(ver.major, ver.minor)


@pytest.mark.parametrize("version", ["3.0", "3.1", "4.0", "4.1", "4.2"])
def test_synthetic_empty_frame(version: str) -> None:
    blob = NatNetEncoder(version).frame(SceneFrame(frame_number=1))
    f = decode_frame(blob, version)
    assert (f.rigid_bodies, f.marker_sets, f.labeled_markers, f.other_markers_m) == ((), (), (), ())


def test_31_and_40_share_the_30_frame_layout_and_41_does_not() -> None:
    blob30 = NatNetEncoder("3.0").frame(full_scene("3.0"))
    assert blob30 == NatNetEncoder("3.1").frame(full_scene("3.1")) == NatNetEncoder("4.0").frame(full_scene("4.0"))
    assert {(v.major, v.minor) for v in guess_frame_versions(blob30)} == {(3, 0), (3, 1), (4, 0)}
    blob41 = NatNetEncoder("4.1").frame(full_scene("4.1"))
    assert {(v.major, v.minor) for v in guess_frame_versions(blob41)} == {(4, 1), (4, 2)}
    with pytest.raises(NatNetDecodeError):
        decode_frame(blob41, "4.0")
    with pytest.raises(NatNetDecodeError):
        decode_frame(blob30, "4.1")


def test_precision_timestamps_accepted_from_40_by_bytes_left_but_never_in_3x() -> None:
    # A 4.0 server that appends the precision pair (as the official 4.1 Python sample expects).
    scene = full_scene("4.1", precision=True)
    blob = NatNetEncoder("4.1").frame(scene)
    # strip the 4.1 sections/assets by re-encoding as 3.0 then splicing the pair before params+eod
    blob30 = NatNetEncoder("3.0").frame(full_scene("3.0"))
    spliced = blob30[:-6] + struct.pack("<II", 7, 8) + blob30[-6:]
    spliced = struct.pack("<HH", 7, len(spliced) - 4) + spliced[4:]
    f = decode_frame(spliced, "4.0")
    assert (f.precision_timestamp_secs, f.precision_timestamp_frac) == (7, 8)
    with pytest.raises(NatNetDecodeError, match="consumed != 4 \\+ nDataBytes"):
        decode_frame(spliced, "3.1")
    # 4.1: anything other than 6 or 14 bytes after the timestamps is an error with the reason
    bad = blob[:-6] + b"\0\0" + blob[-6:]
    bad = struct.pack("<HH", 7, len(bad) - 4) + bad[4:]
    with pytest.raises(NatNetDecodeError, match="16 bytes left after the high-resolution timestamps") as ei:
        decode_frame(bad, "4.1")
    assert ei.value.msg_id == 7


def test_41_section_size_mismatch_is_rejected_with_reason() -> None:
    blob = bytearray(
        NatNetEncoder("4.1").frame(
            SceneFrame(frame_number=5, rigid_bodies=(EncRigidBody(1, v3(1, 2, 3), q4(0, 0, 0, 1)),))
        )
    )
    # layout: hdr(4) frame(4) | ms count(4) DS(4) | other count(4) DS(4) | rb count @24, DS @28
    assert struct.unpack_from("<ii", blob, 24) == (1, 38)
    struct.pack_into("<i", blob, 28, 37)
    with pytest.raises(NatNetDecodeError, match="rigid-body section size field says 37 bytes, its content has 38"):
        decode_frame(bytes(blob), "4.1")


def test_nonzero_end_of_data_and_length_mismatch_rejected() -> None:
    blob = bytearray(NatNetEncoder("3.1").frame(full_scene("3.1")))
    struct.pack_into("<i", blob, len(blob) - 4, 1)
    with pytest.raises(NatNetDecodeError, match="end-of-data tag is 1"):
        decode_frame(bytes(blob), "3.1")
    good = NatNetEncoder("3.1").frame(full_scene("3.1"))
    with pytest.raises(NatNetDecodeError, match="header says"):
        decode_frame(good + b"\0", "3.1")


# --------------------------------------------------------------------------- hand-assembled (third source)


def hx(text: str) -> bytes:
    """Hex with ``#`` comments and whitespace."""
    return bytes.fromhex("".join(line.split("#")[0] for line in text.splitlines()))


# NatNet 4.1 frame, one rigid body, precision timestamps present. Written field by field from §2.7.
HAND_41 = hx(
    """
    0700 a000                  # msg 7, nDataBytes 160
    2a000000                   # frame number 42
    00000000 00000000          # 0 marker sets, DS 0
    00000000 00000000          # 0 other markers, DS 0
    01000000 26000000          # 1 rigid body, DS 38
      05000000                 #   id 5
      0000803f 00000040 00004040   # pos 1, 2, 3
      00000000 00000000 00000000 0000803f   # quat 0, 0, 0, 1
      6f12833a                 #   mean error 0.001
      0100                     #   params: tracking valid
    00000000 00000000          # 0 skeletons, DS 0
    00000000 00000000          # 0 assets, DS 0
    00000000 00000000          # 0 labelled markers, DS 0
    00000000 00000000          # 0 force plates, DS 0
    00000000 00000000          # 0 devices, DS 0
    00000000 00000000          # timecode, subframe
    000000000000f83f           # timestamp 1.5 s (double)
    e803000000000000           # mid-exposure 1000 ticks
    dc05000000000000           # data received 1500
    d007000000000000           # transmit 2000
    10000000 00000080          # precision timestamp 16 s + 0x80000000
    0200                       # frame params: models changed
    00000000                   # eod
    """
)


def test_hand_assembled_41_frame() -> None:
    assert len(HAND_41) == 4 + 160
    f = decode_packet(HAND_41, "4.1", clock_frequency_hz=1_000_000)
    assert isinstance(f, FrameOfData)
    (rb,) = f.rigid_bodies
    assert (rb.id, rb.pos_m, rb.quat_xyzw, rb.tracking_valid) == (5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), True)
    assert rb.mean_error_m == pytest.approx(0.001)
    assert f.timestamp_s == 1.5
    assert (f.precision_timestamp_secs, f.precision_timestamp_frac) == (16, 0x80000000)
    assert f.tracked_models_changed and not f.is_recording
    assert f.system_latency_s == pytest.approx(0.001) and f.software_latency_s == pytest.approx(0.0005)
    # and the independent encoder produces the very same bytes
    scene = SceneFrame(
        frame_number=42,
        rigid_bodies=(EncRigidBody(5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), f32(0.001)),),
        timestamp=1.5,
        mid_exposure_ticks=1000,
        data_received_ticks=1500,
        transmit_ticks=2000,
        precision_timestamp=(16, 0x80000000),
        models_changed=True,
    )
    assert NatNetEncoder("4.1").frame(scene) == HAND_41


# NatNet 4.2 model definition: one rigid body with rotation offset and one marker (sized descriptions).
HAND_42_MODELDEF = hx(
    """
    0500 4f00                  # msg 5, nDataBytes 79
    01000000                   # 1 description
    01000000                   # type 1: rigid body
    43000000                   # sizeInBytes 67 (this description)
      524200                   #   name "RB"
      03000000 ffffffff        #   id 3, parent -1
      00000000 00000000 cdcccc3d    # offset 0, 0, 0.1
      00000000 00000000 f304353f f304353f   # rotation offset (0, 0, 0.7071, 0.7071)
      01000000                 #   1 marker
      0000803f 00000000 00000000    #   marker position 1, 0, 0
      09000000                 #   required active label 9
      4d61726b657231 00        #   marker name "Marker1"
    """
)


def test_hand_assembled_42_modeldef() -> None:
    assert len(HAND_42_MODELDEF) == 4 + 79
    md = decode_packet(HAND_42_MODELDEF, "4.2")
    assert isinstance(md, ModelDefinitions)
    (rb,) = md.descriptions
    assert isinstance(rb, RigidBodyDescription)
    assert (rb.name, rb.id, rb.parent_id) == ("RB", 3, -1)
    assert rb.offset_m == v3(0, 0, 0.1)
    assert rb.rotation_offset_xyzw == q4(0, 0, 0.70710677, 0.70710677)
    assert rb.marker_positions_m == ((1.0, 0.0, 0.0),)
    assert rb.marker_active_labels == (9,)
    assert rb.marker_names == ("Marker1",)
    enc = NatNetEncoder("4.2").modeldef(
        [EncRigidBodyDef("RB", 3, -1, v3(0, 0, 0.1), q4(0, 0, 0.70710677, 0.70710677), ((1.0, 0.0, 0.0),), (9,))]
    )
    assert enc == HAND_42_MODELDEF
    # the same bytes are not a valid 4.1 or 3.0 description
    for older in ("4.1", "3.0"):
        with pytest.raises(NatNetDecodeError):
            decode_modeldef(HAND_42_MODELDEF, older)


# --------------------------------------------------------------------------- model definitions via the encoder


def all_descriptions() -> list[object]:
    rb = EncRigidBodyDef(
        "Quad",
        4,
        -1,
        v3(0.1, 0, 0),
        q4(0, 0, 0.38268343, 0.9238795),
        (v3(0.05, 0, 0), v3(-0.05, 0, 0), v3(0, 0.05, 0.01)),
        (0, 3, 0),
        ("A", "B", "C"),
    )
    return [
        EncMarkerSetDef("Quad", ("A", "B", "C")),
        rb,
        EncSkeletonDef("Skel", 9, (EncRigidBodyDef("Hip", 1), EncRigidBodyDef("Spine", 2, 1, v3(0, 0.1, 0)))),
        EncForcePlateDef(1, "FP-001", calibration=tuple(f32(i * 0.5) for i in range(144)), channels=("Fx", "Fy", "Fz")),
        EncDeviceDef(2, "NIDAQ", "D-02", 1, 2, ("ai0", "ai1")),
        EncCameraDef("Cam 1", v3(1, 2, 3), q4(0, 0, 0, 1)),
        EncAssetDef("Asset", 1, 30, (EncRigidBodyDef("A_rb", 31),), (("m1", 1, v3(0.1, 0.2, 0.3), f32(0.01), 4),)),
    ]


@pytest.mark.parametrize("version", ["3.0", "3.1", "4.0", "4.1", "4.2"])
def test_synthetic_modeldef_every_description_type(version: str) -> None:
    ver = NatNetVersion.parse(version)
    descs = all_descriptions()
    if ver < NatNetVersion(4, 1):
        descs = descs[:-1]  # assets are 4.1+
    md = decode_modeldef(NatNetEncoder(version).modeldef(descs), version)  # type: ignore[arg-type]
    kinds = [type(d) for d in md.descriptions]
    expected_kinds = [
        MarkerSetDescription,
        RigidBodyDescription,
        SkeletonDescription,
        ForcePlateDescription,
        DeviceDescription,
        CameraDescription,
        AssetDescription,
    ][: len(descs)]
    assert kinds == expected_kinds
    ms, rb, sk, fp, dev, cam = md.descriptions[:6]
    assert isinstance(ms, MarkerSetDescription) and ms.marker_names == ("A", "B", "C")
    assert isinstance(rb, RigidBodyDescription)
    assert (rb.name, rb.id, rb.parent_id, rb.offset_m) == ("Quad", 4, -1, v3(0.1, 0, 0))
    assert rb.marker_positions_m == (v3(0.05, 0, 0), v3(-0.05, 0, 0), v3(0, 0.05, 0.01))
    assert rb.marker_active_labels == (0, 3, 0)
    assert rb.marker_names == (("A", "B", "C") if ver >= NatNetVersion(4, 0) else ())
    assert rb.rotation_offset_xyzw == (q4(0, 0, 0.38268343, 0.9238795) if ver >= NatNetVersion(4, 2) else None)
    assert isinstance(sk, SkeletonDescription) and [(b.name, b.id, b.parent_id) for b in sk.bones] == [
        ("Hip", 1, -1),
        ("Spine", 2, 1),
    ]
    assert isinstance(fp, ForcePlateDescription)
    assert (fp.id, fp.serial, fp.channel_names) == (1, "FP-001", ("Fx", "Fy", "Fz"))
    assert fp.calibration_matrix[1][0] == 6.0 and len(fp.calibration_matrix) == 12 and len(fp.corners) == 4
    assert isinstance(dev, DeviceDescription)
    assert (dev.id, dev.name, dev.serial, dev.device_type, dev.channel_data_type) == (2, "NIDAQ", "D-02", 1, 2)
    assert isinstance(cam, CameraDescription) and cam.pos_m == v3(1, 2, 3)
    if ver >= NatNetVersion(4, 1):
        asset = md.descriptions[6]
        assert isinstance(asset, AssetDescription)
        assert (asset.name, asset.asset_type, asset.id, [b.name for b in asset.rigid_bodies]) == (
            "Asset",
            1,
            30,
            ["A_rb"],
        )
        assert [(m.name, m.id, m.pos_m, m.size_m, m.params) for m in asset.markers] == [
            ("m1", 1, v3(0.1, 0.2, 0.3), f32(0.01), 4)
        ]
    assert md.rigid_body_names() == {4: "Quad"}


def test_41_modeldef_skips_unknown_description_types_by_size() -> None:
    known = NatNetEncoder("4.1").modeldef([EncRigidBodyDef("A", 1)])
    payload = known[4:]
    unknown = struct.pack("<ii", 99, 3) + b"xyz"
    body = struct.pack("<i", 2) + payload[4:] + unknown
    blob = struct.pack("<HH", 5, len(body)) + body
    md = decode_modeldef(blob, "4.1")
    assert isinstance(md.descriptions[1], UnknownDescription) and md.descriptions[1].raw == b"xyz"
    with pytest.raises(NatNetDecodeError, match="unknown description type 99"):
        body30 = struct.pack("<i", 1) + struct.pack("<i", 99)
        decode_modeldef(struct.pack("<HH", 5, len(body30)) + body30, "3.0")


# --------------------------------------------------------------------------- other server messages


@pytest.mark.parametrize("version", ["2.9", "3.0", "3.1", "4.0", "4.1", "4.2"])
def test_synthetic_server_info_and_version_tracking(version: str) -> None:
    enc = NatNetEncoder(version)
    info = decode_packet(enc.server_info("Motive", (3, 1, 2, 0), 10_000_000, 1600, False, "239.1.2.3"))
    assert isinstance(info, ServerInfo)
    assert info.app_name == "Motive" and info.sender.app_version == (3, 1, 2, 0)
    assert info.version == NatNetVersion.parse(version)
    if NatNetVersion.parse(version) >= NatNetVersion(3, 0):
        assert (info.clock_frequency_hz, info.data_port, info.multicast, info.multicast_group) == (
            10_000_000,
            1600,
            False,
            "239.1.2.3",
        )
    sd = StreamDecoder()
    sd.decode(enc.server_info())
    frame = sd.decode(enc.frame(full_scene(version)))
    assert isinstance(frame, FrameOfData) and len(frame.rigid_bodies) == 3
    fixed = StreamDecoder("4.2")
    fixed.decode(enc.server_info())
    assert fixed.version == NatNetVersion(4, 2)  # an explicit version is never overridden


def test_responses_strings_echo() -> None:
    enc = NatNetEncoder("4.1")
    r = decode_packet(enc.response_float(120.0))
    assert isinstance(r, Response) and r.float_value == 120.0
    r = decode_packet(enc.response_int(0))
    assert isinstance(r, Response) and r.int_value == 0 and r.text is None
    r = decode_packet(enc.response_text("Bitstream,4.1.0.0"))
    assert isinstance(r, Response) and r.text == "Bitstream,4.1.0.0" and r.int_value is None
    assert decode_packet(enc.message_string("hello")) == MessageString("hello")
    assert decode_packet(enc.echo_response(5, 6)) == EchoResponse(5, 6)
    m = decode_packet(enc.unrecognized())
    assert isinstance(m, OpaqueMessage) and m.msg_id == 100 and len(m.payload) == 264


def test_requests_with_the_official_samples_trailing_nul_are_accepted() -> None:
    # The official Python sample sends nDataBytes = 0 and one extra NUL for keep-alives.
    assert decode_packet(b"\x0a\x00\x00\x00\x00").__class__.__name__ == "EmptyMessage"
    assert frame_layout("0.0").version == NatNetVersion(4, 2)  # unknown version → newest layout (P8)
