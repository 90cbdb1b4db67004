"""Arm and disarm the fleet: real-time runs arm every vehicle after preflight and disarm them after
the landing (the sequence is arm, take off, run the experiment, land, stop, disarm).

:func:`arm_vehicles` sends the request through each vehicle's transport
(:meth:`drivers.base.Transport.arm`: MAVLink ``MAV_CMD_COMPONENT_ARM_DISARM``, CAN ``FTCC_Arm``,
Zenoh/loopback wire type 4), repeats it every :data:`RESEND_S` to the vehicles that have not answered,
and polls every link until each vehicle has answered or :data:`ARM_TIMEOUT_S` has passed on the run's
clock. Arming is all or nothing: if one vehicle does not
acknowledge (no answer, refused, send failed), :class:`ArmRefused` is raised and the run does not
start (its exit path stops and disarms every vehicle). Disarming never raises: what did not disarm
is an event (a UAV in the air refuses, it must land first). Lockstep runs never arm (their simulated
vehicles start armed), and shadow runs send nothing, so they never arm either.
"""

from __future__ import annotations

from typing import Any

from drivers.base import DriverError, Transport

ARM_TIMEOUT_S = 3.0
"""How long every vehicle has to acknowledge an arm or disarm request (s, run clock)."""
RESEND_S = 0.25
"""An unanswered request is sent again this often (a link may drop the first one: a Zenoh put before
the vehicle's subscription is matched is lost); vehicles answer a repeated request the same way."""
POLL_PERIOD_S = 0.005


class ArmRefused(RuntimeError):
    """Not every vehicle acknowledged the arm request; the text names each vehicle's answer."""


def request(
    transports: dict[str, Transport], armed: bool, clock: Any, timeout_s: float = ARM_TIMEOUT_S, seq: int = 0
) -> dict[str, str]:
    """Ask every vehicle (open transport) to arm or disarm and wait for the answers.

    Returns vehicle → outcome: ``armed``/``disarmed`` (acknowledged), ``refused (still armed)`` or
    ``refused (still disarmed)``, ``no answer within T s``, ``link not open`` or ``send failed: …``.
    Reports that arrive meanwhile are drained and dropped (nothing runs before the start, as in
    preflight)."""
    pending: dict[str, Transport] = {}
    out: dict[str, str] = {}
    t0 = clock.now()
    for name, tr in transports.items():
        if tr.is_open:
            pending[name] = tr
        else:
            out[name] = "link not open"
    next_send = t0
    while pending:
        if clock.now() >= next_send:
            for name, tr in list(pending.items()):
                try:
                    tr.arm(armed, clock.now(), seq)
                except (DriverError, OSError) as exc:
                    out[name] = f"send failed: {exc}"
                    del pending[name]
            next_send = clock.now() + RESEND_S
        for name, tr in list(pending.items()):
            try:
                tr.poll()
            except (DriverError, OSError) as exc:
                out[name] = f"poll failed: {exc}"
                del pending[name]
                continue
            ack = tr.arm_ack
            if ack is not None:
                state = "armed" if ack.armed else "disarmed"
                out[name] = state if ack.armed == armed else f"refused (still {state})"
                del pending[name]
        if not pending or clock.now() - t0 >= timeout_s:
            break
        clock.sleep_until(clock.now() + POLL_PERIOD_S)
    for name in pending:
        out[name] = f"no answer within {timeout_s:g} s"
    return {name: out[name] for name in transports if name in out}


def arm_vehicles(runner: Any, armed: bool) -> dict[str, str]:
    """Arm (after preflight; raises :class:`ArmRefused` unless every vehicle armed) or disarm (after
    the landing and the stops; only the vehicles that were asked to arm) the runner's vehicles, with
    an ``armed``/``arm_refused``/``disarmed`` event."""
    want = "armed" if armed else "disarmed"
    transports: dict[str, Transport] = runner.transports
    if not armed:
        transports = {n: tr for n, tr in transports.items() if tr.arm_requested}
        if not transports:
            return {}
    outcome = request(transports, armed, runner.clock, seq=runner._next_seq())
    bad = {n: o for n, o in outcome.items() if o != want}
    t = runner.clock.now()
    if armed and bad:
        runner.log.event(t, "arm_refused", level=4, vehicles=outcome)
        raise ArmRefused(
            "arming refused: "
            + ", ".join(f"{n}: {o}" for n, o in bad.items())
            + " — the experiment did not start; every vehicle was told to stop and disarm"
        )
    runner.log.event(t, want, level=3 if bad else 2, vehicles=outcome)
    return outcome
