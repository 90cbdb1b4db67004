"""Real-time scheduling of the loop threads (ground_station.rt_priority), on real threads of this process."""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from typing import Any

import pytest

from ground_station import rt_priority as rt

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")


@pytest.fixture
def parked_thread() -> Iterator[int]:
    """A thread that waits (so giving it SCHED_FIFO cannot starve anything); its native id."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    assert t.native_id is not None
    yield t.native_id
    stop.set()
    t.join()


def _can_fifo(tid: int) -> bool:
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        return True
    except PermissionError:
        return False


def test_fifo_is_applied_per_thread_and_restored(parked_thread: int) -> None:
    if not _can_fifo(parked_thread):
        pytest.skip("this process may not use SCHED_FIFO")
    interval = sys.getswitchinterval()
    out = rt.apply_scheduling([parked_thread], "fifo", 50, 0.5)
    try:
        assert out.applied and out.threads == 1, out
        assert rt.thread_policy(parked_thread) == ("SCHED_FIFO", 50)
        assert rt.thread_policy(threading.get_native_id())[0] == "SCHED_OTHER"  # only the thread named
        assert sys.getswitchinterval() == pytest.approx(0.0005)
        assert out.as_dict() == {
            "policy": "fifo", "priority": 50, "applied": True, "threads": 1, "switch_interval_ms": 0.5,
        }  # fmt: skip
        # children of a real-time thread start under the normal policy (SCHED_RESET_ON_FORK)
        assert os.sched_getscheduler(parked_thread) & os.SCHED_RESET_ON_FORK
    finally:
        rt.restore_scheduling(out)
    assert rt.thread_policy(parked_thread) == ("SCHED_OTHER", 0)
    assert sys.getswitchinterval() == interval


def test_refusal_is_reported_not_raised(parked_thread: int, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: Any) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    out = rt.apply_scheduling([parked_thread], "rr", 10, None)
    assert not out.applied and out.threads == 0
    assert "not permitted" in out.reason and "SCHED_RR" in out.reason and "rtprio" in out.reason
    assert out.as_dict()["reason"] == out.reason
    monkeypatch.undo()
    assert rt.thread_policy(parked_thread) == ("SCHED_OTHER", 0)


def test_priority_outside_the_policys_range_is_refused(parked_thread: int) -> None:
    out = rt.apply_scheduling([parked_thread], "fifo", 120, None)
    assert not out.applied and "priority 120 outside [1, 99]" in out.reason
    assert rt.thread_policy(parked_thread) == ("SCHED_OTHER", 0)


def test_policy_other_leaves_threads_alone_and_ended_threads_are_skipped(parked_thread: int) -> None:
    out = rt.apply_scheduling([parked_thread], "other", 50, None)
    assert out.applied and out.threads == 0 and out.priority == 0
    with open("/proc/sys/kernel/pid_max") as fh:
        gone = int(fh.read())  # no thread has this id (ids are below pid_max): like one that has ended
    if _can_fifo(parked_thread):
        out = rt.apply_scheduling([gone, parked_thread], "fifo", 5, None)
        try:
            assert out.applied and out.threads == 1
        finally:
            rt.restore_scheduling(out)


def test_config_defaults_and_refuses_bad_values() -> None:
    from pydantic import ValidationError

    from ground_station.config import SchedulingConfig

    sc = SchedulingConfig()
    assert (sc.policy, sc.priority, sc.switch_interval_ms) == ("fifo", 50, 0.5)
    with pytest.raises(ValidationError, match="priority"):
        SchedulingConfig(priority=0)
    with pytest.raises(ValidationError, match="policy"):
        SchedulingConfig(policy="deadline")  # type: ignore[arg-type]
