"""The emulator's independent encoder against the real captures: decoded real datagrams re-encode
to the captured bytes (except the server-info garbage after the name's NUL, pitfall P7)."""

from __future__ import annotations

import pytest
from natnet_helpers import DATA_DIR, data, needs_data, scene_from_frame

from drivers.natnet.decoder import StreamDecoder, decode_packet
from drivers.natnet.messages import (
    FrameOfData,
    MarkerSetDescription,
    ModelDefinitions,
    RigidBodyDescription,
    ServerInfo,
)
from drivers.natnet.pcap import read_capture
from sim_backends.natnet_server import EncMarkerSetDef, EncRigidBodyDef, NatNetEncoder

pytestmark = needs_data

FRAMES = [
    ("natnet-decode/frame-motive-1.5.0-001.bin", "2.5"),
    ("natnet-decode/frame-motive-1.5.0-002.bin", "2.5"),
    ("python-optirx/frame-motive-1.6b2-001.bin", "2.6"),
    ("python-optirx/frame-motive-1.6b2-002.bin", "2.6"),
    ("natnet-decode/frame-motive-1.7.2-001.bin", "2.7"),
    ("natnet-decode/frame-motive-1.7.2-002.bin", "2.7"),
    ("natnet-decode/frame-motive-1.9.0-001.bin", "2.9"),
    ("natnet-decode/frame-motive-1.9.0-002.bin", "2.9"),
    ("python_natnet/mocapframe_packet_v3.bin", "3.0"),
    ("python_natnet/mocapframe_packet_occluded_v3.bin", "3.0"),
]


@pytest.mark.parametrize(("rel", "version"), FRAMES)
def test_real_frames_re_encode_byte_exact(rel: str, version: str) -> None:
    blob = data(rel)
    f = decode_packet(blob, version)
    assert isinstance(f, FrameOfData)
    assert NatNetEncoder(version).frame(scene_from_frame(f)) == blob


def test_all_518_pcap_frames_re_encode_byte_exact() -> None:
    sd = StreamDecoder()
    enc = NatNetEncoder("3.0")
    n = 0
    for dg in read_capture(DATA_DIR / "python_natnet/raw/traffic.pcapng"):
        m = sd.decode(dg.payload)
        if isinstance(m, FrameOfData):
            assert enc.frame(scene_from_frame(m)) == dg.payload, m.frame_number
            n += 1
    assert n == 518


def test_real_modeldef_re_encodes_byte_exact() -> None:
    blob = data("python_natnet/modeldef_packet_v3.bin")
    md = decode_packet(blob, "3.0")
    assert isinstance(md, ModelDefinitions)
    descs: list[EncRigidBodyDef | EncMarkerSetDef] = []
    for d in md.descriptions:
        if isinstance(d, RigidBodyDescription):
            descs.append(
                EncRigidBodyDef(
                    d.name, d.id, d.parent_id, d.offset_m, (0, 0, 0, 1), d.marker_positions_m, d.marker_active_labels
                )
            )
        else:
            assert isinstance(d, MarkerSetDescription)
            descs.append(EncMarkerSetDef(d.name, d.marker_names))
    assert NatNetEncoder("3.0").modeldef(descs) == blob


@pytest.mark.parametrize(
    "rel",
    [
        "python_natnet/serverinfo_packet_v3.bin",
        "natnet-decode/frame-motive-1.5.0-000.bin",
        "python-optirx/frame-motive-1.6b2-000.bin",
        "natnet-decode/frame-motive-1.7.2-000.bin",
        "natnet-decode/frame-motive-1.9.0-000.bin",
    ],
)
def test_real_server_info_re_encodes_except_the_garbage_after_the_name(rel: str) -> None:
    blob = data(rel)
    info = decode_packet(blob)
    assert isinstance(info, ServerInfo)
    v = info.version
    enc = NatNetEncoder((v.major, v.minor))
    out = enc.server_info(
        info.app_name,
        info.sender.app_version,
        info.clock_frequency_hz or 0,
        info.data_port or 0,
        bool(info.multicast),
        info.multicast_group or "0.0.0.0",
    )
    name_end = 4 + len(info.app_name) + 1
    assert len(out) == len(blob)
    assert out[:name_end] == blob[:name_end]
    assert out[4 + 256 :] == blob[4 + 256 :]
    garbage = sum(1 for b in blob[name_end : 4 + 256] if b)
    if rel.startswith("python_natnet"):
        assert garbage > 0  # the Motive 2.1 server really sends uninitialised bytes there
