"""The operator's terminal during a real-time run: a live status table and single-key commands.

Keys (no Enter needed): ``e`` or space = e-stop, ``l`` = land, ``p`` = pause, ``r`` = resume. They go
into the runner's operator queue, the same path as ``ground-station ctl`` (polled every tick, e-stop
first). The table shows per vehicle: link (alive / lost / silent), mocap age, status, γ, its battery
(when batteries are watched) and the last command sent.
"""

from __future__ import annotations

import select
import sys
import termios
import threading
import tty
from typing import Any

from rich.table import Table

from .control_channel import OperatorCommand

KEYS = {"e": "estop", " ": "estop", "l": "land", "p": "pause", "r": "resume"}


class KeyReader:
    """Reads single keys from a TTY stdin in a thread; restores the terminal on :meth:`stop`."""

    def __init__(self, queue: Any) -> None:
        self.queue = queue
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._saved: Any = None

    def start(self) -> KeyReader:
        if not sys.stdin.isatty():
            return self
        fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._run, name="operator-keys", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([sys.stdin], [], [], 0.1)
            if not ready:
                continue
            ch = sys.stdin.read(1).lower()
            cmd = KEYS.get(ch)
            if cmd is not None:
                self.queue.append(OperatorCommand(cmd))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._saved is not None:
            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None


def status_table(runner: Any) -> Table:
    """One snapshot of the run for the operator (built from the runner's state; read-only)."""
    now = runner.clock.now()
    t = Table(title=f"{runner.cfg.experiment}  t = {now:6.2f} s   keys: \\[e]-stop \\[l]and \\[p]ause \\[r]esume")
    cols = ["vehicle", "link", "mocap age", "status", "γ", "last command"]
    if runner.battery is not None:
        cols.insert(5, "battery")
    for col in cols:
        t.add_column(col)
    ages = runner.tracker.ages(now)
    for v in runner.cfg.vehicles:
        if not v.enabled:
            continue
        tr = runner.transports.get(v.name)
        alive = getattr(tr, "link_alive", None)
        heard = runner.coord.last_rx.get(v.name)
        if alive is not None:
            link = "alive" if alive(now) else "[red]lost[/red]"
        else:
            link = "heard" if heard is not None and now - heard < 2.0 else "[yellow]silent[/yellow]"
        age = float(ages[runner.tracker.index[v.rigid_body_id]])
        age_s = "—" if age == float("inf") else f"{age * 1e3:.0f} ms"
        status = runner.coord.status(v.name) if v.kind == "ugv" else ("hold" if runner.leader_hold_xyz else "active")
        status = "active" if status == "nominal" else status
        vs = runner.coord.state.vehicles.get(v.name)
        gamma = f"{vs.gamma:.2f}" if vs is not None else "—"
        cmd = runner.last_command.get(v.name, "—")
        style = "red" if status == "removed" else ("yellow" if status in ("degraded", "hold") else "")
        row = [v.name, link, age_s, f"[{style}]{status}[/{style}]" if style else status, gamma, cmd]
        if runner.battery is not None:
            row.insert(5, _battery_cell(runner.battery, v.name))
        t.add_row(*row)
    paused = " · PAUSED" if runner.coord.paused else ""
    t.caption = f"overruns {runner.overruns} · ticks {len(runner.tick_ms)}{paused}"
    return t


def _battery_cell(watch: Any, name: str) -> str:
    """The vehicle's last reported voltage: yellow below its warning, red once critical."""
    st, lim = watch.state.get(name), watch.limits.get(name)
    if lim is None:
        return ""
    if st is None:
        return "[yellow]no reading[/yellow]"
    cell = f"{st.last_v:.2f} V"
    if st.critical_at_s is not None:
        return f"[red]{cell} critical[/red]"
    return f"[yellow]{cell} low[/yellow]" if st.last_v < lim.warn_v else cell
