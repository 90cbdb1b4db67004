"""The scheduler-trace reader (``python -m tools.bench.sched_trace``): its parser on the kernel's own line
format, the loop thread followed through switches, wake-ups and system calls, the report on a kept run,
and (where this machine lets a test use the kernel tracer: root, tracefs) a traced real-time run."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import pytest

from tools.bench import sched_trace as st

LOOP = 100
T0 = 1000.0  # CLOCK_MONOTONIC of the run's t = 0 in the synthetic trace


def _line(task: str, tgid: str, cpu: int, flags: str, ts: float, event: str, body: str) -> str:
    """One line as the kernel writes ``trace`` with options/record-tgid."""
    return f"{task:>16}   ({tgid:>7}) [{cpu:03d}] {flags} {ts:.6f}: {event}: {body}"


def _switch(cpu: int, ts: float, prev: tuple[str, int, int], state: str, nxt: tuple[str, int, int]) -> str:
    return _line(
        f"{prev[0]}-{prev[1]}", str(prev[1]) if prev[1] else "-------", cpu, "d..2.", ts, "sched_switch",
        f"prev_comm={prev[0]} prev_pid={prev[1]} prev_prio={prev[2]} prev_state={state} ==> "
        f"next_comm={nxt[0]} next_pid={nxt[1]} next_prio={nxt[2]}",
    )  # fmt: skip


LOOP_T = ("python", LOOP, 49)
IDLE = ("swapper/1", 0, 120)
WRITER = ("python", 101, 50)
FLEET = ("python", 200, 59)

TRACE = [
    "# tracer: nop",
    "#",
    # the loop enters a futex (the interpreter lock), leaves the CPU, the writer thread wakes it 2 ms later
    _line("python-100", "100", 1, ".....", T0 + 0.001000, "sys_enter", "NR 202 (7f, 189, 0, 0, 0, 0)"),
    _switch(1, T0 + 0.001010, LOOP_T, "S", IDLE),
    _line("python-101", "100", 0, "d..4.", T0 + 0.003010, "sched_waking", "comm=python pid=100 prio=49 target_cpu=001"),
    _switch(1, T0 + 0.003030, IDLE, "R", LOOP_T),
    # preempted in user space by a fleet process for 1.5 ms
    _line("python-100", "100", 1, ".....", T0 + 0.004000, "sys_enter", "NR 44 (3, 7f, 20, 0, 0, 0)"),
    _switch(1, T0 + 0.004500, LOOP_T, "R+", FLEET),
    _switch(1, T0 + 0.006000, FLEET, "S", LOOP_T),
    # a sleep, ended by a timer (the wake-up runs in a hard interrupt, in whatever task was current)
    _line("python-100", "100", 1, ".....", T0 + 0.007000, "sys_enter", "NR 230 (1, 1, 7ffc, 0, 0, 0)"),
    _switch(1, T0 + 0.007010, LOOP_T, "S", IDLE),
    _line(
        "<idle>-0", "-------", 1, "d.h3.", T0 + 0.009000, "sched_waking", "comm=python pid=100 prio=49 target_cpu=001"
    ),
    _switch(1, T0 + 0.009500, IDLE, "R", LOOP_T),  # on the CPU 0.5 ms after its wake-up
    "not a trace line",
    _switch(0, T0 + 0.010000, WRITER, "S", ("swapper/0", 0, 120)),
    _switch(1, T0 + 0.012000, LOOP_T, "S", IDLE),  # the loop ran 9.5 … 12 ms, by the kernel's account
]


def test_lines_of_the_kernel_format_are_read_and_others_skipped() -> None:
    evs = list(st.read_events(TRACE))
    assert len(evs) == len(TRACE) - 3  # two comments, one stray line
    waking = [e for e in evs if e.name == "sched_waking"]
    assert waking[0].task == "python-101" and waking[0].tgid == 100 and not waking[0].in_interrupt
    assert waking[1].task == "<idle>-0" and waking[1].tgid is None and waking[1].in_interrupt
    assert evs[0].ts_s == pytest.approx(T0 + 0.001) and evs[0].cpu == 1 and evs[0].name == "sys_enter"
    # a line the kernel wrote on this machine (a real trace's first lines), tgid column and all
    real = (
        "          python-16988   (  16988) [001] d..4. 30218.559347: sched_waking: "
        "comm=python pid=16974 prio=120 target_cpu=000"
    )
    (e,) = st.read_events([real])
    assert (e.task, e.tgid, e.cpu, e.flags, e.ts_s) == ("python-16988", 16988, 1, "d..4.", 30218.559347)


def test_the_loop_thread_is_followed_off_and_back_on_the_cpu() -> None:
    tr = st.analyse(st.read_events(TRACE), LOOP, [(T0 + 0.0045, T0 + 0.0060)])
    assert len(tr.off) == 3
    lock, preempted, sleep = tr.off
    assert lock.call == "futex" and lock.state == "S" and lock.waker == "python-101"
    assert lock.ms == pytest.approx(2.02, abs=1e-6) and lock.wake_to_run_ms == pytest.approx(0.02, abs=1e-6)
    assert lock.next_task == "swapper/1-0"
    assert preempted.call == "preempted" and preempted.waker is None and preempted.next_task == "python-200"
    assert preempted.ms == pytest.approx(1.5, abs=1e-6)
    assert sleep.call == "clock_nanosleep" and sleep.waker == "irq in <idle>-0"
    assert st.waker_class(sleep.waker, {}) == "interrupt"
    assert st.waker_class(lock.waker, {"101": "writer:log.mcap"}) == "writer:log.mcap"
    # the window (the preemption) keeps the CPU spells that overlap it: the fleet process's on CPU 1
    assert any(
        s.task == "python-200" and s.cpu == 1 and s.end_s - s.start_s == pytest.approx(0.0015) for s in tr.spells
    )
    assert tr.events == len(TRACE) - 3 and tr.first_s == pytest.approx(T0 + 0.001)
    assert sleep.wake_to_run_ms == pytest.approx(0.5, abs=1e-6)


def _kept_run(tmp: Path) -> Path:
    run = tmp / "run"
    run.mkdir()
    loop = {
        "inner_rate_hz": 200.0, "ticks": 2, "skipped_ticks": 0, "loop_thread_id": LOOP,
        "clock_epoch_ns": int(T0 * 1e9), "threads": {"100": "MainThread", "101": "writer:log.mcap"},
        "slowest_ticks": [
            {"k": 0, "t_s": 0.0012, "ms": 2.5, "cpu_ms": 0.4, "waits": 1, "preempted": 0},
            # on a CPU for all its 2 ms by the trace, its thread clock 0.5 ms: the host had the CPU
            {"k": 1, "t_s": 0.0096, "ms": 2.0, "cpu_ms": 0.5, "waits": 0, "preempted": 0},
        ],
    }  # fmt: skip
    (run / "summary.json").write_text(json.dumps({"loop": loop}))
    overruns = [
        {"t_s": 0.0075, "type": "overrun", "late_ms": 1.5, "skipped_ticks": 0, "due_s": 0.0045},
        {"t_s": 0.0115, "type": "overrun", "late_ms": 0.5, "skipped_ticks": 0, "due_s": 0.009},
        # due at 1.5 ms (its frame's arrival), the loop woken with it only at 3.01 ms
        {"t_s": 0.005, "type": "overrun", "late_ms": 1.55, "skipped_ticks": 0, "due_s": 0.0015},
    ]
    lines = [json.dumps({"t_s": 0.0, "type": "start"})] + [json.dumps(e) for e in overruns]
    (run / "events.jsonl").write_text("\n".join(lines) + "\n")
    (run / st.TRACE_FILE).write_text("\n".join(TRACE) + "\n")
    return run


def test_a_kept_run_is_reported_window_by_window(tmp_path: Path) -> None:
    out = io.StringIO()
    result = st.analyse_dir(_kept_run(tmp_path), out, min_ms=1.0)
    text = out.getvalue()
    # the slow tick: its 2 ms in the futex, woken by the log writer (named from summary.loop.threads)
    assert "## slow tick 0 at 0.0012 s" in text
    assert "2.020 ms, state S, futex; replaced by swapper/1-0 (" not in text  # idle is not a named thread
    assert "futex; replaced by swapper/1-0; woken by python-101 (writer:log.mcap), ran 0.020 ms after" in text
    # the first overrun: due at 4.5 ms, 1.5 ms late; the preemption by the fleet process inside its window
    assert "## overrun, tick due at 0.0045 s started 1.500 ms late" in text
    assert "preempted; replaced by python-200" in text
    assert "CPU 1: python-200 (rt 40) ran 1.500 ms" in text
    # the loop's table: only spells inside the loop (ticks / rate = 10 ms), grouped
    groups = {(g["call"], g["waker"]): g for g in result["groups"]}
    assert groups[("futex", "writer:log.mcap")]["count"] == 1
    assert groups[("preempted", "–")]["max_ms"] == pytest.approx(1.5, abs=1e-6)
    assert groups[("clock_nanosleep", "interrupt")]["count"] == 1
    assert all(w["covered"] for w in result["windows"])
    # each window's verdict, and the count per kind
    why = [w["verdict"] for w in result["windows"]]
    assert why[0] == "waited: 1.83 ms off the CPU in the tick", why  # 1.2 … 3.03 ms of the 2.5 ms tick
    assert why[1].startswith("host took the CPU: ≈ 1.50 ms of 2.00 ms"), why
    assert why[2] == "preempted: 1.50 ms, by python-200", why
    assert why[3] == "woken late: ran 0.50 ms after its wake-up (woken in clock_nanosleep by irq in <idle>-0)", why
    assert why[4] == "handed over late: woken 1.51 ms after it was due, by python-101", why
    assert result["verdicts"] == {
        "waited": 1,
        "host took the CPU": 1,
        "preempted": 1,
        "woken late": 1,
        "handed over late": 1,
    }
    assert "   => host took the CPU" in text


def test_a_run_without_the_loop_ids_is_refused(tmp_path: Path) -> None:
    run = _kept_run(tmp_path)
    (run / "summary.json").write_text(json.dumps({"loop": {"inner_rate_hz": 200.0}}))
    with pytest.raises(st.TraceError, match="loop_thread_id"):
        st.analyse_dir(run, io.StringIO(), 1.0)


def test_no_tracefs_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(st.TraceError, match="no tracefs"):
        st.Tracefs(tmp_path)


def test_the_command_refuses_a_machine_without_tracefs_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import functools

    monkeypatch.setattr(st, "Tracefs", functools.partial(st.Tracefs, tmp_path / "no-tracefs"))
    out = io.StringIO()
    assert st.main(["--duration", "2", "--keep", str(tmp_path / "run")], out) == 2
    err = capsys.readouterr().err
    assert err.startswith("sched_trace: ") and "no tracefs" in err and err.count("\n") == 1
    assert "tracing" not in out.getvalue() and not (tmp_path / "run" / "summary.json").exists()  # nothing ran


def _tracer_usable() -> bool:
    try:
        st.Tracefs()
    except st.TraceError:
        return False
    return os.geteuid() == 0


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.skipif(not _tracer_usable(), reason="the kernel tracer needs root and tracefs")
def test_a_traced_real_time_run_finds_the_loop_thread(tmp_path: Path) -> None:
    out = io.StringIO()
    before = (st.TRACEFS / "trace_clock").read_text()
    assert st.main(["--duration", "2", "--keep", str(tmp_path / "run"), "--buffer-mib", "16", "--json",
                    str(tmp_path / "r.json")], out) == 0  # fmt: skip
    text = out.getvalue()
    assert "warning" not in text, text
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["events"] > 1000
    # the loop waits for its mocap frames: the receive thread wakes it, many times in 2 s
    assert any(g["call"] == "futex" and g["waker"] == "natnet-rx" and g["count"] > 50 for g in result["groups"]), text
    assert result["windows"] and all(w["covered"] for w in result["windows"]), text
    assert (st.TRACEFS / "trace_clock").read_text() == before  # the tracer's settings put back
    assert (st.TRACEFS / "events/sched/sched_switch/enable").read_text().strip() == "0"


def test_an_overrun_without_its_due_time_is_placed_by_its_period() -> None:
    """Runs before ``due_s`` was logged: the window spans the period and the half after its end."""
    summary = {"loop": {"inner_rate_hz": 200.0}}
    (w,) = st.windows_of(summary, [{"t_s": 1.0, "type": "overrun", "late_ms": 2.0}])
    assert (w.start_s, w.end_s, w.is_tick) == (pytest.approx(0.995), pytest.approx(1.0045), False)
    (w,) = st.windows_of(summary, [{"t_s": 1.0, "type": "overrun", "late_ms": 2.0, "due_s": 1.001}])
    assert (w.start_s, w.end_s) == (pytest.approx(1.0005), pytest.approx(1.003))
