"""The operator takes a removed robot back into the team: ``ground-station ctl rejoin VEHICLE``.

A follower is removed for good by the supervisor (a severe fault, a silent link, a lost rigid body,
the geofence, a flat battery); once the cause is gone — the link is back, the robot was carried
inside the fence, its battery changed — the operator may ask for it back. The request is refused,
with the reason, unless the robot is removed, heard on its link, tracked by the mocap, inside the
fence, its battery above its warning and its last FDD report nominal, and the mission goes on. Then
the vehicle is asked to arm (which lifts its latched stop; repeated every 0.25 s until it answers,
3 s at most: the same handshake as the start of a real-time run); once it has, the supervisor takes
it back (:func:`ground_station.ftcc.supervisor.readmit`: nominal, the team re-assigned to the shape
for its new size) and its stops end. Events: ``rejoin_requested``, then a ``rejoin`` decision, or
``rejoin_refused`` / ``rejoin_failed`` (level 3) with the reason.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.base import DriverError

from .arming import ARM_TIMEOUT_S, RESEND_S


def why_not(runner: Any, name: str, now: float) -> str | None:
    """Why ``name`` cannot rejoin now (None: it can)."""
    coord = runner.coord
    st = coord.settings
    if name not in runner.fnames:
        return "not a follower"
    if not coord.enabled:
        return "the FTCC is off (there is no team to rejoin)"
    status = coord.status(name)
    if status != "removed":
        return f"not removed (it is {status})"
    if name in runner.rejoining:
        return "already rejoining"
    if runner.aborted or runner.landing_since is not None or coord.state.aborted:
        return "the mission is ending"
    link_age = coord.link_ages(now).get(name, np.inf)
    if link_age > st.link_timeout_s:
        return f"its link is silent (last heard {link_age:.1f} s ago)"
    body = runner.body_of[name]
    mocap_age = float(runner.tracker.ages(now)[runner.tracker.index[body]])
    if mocap_age > st.mocap_hold_s:
        return f"its rigid body is not tracked (last seen {mocap_age:.2f} s ago)"
    e = runner.tracker.estimate(body, now)
    if runner.fence is not None and (why := runner.fence.breach(e.pos_m[0], e.pos_m[1])) is not None:
        return f"it is outside the geofence ({why})"
    if runner.battery is not None and (b := runner.battery.state.get(name)) is not None:
        lim = runner.battery.limits[name]
        if b.last_v < lim.warn_v:
            return f"its battery is at {b.last_v:.2f} V (below its warning {lim.warn_v:g} V)"
    gamma = coord.actuator_gamma.get(name)
    if gamma is not None and max(gamma) > st.nominal_gamma_max:
        return f"its last FDD report says γ = {max(gamma):.2f} (healthy is ≤ {st.nominal_gamma_max:g})"
    return None


def request(runner: Any, name: str, now: float) -> None:
    """The operator's ``rejoin NAME``: refused with the reason, or the vehicle asked to arm."""
    why = why_not(runner, name, now)
    if why is not None:
        runner.log.event(now, "rejoin_refused", name, level=3, reason=why)
        return
    runner.log.event(now, "rejoin_requested", name, level=3)
    if runner.shadow:  # nothing is sent in shadow mode: taken back at once
        readmit(runner, name, now)
        return
    runner.rejoining[name] = (now, -np.inf)
    _ask_to_arm(runner, name, now)  # forgets any earlier answer (the start's): only a new one counts


def progress(runner: Any, now: float) -> None:
    """Each control tick: the arm requests of the robots rejoining, resent until answered; an
    answer armed → taken back; refused, or none within 3 s → ``rejoin_failed``."""
    for name, (t0, last_sent) in list(runner.rejoining.items()):
        ack = runner.transports[name].arm_ack  # None until the vehicle answers the latest request
        if ack is not None:
            del runner.rejoining[name]
            if ack.armed and ack.accepted:
                readmit(runner, name, now)
            else:
                runner.log.event(now, "rejoin_failed", name, level=3, reason="the vehicle refused to arm")
            continue
        if now - t0 > ARM_TIMEOUT_S:
            del runner.rejoining[name]
            runner.log.event(now, "rejoin_failed", name, level=3, reason=f"no answer within {ARM_TIMEOUT_S:g} s")
            continue
        if now - last_sent >= RESEND_S - 1e-9:
            _ask_to_arm(runner, name, now)


def _ask_to_arm(runner: Any, name: str, now: float) -> None:
    t0, _ = runner.rejoining[name]
    try:
        runner.transports[name].arm(True, now, runner._next_seq())
    except (DriverError, OSError) as exc:
        del runner.rejoining[name]
        runner.log.event(now, "rejoin_failed", name, level=3, reason=f"arm request failed: {exc}")
        return
    runner.rejoining[name] = (t0, now)


def readmit(runner: Any, name: str, now: float) -> None:
    """The supervisor takes ``name`` back; its stops end, its controller starts from rest."""
    pos, _vel, _heading = runner.tracker.planar(runner._follower_ids)
    lead = runner._leader_estimate(now)
    d = runner.coord.readmit(name, now, pos, (lead.pos_m[0], lead.pos_m[1], lead.euler_rad[2]))
    runner._apply_decision(d, now)
    runner._rejoined(name, now)
