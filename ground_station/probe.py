"""``ground-station probe FILE``: an experiment's mocap and vehicle links checked without running it.

The first thing to run when a vehicle, a radio, a cable or the Motive PC is new. The mocap source and
every vehicle link are opened as a run would open them (the same URLs, keys, system ids); nothing is
armed and no setpoint is sent (only the transports' own heartbeats); for ``seconds`` the rigid bodies
and the links are watched, and preflight's live checks (:func:`ground_station.preflight.live_checks`)
give one row each: the rigid body's rate, steps and staleness; the link heard, signed, or why it is
silent (:mod:`ground_station.linkcheck`). A source or link that cannot be opened is a row with its
error; the others are still probed. A simulated source (``sim://``) or link (``loopback://``) has
nothing to probe.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

from drivers.base import DriverContext, DriverError, MocapSource, Transport
from drivers.codec import CodecContext
from drivers.registry import make_mocap_source, make_transport
from drivers.url import DriverUrl, DriverUrlError

from .clock import MonotonicClock
from .config import ExperimentConfig
from .preflight import Check, live_checks


def probe(
    cfg: ExperimentConfig, seconds: float, names: Sequence[str] = (), mocap: bool = True
) -> tuple[list[Check], dict[str, Transport]]:
    """The checks of ``cfg``'s mocap source (unless ``mocap`` is False or it is simulated) and vehicle
    links (every enabled vehicle's, or those in ``names``), watched for ``seconds``; also the links
    (closed), whose counters the caller may read."""
    clock = MonotonicClock()
    vehicles = [(i, v) for i, v in enumerate(cfg.vehicles) if v.enabled and (not names or v.name in names)]
    unknown = set(names) - {v.name for _, v in vehicles}
    if unknown:
        raise ValueError(f"no enabled vehicle named {', '.join(sorted(unknown))}")
    rows: list[Check] = []  # what is not watched: simulated, or could not be opened
    source: MocapSource | None = None
    links: dict[str, Transport] = {}
    try:
        if mocap and DriverUrl.parse(cfg.mocap.source).scheme != "sim":
            try:
                source = make_mocap_source(cfg.mocap.source, DriverContext(clock=clock))
                source.open()
            except (DriverError, DriverUrlError, OSError) as exc:
                rows.append(Check("mocap", "source", False, f"cannot open {cfg.mocap.source}: {exc}"))
                source = None
        for i, v in vehicles:
            if DriverUrl.parse(v.transport).scheme == "loopback":
                rows.append(Check("link", v.name, True, "loopback: simulated in the run's process, nothing to probe"))
                continue
            try:
                ctx = DriverContext(clock=clock, codec=CodecContext(v.name, v.kind, i))
                tr = make_transport(v.transport, v.name, ctx)
                tr.open()
            except (DriverError, DriverUrlError) as exc:
                rows.append(Check("link", v.name, False, f"cannot open: {exc}"))
                continue
            links[v.name] = tr
        pf = cfg.realtime.preflight
        watched = SimpleNamespace(cfg=cfg, clock=clock, mocap=source, transports=links)
        checks = live_checks(
            watched, seconds, pf.min_mocap_rate_hz, pf.max_jump_m, pf.max_age_s, [v.name for _, v in vehicles]
        )
    finally:
        for tr in links.values():
            tr.close()
        if source is not None:
            source.close()
    return rows + checks, links
