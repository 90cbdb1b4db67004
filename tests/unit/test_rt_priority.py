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
    assert sc.cpus is None and sc.fleet_cpus is None  # not pinned unless asked
    for bad in ([], [0, 0], [-1]):
        with pytest.raises(ValidationError, match="cpus"):
            SchedulingConfig(cpus=bad)
    with pytest.raises(ValidationError, match="fleet_cpus"):
        SchedulingConfig(fleet_cpus=[1, 1])


def test_threads_are_pinned_to_the_cpus_asked_for_and_put_back(parked_thread: int) -> None:
    before = os.sched_getaffinity(parked_thread)
    one = min(rt.allowed_cpus())
    out = rt.apply_scheduling([parked_thread], "other", 1, None)
    out = rt.pin_threads(out, [parked_thread, 2**22 + 12345], [one])  # the second: a thread that has ended
    try:
        assert os.sched_getaffinity(parked_thread) == {one}
        assert out.cpus == (one,) and out.as_dict()["cpus"] == [one] and len(out.previous_cpus) == 1
    finally:
        rt.restore_scheduling(out)
    assert os.sched_getaffinity(parked_thread) == before
    assert rt.pin_threads(out, [parked_thread], None) is out  # None: left alone


def test_cpus_of_another_machine_are_named_with_the_ones_this_process_may_use() -> None:
    allowed = sorted(rt.allowed_cpus())
    assert rt.cpus_problem(None) == "" and rt.cpus_problem(allowed[:1]) == ""
    why = rt.cpus_problem([allowed[0], 4096])
    assert why.startswith("CPU 4096 not available to this process") and str(allowed[0]) in why


def test_a_realtime_run_with_cpus_it_cannot_have_is_refused_before_anything_starts(tmp_path: Any) -> None:
    from ground_station.config import ConfigError
    from ground_station.runner import ExperimentRunner
    from tools.bench.teams import team_config

    cfg = team_config(2, 1.0, mcap=False)
    rtc = cfg.realtime.model_copy(
        update={"spawn_fleet": True, "scheduling": cfg.realtime.scheduling.model_copy(update={"fleet_cpus": [4096]})}
    )
    cfg = cfg.model_copy(update={"mode": "realtime", "realtime": rtc})
    with pytest.raises(ConfigError, match=r"realtime\.scheduling\.fleet_cpus: CPU 4096 not available"):
        ExperimentRunner(cfg, tmp_path)
    assert not list(tmp_path.iterdir())  # no log, no journal: nothing was opened
