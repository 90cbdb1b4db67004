"""pcap / pcapng reading and writing (no third-party packet library)."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import pytest

from drivers.natnet.pcap import (
    CaptureError,
    PcapngWriter,
    ipv4_udp_packet,
    is_capture,
    iter_capture,
    read_capture,
)


def _eth(ip: bytes, vlan: bool = False) -> bytes:
    tag = struct.pack(">HH", 0x8100, 5) if vlan else b""
    return b"\x01\x00\x5e\x7f\x2a\x63" + b"\x00\x11\x22\x33\x44\x55" + tag + b"\x08\x00" + ip


def _pcap(linktype: int, packets: list[tuple[float, bytes]], big_endian: bool = False, ns: bool = False) -> bytes:
    bo = ">" if big_endian else "<"
    magic = 0xA1B23C4D if ns else 0xA1B2C3D4
    out = struct.pack(bo + "IHHiIII", magic, 2, 4, 0, 0, 65535, linktype)
    for t, pkt in packets:
        frac = round((t % 1) * (1e9 if ns else 1e6))
        out += struct.pack(bo + "IIII", int(t), frac, len(pkt), len(pkt)) + pkt
    return out


def test_classic_pcap_ethernet_vlan_both_byte_orders_and_ns(tmp_path: Path) -> None:
    ip = ipv4_udp_packet("10.0.0.1", 1511, "239.255.42.99", 1511, b"\x07\x00\x00\x00")
    for be in (False, True):
        for ns in (False, True):
            blob = _pcap(1, [(12.25, _eth(ip)), (13.5, _eth(ip, vlan=True))], be, ns)
            p = tmp_path / f"x{be}{ns}.pcap"
            p.write_bytes(blob)
            assert is_capture(p)
            dgs = read_capture(p)
            assert [d.payload for d in dgs] == [b"\x07\x00\x00\x00"] * 2
            assert dgs[0].t_s == pytest.approx(12.25) and dgs[1].t_s == pytest.approx(13.5)
            assert (dgs[0].src, dgs[0].sport, dgs[0].dst, dgs[0].dport) == ("10.0.0.1", 1511, "239.255.42.99", 1511)


def test_linux_cooked_raw_and_null_link_types() -> None:
    ip = ipv4_udp_packet("127.0.0.1", 5000, "127.0.0.1", 1510, b"hi")
    sll = b"\x00" * 14 + b"\x08\x00" + ip
    sll2 = b"\x08\x00" + b"\x00" * 18 + ip
    null = struct.pack("<I", 2) + ip
    for lt, pkt in ((113, sll), (276, sll2), (101, ip), (228, ip), (0, null)):
        (dg,) = iter_capture(_pcap(lt, [(1.0, pkt)]))
        assert dg.payload == b"hi" and dg.dport == 1510


def test_ipv4_fragments_are_reassembled_and_non_udp_ignored() -> None:
    payload = bytes(range(256)) * 12  # 3072 B: a large NatNet frame crosses the MTU
    whole = ipv4_udp_packet("10.0.0.1", 1511, "239.255.42.99", 1511, payload, ident=77)
    udp = whole[20:]
    hdr = bytearray(whole[:20])
    frags = []
    for off in range(0, len(udp), 1480):
        chunk = udp[off : off + 1480]
        h = bytearray(hdr)
        more = off + 1480 < len(udp)
        struct.pack_into(">HH", h, 2, 20 + len(chunk), 77)
        struct.pack_into(">H", h, 6, (0x2000 if more else 0) | (off // 8))
        frags.append(bytes(h) + chunk)
    tcp = bytearray(whole)
    tcp[9] = 6
    pkts = [(1.0, _eth(f)) for f in reversed(frags)] + [(2.0, _eth(bytes(tcp)))]  # out of order, plus TCP
    (dg,) = iter_capture(_pcap(1, pkts))
    assert dg.payload == payload


def test_ipv6_udp() -> None:
    udp = struct.pack(">HHHH", 4000, 1511, 8 + 3, 0) + b"abc"
    ip6 = struct.pack(">IHBB", 6 << 28, len(udp), 17, 1) + b"\x00" * 15 + b"\x01" + b"\xff\x02" + b"\x00" * 14
    (dg,) = iter_capture(_pcap(229, [(0.0, ip6 + udp)]))
    assert (dg.src, dg.dst, dg.payload) == ("::1", "ff02::", b"abc")


def test_pcapng_writer_round_trip_ns_timestamps() -> None:
    buf = io.BytesIO()
    w = PcapngWriter(buf, comment="test")
    w.write_udp(1.000000001, "127.0.0.1", 1510, "127.0.0.1", 40000, b"\x01\x00\x00\x00")
    w.write_udp(2.5, "127.0.0.1", 1510, "239.255.42.99", 1511, b"odd length!")
    dgs = list(iter_capture(buf.getvalue()))
    assert [d.payload for d in dgs] == [b"\x01\x00\x00\x00", b"odd length!"]
    assert dgs[0].t_s == pytest.approx(1.000000001, abs=1e-9) and dgs[1].dst == "239.255.42.99"
    assert len(buf.getvalue()) % 4 == 0


def test_ipv4_header_checksum_is_valid() -> None:
    ip = ipv4_udp_packet("192.168.0.106", 1511, "239.255.42.99", 1511, b"x")
    words = struct.unpack(">10H", ip[:20])
    total = sum(words)
    while total > 0xFFFF:
        total = (total & 0xFFFF) + (total >> 16)
    assert total == 0xFFFF


def test_bad_captures_raise_capture_error() -> None:
    with pytest.raises(CaptureError):
        list(iter_capture(b"\x00\x01\x02\x03rest"))
    good = _pcap(1, [(1.0, _eth(ipv4_udp_packet("1.2.3.4", 1, "5.6.7.8", 2, b"abc")))])
    with pytest.raises(CaptureError, match="truncated"):
        list(iter_capture(good[:-2]))
    buf = io.BytesIO()
    PcapngWriter(buf).write_udp(0.0, "127.0.0.1", 1, "127.0.0.1", 2, b"z")
    with pytest.raises(CaptureError):
        list(iter_capture(buf.getvalue()[:-3]))
    # blocks of a valid length whose bodies are too short for their fields: an interface description
    # and a packet block with nothing in them
    shb_len = struct.unpack_from("<I", buf.getvalue(), 4)[0]
    shb = buf.getvalue()[:shb_len]
    for btype in (1, 6):
        empty = struct.pack("<II", btype, 12) + struct.pack("<I", 12)
        with pytest.raises(CaptureError, match="too short for its fields"):
            list(iter_capture(shb + empty))
