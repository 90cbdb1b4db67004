"""Lazy registry: a URL scheme maps to ``module:Class``, imported on first use.

Adding a driver is one file and one entry here. An unknown scheme or a failed import is a precise
:class:`~drivers.url.DriverUrlError` naming the scheme and what is known.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .base import DriverContext
from .url import DriverUrl, DriverUrlError

if TYPE_CHECKING:
    from .base import MocapSource, Transport
    from .codec import Codec, CodecContext

MOCAP_SOURCES: dict[str, str] = {
    "sim": "drivers.sim_mocap:SimMocapSource",
    "natnet": "drivers.natnet.source:NatNetSource",
    "replay": "drivers.replay:ReplaySource",
}

TRANSPORTS: dict[str, str] = {
    "loopback": "drivers.loopback:LoopbackTransport",
    "mavlink+udpout": "drivers.mavlink:MavlinkTransport",
    "mavlink+udpin": "drivers.mavlink:MavlinkTransport",
    "mavlink+tcp": "drivers.mavlink:MavlinkTransport",
    "mavlink+tcpin": "drivers.mavlink:MavlinkTransport",
    "mavlink+serial": "drivers.mavlink:MavlinkTransport",
    "can+socketcand": "drivers.can_link:CanTransport",
    "can+socketcan": "drivers.can_link:CanTransport",
    "can+virtual": "drivers.can_link:CanTransport",
    "zenoh": "drivers.zenoh_link:ZenohTransport",
}

CODECS: dict[str, str] = {
    "wire": "drivers.codec:WireCodec",
    "mavlink": "drivers.mavlink_codec:MavlinkCodec",
    "can": "drivers.can_codec:CanCodec",
}


def _load(table: dict[str, str], family: str, scheme: str) -> Any:
    try:
        target = table[scheme]
    except KeyError:
        known = ", ".join(sorted(table))
        raise DriverUrlError(f"unknown {family} scheme {scheme!r} (known: {known})") from None
    mod_name, _, cls_name = target.partition(":")
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as exc:
        raise DriverUrlError(f"{family} scheme {scheme!r}: cannot import {mod_name} ({exc})") from exc
    try:
        return getattr(mod, cls_name)
    except AttributeError:
        raise DriverUrlError(f"{family} scheme {scheme!r}: {mod_name} has no {cls_name}") from None


def check_scheme(family: str, raw_url: str) -> DriverUrl:
    """Parse ``raw_url`` and check its scheme is registered (no import). Used by config validation."""
    table = {"mocap": MOCAP_SOURCES, "transport": TRANSPORTS, "codec": CODECS}[family]
    url = DriverUrl.parse(raw_url)
    if url.scheme not in table:
        known = ", ".join(sorted(table))
        raise DriverUrlError(f"unknown {family} scheme {url.scheme!r} (known: {known})")
    return url


def check_url(family: str, raw_url: str, codec: CodecContext | None = None) -> DriverUrl:
    """Parse ``raw_url``, import its driver and have it check the URL's options (``check_url`` of the
    driver class: what making it would refuse in the URL, without making it); ``codec``: the vehicle,
    for a transport. Raises :class:`DriverUrlError` naming what is wrong. Used by config validation."""
    url = check_scheme(family, raw_url).tracked()
    if family == "mocap":
        _load(MOCAP_SOURCES, "mocap", url.scheme).check_url(url)
    elif family == "transport":
        if codec is None:
            raise ValueError("check_url('transport', …) needs the vehicle's codec context")
        _load(TRANSPORTS, "transport", url.scheme).check_url(url, codec)
    else:
        codec_class(url.scheme)
    unknown = url.unread()
    if unknown:
        listed = ", ".join(unknown)
        why = "misspelt, or for another mode"
        raise DriverUrlError(f"{raw_url!r}: parameter(s) {listed} not used by {url.scheme}:// ({why})")
    return url


def codec_class(name: str) -> type[Codec]:
    cls: type[Codec] = _load(CODECS, "codec", name)
    return cls


def make_codec(name: str, ctx: CodecContext) -> Codec:
    return codec_class(name)(ctx)


def make_mocap_source(raw_url: str, ctx: DriverContext) -> MocapSource:
    url = DriverUrl.parse(raw_url)
    cls = _load(MOCAP_SOURCES, "mocap", url.scheme)
    src: MocapSource = cls(url, ctx)
    return src


def make_transport(raw_url: str, vehicle: str, ctx: DriverContext) -> Transport:
    url = DriverUrl.parse(raw_url)
    cls = _load(TRANSPORTS, "transport", url.scheme)
    tr: Transport = cls(url, vehicle, ctx)
    return tr
