"""Minimal pcap / pcapng reader (UDP payloads) and pcapng writer, no third-party dependency.

Reading: classic pcap (µs and ns variants, either byte order) and pcapng (section header, interface
description, enhanced / simple / obsolete packet blocks, ``if_tsresol``). Link types: Ethernet (with
802.1Q/802.1ad tags), BSD null/loop, raw IP, IPv4, IPv6, Linux cooked SLL and SLL2. IPv4 fragments
are reassembled (large NatNet frames exceed the MTU); IPv6 extension headers are skipped and its
fragments reassembled too. Non-UDP packets are ignored.

Writing (:class:`PcapngWriter`): one section, one interface of link type ``LINKTYPE_IPV4`` (228) with
nanosecond timestamps; each datagram becomes an IPv4/UDP packet (UDP checksum 0, allowed in IPv4), so
Wireshark opens the file and dissects it as UDP.
"""

from __future__ import annotations

import ipaddress
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Final

PCAP_MAGICS: Final = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6),
    b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9),
    b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
PCAPNG_SHB: Final = 0x0A0D0D0A
BYTE_ORDER_MAGIC: Final = 0x1A2B3C4D

LINKTYPE_NULL: Final = 0
LINKTYPE_ETHERNET: Final = 1
LINKTYPE_RAW: Final = 101
LINKTYPE_LOOP: Final = 108
LINKTYPE_LINUX_SLL: Final = 113
LINKTYPE_IPV4: Final = 228
LINKTYPE_IPV6: Final = 229
LINKTYPE_LINUX_SLL2: Final = 276

MAX_UDP_PAYLOAD: Final = 65507


class CaptureError(ValueError):
    """A capture file that cannot be read (bad magic, truncated block)."""


@dataclass(frozen=True, slots=True)
class CapturedDatagram:
    """One UDP datagram of a capture. ``t_s``: capture time in seconds (the file's clock)."""

    t_s: float
    src: str
    sport: int
    dst: str
    dport: int
    payload: bytes


def is_capture(path: str | Path) -> bool:
    """True if the file starts with a pcap or pcapng magic number."""
    with open(path, "rb") as f:
        head = f.read(4)
    return head in PCAP_MAGICS or (len(head) == 4 and struct.unpack("<I", head)[0] == PCAPNG_SHB)


def read_capture(path: str | Path) -> list[CapturedDatagram]:
    """Every UDP datagram of a pcap or pcapng file, in file order."""
    data = Path(path).read_bytes()
    return list(iter_capture(data))


def iter_capture(data: bytes) -> Iterator[CapturedDatagram]:
    """Every UDP datagram of a capture's bytes; a file that is not a whole capture raises
    :class:`CaptureError` (a block too short for its own fields too), after the datagrams before it."""
    if len(data) < 4:
        raise CaptureError("file too short for a capture header")
    try:
        if data[:4] in PCAP_MAGICS:
            yield from _iter_pcap(data)
        elif struct.unpack_from("<I", data, 0)[0] == PCAPNG_SHB:
            yield from _iter_pcapng(data)
        else:
            raise CaptureError(f"not a pcap/pcapng file (magic {data[:4].hex()})")
    except struct.error as exc:  # a block whose body is shorter than the fields its type has
        raise CaptureError(f"malformed capture: a block too short for its fields ({exc})") from exc


# ----------------------------------------------------------------------------------------- pcap


def _iter_pcap(data: bytes) -> Iterator[CapturedDatagram]:
    bo, unit = PCAP_MAGICS[data[:4]]
    if len(data) < 24:
        raise CaptureError("truncated pcap global header")
    (linktype,) = struct.unpack_from(bo + "I", data, 20)
    linktype &= 0x0FFFFFFF  # upper bits may carry FCS info
    rec = struct.Struct(bo + "IIII")
    off = 24
    frags = _Reassembler()
    while off + 16 <= len(data):
        ts_sec, ts_frac, incl, _orig = rec.unpack_from(data, off)
        off += 16
        if off + incl > len(data):
            raise CaptureError(f"truncated pcap record at byte {off - 16}")
        pkt = data[off : off + incl]
        off += incl
        dg = _udp_from_link(linktype, pkt, ts_sec + ts_frac * unit, frags)
        if dg is not None:
            yield dg


# ----------------------------------------------------------------------------------------- pcapng


def _iter_pcapng(data: bytes) -> Iterator[CapturedDatagram]:
    off = 0
    bo = "<"
    ifaces: list[tuple[int, float]] = []  # (linktype, seconds per tick)
    frags = _Reassembler()
    while off + 12 <= len(data):
        (btype,) = struct.unpack_from("<I", data, off)
        if btype == PCAPNG_SHB:
            (magic,) = struct.unpack_from("<I", data, off + 8)
            if magic == BYTE_ORDER_MAGIC:
                bo = "<"
            elif magic == struct.unpack("<I", struct.pack(">I", BYTE_ORDER_MAGIC))[0]:
                bo = ">"
            else:
                raise CaptureError(f"bad pcapng byte-order magic at byte {off}")
            ifaces = []
        btype, blen = struct.unpack_from(bo + "II", data, off)
        if blen < 12 or blen % 4 or off + blen > len(data):
            raise CaptureError(f"bad pcapng block length {blen} at byte {off}")
        body = data[off + 8 : off + blen - 4]
        off += blen
        if btype == 1:  # interface description
            linktype, _res, _snap = struct.unpack_from(bo + "HHI", body, 0)
            ifaces.append((linktype, _tsresol(body[8:], bo)))
        elif btype == 6:  # enhanced packet
            iface, ts_hi, ts_lo, caplen, _orig = struct.unpack_from(bo + "IIIII", body, 0)
            if iface >= len(ifaces):
                raise CaptureError(f"packet block for undeclared interface {iface}")
            linktype, tick = ifaces[iface]
            dg = _udp_from_link(linktype, body[20 : 20 + caplen], ((ts_hi << 32) | ts_lo) * tick, frags)
            if dg is not None:
                yield dg
        elif btype == 3:  # simple packet (interface 0, no timestamp)
            if not ifaces:
                raise CaptureError("simple packet block before any interface")
            (orig,) = struct.unpack_from(bo + "I", body, 0)
            dg = _udp_from_link(ifaces[0][0], body[4 : 4 + orig], 0.0, frags)
            if dg is not None:
                yield dg
        elif btype == 2:  # obsolete packet block
            iface, _drops, ts_hi, ts_lo, caplen, _orig = struct.unpack_from(bo + "HHIIII", body, 0)
            if iface >= len(ifaces):
                raise CaptureError(f"packet block for undeclared interface {iface}")
            linktype, tick = ifaces[iface]
            dg = _udp_from_link(linktype, body[20 : 20 + caplen], ((ts_hi << 32) | ts_lo) * tick, frags)
            if dg is not None:
                yield dg
    if off != len(data):
        raise CaptureError(f"{len(data) - off} trailing bytes after the last pcapng block")


def _tsresol(options: bytes, bo: str) -> float:
    off = 0
    while off + 4 <= len(options):
        code, length = struct.unpack_from(bo + "HH", options, off)
        off += 4
        if code == 0:
            break
        if code == 9 and length >= 1:
            v = options[off]
            return 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0**-v
        off += (length + 3) & ~3
    return 1e-6


# ----------------------------------------------------------------------------------------- link / IP / UDP


class _Reassembler:
    """IP fragment reassembly keyed by (src, dst, id, proto); bounded to avoid unbounded memory."""

    MAX_PENDING = 256

    def __init__(self) -> None:
        self.pending: dict[tuple[object, ...], dict[int, tuple[bytes, bool]]] = {}

    def add(self, key: tuple[object, ...], offset: int, payload: bytes, more: bool) -> bytes | None:
        if offset == 0 and not more:
            return payload
        parts = self.pending.setdefault(key, {})
        if len(self.pending) > self.MAX_PENDING:
            self.pending.pop(next(iter(self.pending)))
        parts[offset] = (payload, more)
        out = bytearray()
        pos = 0
        while pos in parts:
            chunk, more_after = parts[pos]
            out += chunk
            pos += len(chunk)
            if not more_after:
                del self.pending[key]
                return bytes(out)
            if not chunk:
                break
        return None


def _udp_from_link(linktype: int, pkt: bytes, t_s: float, frags: _Reassembler) -> CapturedDatagram | None:
    if linktype == LINKTYPE_ETHERNET:
        if len(pkt) < 14:
            return None
        off = 12
        (etype,) = struct.unpack_from(">H", pkt, off)
        off += 2
        while etype in (0x8100, 0x88A8) and len(pkt) >= off + 4:
            (etype,) = struct.unpack_from(">H", pkt, off + 2)
            off += 4
        if etype not in (0x0800, 0x86DD):
            return None
        return _udp_from_ip(pkt[off:], t_s, frags)
    if linktype in (LINKTYPE_NULL, LINKTYPE_LOOP):
        return _udp_from_ip(pkt[4:], t_s, frags)
    if linktype in (LINKTYPE_RAW, LINKTYPE_IPV4, LINKTYPE_IPV6):
        return _udp_from_ip(pkt, t_s, frags)
    if linktype == LINKTYPE_LINUX_SLL:
        return _udp_from_ip(pkt[16:], t_s, frags) if len(pkt) >= 16 else None
    if linktype == LINKTYPE_LINUX_SLL2:
        return _udp_from_ip(pkt[20:], t_s, frags) if len(pkt) >= 20 else None
    return None


def _udp_from_ip(ip: bytes, t_s: float, frags: _Reassembler) -> CapturedDatagram | None:
    if not ip:
        return None
    version = ip[0] >> 4
    if version == 4:
        if len(ip) < 20:
            return None
        ihl = (ip[0] & 0x0F) * 4
        total, ident, flags_frag = struct.unpack_from(">HHH", ip, 2)
        proto = ip[9]
        if proto != 17 or ihl < 20 or len(ip) < ihl:
            return None
        src = str(ipaddress.IPv4Address(ip[12:16]))
        dst = str(ipaddress.IPv4Address(ip[16:20]))
        payload = ip[ihl : min(total, len(ip))] if total >= ihl else ip[ihl:]
        whole = frags.add((src, dst, ident, proto), (flags_frag & 0x1FFF) * 8, payload, bool(flags_frag & 0x2000))
        if whole is None:
            return None
        return _udp(whole, src, dst, t_s)
    if version == 6:
        if len(ip) < 40:
            return None
        (plen,) = struct.unpack_from(">H", ip, 4)
        nxt = ip[6]
        src = str(ipaddress.IPv6Address(ip[8:24]))
        dst = str(ipaddress.IPv6Address(ip[24:40]))
        body = ip[40 : 40 + plen]
        frag: tuple[int, int, bool] | None = None
        while nxt in (0, 43, 60, 44) and len(body) >= 8:
            if nxt == 44:
                fo, ident = struct.unpack_from(">HI", body, 2)
                frag = (ident, fo & 0xFFF8, bool(fo & 1))
                nxt, body = body[0], body[8:]
            else:
                nxt, hlen = body[0], (body[1] + 1) * 8
                body = body[hlen:]
        if frag is not None:
            whole = frags.add((src, dst, frag[0], 6), frag[1], body, frag[2])
            if whole is None:
                return None
            body = whole
        if nxt != 17:
            return None
        return _udp(body, src, dst, t_s)
    return None


def _udp(seg: bytes, src: str, dst: str, t_s: float) -> CapturedDatagram | None:
    if len(seg) < 8:
        return None
    sport, dport, length = struct.unpack_from(">HHH", seg, 0)
    end = length if 8 <= length <= len(seg) else len(seg)
    return CapturedDatagram(t_s, src, sport, dst, dport, seg[8:end])


# ----------------------------------------------------------------------------------------- writer


def _option(code: int, value: bytes) -> bytes:
    pad = (-len(value)) % 4
    return struct.pack("<HH", code, len(value)) + value + b"\0" * pad


def _block(btype: int, body: bytes) -> bytes:
    n = 12 + len(body)
    return struct.pack("<II", btype, n) + body + struct.pack("<I", n)


def _ipv4_checksum(header: bytes) -> int:
    total = sum(struct.unpack(f">{len(header) // 2}H", header))
    while total > 0xFFFF:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF


def ipv4_udp_packet(src: str, sport: int, dst: str, dport: int, payload: bytes, ident: int = 0) -> bytes:
    """An IPv4 packet carrying one UDP datagram (UDP checksum 0 = none, valid for IPv4)."""
    if len(payload) > MAX_UDP_PAYLOAD:
        raise ValueError(f"UDP payload of {len(payload)} bytes exceeds {MAX_UDP_PAYLOAD}")
    udp = struct.pack(">HHHH", sport, dport, 8 + len(payload), 0) + payload
    hdr = struct.pack(
        ">BBHHHBBH4s4s",
        0x45,
        0,
        20 + len(udp),
        ident & 0xFFFF,
        0x4000,  # don't fragment
        64,
        17,
        0,
        ipaddress.IPv4Address(src).packed,
        ipaddress.IPv4Address(dst).packed,
    )
    hdr = hdr[:10] + struct.pack(">H", _ipv4_checksum(hdr)) + hdr[12:]
    return hdr + udp


class PcapngWriter:
    """Writes UDP datagrams as a pcapng file (one section, one IPv4 interface, ns timestamps).

    ``comment`` goes into the section header (``opt_comment``); ``t_s`` given to :meth:`write_udp` is
    stored as-is (Wireshark shows it as seconds since 1970 — for recordings it is the ground-station
    clock, see :mod:`drivers.natnet.recording`).
    """

    def __init__(self, f: BinaryIO, comment: str = "", application: str = "ftcc-ground-station") -> None:
        self._f = f
        self._ident = 0
        opts = b""
        if comment:
            opts += _option(1, comment.encode("utf-8"))
        opts += _option(4, application.encode("utf-8"))  # shb_userappl
        opts += _option(0, b"")
        shb = struct.pack("<IHHq", BYTE_ORDER_MAGIC, 1, 0, -1) + opts
        idb = struct.pack("<HHI", LINKTYPE_IPV4, 0, 0) + _option(9, b"\x09") + _option(0, b"")
        f.write(_block(PCAPNG_SHB, shb) + _block(1, idb))

    def write_udp(self, t_s: float, src: str, sport: int, dst: str, dport: int, payload: bytes) -> None:
        self._ident = (self._ident + 1) & 0xFFFF
        pkt = ipv4_udp_packet(src, sport, dst, dport, payload, self._ident)
        ticks = max(0, round(t_s * 1e9))
        pad = (-len(pkt)) % 4
        body = struct.pack("<IIIII", 0, ticks >> 32, ticks & 0xFFFFFFFF, len(pkt), len(pkt)) + pkt + b"\0" * pad
        self._f.write(_block(6, body))

    def flush(self) -> None:
        self._f.flush()
