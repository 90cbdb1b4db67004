"""Is a vehicle's link working, and if not, why: the verdict shared by preflight and ``ground-station probe``.

A link is *heard* when a heartbeat or report arrived while it was watched, and *alive* by its own
liveness (heartbeats, a connection, a liveliness token). When it is not heard, its counters usually
say why, and the detail says it in the operator's terms: not connected (and the error), packets
refused by their signature (a wrong or missing key), packets from another system id (a wrong
``sysid=``), bytes of noise with no packet on a serial line (a wrong baud rate), undecodable packets.

Preflight's link rows and ``ground-station probe`` (:mod:`ground_station.probe`) give this verdict.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from drivers.base import Transport

from .messages import Heartbeat, Telemetry, VehicleMessage


@dataclass
class LinkWatch:
    """What one link delivered while it was watched."""

    heartbeats: int = 0
    reports: int = 0  # everything else (fault reports, telemetry, stop confirmations)
    battery_v: float | None = None  # the latest battery voltage reported

    def add(self, msgs: Sequence[VehicleMessage]) -> None:
        beats = sum(isinstance(m, Heartbeat) for m in msgs)
        self.heartbeats += beats
        self.reports += len(msgs) - beats
        for m in msgs:
            if isinstance(m, Telemetry):
                self.battery_v = next((v for k, v in m.values if k == "battery_v"), self.battery_v)

    @property
    def heard(self) -> bool:
        return self.heartbeats + self.reports > 0


def _why_not(tr: Transport) -> list[str]:
    """The transport's counters, read as causes (most telling first)."""
    st = tr.stats
    why: list[str] = []
    if not st.connected:
        why.append(f"not connected ({st.last_error or 'no reason given'})")
    refused = int(getattr(tr, "signature_refusals", 0))
    if refused:
        why.append(f"{refused} packets refused by their signature (a wrong key, an unsigned or replayed sender)")
    noise = int(getattr(tr, "noise_bytes", 0))
    other_errors = st.decode_errors - refused
    if "sysid" in st.last_error and other_errors:
        why.append(f"{st.last_error} (check the URL's sysid=)")
    elif noise and other_errors:
        why.append(f"{noise} bytes of noise (a wrong baud rate, or not MAVLink on this port)")
    elif other_errors > 0:
        why.append(f"{other_errors} undecodable ({st.last_error})")
    shared_link = getattr(tr, "shared_link", None)
    shared = shared_link() if shared_link is not None else None
    if shared and shared["foreign_packets"]:
        heard = ", ".join(f"{k} ({n} packets)" for k, n in sorted(shared["foreign_packets"].items()))
        why.append(f"sysids {heard} heard on {shared['endpoint']}, which no vehicle there has (check the URL's sysid=)")
    if shared and shared["malformed"]:
        why.append(f"{shared['malformed']} malformed datagrams or noise runs on {shared['endpoint']}")
    ignored = int(getattr(tr, "ignored", 0))
    if ignored:
        why.append(f"{ignored} messages ignored (meant for others, or not used)")
    return why


def verdict(tr: Transport, watch: LinkWatch, window_s: float, now_s: float) -> tuple[bool, str]:
    """(ok, detail) of one watched link: heard, alive, and signed where a key is configured."""
    alive = getattr(tr, "link_alive", None)
    ok = watch.heard and (alive is None or bool(alive(now_s)))
    if watch.heard:
        detail = f"heard ({watch.heartbeats} heartbeats, {watch.reports} reports)"
    else:
        detail = f"nothing heard in {window_s:.1f} s"
    if tr.url.param("key_file") is not None or tr.url.param("key") is not None:
        signed = bool(getattr(tr, "signed", False))
        detail += ", signed" if signed else ", NOT signed although a key is configured"
        ok = ok and signed
    why = _why_not(tr)
    if why and not ok:
        detail += ": " + "; ".join(why)
    return ok, f"{tr.url.scheme}: {detail}"
