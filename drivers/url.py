"""Driver URLs: ``scheme://host:port/path?key=value`` parsed once into a frozen object."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from urllib.parse import parse_qsl, urlsplit


class DriverUrlError(ValueError):
    """A driver URL that cannot be parsed or names an unknown scheme."""


@dataclass(frozen=True, slots=True)
class DriverUrl:
    raw: str
    scheme: str
    host: str
    port: int | None
    path: str
    query: tuple[tuple[str, str], ...]
    read: set[str] | None = field(default=None, compare=False, repr=False)
    """With :meth:`tracked`: the parameters looked up so far (a driver's option parser reads every one
    it knows), for :meth:`unread`."""

    def tracked(self) -> DriverUrl:
        """This URL, counting the parameters looked up (:attr:`read`; copies made by ``replace`` share it)."""
        return replace(self, read=set())

    def unread(self) -> list[str]:
        """The parameters of the query that nothing looked up (a :meth:`tracked` URL): unknown to the driver."""
        read = self.read or set()
        return [k for k, _ in self.query if k not in read]

    @classmethod
    def parse(cls, raw: str) -> DriverUrl:
        if "://" not in raw:
            raise DriverUrlError(f"{raw!r}: not a driver URL (expected scheme://...)")
        parts = urlsplit(raw)
        try:
            port = parts.port
        except ValueError as exc:
            raise DriverUrlError(f"{raw!r}: bad port ({exc})") from exc
        return cls(
            raw=raw,
            scheme=parts.scheme.lower(),
            host=parts.hostname or "",
            port=port,
            path=parts.path,
            query=tuple(parse_qsl(parts.query, keep_blank_values=True)),
        )

    def param(self, key: str, default: str | None = None) -> str | None:
        if self.read is not None:
            self.read.add(key)
        for k, v in self.query:
            if k == key:
                return v
        return default

    def endpoints(self, key: str) -> tuple[str, ...]:
        """Every value of a repeatable parameter, each split at commas (``connect=a,b&connect=c``)."""
        if self.read is not None:
            self.read.add(key)
        return tuple(e.strip() for k, v in self.query if k == key for e in v.split(",") if e.strip())

    def param_float(self, key: str, default: float) -> float:
        v = self.param(key)
        if v is None:
            return default
        try:
            return float(v)
        except ValueError as exc:
            raise DriverUrlError(f"{self.raw!r}: parameter {key}={v!r} is not a number") from exc

    def param_bool(self, key: str, default: bool) -> bool:
        """``1``/``true``/``yes`` or ``0``/``false``/``no`` (any case); anything else is refused."""
        v = self.param(key)
        if v is None:
            return default
        low = v.lower()
        if low in ("1", "true", "yes"):
            return True
        if low in ("0", "false", "no"):
            return False
        raise DriverUrlError(f"{self.raw!r}: parameter {key}={v!r} is not true/false")

    def param_int(self, key: str, default: int) -> int:
        v = self.param(key)
        if v is None:
            return default
        try:
            return int(v)
        except ValueError as exc:
            raise DriverUrlError(f"{self.raw!r}: parameter {key}={v!r} is not an integer") from exc
