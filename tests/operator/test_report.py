"""report.html: self-contained, complete, bounded in size, and it renders (headless Chromium)."""

from __future__ import annotations

import base64
import copy
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from operator_helpers import ShortRun

from ground_station.report import DEFAULT_MAX_BYTES, collect_warnings, timeline_events, write_report

DATA_URI = re.compile(r"""<img\b[^>]*\bsrc=['"](data:image/png;base64,([A-Za-z0-9+/=]+))['"]""")
EXTERNAL = re.compile(r"""\b(?:src|href|srcset|action|poster|data)\s*=\s*['"]?\s*(?:https?:|ftp:|file:)?//""", re.I)


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def report(short_run: ShortRun) -> tuple[Path, str]:
    path = write_report(short_run.run_dir, short_run.summary, short_run.tick_ms, [0.01 * (k % 7) for k in range(500)])
    return path, path.read_text(encoding="utf-8")


def test_report_is_self_contained(report: tuple[Path, str]) -> None:
    path, text = report
    assert path.name == "report.html"
    assert text.startswith("<!DOCTYPE html>")
    assert not EXTERNAL.search(text), EXTERNAL.search(text)
    assert "http://" not in text and "https://" not in text
    for forbidden in ("<script", "<link", "@import", "<iframe", "url("):
        assert forbidden not in text.lower(), forbidden
    srcs = re.findall(r"""\bsrc=['"]([^'"]*)""", text)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)


def test_report_embeds_every_figure_and_the_histograms(short_run: ShortRun, report: tuple[Path, str]) -> None:
    _, text = report
    figures = sorted(p.stem for p in (short_run.run_dir / "figures").glob("*.png"))
    assert {"trajectories", "formation_angle", "formation_dist", "velocities", "uav_altitude_pwm"} <= set(figures)
    for name in figures:
        assert f"id='fig-{name}'" in text, name
    images = DATA_URI.findall(text)
    assert len(images) == len(figures) + 2  # + compute-time and lateness histograms
    for _, b64 in images:
        png = base64.b64decode(b64)
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000


def test_report_has_summary_timeline_and_counters(short_run: ShortRun, report: tuple[Path, str]) -> None:
    _, text = report
    s = short_run.summary
    for needle in (
        s["experiment"],
        "lockstep",
        "Real-time factor".lower(),
        "Event timeline",
        "Loop timing",
        "Links and motion capture",
    ):
        assert needle.lower() in text.lower(), needle
    decisions = [e for e in s["events"] if e["type"] == "decision"]
    assert decisions and decisions[0]["decision"] == "reassign" and decisions[0]["vehicle"] == "f2"
    assert (
        "<b>reassign</b>" in text
        and "γ = " in text
        and "cause fault" in text
        and "new slots: f1 → 0.75 m @ 90°" in text
    )
    assert "recovery" in text
    assert "actuator fault (time inferred" in text  # the scheduled fault at 3 s, from since_fault_s
    assert "f2 was removed from the formation." in text
    assert 'svg class="tl"' in text
    for link in s["links"]:
        assert f"<td>{link}</td>" in text


def test_report_size_is_bounded(report: tuple[Path, str]) -> None:
    path, _ = report
    size = path.stat().st_size
    assert 50_000 < size < DEFAULT_MAX_BYTES, size


def test_report_shrinks_figures_to_a_budget(short_run: ShortRun, tmp_path: Path) -> None:
    shutil.copytree(short_run.run_dir / "figures", tmp_path / "figures")
    full = write_report(tmp_path, short_run.summary, short_run.tick_ms).stat().st_size
    small = write_report(tmp_path, short_run.summary, short_run.tick_ms, max_bytes=300_000)
    text = small.read_text()
    assert small.stat().st_size < min(full, 300_000), (full, small.stat().st_size)
    for _, b64 in DATA_URI.findall(text):
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_without_figures_or_timing(tmp_path: Path) -> None:
    summary: dict[str, Any] = {"experiment": "bare", "mode": "realtime", "events": [], "vehicles": {}}
    text = write_report(tmp_path, summary, []).read_text()
    assert "No figures in this run directory" in text and "No events." in text


def test_warnings_cover_limits_fallbacks_rejections_and_errors(short_run: ShortRun) -> None:
    s = copy.deepcopy(short_run.summary)
    s["uav"]["pwm_max_sent"] = s["uav"]["pwm_limits"][1]
    s["vehicles"]["f1"]["max_abs_wheel_radps"] = 12.0
    s["ftcc"]["cbf_fallbacks"] = 3
    s["ftcc"]["reports_rejected"] = {"stale": 2, "gamma_out_of_range": 1}
    s["links"]["f1"]["decode_errors"] = 4
    s["links"]["f1"]["last_error"] = "bad crc"
    s["events"].append({"t_s": 7.5, "type": "error", "vehicle": "", "message": "boom"})
    ticks = [0.1] * 990 + [9.0] * 10
    texts = [w.text for w in collect_warnings(s, ticks, [6.0], wheel_limits_radps={"f1": 12.0})]
    joined = "\n".join(texts)
    for needle in (
        "PWM reached its upper limit",
        "f1: wheel setpoint reached its limit 12 rad/s",
        "CBF fell back 3 time(s)",
        "Rejected fault reports (3)",
        "link f1: 4 decode error(s)",
        "link f1: last error: bad crc",
        "t = 7.50 s: error boom",
        "10 of 1000 ticks (1.00 %) computed longer than the 5 ms period",
        "1 tick(s) started more than one period",
    ):
        assert needle in joined, (needle, joined)


def test_timeline_orders_and_categorises_events() -> None:
    summary = {
        "events": [
            {"t_s": 0.0, "type": "start", "vehicle": ""},
            {
                "t_s": 20.8,
                "type": "decision",
                "vehicle": "f3",
                "decision": "degrade",
                "cause": "fault",
                "since_fault_s": 0.8,
            },
            {"t_s": 12.0, "type": "hold", "vehicle": "leader", "level": 3},
            {"t_s": 30.0, "type": "abort", "vehicle": "leader", "level": 4},
        ]
    }
    ev = timeline_events(summary)
    assert [(e["t_s"], e["category"]) for e in ev] == [
        (0.0, "info"),
        (12.0, "warning"),
        (20.0, "fault"),
        (20.8, "decision"),
        (30.0, "error"),
    ]
    assert ev[2]["vehicle"] == "f3" and ev[2]["inferred"]
    # a logged fault near the inferred time is not duplicated
    summary["events"].append({"t_s": 20.01, "type": "fault_injected", "vehicle": "f3", "gamma": [0.0, 0.4]})
    assert [e["type"] for e in timeline_events(summary)].count("fault") == 0


def test_event_categories_and_warning_aggregation() -> None:
    from ground_station.report import event_category

    cats = {
        "overrun": "warning",
        "late_start": "warning",
        "link_restored": "warning",
        "operator_command": "operator",
        "fault_injected": "fault",
        "stop_all": "info",
        "resume": "info",
        "abort": "error",
    }
    for typ, cat in cats.items():
        assert event_category({"type": typ}) == cat, typ
    assert event_category({"type": "preflight", "go": False}) == "error"
    assert event_category({"type": "preflight", "go": True}) == "info"
    assert event_category({"type": "start", "level": 4}) == "error"
    summary = {"events": [{"t_s": 0.5 * k, "type": "overrun", "late_ms": 7.0} for k in range(1, 41)]}
    summary["events"].append({"t_s": 9.0, "type": "link_restored", "vehicle": "f1"})
    texts = [w.text for w in collect_warnings(summary, [])]
    assert "overrun × 40 (first at t = 0.50 s, last at t = 20.00 s); see the timeline." in texts
    assert "t = 9.00 s: link_restored f1" in texts


def _distinct_colours(png: Path) -> tuple[int, int, int]:
    """(distinct colours, pixels close to matplotlib's tab:blue, close to tab:orange) of a screenshot."""
    from PIL import Image

    img = Image.open(png).convert("RGB")
    colours = img.getcolors(maxcolors=1 << 24) or []

    def near(c: tuple[int, int, int], ref: tuple[int, int, int]) -> bool:
        return all(abs(a - b) <= 10 for a, b in zip(c, ref, strict=True))

    blue = sum(n for n, c in colours if near(c, (31, 119, 180)))
    orange = sum(n for n, c in colours if near(c, (255, 127, 14)))
    return len(colours), blue, orange


@pytest.mark.skipif(_chromium() is None, reason="chromium not installed (apt-get install -y chromium)")
def test_report_renders_in_headless_chromium(report: tuple[Path, str], tmp_path: Path) -> None:
    path, _ = report
    shot = tmp_path / "report.png"
    cmd = [
        str(_chromium()),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={tmp_path / 'profile'}",
        f"--screenshot={shot}",
        "--window-size=1280,3200",
        path.resolve().as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90, stdin=subprocess.DEVNULL)
    assert shot.exists(), proc.stderr[-2000:]
    assert shot.stat().st_size > 50_000
    n_colours, blue, orange = _distinct_colours(shot)
    assert n_colours > 500, n_colours  # text, tables and anti-aliased plots, not a blank page
    # the figures' lines (matplotlib's first two colours, used nowhere in the page's own style)
    assert blue > 500 and orange > 500, (blue, orange)
