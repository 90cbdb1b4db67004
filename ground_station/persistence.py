"""A condition acted on only once it has held for a while (a geofence breach, a flat battery): one
small recorder, per key, of when the condition started to hold."""

from __future__ import annotations

from collections.abc import Hashable


class Persistence:
    """Per key, since when a condition holds; :meth:`update` is True once it has held ``confirm_s``
    (0: at once). Time is the caller's clock [s]."""

    def __init__(self, confirm_s: float) -> None:
        self.confirm_s = confirm_s
        self._since: dict[Hashable, float] = {}

    def update(self, key: Hashable, holds: bool, now_s: float) -> bool:
        """Record whether the condition holds for ``key`` at ``now_s``; True once it has held, without
        a break, for ``confirm_s``."""
        if not holds:
            self._since.pop(key, None)
            return False
        since = self._since.setdefault(key, now_s)
        return now_s - since >= self.confirm_s - 1e-9

    def pending(self) -> list[Hashable]:
        """Keys whose condition holds now (confirmed or not)."""
        return list(self._since)
