"""``report.html``: one self-contained page that explains a run afterwards.

:func:`write_report` turns a run directory's ``summary.json`` contents, its ``figures/*.png`` and
the loop's timing samples into ``report.html``: the summary, a warnings box, the per-vehicle and
per-follower tables, the event timeline (decisions with γ, cause, new slot map and recovery time;
faults; warnings; errors), the paper-style figures, loop-timing histograms and the link and mocap
counters. Everything is inline (CSS, figures as base64 PNG data URIs, no script, no external
asset), so the file opens from disk in any browser with no server. Figures are re-encoded
(palette PNG) and, if still needed, downscaled to keep the page under ``max_bytes``.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

REPORT_NAME = "report.html"
DEFAULT_MAX_BYTES = 2_000_000
"""Upper bound of the page's size (bytes); figures are shrunk to fit it."""

# Paper-style figures written by results.write_figures, in reading order, with captions.
FIGURE_CAPTIONS: dict[str, str] = {
    "trajectories": "Trajectories in the plane (o start, ■ end) — paper Figs. 7/9",
    "formation_angle": "Formation angle of each follower relative to the leader — paper Fig. 8",
    "formation_dist": "Formation distance of each follower to the leader — paper Fig. 8",
    "velocities": "Linear velocities — paper Fig. 10",
    "uav_altitude_pwm": "Leader altitude and motor PWM",
    "wheel_setpoints": "Wheel setpoints sent to the ground robots",
}
STATUS_CLASS = {"active": "ok", "nominal": "ok", "hold": "warn", "degraded": "deg", "removed": "bad"}
CATEGORY_ORDER = ("error", "fault", "decision", "warning", "operator", "info")


@dataclass(frozen=True)
class ReportWarning:
    """One line of the warnings box: ``level`` ``warning`` or ``note``; ``text`` plain text."""

    level: str
    text: str


@dataclass(frozen=True)
class _Figure:
    name: str
    caption: str
    png: bytes
    width_px: int
    height_px: int


# ---------------------------------------------------------------------- small helpers
def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _num(x: Any, nd: int = 3, unit: str = "") -> str:
    if x is None:
        return "—"
    if isinstance(x, bool) or not isinstance(x, int | float):
        return _e(x)
    if isinstance(x, float) and not math.isfinite(x):
        return "—"
    s = f"{x:.{nd}f}" if isinstance(x, float) else str(x)
    return f"{s} {unit}".strip()


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {}
    p = np.percentile(a, [50, 90, 99, 99.9])
    return {
        "n": float(a.size),
        "mean": float(a.mean()),
        "p50": float(p[0]),
        "p90": float(p[1]),
        "p99": float(p[2]),
        "p99.9": float(p[3]),
        "max": float(a.max()),
    }


ERROR_TYPES = frozenset({"error", "abort"})
FAULT_TYPES = frozenset({"fault", "fault_injected", "fault_report"})
WARNING_TYPES = frozenset(
    {
        "warning",
        "hold",
        "interrupted",
        "overrun",
        "late_start",
        "inject_refused",
        "link_lost",
        "link_restored",
        "fleet_exited",
    }
)
OPERATOR_TYPES = frozenset({"operator_command", "estop", "land", "pause", "resume_mission"})


def event_category(ev: Mapping[str, Any]) -> str:
    """``error``, ``fault``, ``decision``, ``warning``, ``operator`` or ``info`` for an event dict:
    by its ``level`` when the dict carries one (≥ 4 error, 3 warning), else by its ``type``."""
    typ = str(ev.get("type", ""))
    lvl = ev.get("level")
    if typ in ERROR_TYPES or (typ == "preflight" and ev.get("go") is False):
        return "error"
    if typ in FAULT_TYPES:
        return "fault"
    if typ == "decision":
        return "decision"
    if typ in OPERATOR_TYPES:
        return "operator"
    if isinstance(lvl, int) and not isinstance(lvl, bool):
        return "error" if lvl >= 4 else "warning" if lvl == 3 else "info"
    return "warning" if typ in WARNING_TYPES else "info"


def timeline_events(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The run's events in time order, each with ``category``; scheduled faults that only show
    through a decision's ``since_fault_s`` are added as ``fault`` events (``inferred: True``)."""
    events = [dict(e) for e in summary.get("events", []) if isinstance(e, Mapping)]
    known: list[float] = [float(e.get("t_s", 0.0)) for e in events if event_category(e) == "fault"]

    def is_known(t: float) -> bool:  # a fault already on the timeline within 50 ms
        return any(abs(t - k) <= 0.05 for k in known)

    extra: list[dict[str, Any]] = []
    for f in summary.get("faults", []) or []:  # an explicit schedule, if the summary carries one
        if isinstance(f, Mapping) and isinstance(f.get("t_s"), int | float) and not is_known(float(f["t_s"])):
            extra.append({"type": "fault", **dict(f), "scheduled": True})
            known.append(float(f["t_s"]))
    for e in events:
        if e.get("type") == "decision" and isinstance(e.get("since_fault_s"), int | float):
            t_f = round(float(e["t_s"]) - float(e["since_fault_s"]), 3)
            if not is_known(t_f):
                known.append(t_f)
                who = e.get("vehicle", "") if "fault" in str(e.get("cause", "")) else ""
                extra.append({"t_s": t_f, "type": "fault", "vehicle": who, "inferred": True})
    out = events + extra
    for e in out:
        e["category"] = event_category(e)
    out.sort(key=lambda e: (float(e.get("t_s", 0.0)), CATEGORY_ORDER.index(e["category"])))
    return out


def collect_warnings(
    summary: Mapping[str, Any],
    tick_ms: Sequence[float],
    lateness_ms: Sequence[float] | None = None,
    wheel_limits_radps: Mapping[str, float] | None = None,
) -> list[ReportWarning]:
    """Everything an operator should look at: limits reached, CBF fallbacks, rejected reports,
    decode errors and drops, removed vehicles, unrecovered re-assignments, error events, ticks
    over their period. ``wheel_limits_radps``: vehicle → configured wheel limit (rad/s), used when
    the summary's vehicles carry no ``wheel_limit_radps``."""
    out: list[ReportWarning] = []
    W, N = "warning", "note"
    uav = summary.get("uav") or {}
    lim = uav.get("pwm_limits")
    if isinstance(lim, Sequence) and len(lim) == 2:
        lo, hi = float(lim[0]), float(lim[1])
        tol = 1e-9 + 1e-6 * abs(hi - lo)
        if isinstance(uav.get("pwm_max_sent"), int | float) and uav["pwm_max_sent"] >= hi - tol:
            out.append(ReportWarning(W, f"Leader PWM reached its upper limit {hi:g} (motor saturation)."))
        if isinstance(uav.get("pwm_min_sent"), int | float) and uav["pwm_min_sent"] <= lo + tol:
            out.append(ReportWarning(N, f"Leader PWM reached its lower limit {lo:g} (includes idle before take-off)."))
    for name, v in (summary.get("vehicles") or {}).items():
        if not isinstance(v, Mapping):
            continue
        wmax = v.get("max_abs_wheel_radps")
        wlim = v.get("wheel_limit_radps", (wheel_limits_radps or {}).get(name))
        if isinstance(wmax, int | float) and isinstance(wlim, int | float) and wmax >= float(wlim) - 1e-9:
            out.append(
                ReportWarning(W, f"{name}: wheel setpoint reached its limit {float(wlim):g} rad/s (saturation).")
            )
        status = v.get("status")
        if status == "removed":
            out.append(ReportWarning(W, f"{name} was removed from the formation."))
        elif status == "degraded":
            out.append(ReportWarning(W, f"{name} ended the run degraded."))
    ftcc = summary.get("ftcc") or {}
    fb = ftcc.get("cbf_fallbacks")
    if isinstance(fb, int | float) and fb > 0:
        out.append(ReportWarning(W, f"Collision-avoidance CBF fell back {int(fb)} time(s) (QP infeasible or failed)."))
    rej = ftcc.get("reports_rejected") or {}
    if isinstance(rej, Mapping) and rej:
        txt = ", ".join(f"{k}: {v}" for k, v in rej.items())
        out.append(ReportWarning(W, f"Rejected fault reports ({sum(int(v) for v in rej.values())}): {txt}."))
    counters = dict(summary.get("links") or {})
    if summary.get("mocap"):
        counters["mocap"] = summary["mocap"]
    for name, c in counters.items():
        if not isinstance(c, Mapping):
            continue
        what = "mocap" if name == "mocap" else f"link {name}"
        if c.get("decode_errors"):
            out.append(ReportWarning(W, f"{what}: {c['decode_errors']} decode error(s)."))
        if c.get("dropped"):
            out.append(ReportWarning(N if name == "mocap" else W, f"{what}: {c['dropped']} message(s) dropped."))
        if c.get("bad_poses"):
            bad = c["bad_poses"]
            out.append(ReportWarning(W, f"{what}: {bad} pose(s) not finite or not unit, taken as not tracked."))
        if c.get("bad_latencies"):
            bad = c["bad_latencies"]
            out.append(ReportWarning(W, f"{what}: {bad} frame(s) with an implausible latency, taken as 0."))
        if c.get("last_error"):
            out.append(ReportWarning(W, f"{what}: last error: {c['last_error']}"))
    outliers = (summary.get("mocap") or {}).get("outliers") or {}
    if isinstance(outliers, Mapping) and any(outliers.values()):
        txt = ", ".join(f"{k}: {v}" for k, v in outliers.items() if v)
        out.append(
            ReportWarning(W, f"mocap: {sum(outliers.values())} outlier measurement(s) refused by the tracker ({txt}).")
        )
    flagged: dict[str, list[Mapping[str, Any]]] = {}
    for e in summary.get("events", []) or []:
        if not isinstance(e, Mapping):
            continue
        cat = event_category(e)
        t = _num(e.get("t_s"), 2, "s")
        if cat in ("error", "warning"):
            flagged.setdefault(str(e.get("type")), []).append(e)
        elif e.get("type") == "decision" and e.get("decision") == "reassign" and e.get("recovery_s", 0) is None:
            out.append(
                ReportWarning(
                    W,
                    f"t = {t}: the re-assignment after {e.get('vehicle')} never settled within 3 cm of the new slots.",
                )
            )
        elif e.get("type") == "stop_all" and e.get("reason") not in (None, "exit"):
            out.append(ReportWarning(W, f"t = {t}: every vehicle stopped ({e.get('reason')})."))
    for typ, evs in flagged.items():  # every one if few, else one line per type
        if len(evs) <= 3:
            for e in evs:
                keys = ("vehicle", "cause", "reason", "message")
                what = " ".join(str(x) for x in (typ, *(e.get(k) for k in keys)) if x)
                out.append(ReportWarning(W, f"t = {_num(e.get('t_s'), 2, 's')}: {what}"))
        else:
            t0, t1 = _num(evs[0].get("t_s"), 2, "s"), _num(evs[-1].get("t_s"), 2, "s")
            out.append(ReportWarning(W, f"{typ} × {len(evs)} (first at t = {t0}, last at t = {t1}); see the timeline."))
    loop = summary.get("loop") or {}
    inner = loop.get("inner_rate_hz")
    if isinstance(inner, int | float) and inner > 0 and len(tick_ms):
        period = 1000.0 / float(inner)
        a = np.asarray(tick_ms, dtype=float)
        over = int((a > period).sum())
        if over:
            out.append(
                ReportWarning(
                    W if over / a.size > 1e-3 else N,
                    f"{over} of {a.size} ticks ({100.0 * over / a.size:.2f} %) computed longer than "
                    f"the {period:g} ms period (max {a.max():.2f} ms).",
                )
            )
        if lateness_ms is not None and len(lateness_ms):
            b = np.asarray(lateness_ms, dtype=float)
            late = int((b > period).sum())
            if late:
                out.append(
                    ReportWarning(
                        W, f"{late} tick(s) started more than one period ({period:g} ms) late (max {b.max():.2f} ms)."
                    )
                )
    return out


# ---------------------------------------------------------------------- figures
def _load_figures(fig_dir: Path) -> list[_Figure]:
    if not fig_dir.is_dir():
        return []
    paths = sorted(fig_dir.glob("*.png"))
    order = {n: i for i, n in enumerate(FIGURE_CAPTIONS)}
    paths.sort(key=lambda p: (order.get(p.stem, len(order)), p.stem))
    out = []
    for p in paths:
        data = p.read_bytes()
        w, h = _png_size(data)
        out.append(_Figure(p.stem, FIGURE_CAPTIONS.get(p.stem, p.stem.replace("_", " ").capitalize()), data, w, h))
    return out


def _png_size(data: bytes) -> tuple[int, int]:
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    return 0, 0


def _reencode(fig: _Figure, scale: float) -> _Figure:
    """Palette PNG (256 colours, what matplotlib line plots need), downscaled by ``scale`` < 1."""
    from PIL import Image

    img: Any = Image.open(io.BytesIO(fig.png))
    img = img.convert("RGB")
    if scale < 0.999:
        w, h = max(1, round(img.width * scale)), max(1, round(img.height * scale))
        img = img.resize((w, h), Image.Resampling.LANCZOS)
    img = img.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    data = buf.getvalue()
    if scale >= 0.999 and len(data) >= len(fig.png):
        return fig
    return _Figure(fig.name, fig.caption, data, img.width, img.height)


def _fit_figures(figs: list[_Figure], budget_bytes: int) -> list[_Figure]:
    """Shrink the figures until their base64 fits ``budget_bytes`` (re-encode, then downscale)."""

    def size(fs: list[_Figure]) -> int:
        return sum(4 * ((len(f.png) + 2) // 3) for f in fs)

    if size(figs) <= budget_bytes:
        return figs
    try:
        out = [_reencode(f, 1.0) for f in figs]
        scale = 1.0
        while size(out) > budget_bytes and scale > 0.2:
            scale *= max(0.5, min(0.9, math.sqrt(budget_bytes / size(out))))
            out = [_reencode(f, scale) for f in figs]
        log.info("report: figures re-encoded to %d bytes (scale %.2f)", size(out), scale)
        return out
    except Exception as exc:  # Pillow missing or a broken PNG: keep the originals, warn
        log.warning("report: could not shrink figures: %s", exc)
        return figs


def _histogram_png(
    series: Sequence[tuple[Sequence[float], str, str]],
    title: str,
    xlabel: str,
    marks: Sequence[tuple[float, str, str]],
) -> bytes | None:
    """A stacked histogram (log count axis) as PNG bytes. ``series``: (values, label, colour);
    ``marks``: (x, label, colour) vertical lines."""
    data = [(np.asarray(v, dtype=float), lab, c) for v, lab, c in series]
    data = [(v[np.isfinite(v)], lab, c) for v, lab, c in data]
    data = [d for d in data if d[0].size]
    if not data:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 2.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    hi = max(float(v.max()) for v, _, _ in data)
    lo = min(0.0, *(float(v.min()) for v, _, _ in data))
    bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 101)
    ax.hist(
        [v for v, _, _ in data],
        bins=bins.tolist(),
        color=[c for _, _, c in data],
        label=[lab for _, lab, _ in data],
        stacked=True,
        edgecolor="none",
    )
    ax.set_yscale("log")
    for x, label, colour in marks:
        if math.isfinite(x):
            ax.axvline(x, color=colour, lw=1.2, ls="--", label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("ticks")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _split_control_ticks(tick_ms: Sequence[float], loop: Mapping[str, Any]) -> tuple[list[float], list[float]] | None:
    """(control ticks, inner-only ticks) when the loop runs ``inner_rate_hz / rate_hz`` > 1 inner
    ticks per control tick (the control tick is tick 0, m, 2m, …), else None."""
    rate, inner = loop.get("rate_hz"), loop.get("inner_rate_hz")
    if not isinstance(rate, int | float) or not isinstance(inner, int | float) or rate <= 0:
        return None
    m = round(float(inner) / float(rate))
    if m <= 1 or abs(m * float(rate) - float(inner)) > 1e-6 * float(inner):
        return None
    a = list(tick_ms)
    return a[::m], [x for k, x in enumerate(a) if k % m]


# ---------------------------------------------------------------------- HTML sections
_CSS = """
:root{--ok:#2e9e4f;--warn:#d99a00;--deg:#ff7300;--bad:#d61f1f;--info:#6b7280;--dec:#c2410c;--fault:#b91c1c;
--err:#7f1d1d;--bg:#f6f7f9;--card:#fff;--ink:#1f2933;--mute:#52606d;--line:#d9dee5}
*{box-sizing:border-box}body{margin:0;background:var(--bg);color:var(--ink);
font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif}
header{background:#1f2933;color:#fff;padding:18px 28px}header h1{margin:0 0 4px;font-size:22px}
header .sub{color:#cbd2d9;font-size:13px}main{max-width:1240px;margin:0 auto;padding:18px 24px 40px}
section{background:var(--card);border:1px solid var(--line);border-radius:8px;padding:14px 18px;margin:0 0 16px}
h2{font-size:17px;margin:0 0 10px}h3{font-size:14px;margin:14px 0 6px;color:var(--mute)}
table{border-collapse:collapse;width:100%;font-size:13px}th,td{border-bottom:1px solid var(--line);
padding:5px 8px;text-align:left;vertical-align:top}th{background:#eef1f5;font-weight:600}
td.n,th.n{text-align:right;font-variant-numeric:tabular-nums}
.kv{display:grid;grid-template-columns:repeat(auto-fill,minmax(180px,1fr));gap:8px}
.kv div{background:#eef1f5;border-radius:6px;padding:8px 10px;overflow-wrap:anywhere}.kv b{display:block;font-size:11px;
color:var(--mute);font-weight:600;text-transform:uppercase;letter-spacing:.03em}.kv span{font-size:16px}
.badge{display:inline-block;border-radius:10px;padding:1px 8px;font-size:12px;font-weight:600;color:#fff}
.ok{background:var(--ok)}.warn{background:var(--warn)}.deg{background:var(--deg)}.bad{background:var(--bad)}
.cat-info{background:var(--info)}.cat-decision{background:var(--dec)}.cat-fault{background:var(--fault)}
.cat-warning{background:var(--warn)}.cat-error{background:var(--err)}.cat-operator{background:#2563eb}
ul.warnings{margin:0;padding-left:0;list-style:none}ul.warnings li{padding:5px 10px;margin:3px 0;border-radius:5px}
li.warning{background:#fff4e0;border-left:4px solid var(--deg)}
li.note{background:#eef1f5;border-left:4px solid var(--info)}
.none{color:var(--ok);font-weight:600}
.figs{display:grid;grid-template-columns:repeat(auto-fill,minmax(520px,1fr));gap:14px}
figure{margin:0;border:1px solid var(--line);border-radius:6px;padding:8px;background:#fff}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{font-size:12px;color:var(--mute);margin-top:4px}
svg.tl{width:100%;height:auto;background:#fbfcfd;border:1px solid var(--line);border-radius:6px}
pre{white-space:pre-wrap;font-size:12px;background:#eef1f5;padding:10px;border-radius:6px;max-height:520px;overflow:auto}
details summary{cursor:pointer;color:var(--mute)}
@media print{body{background:#fff}section{break-inside:avoid}}
"""


def _kv(items: Sequence[tuple[str, str]]) -> str:
    return '<div class="kv">' + "".join(f"<div><b>{_e(k)}</b><span>{v}</span></div>" for k, v in items) + "</div>"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], numeric: set[int] | None = None) -> str:
    numeric = numeric or set()
    th = "".join(f'<th class="n">{_e(h)}</th>' if i in numeric else f"<th>{_e(h)}</th>" for i, h in enumerate(head))
    body = "".join(
        "<tr>"
        + "".join(f'<td class="n">{c}</td>' if i in numeric else f"<td>{c}</td>" for i, c in enumerate(r))
        + "</tr>"
        for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _status_badge(status: Any) -> str:
    return f'<span class="badge {STATUS_CLASS.get(str(status), "warn")}">{_e(status)}</span>'


def _slot_map_text(slot_map: Any) -> str:
    if not isinstance(slot_map, Mapping) or not slot_map:
        return ""
    parts = []
    for k, s in slot_map.items():
        if isinstance(s, Mapping):
            parts.append(f"{k} → {_num(s.get('distance_m'), 2)} m @ {_num(s.get('angle_deg'), 0)}°")
    return ", ".join(parts)


def _event_details(e: Mapping[str, Any]) -> str:
    """HTML details of one timeline event."""
    bits: list[str] = []
    if e.get("type") == "decision":
        bits.append(f"<b>{_e(e.get('decision', '?'))}</b>")
        if isinstance(e.get("gamma"), int | float):
            bits.append(f"γ = {float(e['gamma']):.3f}")
        if e.get("cause"):
            bits.append(f"cause {_e(e['cause'])}")
        removed = e.get("removed") or {}
        if removed:
            bits.append("removed " + _e(", ".join(f"{k} ({v})" for k, v in removed.items())))
        if e.get("slot_map"):
            bits.append("new slots: " + _e(_slot_map_text(e["slot_map"])))
        if "recovery_s" in e:
            rec = e["recovery_s"]
            bits.append(f"recovery {_num(rec, 2, 's')}" if rec is not None else "<b>not recovered</b>")
        if isinstance(e.get("since_fault_s"), int | float):
            bits.append(f"{float(e['since_fault_s']):.3f} s after the fault")
        sp = e.get("speeds_mps")
        if isinstance(sp, Mapping) and sp:
            ratios = [f"{k} ×{_num(v.get('ratio'), 2)}" for k, v in sp.items() if isinstance(v, Mapping)]
            bits.append("speed after/before: " + _e(", ".join(ratios)))
        return " · ".join(bits)
    if e.get("inferred"):
        return "actuator fault (time inferred from the decision's detection delay, since_fault_s)"
    skip = {"t_s", "type", "vehicle", "category", "level"}
    for k, v in e.items():
        if k not in skip:
            bits.append(f"{_e(k)} = {_e(json.dumps(v) if isinstance(v, dict | list) else v)}")
    return " · ".join(bits)


def _timeline_svg(events: Sequence[Mapping[str, Any]], duration_s: float) -> str:
    """An inline SVG strip: the run's time axis with one marker per event."""
    W, H, x0, x1 = 1000, 92, 40, 980
    dur = duration_s if duration_s > 0 else max([float(e.get("t_s", 0.0)) for e in events] + [1.0])
    colours = {
        "info": "#6b7280",
        "decision": "#c2410c",
        "fault": "#b91c1c",
        "warning": "#d99a00",
        "error": "#7f1d1d",
        "operator": "#2563eb",
    }
    step = next((s for s in (1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800, 3600) if dur / s <= 12), 3600)
    parts = [f'<svg class="tl" viewBox="0 0 {W} {H}" role="img" aria-label="event timeline">']
    parts.append(f'<line x1="{x0}" y1="60" x2="{x1}" y2="60" stroke="#9aa5b1" stroke-width="2"/>')
    t = 0.0
    while t <= dur + 1e-9:
        x = x0 + (x1 - x0) * t / dur
        parts.append(f'<line x1="{x:.1f}" y1="56" x2="{x:.1f}" y2="64" stroke="#9aa5b1"/>')
        parts.append(f'<text x="{x:.1f}" y="80" font-size="11" text-anchor="middle" fill="#52606d">{t:g} s</text>')
        t += step
    for i, e in enumerate(events):
        te = float(e.get("t_s", 0.0))
        x = x0 + (x1 - x0) * min(max(te / dur, 0.0), 1.0)
        c = colours.get(str(e.get("category")), "#6b7280")
        label = e.get("decision") or e.get("type")
        who = e.get("vehicle") or ""
        y = 22 if i % 2 == 0 else 38
        tip = _e(f"t = {te:.3f} s {label} {who}".strip())
        text = _e(f"{label} {who}".strip())
        parts.append(
            f"<g><title>{tip}</title>"
            f'<line x1="{x:.1f}" y1="{y + 4}" x2="{x:.1f}" y2="60" stroke="{c}" stroke-width="1.5"/>'
            f'<circle cx="{x:.1f}" cy="60" r="6" fill="{c}"/>'
            f'<text x="{x:.1f}" y="{y}" font-size="11" text-anchor="middle" fill="{c}">'
            f"{text}</text></g>"
        )
    parts.append("</svg>")
    return "".join(parts)


def _timing_table(rows: Sequence[tuple[str, Sequence[float] | None]], period_ms: float | None) -> str:
    head = ["series", "samples", "mean", "p50", "p90", "p99", "p99.9", "max"]
    if period_ms:
        head.append(f"over {period_ms:g} ms")
    body = []
    for name, values in rows:
        st = _stats(values) if values is not None else {}
        if not st:
            continue
        r = [_e(name), str(int(st["n"]))] + [f"{st[k]:.3f} ms" for k in ("mean", "p50", "p90", "p99", "p99.9", "max")]
        if period_ms:
            r.append(str(int((np.asarray(values, dtype=float) > period_ms).sum())))
        body.append(r)
    return _table(head, body, numeric=set(range(1, len(head))))


# ---------------------------------------------------------------------- the page
def render_report(
    run_dir: Path,
    summary: Mapping[str, Any],
    tick_ms: Sequence[float],
    lateness_ms: Sequence[float] | None = None,
    *,
    wheel_limits_radps: Mapping[str, float] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> str:
    """The report's HTML text (see :func:`write_report`)."""
    s = summary
    loop = s.get("loop") or {}
    inner = loop.get("inner_rate_hz")
    period_ms = 1000.0 / float(inner) if isinstance(inner, int | float) and inner > 0 else None
    events = timeline_events(s)
    warnings = collect_warnings(s, tick_ms, lateness_ms, wheel_limits_radps)
    title = f"{s.get('experiment', 'run')} — run report"

    # --- timing histograms (small, made here)
    tick_stats = _stats(tick_ms)
    late_stats = _stats(lateness_ms) if lateness_ms is not None else {}
    split = _split_control_ticks(tick_ms, loop)
    timing_rows: list[tuple[str, Sequence[float] | None]] = [("tick compute, all ticks", tick_ms)]
    if split is not None:
        timing_rows += [("· control ticks (MPC, LQR, supervisor)", split[0]), ("· inner-only ticks (SMC)", split[1])]
    timing_rows.append(("tick lateness", lateness_ms))

    def marks_for(st: Mapping[str, float]) -> list[tuple[float, str, str]]:
        m = [(st["p50"], f"p50 {st['p50']:.3f} ms", "#2e9e4f"), (st["p99"], f"p99 {st['p99']:.3f} ms", "#d99a00")]
        if period_ms and st["max"] >= 0.5 * period_ms:
            m.append((period_ms, f"period {period_ms:g} ms", "#d61f1f"))
        return m

    hist_imgs: list[tuple[str, bytes]] = []
    if tick_stats:
        series = (
            [(split[0], "control ticks", "#c2410c"), (split[1], "inner-only ticks", "#4c72b0")]
            if split is not None
            else [(tick_ms, "ticks", "#4c72b0")]
        )
        png = _histogram_png(series, "Tick compute time", "compute time per tick (ms)", marks_for(tick_stats))
        if png:
            hist_imgs.append(("Tick compute time (wall clock, from reading mocap to the last command sent)", png))
    if late_stats and lateness_ms is not None:
        png = _histogram_png(
            [(lateness_ms, "ticks", "#4c72b0")],
            "Tick lateness",
            "start of tick after its deadline (ms)",
            marks_for(late_stats),
        )
        if png:
            hist_imgs.append(("Tick lateness (how late each tick started against its schedule)", png))

    # --- figures within what is left of the size budget
    figs = _load_figures(run_dir / "figures")
    fixed = sum(4 * ((len(p) + 2) // 3) for _, p in hist_imgs) + 80_000 + 60 * len(events)
    figs = _fit_figures(figs, max(200_000, max_bytes - fixed))

    out: list[str] = []
    a = out.append
    a("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>")
    a("<meta name='viewport' content='width=device-width, initial-scale=1'>")
    a(f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>")
    generated = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    removed = [
        n for n, v in (s.get("vehicles") or {}).items() if isinstance(v, Mapping) and v.get("status") == "removed"
    ]
    a(
        f"<header><h1>{_e(s.get('experiment', 'run'))}</h1>"
        f"<div class='sub'>run report · {_e(run_dir.name)} · generated {generated}"
    )
    if removed:
        a(f" · removed: {_e(', '.join(removed))}")
    a("</div></header><main>")
    rc = s.get("recovered")
    if isinstance(rc, Mapping):  # rebuilt by `ground-station recover` after the run died
        same = "every recorded command recomputed"
        if not rc.get("replay_identical"):
            same = "COMMANDS DIFFER from the recording"
        a(
            "<section id='recovered'><h2>Rebuilt after the run died</h2><p>"
            f"{_e(rc.get('log', ''))}. {_e(rc.get('ticks_replayed', '—'))} ticks replayed up to "
            f"t = {_num(rc.get('last_tick_t_s'), 3, 's')} ({_e(same)}). Not recoverable: {_e(rc.get('lost', ''))}."
            "</p></section>"
        )

    # summary
    rtf = s.get("realtime_factor")
    a("<section id='summary'><h2>Summary</h2>")
    a(
        _kv(
            [
                ("experiment", _e(s.get("experiment", "—"))),
                ("mode", _e(s.get("mode", "—"))),
                ("seed", _e(s.get("seed", "—"))),
                ("duration", _num(s.get("duration_s"), 1, "s")),
                ("simulated / run time", _num(s.get("sim_time_s"), 2, "s")),
                ("wall time", _num(s.get("wall_time_s"), 2, "s")),
                ("real-time factor", f"{_num(rtf, 2)} ×" if rtf is not None else "—"),
                ("control / inner rate", f"{_num(loop.get('rate_hz'), 0)} / {_num(inner, 0)} Hz"),
                ("ticks", _num(loop.get("ticks"))),
                ("min ground separation", _num(s.get("min_ground_separation_m"), 3, "m")),
                ("decisions", str(sum(1 for e in events if e["category"] == "decision"))),
                ("warnings", str(sum(1 for w in warnings if w.level == "warning"))),
            ]
        )
    )
    a("</section>")

    # warnings
    a("<section id='warnings'><h2>Warnings</h2>")
    if warnings:
        a("<ul class='warnings'>" + "".join(f"<li class='{w.level}'>{_e(w.text)}</li>" for w in warnings) + "</ul>")
    else:
        a("<p class='none'>No warnings: no limit reached, no rejected report, no decode error, no late tick.</p>")
    a("</section>")

    # timeline
    a("<section id='timeline'><h2>Event timeline</h2>")
    a(_timeline_svg(events, float(s.get("sim_time_s") or s.get("duration_s") or 0.0)))
    rows = [
        [
            _num(e.get("t_s"), 3),
            f"<span class='badge cat-{_e(e['category'])}'>{_e(e['category'])}</span>",
            _e(e.get("type", "")),
            _e(e.get("vehicle", "")),
            _event_details(e),
        ]
        for e in events
    ]
    a(_table(["t (s)", "category", "type", "vehicle", "details"], rows, numeric={0}) if rows else "<p>No events.</p>")
    a("</section>")

    # vehicles
    links = s.get("links") or {}
    vrows = []
    for name, v in (s.get("vehicles") or {}).items():
        if not isinstance(v, Mapping):
            continue
        p = v.get("final_pose") or {}
        pose = ", ".join(f"{k.split('_')[0]} {_num(val, 3)}" for k, val in p.items())
        wl = v.get("wheel_limit_radps", (wheel_limits_radps or {}).get(name))
        wmax = _num(v.get("max_abs_wheel_radps"), 2)
        if wl is not None and v.get("max_abs_wheel_radps") is not None:
            wmax += f" / {float(wl):g}"
        lk = links.get(name) or {}
        vrows.append(
            [
                _e(name),
                _e(v.get("kind", "")),
                _status_badge(v.get("status", "?")),
                _e(pose),
                wmax,
                _num(lk.get("sent")),
                _num(lk.get("received")),
                _num(lk.get("dropped")),
                _num(lk.get("decode_errors")),
            ]
        )
    a("<section id='vehicles'><h2>Vehicles</h2>")
    a(
        _table(
            [
                "vehicle",
                "kind",
                "status",
                "final pose (m, deg)",
                "max |wheel| (rad/s)",
                "sent",
                "received",
                "dropped",
                "decode errors",
            ],
            vrows,
            numeric={4, 5, 6, 7, 8},
        )
    )
    uav = s.get("uav") or {}
    if uav:
        lim = uav.get("pwm_limits") or [None, None]
        a(
            "<h3>Leader</h3>"
            + _kv(
                [
                    ("max altitude error after take-off", _num(uav.get("max_altitude_error_m_after_takeoff"), 4, "m")),
                    (
                        "PWM sent (min … max)",
                        f"{_num(uav.get('pwm_min_sent'), 4)} … {_num(uav.get('pwm_max_sent'), 4)}",
                    ),
                    ("PWM limits", f"{_num(lim[0], 4)} … {_num(lim[1], 4)}"),
                ]
            )
        )
    a("</section>")

    # formation
    frows = []
    for name, f in (s.get("formation") or {}).items():
        if not isinstance(f, Mapping):
            continue
        slot = f.get("slot") or {}
        slot_txt = f"{_num(slot.get('distance_m'), 2)} m @ {_num(slot.get('angle_deg'), 1)}°" if slot else "—"
        frows.append(
            [
                _e(name),
                _status_badge(f.get("status", "active")),
                slot_txt,
                _num(f.get("final_distance_m"), 3),
                _num(f.get("final_angle_deg"), 2),
                _num(f.get("rms_error_m"), 4),
                _num(f.get("max_error_m_last_window"), 4),
                _num(f.get("max_angle_error_deg_last_window"), 2),
            ]
        )
    a("<section id='formation'><h2>Formation</h2>")
    a(
        _table(
            [
                "follower",
                "status",
                "final slot",
                "final distance (m)",
                "final angle (°)",
                "RMS slot error, last window (m)",
                "max slot error, last window (m)",
                "max angle error, last window (°)",
            ],
            frows,
            numeric={3, 4, 5, 6, 7},
        )
        if frows
        else "<p>No followers.</p>"
    )
    a("</section>")

    # figures
    a("<section id='figures'><h2>Figures</h2>")
    if figs:
        a("<div class='figs'>")
        for fg in figs:
            dims = f" width='{fg.width_px}' height='{fg.height_px}'" if fg.width_px else ""
            a(
                f"<figure id='fig-{_e(fg.name)}'><img alt='{_e(fg.caption)}' src='{_data_uri(fg.png)}'{dims}>"
                f"<figcaption>{_e(fg.caption)}</figcaption></figure>"
            )
        a("</div>")
    else:
        a("<p>No figures in this run directory (outputs.figures off?).</p>")
    a("</section>")

    # timing
    a("<section id='timing'><h2>Loop timing</h2>")
    a(_timing_table(timing_rows, period_ms))
    if hist_imgs:
        a("<div class='figs'>")
        for cap, png in hist_imgs:
            a(
                f"<figure class='hist'><img alt='{_e(cap)}' src='{_data_uri(png)}'>"
                f"<figcaption>{_e(cap)}</figcaption></figure>"
            )
        a("</div>")
    if not lateness_ms:
        a("<p><small>No lateness samples were recorded for this run (lockstep runs have none).</small></p>")
    a("</section>")

    # links, mocap, FTCC counters
    crow = []
    counters = dict(links)
    if s.get("mocap"):
        counters["mocap"] = s["mocap"]
    for name, c in counters.items():
        if isinstance(c, Mapping):
            crow.append(
                [
                    _e(name),
                    _num(c.get("sent")),
                    _num(c.get("received")),
                    _num(c.get("dropped")),
                    _num(c.get("decode_errors")),
                    _e(c.get("last_error") or ""),
                ]
            )
    a("<section id='counters'><h2>Links and motion capture</h2>")
    a(_table(["link", "sent", "received", "dropped", "decode errors", "last error"], crow, numeric={1, 2, 3, 4}))
    ftcc = s.get("ftcc") or {}
    if ftcc:
        rp = ftcc.get("replanner") or {}
        rej = ftcc.get("reports_rejected") or {}
        items = [
            ("fault reports received", _num(ftcc.get("reports_received"))),
            ("valid", _num(ftcc.get("reports_valid"))),
            ("rejected", _e(", ".join(f"{k}: {v}" for k, v in rej.items()) or "0")),
            ("re-planner", f"{_e(rp.get('mode', '—'))}, γ = {_num(rp.get('gamma'), 3)}"),
        ]
        if "cbf_fallbacks" in ftcc:
            items.append(("CBF fallbacks", _num(ftcc.get("cbf_fallbacks"))))
        a("<h3>Fault tolerance</h3>" + _kv(items))
    a("</section>")

    a("<section id='raw'><details><summary>summary.json</summary><pre>")
    a(_e(json.dumps(s, indent=2, default=str)))
    a("</pre></details></section>")
    a("</main></body></html>\n")
    return "".join(out)


def write_report(
    run_dir: Path,
    summary: Mapping[str, Any],
    tick_ms: Sequence[float],
    lateness_ms: Sequence[float] | None = None,
    *,
    wheel_limits_radps: Mapping[str, float] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Path:
    """Write ``run_dir/report.html`` and return its path.

    ``summary``: the dict written to ``summary.json``; ``tick_ms``: compute time of every tick (ms);
    ``lateness_ms``: how late each tick started (ms), real-time runs only; ``wheel_limits_radps``:
    vehicle → configured wheel limit (rad/s), to flag saturation when the summary does not carry
    ``wheel_limit_radps``; ``max_bytes``: size budget of the page (figures are shrunk to fit)."""
    run_dir = Path(run_dir)
    text = render_report(
        run_dir, summary, tick_ms, lateness_ms, wheel_limits_radps=wheel_limits_radps, max_bytes=max_bytes
    )
    path = run_dir / REPORT_NAME
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    size = path.stat().st_size
    if size > max_bytes:
        log.warning("report: %s is %d bytes, over the %d budget", path, size, max_bytes)
    log.info("report: %s (%d bytes)", path, size)
    return path
