"""Recording the raw NatNet datagrams of a run, and reading recordings (and captures) back.

Format: **pcapng**, written by :class:`~drivers.natnet.pcap.PcapngWriter` — one section, one interface
of link type ``LINKTYPE_IPV4`` (228), nanosecond timestamps, each datagram stored as an IPv4/UDP packet
with its real source and destination address and port (multicast frames keep their group address).
Wireshark and tshark open it directly (``udp.port == 1510 || udp.port == 1511``).

Timestamps are the **ground station's clock** (:class:`~ground_station.clock.Clock`, seconds since the
run started), not the wall clock, so Wireshark shows them as early 1970; the section comment says so.
:func:`read_recording` also reads pcap/pcapng captures made by Wireshark or tcpdump.
"""

from __future__ import annotations

import threading
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from .pcap import MAX_UDP_PAYLOAD, CapturedDatagram, PcapngWriter, read_capture

RecordedDatagram = CapturedDatagram

COMMENT = (
    "NatNet datagrams recorded by ftcc-ground-station; timestamps are ground-station clock seconds "
    "since the start of the run (not wall-clock time)."
)


class NatNetRecorder:
    """Appends datagrams to a pcapng file. Thread-safe; close it (or use ``with``) to flush."""

    def __init__(self, path: str | Path, comment: str = COMMENT) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._w = PcapngWriter(self._f, comment=comment)
        except BaseException:
            self._f.close()
            raise
        self._lock = threading.Lock()
        self.count = 0
        self.skipped = 0

    def record(self, t_s: float, payload: bytes, src: tuple[str, int], dst: tuple[str, int]) -> None:
        """Store one datagram seen at clock time ``t_s`` from ``src`` to ``dst`` (IPv4 addresses)."""
        with self._lock:
            if self._f is None:
                return
            if len(payload) > MAX_UDP_PAYLOAD:
                self.skipped += 1
                return
            self._w.write_udp(t_s, src[0], src[1], dst[0], dst[1], payload)
            self.count += 1

    def flush(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None

    def __enter__(self) -> NatNetRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def read_recording(path: str | Path) -> list[RecordedDatagram]:
    """Every datagram of a recording (or of any pcap/pcapng capture), in order."""
    return read_capture(path)
