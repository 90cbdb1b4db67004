"""Decoded NatNet messages: frozen, slotted dataclasses with units in the field names.

Conventions (the wire's, unchanged by the decoder):

* positions in metres (``*_m``), in the frame Motive streams (Y-up by default, Z-up if selected in
  Motive; :mod:`drivers.natnet.source` converts to the ground station's world frame);
* quaternions ``quat_xyzw`` (scalar last);
* times in seconds (``*_s``); high-resolution server clock values in ticks (``*_ticks``), divided by
  :attr:`ServerInfo.clock_frequency_hz` to get seconds.

The two fixed-size marker sections of a frame (legacy "other" markers and labelled markers) are
validated by the decoder (counts, sizes, exact consumption) but kept as their raw bytes and unpacked
on access (:attr:`FrameOfData.other_markers_m`, :attr:`FrameOfData.labeled_markers`): a control
loop that only needs rigid bodies does not pay for unpacking markers (it is about half of the
decode time of a typical frame otherwise).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Final

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Version4 = tuple[int, int, int, int]

# ----------------------------------------------------------------------------------------- message ids

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100

#: Short names used in logs and in the JSON of ``natnet decode``.
MESSAGE_NAMES: dict[int, str] = {
    NAT_CONNECT: "connect",
    NAT_SERVERINFO: "server_info",
    NAT_REQUEST: "request",
    NAT_RESPONSE: "response",
    NAT_REQUEST_MODELDEF: "request_modeldef",
    NAT_MODELDEF: "modeldef",
    NAT_REQUEST_FRAMEOFDATA: "request_frame",
    NAT_FRAMEOFDATA: "frame",
    NAT_MESSAGESTRING: "message_string",
    NAT_DISCONNECT: "disconnect",
    NAT_KEEPALIVE: "keepalive",
    NAT_DISCONNECTBYTIMEOUT: "disconnect_by_timeout",
    NAT_ECHOREQUEST: "echo_request",
    NAT_ECHORESPONSE: "echo_response",
    NAT_DISCOVERY: "discovery",
    NAT_UNRECOGNIZED_REQUEST: "unrecognized_request",
}

# Frame-parameter bits (only 0x01 and 0x02 are consistent across SDK versions, see pitfall P5).
FRAME_PARAM_RECORDING = 0x01
FRAME_PARAM_MODELS_CHANGED = 0x02

# Labelled-marker parameter bits.
MARKER_OCCLUDED = 0x01
MARKER_PC_SOLVED = 0x02
MARKER_MODEL_SOLVED = 0x04
MARKER_HAS_MODEL = 0x08
MARKER_UNLABELED = 0x10
MARKER_ACTIVE = 0x20


# ----------------------------------------------------------------------------------------- versions


@dataclass(frozen=True, slots=True, order=True)
class NatNetVersion:
    """A NatNet bitstream version. ``0.0`` means "unknown": decoders then use the newest layout."""

    major: int
    minor: int
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str) -> NatNetVersion:
        """Parse ``"4.1"``, ``"4.1.0"`` or ``"4.1.0.0"``."""
        parts = text.strip().split(".")
        if not 1 <= len(parts) <= 4 or not all(p.isdigit() for p in parts):
            raise ValueError(f"{text!r} is not a NatNet version (expected e.g. 3.1 or 4.1.0.0)")
        nums = [int(p) for p in parts] + [0] * (4 - len(parts))
        if any(n > 255 for n in nums):
            raise ValueError(f"{text!r}: version parts are bytes (0..255)")
        return cls(nums[0], nums[1], nums[2], nums[3])

    @classmethod
    def of(cls, value: NatNetVersion | str | tuple[int, ...]) -> NatNetVersion:
        if isinstance(value, NatNetVersion):
            return value
        if isinstance(value, str):
            return cls.parse(value)
        nums = [*value, 0, 0, 0, 0][:4]
        return cls(nums[0], nums[1], nums[2], nums[3])

    @property
    def known(self) -> bool:
        return self.major != 0

    def as_tuple(self) -> Version4:
        return (self.major, self.minor, self.build, self.revision)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"


# ----------------------------------------------------------------------------------------- frame records

V3_STRUCT: Final = struct.Struct("<3f")
LABELED_MARKER_25: Final = struct.Struct("<i4f")  # id, pos, size (2.3–2.5)
LABELED_MARKER_26: Final = struct.Struct("<i4fH")  # + params (2.6–2.x)
LABELED_MARKER_30: Final = struct.Struct("<i4fHf")  # + residual (3.0+), 26 bytes


def labeled_marker_struct(version: NatNetVersion) -> struct.Struct:
    """The labelled-marker record of a version (0.x = newest)."""
    if version.major == 0 or version.major >= 3:
        return LABELED_MARKER_30
    return LABELED_MARKER_26 if version.minor >= 6 else LABELED_MARKER_25


@dataclass(frozen=True, slots=True)
class Marker:
    """A 3-D point (legacy "other"/unlabelled markers, marker-set members, pre-3.0 rigid-body markers)."""

    pos_m: Vec3
    id: int | None = None  # pre-3.0 rigid-body markers carry an id and a size
    size_m: float | None = None


@dataclass(frozen=True, slots=True)
class MarkerSetData:
    """One marker set of a frame: its name and its markers' positions."""

    name: str
    positions_m: tuple[Vec3, ...]


@dataclass(frozen=True, slots=True)
class RigidBody:
    """One rigid body (or skeleton bone, or asset rigid body) of a frame.

    ``params`` bit 0x01 = tracking valid (NatNet ≥ 2.6). Before 2.6 there is no such field; the decoder
    sets ``params`` to 0x01 so that ``tracking_valid`` is True (the body was streamed).
    ``mean_error_m`` is 0.0 before NatNet 2.0. ``markers`` is filled only before NatNet 3.0.
    """

    id: int
    pos_m: Vec3
    quat_xyzw: Quat
    mean_error_m: float
    params: int
    markers: tuple[Marker, ...] = ()

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True, slots=True)
class Skeleton:
    id: int
    bones: tuple[RigidBody, ...]


@dataclass(frozen=True, slots=True)
class LabeledMarker:
    """A labelled marker. ``id``: high 16 bits = model (asset) id, low 16 bits = marker id.

    ``params`` (≥ 2.6) and ``residual_m`` (≥ 3.0) are 0 when the version has no such field. The
    occluded bit is not trustworthy (pitfall P6).
    """

    id: int
    pos_m: Vec3
    size_m: float
    params: int = 0
    residual_m: float = 0.0

    @property
    def model_id(self) -> int:
        return (self.id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.id & 0xFFFF

    @property
    def occluded(self) -> bool:
        return bool(self.params & MARKER_OCCLUDED)

    @property
    def point_cloud_solved(self) -> bool:
        return bool(self.params & MARKER_PC_SOLVED)

    @property
    def model_solved(self) -> bool:
        return bool(self.params & MARKER_MODEL_SOLVED)

    @property
    def has_model(self) -> bool:
        return bool(self.params & MARKER_HAS_MODEL)

    @property
    def unlabeled(self) -> bool:
        return bool(self.params & MARKER_UNLABELED)

    @property
    def active(self) -> bool:
        return bool(self.params & MARKER_ACTIVE)


@dataclass(frozen=True, slots=True)
class AssetMarker:
    id: int
    pos_m: Vec3
    size_m: float
    params: int
    residual_m: float


@dataclass(frozen=True, slots=True)
class Asset:
    """A NatNet ≥ 4.1 asset (e.g. a trained markerset): its rigid bodies and markers."""

    id: int
    rigid_bodies: tuple[RigidBody, ...]
    markers: tuple[AssetMarker, ...]


@dataclass(frozen=True, slots=True)
class AnalogData:
    """A force plate or device: per channel, the samples of this mocap frame (server units)."""

    id: int
    channels: tuple[tuple[float, ...], ...]


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """NAT_FRAMEOFDATA (message 7).

    Timestamps: ``timestamp_s`` is the server's frame time (None before 2.6). The three ``*_ticks`` are
    the server's high-resolution clock (NatNet ≥ 3.0). ``system_latency_s`` = (transmit − mid-exposure)
    / clock frequency and ``software_latency_s`` = (transmit − data received) / clock frequency are set
    when the decoder was given the clock frequency from NAT_SERVERINFO. ``precision_timestamp_*`` are
    the 4.1 pair (None when the frame has none, decided by the bytes left; pitfall P3).
    ``legacy_latency_s`` is the pre-3.0 float "latency" field, which in practice holds the frame time.
    """

    frame_number: int
    marker_sets: tuple[MarkerSetData, ...]
    other_markers_raw: bytes
    rigid_bodies: tuple[RigidBody, ...]
    skeletons: tuple[Skeleton, ...]
    assets: tuple[Asset, ...]
    labeled_markers_raw: bytes
    force_plates: tuple[AnalogData, ...]
    devices: tuple[AnalogData, ...]
    timecode: int
    timecode_subframe: int
    timestamp_s: float | None
    camera_mid_exposure_ticks: int | None
    camera_data_received_ticks: int | None
    transmit_ticks: int | None
    precision_timestamp_secs: int | None
    precision_timestamp_frac: int | None
    params: int
    legacy_latency_s: float | None
    system_latency_s: float | None
    software_latency_s: float | None
    version: NatNetVersion

    @property
    def other_markers_m(self) -> tuple[Vec3, ...]:
        """The legacy "other" (unlabelled) marker positions."""
        return tuple(V3_STRUCT.iter_unpack(self.other_markers_raw))

    @property
    def labeled_marker_rows(self) -> tuple[tuple[Any, ...], ...]:
        """The labelled markers as raw tuples: ``(id, x, y, z, size)`` before 2.6, ``+ params``
        before 3.0, ``+ residual`` from 3.0."""
        return tuple(labeled_marker_struct(self.version).iter_unpack(self.labeled_markers_raw))

    @property
    def labeled_markers(self) -> tuple[LabeledMarker, ...]:
        """The labelled markers as records (built on each access)."""
        return tuple(LabeledMarker(r[0], (r[1], r[2], r[3]), *r[4:]) for r in self.labeled_marker_rows)

    @property
    def is_recording(self) -> bool:
        return bool(self.params & FRAME_PARAM_RECORDING)

    @property
    def tracked_models_changed(self) -> bool:
        return bool(self.params & FRAME_PARAM_MODELS_CHANGED)

    @property
    def timecode_hmsf(self) -> tuple[int, int, int, int]:
        """SMPTE timecode unpacked as (hours, minutes, seconds, frames)."""
        tc = self.timecode
        return ((tc >> 24) & 255, (tc >> 16) & 255, (tc >> 8) & 255, tc & 255)

    def latency_s(self, clock_frequency_hz: float) -> float | None:
        """System latency for a given server clock frequency (None before NatNet 3.0)."""
        if self.transmit_ticks is None or self.camera_mid_exposure_ticks is None or clock_frequency_hz <= 0:
            return None
        return (self.transmit_ticks - self.camera_mid_exposure_ticks) / clock_frequency_hz

    def rigid_body(self, body_id: int) -> RigidBody | None:
        for rb in self.rigid_bodies:
            if rb.id == body_id:
                return rb
        return None


# ----------------------------------------------------------------------------------------- descriptions


@dataclass(frozen=True, slots=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """A rigid body (or bone) description. ``rotation_offset_xyzw`` is NatNet ≥ 4.2 only.

    ``marker_positions_m`` and ``marker_active_labels`` are ≥ 3.0, ``marker_names`` ≥ 4.0.
    """

    name: str
    id: int
    parent_id: int
    offset_m: Vec3
    rotation_offset_xyzw: Quat | None = None
    marker_positions_m: tuple[Vec3, ...] = ()
    marker_active_labels: tuple[int, ...] = ()
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SkeletonDescription:
    name: str
    id: int
    bones: tuple[RigidBodyDescription, ...]


@dataclass(frozen=True, slots=True)
class ForcePlateDescription:
    """Force-plate geometry in the server's units (not specified by the SDK samples)."""

    id: int
    serial: str
    width: float
    length: float
    origin: Vec3
    calibration_matrix: tuple[tuple[float, ...], ...]
    corners: tuple[Vec3, ...]
    plate_type: int
    channel_data_type: int
    channel_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class DeviceDescription:
    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class CameraDescription:
    name: str
    pos_m: Vec3
    quat_xyzw: Quat


@dataclass(frozen=True, slots=True)
class AssetMarkerDescription:
    name: str
    id: int
    pos_m: Vec3
    size_m: float
    params: int


@dataclass(frozen=True, slots=True)
class AssetDescription:
    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...]
    markers: tuple[AssetMarkerDescription, ...]


@dataclass(frozen=True, slots=True)
class UnknownDescription:
    """A description of a type this decoder does not know, skipped by its 4.1+ size field."""

    type: int
    raw: bytes


Description = (
    MarkerSetDescription
    | RigidBodyDescription
    | SkeletonDescription
    | ForcePlateDescription
    | DeviceDescription
    | CameraDescription
    | AssetDescription
    | UnknownDescription
)


@dataclass(frozen=True, slots=True)
class ModelDefinitions:
    """NAT_MODELDEF (message 5): the data descriptions, in wire order."""

    descriptions: tuple[Description, ...]
    version: NatNetVersion

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))

    @property
    def marker_sets(self) -> tuple[MarkerSetDescription, ...]:
        return tuple(d for d in self.descriptions if isinstance(d, MarkerSetDescription))

    @property
    def skeletons(self) -> tuple[SkeletonDescription, ...]:
        return tuple(d for d in self.descriptions if isinstance(d, SkeletonDescription))

    @property
    def assets(self) -> tuple[AssetDescription, ...]:
        return tuple(d for d in self.descriptions if isinstance(d, AssetDescription))

    def rigid_body_names(self) -> dict[int, str]:
        """Rigid-body id → name."""
        return {d.id: d.name for d in self.rigid_bodies}


# ----------------------------------------------------------------------------------------- other messages


@dataclass(frozen=True, slots=True)
class SenderInfo:
    """The 264-byte sSender block: application name (up to the NUL) and two version quads."""

    name: str
    app_version: Version4
    natnet_version: Version4


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """NAT_SERVERINFO (message 1). The connection fields exist from NatNet 3.0 on (else None)."""

    sender: SenderInfo
    clock_frequency_hz: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None

    @property
    def app_name(self) -> str:
        return self.sender.name

    @property
    def version(self) -> NatNetVersion:
        return NatNetVersion.of(self.sender.natnet_version)


@dataclass(frozen=True, slots=True)
class Connect:
    """NAT_CONNECT (0) or the NatNetLib discovery broadcast (14): an sSender, 4.x connection options."""

    msg_id: int
    sender: SenderInfo
    subscribed_data_only: bool | None = None
    requested_version: Version4 | None = None


@dataclass(frozen=True, slots=True)
class Request:
    """NAT_REQUEST (2): a command string such as ``"FrameRate"`` or ``"Bitstream,4.1"``."""

    command: str


@dataclass(frozen=True, slots=True)
class Response:
    """NAT_RESPONSE (3): 4 bytes (an int32 code or a float32 value, both given) or a string."""

    raw: bytes
    int_value: int | None = None
    float_value: float | None = None
    text: str | None = None


@dataclass(frozen=True, slots=True)
class MessageString:
    """NAT_MESSAGESTRING (8)."""

    text: str


@dataclass(frozen=True, slots=True)
class EchoRequest:
    """Message 12 (NatNetLib clock sync): the client's timestamp."""

    client_timestamp: int


@dataclass(frozen=True, slots=True)
class EchoResponse:
    """Message 13: the echoed client timestamp and the server's high-resolution clock at reception."""

    client_timestamp: int
    server_received_ticks: int


@dataclass(frozen=True, slots=True)
class EmptyMessage:
    """Requests without payload: NAT_REQUEST_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_DISCONNECT,
    NAT_KEEPALIVE, disconnect-by-timeout."""

    msg_id: int


@dataclass(frozen=True, slots=True)
class OpaqueMessage:
    """A message whose payload the decoder does not interpret (NAT_UNRECOGNIZED_REQUEST, unknown ids)."""

    msg_id: int
    payload: bytes


NatNetMessage = (
    FrameOfData
    | ServerInfo
    | ModelDefinitions
    | Connect
    | Request
    | Response
    | MessageString
    | EchoRequest
    | EchoResponse
    | EmptyMessage
    | OpaqueMessage
)


def message_name(msg_id: int) -> str:
    return MESSAGE_NAMES.get(msg_id, f"unknown_{msg_id}")
