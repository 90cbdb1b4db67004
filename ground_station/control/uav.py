"""Leader-quadrotor controller (paper §2.4): SMC for altitude, yaw and attitude, LQR for x/y.

Structure (paper Fig. 3, Eqs. 8–9), as pure functions of explicit state:

* :func:`outer_step` (50–100 Hz): an LQR on the x and y double integrators gives a desired horizontal
  acceleration (plus the reference's feed-forward), which the current yaw and the nominal thrust turn
  into desired roll and pitch (inverting Eq. 9), clipped to a tilt limit.
* :func:`inner_step` (200–500 Hz, an integer multiple of the outer rate): sliding-mode controllers for
  altitude (U1 = Uz with cosθ cosφ compensation and gravity feed-forward), yaw (U4 = Uψ) and roll /
  pitch tracking the outer loop's angles (U2 = Uφ, U3 = Uθ); Eq. 3 inverted to four thrusts F_i, then
  through the motor model (Eq. 4, F = K v, v̇ = ω_m (u − v)) to PWM, with lag compensation.

Every SMC channel uses the sliding surface ``s = ė + λ e`` and the reaching law
``ṡ = −k sat(s / Φ)`` (a saturated sign over a boundary layer of width Φ, so no chattering). The
commanded second derivative of the channel is therefore ``ÿ_cmd = ÿ_ref − λ ė − k sat(s/Φ)``; inside
the boundary layer this is the linear law ``−(λ + k/Φ) ė − (λ k/Φ) e`` (natural frequency
``√(λ k/Φ)``, damping ``(λ + k/Φ) / (2√(λ k/Φ))``), outside it the correction is bounded by ``k``.
Altitude may add a conditionally-integrated term ``λ_i ∫e`` to the surface (model-error rejection).

Motor-lag compensation: the controller carries its own model ``v̂_i`` of the four motor levels and,
each inner step, commands ``u = v̂ + (v_des − v̂)·(1 − e^{−dt/τ_c}) / (1 − e^{−ω_m dt})``, which makes
the modelled level approach the wanted level ``v_des`` with time constant ``τ_c`` instead of the
motor's ``1/ω_m`` (67 ms). ``v̂`` is then advanced exactly (zero-order hold) with the *clamped* command,
so saturation never winds it up.

Motor numbering and signs follow Eq. 3: motors 1/2 make pitch (Uθ = L (F1 − F2)), 3/4 make roll
(Uφ = L (F3 − F4)), pair 1+2 against 3+4 makes yaw (Uψ = K_yaw (F1 + F2 − F3 − F4)).

Angles are ZYX Euler (roll φ, pitch θ, yaw ψ) [rad]; positions in the world frame (z up) [m].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ground_station.params import QuadrotorParams

Vec3 = tuple[float, float, float]
Pwm4 = tuple[float, float, float, float]


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True, slots=True)
class SmcGains:
    """One sliding-mode channel: surface ``s = ė + λ e``, reaching law ``ṡ = −k sat(s/Φ)``.

    :param lam_ps: surface slope λ [1/s].
    :param k: reaching gain, the bound of the robust correction [channel units/s², e.g. m/s² or rad/s²].
    :param boundary: boundary-layer width Φ [channel units/s, e.g. m/s or rad/s].
    """

    lam_ps: float
    k: float
    boundary: float


@dataclass(frozen=True, slots=True)
class UavGains:
    """Gains of the UAV controller; the defaults suit the default :class:`QuadrotorParams` (Qball-X4).

    Inside the boundary layers the defaults are equivalent to linear loops: altitude s² + 6 s + 8
    (poles −2, −4: ω_n ≈ 2.8 rad/s, ζ ≈ 1.06), with the integral term (near the setpoint) poles −4, −1,
    −1; yaw ω_n = 4 rad/s, ζ = 1; roll/pitch ω_n = 10 rad/s, ζ = 1 (both poles at −λ).
    The x/y LQR (Q = diag(4, 1), R = 1, continuous) gives k_pos = 2 (m/s²)/m, k_vel = √5 (m/s²)/(m/s),
    i.e. ω_n ≈ 1.4 rad/s, ζ ≈ 0.79; at 50 Hz the discrete gain is within 3 % of it.
    """

    altitude: SmcGains = field(default_factory=lambda: SmcGains(lam_ps=2.0, k=4.0, boundary=1.0))
    altitude_ki_ps2: float = 1.0
    """Slope λ_i [1/s²] of the altitude surface's integral term s = ė + λ e + λ_i ∫e (0 disables it).

    On the surface the error obeys ë + λ ė + λ_i e = 0 (for ∫e); λ_i = λ²/4 makes it critically damped.
    """
    altitude_integral_max_ms: float = 0.5
    """Clamp of the altitude integral ∫e [m·s]."""
    altitude_integral_band_m: float = 0.3
    """The integral runs only while |z − z_ref| is below this [m] ..."""
    altitude_integral_rate_mps: float = 0.2
    """... and |ż − ż_ref| below this [m/s], and inside the boundary layer (no wind-up in manoeuvres)."""
    yaw: SmcGains = field(default_factory=lambda: SmcGains(lam_ps=4.0, k=4.0, boundary=1.0))
    attitude: SmcGains = field(default_factory=lambda: SmcGains(lam_ps=10.0, k=20.0, boundary=2.0))
    """Roll and pitch (same gains for both)."""
    lqr_q_pos: float = 4.0
    """LQR state weight on the x/y position error [1/m²]."""
    lqr_q_vel: float = 1.0
    """LQR state weight on the x/y velocity error [s²/m²]."""
    lqr_r: float = 1.0
    """LQR input weight on the x/y acceleration [s⁴/m²]."""
    max_tilt_rad: float = 0.25
    """Limit of the desired roll and pitch from the outer loop [rad]."""
    vertical_acc_min_mps2: float = -5.0
    """Lower bound of the commanded vertical acceleration [m/s²] (> −g keeps some thrust)."""
    vertical_acc_max_mps2: float = 6.0
    """Upper bound of the commanded vertical acceleration [m/s²]."""
    min_tilt_cos: float = 0.5
    """Lower bound of cosθ cosφ in the thrust compensation (no thrust blow-up at large tilt)."""
    motor_tc_s: float = 0.02
    """Closed-loop time constant τ_c [s] wanted from the lag-compensated motors (≥ 0; 0 = deadbeat)."""


@dataclass(frozen=True, slots=True)
class UavDesign:
    """Everything fixed for a run: plant model, gains, rates and the LQR gain (make with :func:`design`).

    :param lqr_k: outer-loop gain ``(k_pos [1/s²], k_vel [1/s])``: a = a_ref − k_pos e_p − k_vel e_v.
    """

    params: QuadrotorParams
    gains: UavGains
    outer_dt_s: float
    inner_dt_s: float
    lqr_k: tuple[float, float]

    @property
    def inner_per_outer(self) -> int:
        """Number of inner steps per outer step."""
        return round(self.outer_dt_s / self.inner_dt_s)


# --------------------------------------------------------------------------- signals


@dataclass(frozen=True, slots=True)
class UavEstimate:
    """What the controller knows of the vehicle (world frame; ZYX Euler angles).

    ``euler_rad`` = (roll φ, pitch θ, yaw ψ) [rad]; ``euler_rate_radps`` their time derivatives [rad/s].
    """

    pos_m: Vec3
    vel_mps: Vec3
    euler_rad: Vec3
    euler_rate_radps: Vec3


@dataclass(frozen=True, slots=True)
class UavReference:
    """Reference trajectory sample: position [m], velocity [m/s], acceleration [m/s²], yaw [rad]."""

    pos_m: Vec3
    vel_mps: Vec3 = (0.0, 0.0, 0.0)
    acc_mps2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_radps: float = 0.0


@dataclass(frozen=True, slots=True)
class UavControllerState:
    """Everything the controller carries between steps.

    :param roll_des_rad: desired roll φ_r from the last outer step [rad].
    :param pitch_des_rad: desired pitch θ_r from the last outer step [rad].
    :param acc_des_mps2: desired horizontal acceleration (x, y) of the last outer step [m/s²].
    :param motor_model: the controller's model v̂_i of the four lagged motor levels [PWM units].
    :param z_integral_ms: altitude-error integral ∫(z − z_ref) dt [m·s].
    :param pwm: last PWM command [PWM units].
    :param u_cmd: last generalised forces (Uz [N], Uφ [N·m], Uθ [N·m], Uψ) asked of the mixer.
    """

    roll_des_rad: float = 0.0
    pitch_des_rad: float = 0.0
    acc_des_mps2: tuple[float, float] = (0.0, 0.0)
    motor_model: Pwm4 = (0.0, 0.0, 0.0, 0.0)
    z_integral_ms: float = 0.0
    pwm: Pwm4 = (0.0, 0.0, 0.0, 0.0)
    u_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- design


def lqr_gain(gains: UavGains, dt_s: float = 0.0) -> NDArray[np.float64]:
    """LQR gain ``(1, 2)`` [k_pos, k_vel] of one horizontal axis, a double integrator ṗ = v, v̇ = a.

    With ``dt_s > 0`` the plant is discretised with a zero-order hold at ``dt_s`` [s] and the
    discrete Riccati equation is solved (cost Σ xᵀQx + R a², Q = diag(q_pos, q_vel)); with
    ``dt_s = 0`` the continuous one. The control law is ``a = −K [e_p, e_v]ᵀ``.
    """
    if gains.lqr_r <= 0.0 or gains.lqr_q_pos <= 0.0 or gains.lqr_q_vel < 0.0:
        raise ValueError("LQR weights: need q_pos > 0, q_vel ≥ 0, r > 0")
    q = np.diag([gains.lqr_q_pos, gains.lqr_q_vel])
    r = np.array([[gains.lqr_r]])
    if dt_s <= 0.0:
        a = np.array([[0.0, 1.0], [0.0, 0.0]])
        b = np.array([[0.0], [1.0]])
        p = linalg.solve_continuous_are(a, b, q, r)
        return np.asarray(np.linalg.solve(r, b.T @ p), dtype=np.float64)
    h = dt_s
    ad = np.array([[1.0, h], [0.0, 1.0]])
    bd = np.array([[0.5 * h * h], [h]])
    p = linalg.solve_discrete_are(ad, bd, q * h, r * h)
    return np.asarray(np.linalg.solve(r * h + bd.T @ p @ bd, bd.T @ p @ ad), dtype=np.float64)


def design(
    params: QuadrotorParams,
    gains: UavGains | None = None,
    outer_dt_s: float = 0.02,
    inner_dt_s: float = 0.004,
) -> UavDesign:
    """Fix the controller for a run: validate the rates and compute the LQR gain once.

    :param params: the controller's model of the plant.
    :param gains: controller gains (default :class:`UavGains`).
    :param outer_dt_s: outer (position) loop period [s], e.g. 0.02 (50 Hz) or 0.01 (100 Hz).
    :param inner_dt_s: inner (attitude/altitude) loop period [s]; ``outer_dt_s`` must be an integer
        multiple of it, e.g. 0.004 (250 Hz).
    """
    g = gains if gains is not None else UavGains()
    if not (inner_dt_s > 0.0 and outer_dt_s > 0.0):
        raise ValueError("loop periods must be > 0")
    ratio = outer_dt_s / inner_dt_s
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ValueError(f"outer period {outer_dt_s} s is not an integer multiple of inner period {inner_dt_s} s")
    for name, s in (("altitude", g.altitude), ("yaw", g.yaw), ("attitude", g.attitude)):
        if not (s.lam_ps > 0.0 and s.k > 0.0 and s.boundary > 0.0):
            raise ValueError(f"SMC {name} gains must be > 0")
    if g.motor_tc_s < 0.0:
        raise ValueError("motor_tc_s must be ≥ 0")
    if not 0.0 < g.max_tilt_rad < 0.5 * math.pi:
        raise ValueError("max_tilt_rad must be in (0, π/2)")
    k = lqr_gain(g, outer_dt_s)
    return UavDesign(
        params=params,
        gains=g,
        outer_dt_s=outer_dt_s,
        inner_dt_s=inner_dt_s,
        lqr_k=(float(k[0, 0]), float(k[0, 1])),
    )


def initial_state(params: QuadrotorParams, motor_level: float | Sequence[float] | None = None) -> UavControllerState:
    """Controller state for a vehicle whose motors are at ``motor_level`` (default ``pwm_min``: idle).

    Pass ``params.hover_pwm`` to start a vehicle that is already hovering.
    """
    if motor_level is None:
        level: Pwm4 = (params.pwm_min,) * 4
    elif isinstance(motor_level, int | float):
        level = (float(motor_level),) * 4
    else:
        m = [float(v) for v in motor_level]
        if len(m) != 4:
            raise ValueError("motor_level needs 4 values")
        level = (m[0], m[1], m[2], m[3])
    level = _clamp4(level, params)
    return UavControllerState(motor_model=level, pwm=level)


def safe_pwm_for_stop(params: QuadrotorParams) -> Pwm4:
    """PWM that stops all four motors: ``pwm_min`` each."""
    return (params.pwm_min,) * 4


# --------------------------------------------------------------------------- helpers


def _sat(x: float) -> float:
    """Saturated sign: x clipped to [−1, 1]."""
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)


def _wrap(a: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _finite(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


def _cos(x: float) -> float:
    """cos that gives NaN (not an exception) for ±inf."""
    return math.cos(x) if math.isfinite(x) else math.nan


def _clamp(x: float, lo: float, hi: float) -> float:
    """Clamp with NaN → ``lo``."""
    if not x >= lo:  # also catches NaN
        return lo
    return hi if x > hi else x


def _clamp4(v: Sequence[float], params: QuadrotorParams) -> Pwm4:
    lo, hi = params.pwm_min, params.pwm_max
    return (_clamp(v[0], lo, hi), _clamp(v[1], lo, hi), _clamp(v[2], lo, hi), _clamp(v[3], lo, hi))


def _smc(e: float, e_dot: float, ff: float, g: SmcGains, extra: float = 0.0) -> float:
    """Commanded second derivative ``ff − λ ė − k sat(s/Φ)`` with ``s = ė + λ e + extra``."""
    s = e_dot + g.lam_ps * e + extra
    return ff - g.lam_ps * e_dot - g.k * _sat(s / g.boundary)


def mix(params: QuadrotorParams, uz_n: float, uphi_nm: float, utheta_nm: float, upsi: float) -> Pwm4:
    """Invert Eq. 3: thrusts (F1, F2, F3, F4) [N] giving (Uz, Uφ, Uθ, Uψ) exactly.

    F1 + F2 = (Uz + Uψ/K_yaw)/2, F3 + F4 = (Uz − Uψ/K_yaw)/2, F1 − F2 = Uθ/L, F3 − F4 = Uφ/L.
    """
    a = 0.5 * (uz_n + upsi / params.k_yaw_nm)
    b = 0.5 * (uz_n - upsi / params.k_yaw_nm)
    dth = utheta_nm / params.arm_m
    dph = uphi_nm / params.arm_m
    return (0.5 * (a + dth), 0.5 * (a - dth), 0.5 * (b + dph), 0.5 * (b - dph))


def generalised_forces(params: QuadrotorParams, f: Sequence[float]) -> tuple[float, float, float, float]:
    """Eq. 3: (Uz [N], Uφ [N·m], Uθ [N·m], Uψ) of the thrusts ``f`` = (F1..F4) [N]."""
    return (
        f[0] + f[1] + f[2] + f[3],
        params.arm_m * (f[2] - f[3]),
        params.arm_m * (f[0] - f[1]),
        params.k_yaw_nm * (f[0] + f[1] - f[2] - f[3]),
    )


def _fit_levels(v: Pwm4, params: QuadrotorParams) -> Pwm4:
    """Fit desired motor levels into [pwm_min, pwm_max] keeping the torques' priority.

    If the spread of the four levels exceeds the range, their differences from the mean (the
    torques) are scaled down uniformly; then all four are shifted together (collective thrust
    sacrificed before attitude). NaN levels become ``pwm_min``.
    """
    lo, hi = params.pwm_min, params.pwm_max
    w = [x if math.isfinite(x) else lo for x in v]
    top, bot = max(w), min(w)
    if top <= hi and bot >= lo:
        return (w[0], w[1], w[2], w[3])
    mean = 0.25 * (w[0] + w[1] + w[2] + w[3])
    spread = top - bot
    if spread > hi - lo:
        scale = (hi - lo) / spread
        w = [mean + (x - mean) * scale for x in w]
        top, bot = max(w), min(w)
    shift = hi - top if top > hi else (lo - bot if bot < lo else 0.0)
    return _clamp4([x + shift for x in w], params)


# --------------------------------------------------------------------------- steps


def outer_step(dsg: UavDesign, state: UavControllerState, est: UavEstimate, ref: UavReference) -> UavControllerState:
    """Outer (position) loop: LQR on x/y → desired acceleration → desired roll/pitch (clipped).

    The desired horizontal acceleration is ``a_ref − k_pos (p − p_ref) − k_vel (v − v_ref)``, limited in
    norm to ``g tan(max_tilt)``. With the current yaw ψ and the nominal specific thrust
    ``f_z = g + a_z,ref`` it gives, inverting Eq. 9 exactly for the thrust direction,
    ``θ_r = atan((cψ a_x + sψ a_y)/f_z)`` and ``φ_r = atan((sψ a_x − cψ a_y) cos θ_r / f_z)``
    (to first order Eq. 9's ``[θ; φ] = (M/U1) [[cψ, sψ], [sψ, −cψ]] [a_x; a_y]``), each clipped to
    ``±max_tilt``. Non-finite inputs give level attitude.
    """
    p = dsg.params
    g = dsg.gains
    kp, kv = dsg.lqr_k
    ax = ref.acc_mps2[0] - kp * (est.pos_m[0] - ref.pos_m[0]) - kv * (est.vel_mps[0] - ref.vel_mps[0])
    ay = ref.acc_mps2[1] - kp * (est.pos_m[1] - ref.pos_m[1]) - kv * (est.vel_mps[1] - ref.vel_mps[1])
    if not (math.isfinite(ax) and math.isfinite(ay)):
        ax = ay = 0.0
    a_max = p.gravity_mps2 * math.tan(g.max_tilt_rad)
    norm = math.hypot(ax, ay)
    if norm > a_max:
        ax, ay = ax * a_max / norm, ay * a_max / norm
    fz = max(p.gravity_mps2 + _finite(ref.acc_mps2[2], 0.0), 0.5 * p.gravity_mps2)
    psi = _finite(est.euler_rad[2], 0.0)
    c, s = math.cos(psi), math.sin(psi)
    pitch = math.atan((c * ax + s * ay) / fz)
    roll = math.atan((s * ax - c * ay) * math.cos(pitch) / fz)
    lim = g.max_tilt_rad
    return replace(
        state,
        roll_des_rad=_clamp(_finite(roll, 0.0), -lim, lim),
        pitch_des_rad=_clamp(_finite(pitch, 0.0), -lim, lim),
        acc_des_mps2=(ax, ay),
    )


def inner_step(
    dsg: UavDesign,
    state: UavControllerState,
    est: UavEstimate,
    ref: UavReference,
    dt_s: float | None = None,
) -> tuple[Pwm4, UavControllerState]:
    """Inner loop: SMC for z, ψ, φ, θ → (Uz, Uφ, Uθ, Uψ) → thrusts (Eq. 3 inverted) → PWM.

    :param dt_s: period of this step [s] (default ``dsg.inner_dt_s``); used by the motor-lag
        compensation and the altitude integral.
    :returns: the four PWM commands, always within ``[pwm_min, pwm_max]`` (NaN-safe), and the new state.

    Altitude: ``Uz = M (g + z̈_cmd) / max(cosθ cosφ, min_tilt_cos)``, with z̈_cmd from the SMC clipped
    to ``[vertical_acc_min, vertical_acc_max]``. Yaw: ``Uψ = Jzz ψ̈_cmd`` (wrapped yaw error). Roll and
    pitch: ``Uφ = Jxx φ̈_cmd``, ``Uθ = Jyy θ̈_cmd`` tracking the outer loop's desired angles (their
    derivatives taken as zero). A non-finite estimate gives ``pwm_min`` on the motors it affects.
    """
    p = dsg.params
    g = dsg.gains
    h = dsg.inner_dt_s if dt_s is None else dt_s
    phi, theta, psi = est.euler_rad
    dphi, dtheta, dpsi = est.euler_rate_radps

    # -- altitude (conditional integration: near the setpoint and inside the boundary layer, clamped)
    ez = est.pos_m[2] - ref.pos_m[2]
    ez_dot = est.vel_mps[2] - ref.vel_mps[2]
    ga = g.altitude
    integ = state.z_integral_ms
    ki = g.altitude_ki_ps2
    s_z = ez_dot + ga.lam_ps * ez + ki * integ
    integrating = (
        ki > 0.0
        and abs(ez) < g.altitude_integral_band_m
        and abs(ez_dot) < g.altitude_integral_rate_mps
        and abs(s_z) < ga.boundary
    )
    if integrating:
        lim_i = g.altitude_integral_max_ms
        integ = _clamp(integ + ez * h, -lim_i, lim_i)
    # ṡ = ë + λ ė + λ_i İ = −k sat(s/Φ), with İ = e while integrating, else 0
    zdd = _smc(ez, ez_dot, ref.acc_mps2[2], ga, ki * integ) - (ki * ez if integrating else 0.0)
    zdd = _clamp(zdd, g.vertical_acc_min_mps2, g.vertical_acc_max_mps2) if math.isfinite(zdd) else math.nan
    tilt = max(_cos(phi) * _cos(theta), g.min_tilt_cos)  # NaN → min_tilt_cos
    uz = p.mass_kg * (p.gravity_mps2 + zdd) / tilt

    # -- yaw and attitude
    e_psi = _wrap(psi - ref.yaw_rad)
    upsi = p.jzz_kgm2 * _smc(e_psi, dpsi - ref.yaw_rate_radps, 0.0, g.yaw)
    uphi = p.jxx_kgm2 * _smc(phi - state.roll_des_rad, dphi, 0.0, g.attitude)
    utheta = p.jyy_kgm2 * _smc(theta - state.pitch_des_rad, dtheta, 0.0, g.attitude)

    # -- Eq. 3 inverted, motor model F = K v, fit into the PWM range
    f = mix(p, uz, uphi, utheta, upsi)
    k = p.k_thrust_n
    v_des = _fit_levels((f[0] / k, f[1] / k, f[2] / k, f[3] / k), p)

    # -- motor-lag compensation and exact (ZOH) update of the controller's motor model
    decay = math.exp(-p.motor_bw_radps * h)
    gain = (1.0 - math.exp(-h / g.motor_tc_s)) / (1.0 - decay) if g.motor_tc_s > 0.0 else 1.0 / (1.0 - decay)
    vm = state.motor_model
    pwm = _clamp4([vm[i] + (v_des[i] - vm[i]) * gain for i in range(4)], p)
    model = _clamp4([pwm[i] + (vm[i] - pwm[i]) * decay for i in range(4)], p)

    new_state = replace(
        state,
        motor_model=model,
        z_integral_ms=integ if math.isfinite(integ) else state.z_integral_ms,
        pwm=pwm,
        u_cmd=(uz, uphi, utheta, upsi),
    )
    return pwm, new_state
