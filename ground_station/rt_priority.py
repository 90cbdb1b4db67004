"""Real-time scheduling of the ground station's time-critical threads (Linux).

A real-time run shares its machine with other programs (on the loopback testbed, with the simulated
fleet's own processes). Under the default time-sharing policy the loop thread waits its turn behind
them when its mocap frame arrives; under ``SCHED_FIFO`` it runs as soon as it is runnable. The
policy is set per thread: the loop thread and the mocap receive thread(s) at the configured priority,
the process's other threads one level lower (see :func:`apply_scheduling`), with
``SCHED_RESET_ON_FORK`` so that child processes (the spawned fleet, helpers) start with the normal
policy. This is what ros2_control's controller manager does (``SCHED_FIFO`` priority 50, a warning
when the process may not), and what ``chrt -f 50`` would do for the whole process.

CPython's threads share one interpreter lock: a real-time thread that wakes while another thread of
the process holds it waits until that thread lets it go, at the latest after the interpreter's
switch interval (5 ms by default). ``switch_interval_ms`` shortens that bound for the run.

Permission: root, ``CAP_SYS_NICE`` or an ``rtprio`` limit (``/etc/security/limits.conf``:
``@lab - rtprio 60``). Without it the run goes on under the normal policy and says so (an event
and a warning), since a lab run must not be refused for it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Final, Literal

Policy = Literal["fifo", "rr", "other"]

_POLICIES: Final[dict[str, str]] = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR", "other": "SCHED_OTHER"}


@dataclass(frozen=True, slots=True)
class SchedulingOutcome:
    """What :func:`apply_scheduling` did: the policy asked for and whether every thread got it."""

    policy: Policy
    priority: int
    applied: bool
    threads: int
    switch_interval_ms: float
    reason: str = ""
    # what to put back (:func:`restore_scheduling`): (thread id, policy, priority) and the switch interval
    previous: tuple[tuple[int, int, int], ...] = ()
    previous_switch_interval_s: float | None = None
    cpus: tuple[int, ...] = ()  # the CPUs the threads were pinned to (:func:`pin_threads`; () = not pinned)
    previous_cpus: tuple[tuple[int, frozenset[int]], ...] = ()  # (thread id, its CPUs before)

    def as_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "priority": self.priority,
            "applied": self.applied,
            "threads": self.threads,
            "switch_interval_ms": self.switch_interval_ms,
            **({"reason": self.reason} if self.reason else {}),
            **({"cpus": list(self.cpus)} if self.cpus else {}),
        }


def process_thread_ids() -> list[int]:
    """Native ids of every thread of this process (``/proc/self/task``; [] where there is none)."""
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return []


def apply_scheduling(
    native_thread_ids: list[int],
    policy: Policy,
    priority: int,
    switch_interval_ms: float | None,
    others: list[int] | None = None,
) -> SchedulingOutcome:
    """Give each thread (Linux thread ids, ``threading.get_native_id()``) ``policy`` at ``priority``,
    and the threads in ``others`` (not among the first) the same policy one priority level lower.

    Why the others: a thread of this process that holds the interpreter lock while the scheduler has
    put it aside (behind the machine's normal processes) keeps the real-time thread waiting until it
    runs again (priority inversion through the lock; measured: 25–200 ms stalls of the loop on a
    loaded machine). One level lower they still run before every normal process, never before the loop.

    Never raises for a refusal: the outcome says what happened (``applied`` False and the reason).
    ``policy="other"`` leaves the threads alone. ``switch_interval_ms`` (None: unchanged) is set for the
    whole interpreter either way.
    """
    old_interval = sys.getswitchinterval()
    if switch_interval_ms is not None:
        sys.setswitchinterval(switch_interval_ms / 1e3)
    interval_ms = round(sys.getswitchinterval() * 1e3, 3)

    def outcome(applied: bool, done: list[tuple[int, int, int]], reason: str = "") -> SchedulingOutcome:
        prio = priority if policy != "other" else 0
        return SchedulingOutcome(policy, prio, applied, len(done), interval_ms, reason, tuple(done), old_interval)

    if policy == "other":
        return outcome(True, [], "normal time-sharing policy (configured)")
    if not hasattr(os, "sched_setscheduler"):
        return outcome(False, [], f"{sys.platform} has no sched_setscheduler")
    base = getattr(os, _POLICIES[policy])
    lo, hi = os.sched_get_priority_min(base), os.sched_get_priority_max(base)
    if not lo <= priority <= hi:
        return outcome(False, [], f"priority {priority} outside [{lo}, {hi}]")
    kind = base | getattr(os, "SCHED_RESET_ON_FORK", 0)
    done: list[tuple[int, int, int]] = []
    wanted = [(t, priority) for t in dict.fromkeys(native_thread_ids)]
    wanted += [(t, max(lo, priority - 1)) for t in dict.fromkeys(others or []) if t not in native_thread_ids]
    for tid, prio in wanted:
        try:
            before = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            os.sched_setscheduler(tid, kind, os.sched_param(prio))
        except PermissionError:
            why = f"not permitted ({_POLICIES[policy]} needs root, CAP_SYS_NICE or an rtprio limit >= {priority})"
            return outcome(False, done, why)
        except ProcessLookupError:
            continue  # a thread that has ended
        except OSError as exc:
            return outcome(False, done, f"{_POLICIES[policy]}: {exc}")
        done.append(before)
    return outcome(True, done)


def allowed_cpus() -> frozenset[int]:
    """The CPUs this process may run on (empty where the platform cannot pin threads)."""
    return frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else frozenset()


def cpus_problem(cpus: Sequence[int] | None) -> str:
    """Why ``cpus`` cannot be used here ("" if it can, or if None): a CPU this process may not run
    on (a CPU list made for another machine), or a platform that cannot pin threads."""
    if not cpus:
        return ""
    allowed = allowed_cpus()
    if not allowed:
        return f"{sys.platform} cannot pin threads to CPUs"
    missing = sorted(set(cpus) - allowed)
    if missing:
        return (
            f"CPU {', '.join(map(str, missing))} not available to this process "
            f"(it may run on {', '.join(map(str, sorted(allowed)))})"
        )
    return ""


def pin_threads(out: SchedulingOutcome, native_thread_ids: list[int], cpus: Sequence[int] | None) -> SchedulingOutcome:
    """Pin each thread to ``cpus`` (None or empty: left alone); threads they start later inherit it.
    Returns ``out`` with the CPUs and what to put back (:func:`restore_scheduling`). Check the CPUs
    first (:func:`cpus_problem`): a CPU the process may not use raises ``OSError`` here."""
    if not cpus:
        return out
    want = set(cpus)
    before: list[tuple[int, frozenset[int]]] = []
    for tid in dict.fromkeys(native_thread_ids):
        try:
            old = frozenset(os.sched_getaffinity(tid))
            os.sched_setaffinity(tid, want)
        except ProcessLookupError:
            continue  # a thread that has ended
        before.append((tid, old))
    return replace(out, cpus=tuple(sorted(want)), previous_cpus=tuple(before))


def restore_scheduling(out: SchedulingOutcome) -> None:
    """Put back the policies, CPUs and the switch interval :func:`apply_scheduling` and
    :func:`pin_threads` changed (threads that have ended are skipped), so that what runs after a
    real-time run (results, or a test session running runs in-process) does not keep real-time
    priority or its pinning."""
    for tid, kind, prio in out.previous:
        try:
            os.sched_setscheduler(tid, kind, os.sched_param(prio))
        except (ProcessLookupError, PermissionError):
            continue
    for tid, cpus in out.previous_cpus:
        try:
            os.sched_setaffinity(tid, cpus)
        except (ProcessLookupError, PermissionError):
            continue
    if out.previous_switch_interval_s is not None:
        sys.setswitchinterval(out.previous_switch_interval_s)


def thread_policy(native_thread_id: int) -> tuple[str, int]:
    """The (policy name, priority) a thread runs under now, e.g. ``("SCHED_FIFO", 50)``."""
    kind = os.sched_getscheduler(native_thread_id) & 0xFF
    names = {getattr(os, v): v for v in _POLICIES.values() if hasattr(os, v)}
    return names.get(kind, str(kind)), os.sched_getparam(native_thread_id).sched_priority
