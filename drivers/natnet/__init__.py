"""OptiTrack NatNet: decoder (bitstream 2.5 → 4.2), client :class:`~.source.NatNetSource`
(``natnet://`` URLs), capture reading and raw-datagram recording.

Modules: :mod:`.messages` (frozen message types), :mod:`.decoder`, :mod:`.commands` (client requests),
:mod:`.source` (the MocapSource; imported lazily by the driver registry), :mod:`.pcap`,
:mod:`.recording`. The server emulator lives in :mod:`sim_backends.natnet_server`.
"""

from __future__ import annotations

from .decoder import (
    KNOWN_VERSIONS,
    NEWEST_VERSION,
    NatNetDecodeError,
    StreamDecoder,
    decode_frame,
    decode_modeldef,
    decode_packet,
    decode_server_info,
    guess_frame_versions,
)
from .messages import FrameOfData, ModelDefinitions, NatNetMessage, NatNetVersion, RigidBody, ServerInfo
from .recording import NatNetRecorder, read_recording

__all__ = [
    "KNOWN_VERSIONS",
    "NEWEST_VERSION",
    "FrameOfData",
    "ModelDefinitions",
    "NatNetDecodeError",
    "NatNetMessage",
    "NatNetRecorder",
    "NatNetVersion",
    "RigidBody",
    "ServerInfo",
    "StreamDecoder",
    "decode_frame",
    "decode_modeldef",
    "decode_packet",
    "decode_server_info",
    "guess_frame_versions",
    "read_recording",
]
