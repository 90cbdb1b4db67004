"""NatNet datagram decoder, bitstream 2.5 → 4.2 (real captures: 2.5, 2.6, 2.7, 2.9, 3.0; synthetic: 3.1 → 4.2).

Entry points:

* :func:`decode_packet` — one UDP payload → one message object (:mod:`drivers.natnet.messages`);
* :func:`decode_frame` / :func:`decode_modeldef` / :func:`decode_server_info` — the payload decoders;
* :class:`StreamDecoder` — remembers the server's version and clock frequency from NAT_SERVERINFO.

Every failure is a :class:`NatNetDecodeError` carrying the reason and the byte offset; no other
exception escapes (truncation, bad counts, unterminated strings, section-size mismatches, trailing
bytes). A frame is accepted only when it is consumed exactly: consumed == 4 + nDataBytes == len(datagram).

Layout decisions where the SDK samples disagree (see ``shared/reference/natnet-wire-format.md``):

* 4.1 precision timestamps (pitfall P3) are decided by the bytes left after the three high-resolution
  timestamps: 6 → absent, 14 → present. The rule is applied for every version ≥ 4.0 (the official 4.1
  Python sample reads them for 4.0 too).
* 4.1+ section byte sizes (``DS``) must agree with what the section decodes to, else the frame is
  rejected (a mismatch means a misread layout).
* The end-of-data tag must be 0.
* Version 0.x ("unknown", pitfall P8) decodes with the newest layout (4.2).
* Messages other than frames and model definitions may carry trailing bytes (the official Python
  sample appends a NUL to every request); frames and model definitions may not.

Speed (CPU time on the 2-core dev VM, loaded; ``tests/natnet/test_decoder_perf.py`` prints it): the
real 336-byte 3.0 frame (1 body, 5 + 6 markers) ≈ 8 µs, a synthetic 10-body 3.1 frame ≈ 19 µs
(≈ 53 000 frames/s), 50 bodies ≈ 64 µs. How: fields are read with precompiled
:class:`struct.Struct` objects (one ``iter_unpack`` per rigid-body section, a single ``unpack_from``
for the whole 3.0+ suffix); the fixed-size marker sections are validated and kept as bytes, unpacked
on access (see :mod:`.messages`); records are built by :func:`_fast_ctor`, which skips the frozen
dataclass ``__init__`` (one ``object.__setattr__`` call per field, ~3× slower).
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Final, TypeVar

from .messages import (
    LABELED_MARKER_25,
    LABELED_MARKER_26,
    LABELED_MARKER_30,
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_DISCONNECTBYTIMEOUT,
    NAT_DISCOVERY,
    NAT_ECHOREQUEST,
    NAT_ECHORESPONSE,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_MESSAGESTRING,
    NAT_MODELDEF,
    NAT_REQUEST,
    NAT_REQUEST_FRAMEOFDATA,
    NAT_REQUEST_MODELDEF,
    NAT_RESPONSE,
    NAT_SERVERINFO,
    AnalogData,
    Asset,
    AssetDescription,
    AssetMarker,
    AssetMarkerDescription,
    CameraDescription,
    Connect,
    Description,
    DeviceDescription,
    EchoRequest,
    EchoResponse,
    EmptyMessage,
    ForcePlateDescription,
    FrameOfData,
    Marker,
    MarkerSetData,
    MarkerSetDescription,
    MessageString,
    ModelDefinitions,
    NatNetMessage,
    NatNetVersion,
    OpaqueMessage,
    Request,
    Response,
    RigidBody,
    RigidBodyDescription,
    SenderInfo,
    ServerInfo,
    Skeleton,
    SkeletonDescription,
    UnknownDescription,
    Vec3,
)

C = TypeVar("C")

NEWEST_VERSION: Final = NatNetVersion(4, 2, 0, 0)
#: Bitstream versions whose frame layout this decoder knows (every distinct layout from 2.5 on).
KNOWN_VERSIONS: Final = tuple(
    NatNetVersion.parse(v) for v in ("2.5", "2.6", "2.7", "2.9", "2.11", "3.0", "3.1", "4.0", "4.1", "4.2")
)
MAX_DATAGRAM: Final = 4 + 0xFFFF


class NatNetDecodeError(ValueError):
    """A datagram that does not decode. ``reason`` says why, ``offset`` where (datagram offset)."""

    def __init__(self, reason: str, offset: int | None = None, msg_id: int | None = None) -> None:
        self.reason = reason
        self.offset = offset
        self.msg_id = msg_id
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{reason}{where}")


def _fast_ctor(cls: type[C]) -> Callable[..., C]:
    """A positional constructor for a frozen slotted dataclass, ~3× faster than its ``__init__``.

    A frozen dataclass's ``__init__`` sets every field through ``object.__setattr__`` (about 0.13 µs a
    field here). This builds the object as an instance of a private *mutable* class with the very same
    ``__slots__`` (plain attribute stores), then retypes it to ``cls``: the result is an ordinary,
    immutable ``cls`` instance. Equivalent to ``cls(*args)`` for dataclasses without ``__post_init__``
    or defaults factories (the tests compare both). Falls back to slot-descriptor stores if the retype
    is refused.
    """
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    slots = getattr(cls, "__slots__", None)
    ns: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    lines = [f"def make({', '.join(names)}):"]
    twin: type | None = None
    if slots is not None and tuple(slots) == tuple(names) and cls.__bases__ == (object,):
        twin = type(f"_{cls.__name__}Builder", (object,), {"__slots__": tuple(names)})
        try:
            probe: object = object.__new__(twin)
            probe.__class__ = cls
        except TypeError:  # pragma: no cover - layout mismatch on an unusual interpreter
            twin = None
    if twin is not None:
        ns["_twin"] = twin
        lines.append("    o = _new(_twin)")
        lines += [f"    o.{name} = {name}" for name in names]
        lines.append("    o.__class__ = _cls")
    else:  # pragma: no cover
        lines.append("    o = _new(_cls)")
        for i, name in enumerate(names):
            ns[f"_set{i}"] = cls.__dict__[name].__set__
            lines.append(f"    _set{i}(o, {name})")
    lines.append("    return o")
    exec("\n".join(lines), ns)
    make: Callable[..., C] = ns["make"]
    return make


_mk_rb = _fast_ctor(RigidBody)
_mk_frame = _fast_ctor(FrameOfData)

# --------------------------------------------------------------------------------------------- structs

_HDR = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_I32x2 = struct.Struct("<ii")
_U32x2 = struct.Struct("<II")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_U64x2 = struct.Struct("<QQ")
_U64x3 = struct.Struct("<QQQ")
_V3 = struct.Struct("<3f")
_Q4 = struct.Struct("<4f")
_RB_HEAD = struct.Struct("<i7f")  # id, pos, quat: the pre-3.0 record's fixed part
_RB3 = struct.Struct("<i7ffH")  # 3.0+ record: id, pos, quat, mean error, params (38 bytes)
_RB3_SIZE: Final = _RB3.size
_LM_25 = LABELED_MARKER_25
_LM_26 = LABELED_MARKER_26
_LM_30 = LABELED_MARKER_30
_ASSET_MK = struct.Struct("<i4fHf")
_SENDER = struct.Struct("<256s4B4B")
_SUFFIX_30 = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp, 3 high-resolution timestamps
_TAIL = struct.Struct("<Hi")  # frame params, eod
_PREC_TAIL = struct.Struct("<IIHi")  # precision secs, fraction, frame params, eod

# --------------------------------------------------------------------------------------------- layouts


@dataclass(frozen=True, slots=True)
class FrameLayout:
    """Which optional fields a version's frames carry (derived once per version)."""

    version: NatNetVersion
    rb_legacy_markers: bool  # < 3.0: rigid bodies carry their markers
    rb_marker_ids_sizes: bool  # >= 2.0
    rb_mean_error: bool  # >= 2.0
    rb_params: bool  # >= 2.6
    skeletons: bool  # >= 2.1
    assets: bool  # >= 4.1
    lm_struct: struct.Struct | None  # >= 2.3 labelled markers, row layout by version
    force_plates: bool  # >= 2.9
    devices: bool  # >= 2.11
    legacy_latency: bool  # < 3.0
    timestamp: str  # "", "f" (2.6) or "d" (>= 2.7)
    hires: bool  # >= 3.0
    precision_by_bytes_left: bool  # >= 4.0 (P3)
    frame_params: bool  # >= 2.6
    section_sizes: bool  # >= 4.1 (DS)


_LAYOUTS: dict[object, FrameLayout] = {}


def frame_layout(version: NatNetVersion | str | tuple[int, ...]) -> FrameLayout:
    """The frame layout of a version (0.x → newest). Cached per version value."""
    try:
        return _LAYOUTS[version]
    except (KeyError, TypeError):
        pass
    v = NatNetVersion.of(version)
    eff = (v.major, v.minor) if v.known else (NEWEST_VERSION.major, NEWEST_VERSION.minor)
    if eff >= (3, 0):
        lm_struct: struct.Struct | None = _LM_30
    elif eff >= (2, 6):
        lm_struct = _LM_26
    elif eff >= (2, 3):
        lm_struct = _LM_25
    else:
        lm_struct = None
    lay = FrameLayout(
        version=NatNetVersion(eff[0], eff[1]),
        rb_legacy_markers=eff < (3, 0),
        rb_marker_ids_sizes=eff >= (2, 0),
        rb_mean_error=eff >= (2, 0),
        rb_params=eff >= (2, 6),
        skeletons=eff >= (2, 1),
        assets=eff >= (4, 1),
        lm_struct=lm_struct,
        force_plates=eff >= (2, 9),
        devices=eff >= (2, 11),
        legacy_latency=eff < (3, 0),
        timestamp="d" if eff >= (2, 7) else ("f" if eff >= (2, 6) else ""),
        hires=eff >= (3, 0),
        precision_by_bytes_left=eff >= (4, 0),
        frame_params=eff >= (2, 6),
        section_sizes=eff >= (4, 1),
    )
    if len(_LAYOUTS) < 1024:  # versions come from servers: bound the cache
        with contextlib.suppress(TypeError):  # unhashable input: no caching
            _LAYOUTS[version] = lay
    return lay


# --------------------------------------------------------------------------------------------- helpers


def _cstr(data: bytes, off: int, end: int, what: str) -> tuple[str, int]:
    z = data.find(b"\0", off, end)
    if z < 0:
        raise NatNetDecodeError(f"unterminated string ({what})", off)
    return data[off:z].decode("utf-8", "replace"), z + 1


def _bad_count(n: int, what: str, off: int, left: int) -> NatNetDecodeError:
    if n < 0:
        return NatNetDecodeError(f"negative {what} count {n}", off)
    return NatNetDecodeError(f"{what} count {n} does not fit in the {left} bytes left", off)


def _count(data: bytes, off: int, end: int, item_min: int, what: str) -> int:
    """Read an int32 count and check that ``count`` items of at least ``item_min`` bytes can fit."""
    if off + 4 > end:
        raise NatNetDecodeError(f"truncated: no room for the {what} count", off)
    (n,) = _I32.unpack_from(data, off)
    if n < 0 or n * item_min > end - off - 4:
        raise _bad_count(n, what, off, end - off - 4)
    return n


def _section_size(data: bytes, off: int, end: int, what: str) -> int:
    if off + 4 > end:
        raise NatNetDecodeError(f"truncated: no room for the {what} section size", off)
    (ds,) = _I32.unpack_from(data, off)
    if ds < 0 or ds > end - off - 4:
        raise NatNetDecodeError(f"{what} section size {ds} does not fit in the {end - off - 4} bytes left", off)
    return ds


def _size_mismatch(start: int, off: int, ds: int, what: str) -> NatNetDecodeError:
    return NatNetDecodeError(f"{what} section size field says {ds} bytes, its content has {off - start}", start - 4)


def _header(data: bytes) -> tuple[int, int]:
    if len(data) < 4:
        raise NatNetDecodeError(f"datagram of {len(data)} bytes is shorter than the 4-byte header", 0)
    msg_id, n = _HDR.unpack_from(data, 0)
    return msg_id, n


# --------------------------------------------------------------------------------------------- frames


def _section_count(data: bytes, off: int, end: int, ds_on: bool, item_min: int, what: str) -> tuple[int, int, int]:
    """A section's ``count [DS]`` header: returns (count, declared size or 0, offset after it); a count
    that cannot fit in the bytes left (``item_min`` bytes per item) is a decode error."""
    if ds_on:
        n, ds = _I32x2.unpack_from(data, off)
        off += 8
    else:
        (n,) = _I32.unpack_from(data, off)
        ds = 0
        off += 4
    if n < 0 or n * item_min > end - off:
        raise _bad_count(n, what, off - 8 if ds_on else off - 4, end - off)
    return n, ds, off


def _analog_section(data: bytes, off: int, end: int, ds_on: bool, what: str) -> tuple[tuple[AnalogData, ...], int]:
    """Force plates or devices: count [DS] {id, nCh, nCh × {nFrames, nFrames × f32}}."""
    n, ds, off = _section_count(data, off, end, ds_on, 8, what)
    start = off
    items = []
    for _ in range(n):
        item, off = _decode_analog(data, off, end, what)
        items.append(item)
    if ds_on and off - start != ds:
        raise _size_mismatch(start, off, ds, what)
    return tuple(items), off


def decode_frame(
    data: bytes,
    version: NatNetVersion | str | tuple[int, ...] = NEWEST_VERSION,
    clock_frequency_hz: float | None = None,
) -> FrameOfData:
    """Decode a whole NAT_FRAMEOFDATA datagram (header included)."""
    if type(data) is not bytes:
        data = bytes(data)
    end = len(data)
    if end < 4:
        raise NatNetDecodeError(f"datagram of {end} bytes is shorter than the 4-byte header", 0)
    msg_id, n = _HDR.unpack_from(data, 0)
    if msg_id != NAT_FRAMEOFDATA:
        raise NatNetDecodeError(f"message id {msg_id} is not a frame (7)", 0, msg_id)
    if end != 4 + n:
        raise NatNetDecodeError(f"datagram is {end} bytes but its header says 4 + {n}", 2, msg_id)
    lay = frame_layout(version)
    try:
        return _decode_frame_body(data, end, lay, clock_frequency_hz)
    except NatNetDecodeError as exc:
        exc.msg_id = msg_id
        raise
    except struct.error as exc:
        # Reads past the end raise struct.error; counts and strings are checked explicitly.
        raise NatNetDecodeError(f"truncated frame ({exc})", None, msg_id) from exc
    except (IndexError, ValueError, OverflowError, MemoryError) as exc:  # pragma: no cover
        raise NatNetDecodeError(f"malformed frame ({type(exc).__name__}: {exc})", None, msg_id) from exc


def _decode_legacy_rb(data: bytes, off: int, end: int, lay: FrameLayout) -> tuple[RigidBody, int]:
    """A pre-3.0 rigid-body record (with its marker list)."""
    rid, x, y, z, qx, qy, qz, qw = _RB_HEAD.unpack_from(data, off)
    off += 32
    per = 20 if lay.rb_marker_ids_sizes else 12
    nm = _count(data, off, end, per, "rigid-body marker")
    off += 4
    pos = tuple(_V3.iter_unpack(data[off : off + 12 * nm]))
    off += 12 * nm
    if lay.rb_marker_ids_sizes:
        ids = struct.unpack_from(f"<{nm}i", data, off)
        off += 4 * nm
        sizes = struct.unpack_from(f"<{nm}f", data, off)
        off += 4 * nm
        markers = tuple(Marker(p, i, s) for p, i, s in zip(pos, ids, sizes, strict=True))
    else:
        markers = tuple(Marker(p) for p in pos)
    err = 0.0
    if lay.rb_mean_error:
        (err,) = _F32.unpack_from(data, off)
        off += 4
    params = 1
    if lay.rb_params:
        (params,) = _U16.unpack_from(data, off)
        off += 2
    return _mk_rb(rid, (x, y, z), (qx, qy, qz, qw), err, params, markers), off


def _decode_rbs(data: bytes, off: int, end: int, n: int, lay: FrameLayout) -> tuple[tuple[RigidBody, ...], int]:
    if not lay.rb_legacy_markers:
        stop = off + _RB3_SIZE * n
        if stop > end:
            raise NatNetDecodeError(f"truncated: {n} rigid bodies need {_RB3_SIZE * n} bytes", off)
        mk = _mk_rb
        return (
            tuple(
                [
                    mk(i, (x, y, z), (qx, qy, qz, qw), e, p, ())
                    for i, x, y, z, qx, qy, qz, qw, e, p in _RB3.iter_unpack(data[off:stop])
                ]
            ),
            stop,
        )
    out = []
    for _ in range(n):
        rb, off = _decode_legacy_rb(data, off, end, lay)
        out.append(rb)
    return tuple(out), off


def _decode_analog(data: bytes, off: int, end: int, what: str) -> tuple[AnalogData, int]:
    (dev_id,) = _I32.unpack_from(data, off)
    off += 4
    nch = _count(data, off, end, 4, f"{what} channel")
    off += 4
    channels = []
    for _ in range(nch):
        nf = _count(data, off, end, 4, f"{what} sample")
        off += 4
        channels.append(struct.unpack_from(f"<{nf}f", data, off))
        off += 4 * nf
    return AnalogData(dev_id, tuple(channels)), off


def _decode_frame_body(data: bytes, end: int, lay: FrameLayout, clock_hz: float | None) -> FrameOfData:
    """The frame after the header. Out-of-range reads raise struct.error (mapped by the caller); every
    count is checked against the bytes left before it drives a loop or an allocation."""
    i32 = _I32.unpack_from
    ds_on = lay.section_sizes
    ds = start = 0
    frame_number, n = _I32x2.unpack_from(data, 4)
    off = 12

    # -- marker sets: count [DS] {name, n, n × xyz}
    if ds_on:
        (ds,) = i32(data, off)
        off += 4
    start = off
    if n < 0 or n * 5 > end - off:
        raise _bad_count(n, "marker set", start - 8 if ds_on else start - 4, end - off)
    marker_sets: tuple[MarkerSetData, ...] = ()
    if n:
        sets = []
        for _ in range(n):
            name, off = _cstr(data, off, end, "marker-set name")
            nm = _count(data, off, end, 12, "marker-set marker")
            off += 4
            sets.append(MarkerSetData(name, tuple(_V3.iter_unpack(data[off : off + 12 * nm]))))
            off += 12 * nm
        marker_sets = tuple(sets)
    if ds_on and off - start != ds:
        raise _size_mismatch(start, off, ds, "marker-set")

    # -- legacy "other" markers: count [DS] n × xyz
    n, ds, off = _section_count(data, off, end, ds_on, 12, "other-marker")
    start = off
    other = b""
    if n:
        other = data[off : off + 12 * n]
        off += 12 * n
    if ds_on and off - start != ds:
        raise _size_mismatch(start, off, ds, "other-marker")

    # -- rigid bodies: count [DS] n × RB(v)
    n, ds, off = _section_count(data, off, end, ds_on, 32, "rigid-body")
    start = off
    rigid_bodies: tuple[RigidBody, ...] = ()
    if n == 1 and not lay.rb_legacy_markers:  # the common single-vehicle case, without the loop
        i, x, y, z, qx, qy, qz, qw, e, p = _RB3.unpack_from(data, off)
        rigid_bodies = (_mk_rb(i, (x, y, z), (qx, qy, qz, qw), e, p, ()),)
        off += _RB3_SIZE
    elif n:
        rigid_bodies, off = _decode_rbs(data, off, end, n, lay)
    if ds_on and off - start != ds:
        raise _size_mismatch(start, off, ds, "rigid-body")

    # -- skeletons (2.1+): count [DS] {id, nBones, bones × RB(v)}
    skeletons: tuple[Skeleton, ...] = ()
    if lay.skeletons:
        n, ds, off = _section_count(data, off, end, ds_on, 8, "skeleton")
        start = off
        if n:
            skels = []
            for _ in range(n):
                (sk_id,) = i32(data, off)
                off += 4
                nb = _count(data, off, end, 32, "skeleton bone")
                off += 4
                bones, off = _decode_rbs(data, off, end, nb, lay)
                skels.append(Skeleton(sk_id, bones))
            skeletons = tuple(skels)
        if ds_on and off - start != ds:
            raise _size_mismatch(start, off, ds, "skeleton")

    # -- assets (4.1+): count DS {id, nRB, nRB × RB, nMarkers, nMarkers × marker}
    assets: tuple[Asset, ...] = ()
    if lay.assets:
        n, ds = _I32x2.unpack_from(data, off)
        off += 8
        start = off
        if n < 0 or n * 12 > end - off:
            raise _bad_count(n, "asset", start - 8, end - off)
        if n:
            lst = []
            mk_size = _ASSET_MK.size
            for _ in range(n):
                (asset_id,) = i32(data, off)
                off += 4
                nrb = _count(data, off, end, _RB3_SIZE, "asset rigid body")
                off += 4
                arbs, off = _decode_rbs(data, off, end, nrb, lay)
                nmk = _count(data, off, end, mk_size, "asset marker")
                off += 4
                markers = tuple(
                    AssetMarker(r[0], (r[1], r[2], r[3]), r[4], r[5], r[6])
                    for r in _ASSET_MK.iter_unpack(data[off : off + mk_size * nmk])
                )
                off += mk_size * nmk
                lst.append(Asset(asset_id, arbs, markers))
            assets = tuple(lst)
        if off - start != ds:
            raise _size_mismatch(start, off, ds, "asset")

    # -- labelled markers (2.3+): count [DS] n × row
    labeled = b""
    lm_struct = lay.lm_struct
    if lm_struct is not None:
        sz = lm_struct.size
        n, ds, off = _section_count(data, off, end, ds_on, sz, "labeled-marker")
        start = off
        if n:
            labeled = data[off : off + sz * n]
            off += sz * n
        if ds_on and off - start != ds:
            raise _size_mismatch(start, off, ds, "labeled-marker")

    # -- force plates (2.9+), devices (2.11+): count [DS] {id, nCh, nCh × {nFrames, nFrames × f32}}
    force_plates: tuple[AnalogData, ...] = ()
    devices: tuple[AnalogData, ...] = ()
    if lay.force_plates:
        force_plates, off = _analog_section(data, off, end, ds_on, "force-plate")
    if lay.devices:
        devices, off = _analog_section(data, off, end, ds_on, "device")

    # -- suffix
    legacy_latency: float | None = None
    timestamp: float | None = None
    mid = received = transmit = None
    prec_s = prec_frac = None
    params = 0
    if lay.hires:
        # timecode, subframe, f64 timestamp, 3 × u64 ticks, [precision pair], params, eod
        timecode, subframe, timestamp, mid, received, transmit = _SUFFIX_30.unpack_from(data, off)
        off += 40
        left = end - off
        if left == 6:
            params, eod = _TAIL.unpack_from(data, off)
        elif left == 14 and lay.precision_by_bytes_left:
            prec_s, prec_frac, params, eod = _PREC_TAIL.unpack_from(data, off)
        elif lay.precision_by_bytes_left:
            raise NatNetDecodeError(
                f"{left} bytes left after the high-resolution timestamps, expected 6 (params, eod) "
                "or 14 (precision timestamp, params, eod)",
                off,
            )
        else:
            raise _trailing(lay, off + 6, end)
        off = end - 4
    else:
        if lay.legacy_latency:
            (legacy_latency,) = _F32.unpack_from(data, off)
            off += 4
        timecode, subframe = _U32x2.unpack_from(data, off)
        off += 8
        if lay.timestamp == "d":
            (timestamp,) = _F64.unpack_from(data, off)
            off += 8
        elif lay.timestamp == "f":
            (timestamp,) = _F32.unpack_from(data, off)
            off += 4
        if lay.frame_params:
            (params,) = _U16.unpack_from(data, off)
            off += 2
        (eod,) = i32(data, off)
        if off + 4 != end:
            raise _trailing(lay, off + 4, end)
    if eod != 0:
        raise NatNetDecodeError(f"end-of-data tag is {eod}, expected 0", off)

    system_latency = software_latency = None
    if clock_hz and transmit is not None:
        system_latency = (transmit - mid) / clock_hz
        software_latency = (transmit - received) / clock_hz
    return _mk_frame(
        frame_number,
        marker_sets,
        other,
        rigid_bodies,
        skeletons,
        assets,
        labeled,
        force_plates,
        devices,
        timecode,
        subframe,
        timestamp,
        mid,
        received,
        transmit,
        prec_s,
        prec_frac,
        params,
        legacy_latency,
        system_latency,
        software_latency,
        lay.version,
    )


def _trailing(lay: FrameLayout, consumed: int, end: int) -> NatNetDecodeError:
    what = "ends" if consumed <= end else "would need"
    return NatNetDecodeError(
        f"frame decoded as NatNet {lay.version.major}.{lay.version.minor} {what} {consumed} bytes but the "
        f"datagram has {end} (consumed != 4 + nDataBytes)",
        min(consumed, end),
    )


# ------------------------------------------------------------------------------------ model definitions


def decode_modeldef(data: bytes, version: NatNetVersion | str | tuple[int, ...] = NEWEST_VERSION) -> ModelDefinitions:
    """Decode a whole NAT_MODELDEF datagram (header included)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    msg_id, n = _header(data)
    if msg_id != NAT_MODELDEF:
        raise NatNetDecodeError(f"message id {msg_id} is not a model definition (5)", 0, msg_id)
    end = len(data)
    if end != 4 + n:
        raise NatNetDecodeError(f"datagram is {end} bytes but its header says 4 + {n}", 2, msg_id)
    v = NatNetVersion.of(version)
    eff = (v.major, v.minor) if v.known else (NEWEST_VERSION.major, NEWEST_VERSION.minor)
    try:
        descs, off = _decode_descriptions(data, 4, end, eff)
    except NatNetDecodeError as exc:
        exc.msg_id = msg_id
        raise
    except (struct.error, IndexError, ValueError, OverflowError, MemoryError) as exc:  # pragma: no cover
        raise NatNetDecodeError(f"malformed model definition ({type(exc).__name__}: {exc})", None, msg_id) from exc
    if off != end:
        raise NatNetDecodeError(f"model definition ends at byte {off} but the datagram has {end}", off, msg_id)
    return ModelDefinitions(descs, NatNetVersion(eff[0], eff[1]))


def _need(off: int, size: int, end: int, what: str) -> None:
    if off + size > end:
        raise NatNetDecodeError(f"truncated: no room for the {what}", off)


def _rb_description(data: bytes, off: int, end: int, v: tuple[int, int]) -> tuple[RigidBodyDescription, int]:
    name = ""
    if v >= (2, 0):
        name, off = _cstr(data, off, end, "rigid-body name")
    _need(off, 20, end, "rigid-body description")
    rb_id, parent = _I32x2.unpack_from(data, off)
    offset = _V3.unpack_from(data, off + 8)
    off += 20
    rot = None
    if v >= (4, 2):
        _need(off, 16, end, "rigid-body rotation offset")
        rot = _Q4.unpack_from(data, off)
        off += 16
    positions: tuple[Vec3, ...] = ()
    labels: tuple[int, ...] = ()
    names: tuple[str, ...] = ()
    if v >= (3, 0):
        nm = _count(data, off, end, 16, "rigid-body description marker")
        off += 4
        positions = tuple(_V3.iter_unpack(data[off : off + 12 * nm]))
        off += 12 * nm
        labels = struct.unpack_from(f"<{nm}i", data, off)
        off += 4 * nm
        if v >= (4, 0):
            lst = []
            for _ in range(nm):
                s, off = _cstr(data, off, end, "rigid-body marker name")
                lst.append(s)
            names = tuple(lst)
    return RigidBodyDescription(name, rb_id, parent, offset, rot, positions, labels, names), off


def _decode_descriptions(data: bytes, off: int, end: int, v: tuple[int, int]) -> tuple[tuple[Description, ...], int]:
    nd = _count(data, off, end, 4, "description")
    off += 4
    sized = v >= (4, 1)
    out: list[Description] = []
    for _ in range(nd):
        _need(off, 4, end, "description type")
        (dtype,) = _I32.unpack_from(data, off)
        off += 4
        size = -1
        if sized:
            size = _section_size(data, off, end, "description")
            off += 4
        start = off
        desc: Description
        if dtype == 0:
            name, off = _cstr(data, off, end, "marker-set name")
            nm = _count(data, off, end, 1, "marker-set name")
            off += 4
            names = []
            for _ in range(nm):
                s, off = _cstr(data, off, end, "marker name")
                names.append(s)
            desc = MarkerSetDescription(name, tuple(names))
        elif dtype == 1:
            desc, off = _rb_description(data, off, end, v)
        elif dtype == 2:
            name, off = _cstr(data, off, end, "skeleton name")
            _need(off, 4, end, "skeleton id")
            (sk_id,) = _I32.unpack_from(data, off)
            off += 4
            nb = _count(data, off, end, 20, "skeleton bone")
            off += 4
            bones = []
            for _ in range(nb):
                bone, off = _rb_description(data, off, end, v)
                bones.append(bone)
            desc = SkeletonDescription(name, sk_id, tuple(bones))
        elif dtype == 3:
            _need(off, 4, end, "force-plate id")
            (fp_id,) = _I32.unpack_from(data, off)
            off += 4
            serial, off = _cstr(data, off, end, "force-plate serial")
            _need(off, 4 * (2 + 3 + 144 + 12) + 8, end, "force-plate description")
            width, length = struct.unpack_from("<2f", data, off)
            off += 8
            origin = _V3.unpack_from(data, off)
            off += 12
            cal = struct.unpack_from("<144f", data, off)
            off += 576
            corners = tuple(_V3.iter_unpack(data[off : off + 48]))
            off += 48
            plate_type, cdt = _I32x2.unpack_from(data, off)
            off += 8
            nch = _count(data, off, end, 1, "force-plate channel")
            off += 4
            chans = []
            for _ in range(nch):
                s, off = _cstr(data, off, end, "force-plate channel name")
                chans.append(s)
            desc = ForcePlateDescription(
                fp_id,
                serial,
                width,
                length,
                origin,
                tuple(cal[i : i + 12] for i in range(0, 144, 12)),
                corners,
                plate_type,
                cdt,
                tuple(chans),
            )
        elif dtype == 4:
            _need(off, 4, end, "device id")
            (dev_id,) = _I32.unpack_from(data, off)
            off += 4
            name, off = _cstr(data, off, end, "device name")
            serial, off = _cstr(data, off, end, "device serial")
            _need(off, 8, end, "device types")
            dev_type, cdt = _I32x2.unpack_from(data, off)
            off += 8
            nch = _count(data, off, end, 1, "device channel")
            off += 4
            chans = []
            for _ in range(nch):
                s, off = _cstr(data, off, end, "device channel name")
                chans.append(s)
            desc = DeviceDescription(dev_id, name, serial, dev_type, cdt, tuple(chans))
        elif dtype == 5:
            name, off = _cstr(data, off, end, "camera name")
            _need(off, 28, end, "camera pose")
            pos = _V3.unpack_from(data, off)
            quat = _Q4.unpack_from(data, off + 12)
            off += 28
            desc = CameraDescription(name, pos, quat)
        elif dtype == 6:
            name, off = _cstr(data, off, end, "asset name")
            _need(off, 8, end, "asset type and id")
            asset_type, asset_id = _I32x2.unpack_from(data, off)
            off += 8
            nrb = _count(data, off, end, 20, "asset rigid body")
            off += 4
            arbs = []
            for _ in range(nrb):
                rbd, off = _rb_description(data, off, end, v)
                arbs.append(rbd)
            nmk = _count(data, off, end, 23, "asset marker")
            off += 4
            mks = []
            for _ in range(nmk):
                mname, off = _cstr(data, off, end, "asset marker name")
                _need(off, 22, end, "asset marker")
                mk_id, mx, my, mz, msize, mparams = struct.unpack_from("<i4fh", data, off)
                off += 22
                mks.append(AssetMarkerDescription(mname, mk_id, (mx, my, mz), msize, mparams & 0xFFFF))
            desc = AssetDescription(name, asset_type, asset_id, tuple(arbs), tuple(mks))
        elif sized:
            desc = UnknownDescription(dtype, data[off : off + size])
            off += size
        else:
            raise NatNetDecodeError(f"unknown description type {dtype} (no size field before NatNet 4.1)", start - 4)
        if sized and off - start != size:
            raise NatNetDecodeError(
                f"description type {dtype} size field says {size} bytes, its content has {off - start}", start
            )
        out.append(desc)
    return tuple(out), off


# ------------------------------------------------------------------------------------ server info etc.


def _sender(data: bytes, off: int, end: int) -> SenderInfo:
    """An sSender block; shorter blocks (old NAT_PING) give what is there, versions 0."""
    if end - off >= 264:
        raw, a0, a1, a2, a3, n0, n1, n2, n3 = _SENDER.unpack_from(data, off)
        return SenderInfo(_name(raw), (a0, a1, a2, a3), (n0, n1, n2, n3))
    return SenderInfo(_name(data[off:end]), (0, 0, 0, 0), (0, 0, 0, 0))


def _name(raw: bytes) -> str:
    z = raw.find(b"\0")  # bytes after the NUL may be garbage (pitfall P7)
    return (raw if z < 0 else raw[:z]).decode("utf-8", "replace")


def decode_server_info(data: bytes) -> ServerInfo:
    """Decode a whole NAT_SERVERINFO datagram (header included)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    msg_id, n = _header(data)
    if msg_id != NAT_SERVERINFO:
        raise NatNetDecodeError(f"message id {msg_id} is not server info (1)", 0, msg_id)
    return _server_info(data, n)


def _check_declared(data: bytes, n: int, msg_id: int) -> None:
    if len(data) < 4 + n:
        raise NatNetDecodeError(f"datagram is {len(data)} bytes but its header says 4 + {n}", 2, msg_id)


def _server_info(data: bytes, n: int) -> ServerInfo:
    _check_declared(data, n, NAT_SERVERINFO)
    if n < 264:
        raise NatNetDecodeError(f"server info payload of {n} bytes is shorter than the 264-byte sSender", 2, 1)
    sender = _sender(data, 4, 4 + n)
    if n < 279:
        return ServerInfo(sender)
    (freq,) = _U64.unpack_from(data, 268)
    (port,) = _U16.unpack_from(data, 276)
    mc = data[278]
    group = ".".join(str(b) for b in data[279:283])
    return ServerInfo(sender, freq, port, bool(mc), group)


_EMPTY_IDS: Final = frozenset(
    (NAT_REQUEST_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_DISCONNECT, NAT_KEEPALIVE, NAT_DISCONNECTBYTIMEOUT)
)


def decode_packet(
    data: bytes | bytearray | memoryview,
    version: NatNetVersion | str | tuple[int, ...] = NEWEST_VERSION,
    clock_frequency_hz: float | None = None,
) -> NatNetMessage:
    """Decode one UDP payload. ``version`` is the server's NatNet version (frames and descriptions
    depend on it); ``clock_frequency_hz`` (from NAT_SERVERINFO) enables the latency fields."""
    if not isinstance(data, bytes):
        data = bytes(data)
    msg_id, n = _header(data)
    if msg_id == NAT_FRAMEOFDATA:
        return decode_frame(data, version, clock_frequency_hz)
    if msg_id == NAT_MODELDEF:
        return decode_modeldef(data, version)
    _check_declared(data, n, msg_id)
    end = 4 + n
    if msg_id == NAT_SERVERINFO:
        return _server_info(data, n)
    if msg_id in (NAT_CONNECT, NAT_DISCOVERY):
        sender = _sender(data, 4, end)
        if n >= 269:
            opts = data[4 + 264 : 4 + 269]
            return Connect(msg_id, sender, bool(opts[0]), (opts[1], opts[2], opts[3], opts[4]))
        return Connect(msg_id, sender)
    if msg_id == NAT_REQUEST:
        return Request(_name(data[4:end]))
    if msg_id == NAT_RESPONSE:
        payload = data[4:end]
        if n == 4:
            (ival,) = _I32.unpack_from(data, 4)
            (fval,) = _F32.unpack_from(data, 4)
            return Response(payload, ival, fval, _printable(payload))
        return Response(payload, text=_name(payload))
    if msg_id == NAT_MESSAGESTRING:
        return MessageString(_name(data[4:end]))
    if msg_id == NAT_ECHOREQUEST:
        if n < 8:
            raise NatNetDecodeError(f"echo request payload of {n} bytes (expected 8)", 2, msg_id)
        return EchoRequest(_U64.unpack_from(data, 4)[0])
    if msg_id == NAT_ECHORESPONSE:
        if n < 16:
            raise NatNetDecodeError(f"echo response payload of {n} bytes (expected 16)", 2, msg_id)
        a, b = _U64x2.unpack_from(data, 4)
        return EchoResponse(a, b)
    if msg_id in _EMPTY_IDS:
        return EmptyMessage(msg_id)
    return OpaqueMessage(msg_id, data[4:end])


def _printable(payload: bytes) -> str | None:
    z = payload.find(b"\0")
    if z <= 0:
        return None
    s = payload[:z]
    if all(32 <= c < 127 for c in s):
        return s.decode("ascii")
    return None


# --------------------------------------------------------------------------------------------- stream state


class StreamDecoder:
    """Decodes a stream of datagrams, learning version and clock frequency from NAT_SERVERINFO.

    ``version`` given explicitly (not None) is never overridden by server info.
    """

    def __init__(self, version: NatNetVersion | str | None = None, clock_frequency_hz: float | None = None) -> None:
        self.fixed_version = NatNetVersion.of(version) if version is not None else None
        self.version: NatNetVersion | None = self.fixed_version
        self.clock_frequency_hz = clock_frequency_hz
        self.server_info: ServerInfo | None = None

    def decode(self, data: bytes | bytearray | memoryview) -> NatNetMessage:
        version = self.version if self.version is not None else NEWEST_VERSION
        msg = decode_packet(data, version, self.clock_frequency_hz)
        if isinstance(msg, ServerInfo):
            self.server_info = msg
            if self.fixed_version is None and msg.version.known:
                self.version = msg.version
            if msg.clock_frequency_hz:
                self.clock_frequency_hz = float(msg.clock_frequency_hz)
        return msg


def guess_frame_versions(data: bytes) -> list[NatNetVersion]:
    """The known versions under which a frame datagram decodes exactly (newest first).

    Frames carry no version (pitfall P8); 3.0, 3.1 and 4.0 share one layout, so several may match.
    """
    out = []
    for v in reversed(KNOWN_VERSIONS):
        try:
            decode_frame(data, v)
        except NatNetDecodeError:
            continue
        out.append(v)
    return out
