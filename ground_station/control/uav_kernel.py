"""Compiled inner loop of the leader-quadrotor controller (:func:`ground_station.control.uav.inner_step`).

:func:`inner` is the inner loop's arithmetic written once (numba): the altitude SMC with its
conditional integral, the yaw and attitude SMCs, Eq. 3 inverted, the fit into the PWM range, the
motor-lag compensation and the controller's motor model. It is the plain-float update it replaced
operation for operation (numba keeps IEEE double semantics without ``fastmath``: no reassociation, no
fused multiply-add, the same libm ``cos``/``exp``, Python's float ``%``; ``max``/``min`` and the clamps
are spelled out so that NaN goes where the interpreter sent it), so runs give the same bits.

:func:`clamp` and :func:`mix` are plain functions, compiled into :func:`inner` and interpreted where
the Python side of the controller needs them (the outer loop, :func:`ground_station.control.uav.mix`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

INNER_PARAMS = (
    "mass_kg",
    "gravity_mps2",
    "jxx_kgm2",
    "jyy_kgm2",
    "jzz_kgm2",
    "arm_m",
    "k_thrust_n",
    "k_yaw_nm",
    "motor_bw_radps",
    "pwm_min",
    "pwm_max",
)
"""The fields of :class:`ground_station.params.QuadrotorParams` that :func:`inner` reads, in the order of
its design constants ``c``."""

INNER_GAINS = (
    "altitude.lam_ps",
    "altitude.k",
    "altitude.boundary",
    "altitude_ki_ps2",
    "altitude_integral_max_ms",
    "altitude_integral_band_m",
    "altitude_integral_rate_mps",
    "yaw.lam_ps",
    "yaw.k",
    "yaw.boundary",
    "attitude.lam_ps",
    "attitude.k",
    "attitude.boundary",
    "vertical_acc_min_mps2",
    "vertical_acc_max_mps2",
    "min_tilt_cos",
    "motor_tc_s",
)
"""The fields of :class:`ground_station.control.uav.UavGains` (dotted: of an :class:`SmcGains` channel)
that :func:`inner` reads, in the order of its design constants ``c``, after :data:`INNER_PARAMS`."""

Pwm4 = tuple[float, float, float, float]


def clamp(x: float, lo: float, hi: float) -> float:
    """``x`` clamped to ``[lo, hi]``, NaN → ``lo``."""
    if not x >= lo:  # also catches NaN
        return lo
    return hi if x > hi else x


def mix(k_yaw_nm: float, arm_m: float, uz_n: float, uphi_nm: float, utheta_nm: float, upsi: float) -> Pwm4:
    """Eq. 3 inverted: thrusts (F1, F2, F3, F4) [N] giving (Uz [N], Uφ [N·m], Uθ [N·m], Uψ) exactly,
    with the yaw coefficient ``k_yaw_nm`` and the arm length ``arm_m`` [m]."""
    a = 0.5 * (uz_n + upsi / k_yaw_nm)
    b = 0.5 * (uz_n - upsi / k_yaw_nm)
    dth = utheta_nm / arm_m
    dph = uphi_nm / arm_m
    return (0.5 * (a + dth), 0.5 * (a - dth), 0.5 * (b + dph), 0.5 * (b - dph))


_clamp = njit(cache=True)(clamp)
_mix = njit(cache=True)(mix)


@njit(cache=True)
def _sat(x: float) -> float:  # pragma: no cover - compiled
    """Saturated sign: x clipped to [−1, 1]."""
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)


@njit(cache=True)
def _cos(x: float) -> float:  # pragma: no cover - compiled
    """cos, with ``math.nan`` for ±inf (as the interpreted controller had it: libm's cos gives −NaN)."""
    return math.cos(x) if math.isfinite(x) else math.nan


@njit(cache=True)
def _smc(  # pragma: no cover - compiled
    e: float, e_dot: float, ff: float, lam: float, k: float, boundary: float, extra: float
) -> float:
    """Commanded second derivative ``ff − λ ė − k sat(s/Φ)`` with ``s = ė + λ e + extra``."""
    s = e_dot + lam * e + extra
    return ff - lam * e_dot - k * _sat(s / boundary)


@njit(cache=True)
def _top(a: float, b: float, c: float, d: float) -> float:  # pragma: no cover - compiled
    """The largest of four, as Python's ``max``: the first of equal ones (−0.0 and 0.0 stay apart)."""
    m = a
    if b > m:
        m = b
    if c > m:
        m = c
    if d > m:
        m = d
    return m


@njit(cache=True)
def _bottom(a: float, b: float, c: float, d: float) -> float:  # pragma: no cover - compiled
    """The smallest of four, as Python's ``min``: the first of equal ones."""
    m = a
    if b < m:
        m = b
    if c < m:
        m = c
    if d < m:
        m = d
    return m


@njit(cache=True)
def _fit_levels(  # pragma: no cover - compiled
    v0: float, v1: float, v2: float, v3: float, lo: float, hi: float
) -> Pwm4:
    """Fit desired motor levels into [lo, hi] keeping the torques' priority.

    If the spread of the four levels exceeds the range, their differences from the mean (the
    torques) are scaled down uniformly; then all four are shifted together (collective thrust
    sacrificed before attitude). Non-finite levels become ``lo``.
    """
    w0 = v0 if math.isfinite(v0) else lo
    w1 = v1 if math.isfinite(v1) else lo
    w2 = v2 if math.isfinite(v2) else lo
    w3 = v3 if math.isfinite(v3) else lo
    top, bot = _top(w0, w1, w2, w3), _bottom(w0, w1, w2, w3)
    if top <= hi and bot >= lo:
        return (w0, w1, w2, w3)
    mean = 0.25 * (w0 + w1 + w2 + w3)
    spread = top - bot
    if spread > hi - lo:
        scale = (hi - lo) / spread
        w0 = mean + (w0 - mean) * scale
        w1 = mean + (w1 - mean) * scale
        w2 = mean + (w2 - mean) * scale
        w3 = mean + (w3 - mean) * scale
        top, bot = _top(w0, w1, w2, w3), _bottom(w0, w1, w2, w3)
    shift = hi - top if top > hi else (lo - bot if bot < lo else 0.0)
    return (
        _clamp(w0 + shift, lo, hi),
        _clamp(w1 + shift, lo, hi),
        _clamp(w2 + shift, lo, hi),
        _clamp(w3 + shift, lo, hi),
    )


@njit(cache=True)
def inner(  # pragma: no cover - compiled
    c: np.ndarray,
    h: float,
    roll_des: float,
    pitch_des: float,
    vm0: float,
    vm1: float,
    vm2: float,
    vm3: float,
    integ0: float,
    phi: float,
    theta: float,
    psi: float,
    dphi: float,
    dtheta: float,
    dpsi: float,
    z: float,
    vz: float,
    z_ref: float,
    vz_ref: float,
    az_ref: float,
    yaw_ref: float,
    yaw_rate_ref: float,
) -> tuple[Pwm4, Pwm4, float, tuple[float, float, float, float]]:
    """One inner step (see :func:`ground_station.control.uav.inner_step`) of period ``h`` [s].

    ``c`` holds the design constants, :data:`INNER_PARAMS` then :data:`INNER_GAINS`; the other arguments are the
    controller state (desired roll and pitch [rad], motor model v̂ [PWM units], altitude integral
    [m·s]), the estimate (Euler angles [rad], their rates [rad/s], height [m], vertical speed [m/s])
    and the reference (height [m], vertical speed [m/s] and acceleration [m/s²], yaw [rad], yaw rate
    [rad/s]). Returns the PWM command, the new motor model, the new altitude integral (the old one if
    the new is not finite) and (Uz, Uφ, Uθ, Uψ).
    """
    mass, gravity, jxx, jyy, jzz, arm = c[0], c[1], c[2], c[3], c[4], c[5]
    k_thrust, k_yaw, motor_bw, lo, hi = c[6], c[7], c[8], c[9], c[10]
    a_lam, a_k, a_phi, ki, i_max, i_band, i_rate = c[11], c[12], c[13], c[14], c[15], c[16], c[17]
    y_lam, y_k, y_phi, t_lam, t_k, t_phi = c[18], c[19], c[20], c[21], c[22], c[23]
    acc_min, acc_max, min_tilt_cos, motor_tc = c[24], c[25], c[26], c[27]

    # -- altitude (conditional integration: near the setpoint and inside the boundary layer, clamped)
    ez = z - z_ref
    ez_dot = vz - vz_ref
    integ = integ0
    s_z = ez_dot + a_lam * ez + ki * integ
    integrating = ki > 0.0 and abs(ez) < i_band and abs(ez_dot) < i_rate and abs(s_z) < a_phi
    if integrating:
        integ = _clamp(integ + ez * h, -i_max, i_max)
    # ṡ = ë + λ ė + λ_i İ = −k sat(s/Φ), with İ = e while integrating, else 0
    zdd = _smc(ez, ez_dot, az_ref, a_lam, a_k, a_phi, ki * integ) - (ki * ez if integrating else 0.0)
    zdd = _clamp(zdd, acc_min, acc_max) if math.isfinite(zdd) else math.nan
    cc = _cos(phi) * _cos(theta)
    tilt = min_tilt_cos if min_tilt_cos > cc else cc  # Python's max(cc, min_tilt_cos): NaN stays NaN
    uz = mass * (gravity + zdd) / tilt

    # -- yaw and attitude
    e_psi = (psi - yaw_ref + math.pi) % (2.0 * math.pi) - math.pi  # wrapped to [−π, π)
    upsi = jzz * _smc(e_psi, dpsi - yaw_rate_ref, 0.0, y_lam, y_k, y_phi, 0.0)
    uphi = jxx * _smc(phi - roll_des, dphi, 0.0, t_lam, t_k, t_phi, 0.0)
    utheta = jyy * _smc(theta - pitch_des, dtheta, 0.0, t_lam, t_k, t_phi, 0.0)

    # -- Eq. 3 inverted, motor model F = K v, fit into the PWM range
    f0, f1, f2, f3 = _mix(k_yaw, arm, uz, uphi, utheta, upsi)
    d0, d1, d2, d3 = _fit_levels(f0 / k_thrust, f1 / k_thrust, f2 / k_thrust, f3 / k_thrust, lo, hi)

    # -- motor-lag compensation and exact (ZOH) update of the controller's motor model
    decay = math.exp(-motor_bw * h)
    gain = (1.0 - math.exp(-h / motor_tc)) / (1.0 - decay) if motor_tc > 0.0 else 1.0 / (1.0 - decay)
    p0 = _clamp(vm0 + (d0 - vm0) * gain, lo, hi)
    p1 = _clamp(vm1 + (d1 - vm1) * gain, lo, hi)
    p2 = _clamp(vm2 + (d2 - vm2) * gain, lo, hi)
    p3 = _clamp(vm3 + (d3 - vm3) * gain, lo, hi)
    m0 = _clamp(p0 + (vm0 - p0) * decay, lo, hi)
    m1 = _clamp(p1 + (vm1 - p1) * decay, lo, hi)
    m2 = _clamp(p2 + (vm2 - p2) * decay, lo, hi)
    m3 = _clamp(p3 + (vm3 - p3) * decay, lo, hi)
    return (p0, p1, p2, p3), (m0, m1, m2, m3), integ if math.isfinite(integ) else integ0, (uz, uphi, utheta, upsi)


def warm_up() -> None:
    """Call :func:`inner` once with the argument types :func:`ground_station.control.uav.inner_step` passes
    (numba compiles it, or loads it from its cache, before a run's loop)."""
    c = np.ones(len(INNER_PARAMS) + len(INNER_GAINS))
    c.flags.writeable = False  # as UavDesign.inner_constants
    inner(c, 0.005, *(0.0,) * 20)
