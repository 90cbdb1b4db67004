"""Battery supervision: the voltages the vehicles report (MAVLink ``SYS_STATUS.voltage_battery``,
CAN and Zenoh telemetry ``battery_v``), against each vehicle's ``battery`` limits.

Below ``warn_v`` the operator is told once (``battery_low``, level 3); below ``critical_v`` for
``confirm_s`` without a break (a voltage sags under load for moments) the vehicle is taken out
(``battery_critical``, level 4): a ground robot is stopped and removed from the formation, its slot
re-assigned (cause ``battery``); the leader lands where it is, then everything stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from .persistence import Persistence


@dataclass(frozen=True, slots=True)
class BatteryLimits:
    """Thresholds of one vehicle's battery [V], and how long a critical reading must last [s]."""

    warn_v: float
    critical_v: float
    confirm_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.warn_v > self.critical_v > 0:
            raise ValueError(f"need warn_v > critical_v > 0 (got {self.warn_v:g}, {self.critical_v:g})")
        if not self.confirm_s >= 0:
            raise ValueError(f"confirm_s must be >= 0, got {self.confirm_s!r}")


@dataclass
class BatteryState:
    last_v: float
    min_v: float
    low_at_s: float | None = None
    critical_at_s: float | None = None


@dataclass
class BatteryWatch:
    """The latest and lowest voltage of every vehicle with limits, and what it has crossed."""

    limits: dict[str, BatteryLimits]
    state: dict[str, BatteryState] = field(default_factory=dict)
    _critical: dict[str, Persistence] = field(default_factory=dict)

    def observe(self, vehicle: str, t_s: float, volts: float) -> Literal["low", "critical"] | None:
        """One reading; returns ``"low"`` or ``"critical"`` when the vehicle has just crossed that
        threshold (each once), else None. Vehicles without limits and non-finite readings are ignored."""
        lim = self.limits.get(vehicle)
        if lim is None or not math.isfinite(volts):
            return None
        st = self.state.get(vehicle)
        if st is None:
            st = self.state[vehicle] = BatteryState(volts, volts)
        st.last_v, st.min_v = volts, min(st.min_v, volts)
        if st.critical_at_s is None:
            crit = self._critical.setdefault(vehicle, Persistence(lim.confirm_s))
            if crit.update(vehicle, volts < lim.critical_v, t_s):
                st.critical_at_s = t_s
                return "critical"
        if st.low_at_s is None and volts < lim.warn_v:
            st.low_at_s = t_s
            return "low"
        return None

    def forget(self, vehicle: str) -> None:
        """Start ``vehicle`` afresh (its battery was changed: it rejoined the team)."""
        self.state.pop(vehicle, None)
        self._critical.pop(vehicle, None)

    def summary(self) -> dict[str, Any]:
        """Per vehicle: last and lowest voltage, when it went low and critical (None: never)."""
        return {
            name: {
                "last_v": round(st.last_v, 3),
                "min_v": round(st.min_v, 3),
                "low_at_s": st.low_at_s,
                "critical_at_s": st.critical_at_s,
            }
            for name, st in self.state.items()
        }
