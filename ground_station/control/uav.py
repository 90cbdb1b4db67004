"""Leader-quadrotor controller (paper §2.4): SMC for altitude, yaw and attitude, LQR for x/y.

Structure (paper Fig. 3, Eqs. 8–9), as pure functions of explicit state:

* :func:`outer_step` (50–100 Hz): an LQR on the x and y double integrators gives a desired horizontal
  acceleration (plus the reference's feed-forward), which the current yaw and the nominal thrust turn
  into desired roll and pitch (inverting Eq. 9), clipped to a tilt limit.
* :func:`inner_step` (200–500 Hz, an integer multiple of the outer rate): sliding-mode controllers for
  altitude (U1 = Uz with cosθ cosφ compensation and gravity feed-forward), yaw (U4 = Uψ) and roll /
  pitch tracking the outer loop's angles (U2 = Uφ, U3 = Uθ); Eq. 3 inverted to four thrusts F_i, then
  through the motor model (Eq. 4, F = K v, v̇ = ω_m (u − v)) to PWM, with lag compensation. Its
  arithmetic is compiled (:mod:`ground_station.control.uav_kernel`, numba; the same bits).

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
from dataclasses import dataclass, field
from operator import attrgetter

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ground_station.params import QuadrotorParams

from . import uav_kernel
from .uav_kernel import clamp as _clamp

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
    """Altitude (the collective thrust)."""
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
    """Yaw."""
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
    inner_constants: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    """The design constants of :func:`inner_step`'s kernel (:func:`ground_station.control.uav_kernel.inner`):
    the fields :data:`~ground_station.control.uav_kernel.INNER_PARAMS` of ``params``, then
    :data:`~ground_station.control.uav_kernel.INNER_GAINS` of ``gains``, packed once (read only)."""

    def __post_init__(self) -> None:
        values = [attrgetter(n)(self.params) for n in uav_kernel.INNER_PARAMS]
        values += [attrgetter(n)(self.gains) for n in uav_kernel.INNER_GAINS]
        c = np.array(values, dtype=np.float64)
        c.flags.writeable = False
        object.__setattr__(self, "inner_constants", c)  # frozen: set once, here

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
    """Fix the controller for a run: validate the rates, compute the LQR gain once, and have the inner
    loop's kernel compiled (or loaded from numba's cache) before any loop runs it.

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
    uav_kernel.warm_up()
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


BLIND_AIRBORNE_Z_M = 0.15
"""Above this height [m] a UAV whose pose is lost is taken to be in the air (:func:`blind_pwm`)."""


def blind_pwm(params: QuadrotorParams, last_z_m: float) -> Pwm4:
    """The motor commands while the UAV's pose is not known (its rigid body untracked for longer than
    the hold time): every loop of this controller closes on the mocap, so none can run. In the air
    (last known height above :data:`BLIND_AIRBORNE_Z_M`): the hover PWM on all four motors — thrust
    ≈ weight and no commanded torque, so the attitude keeps what it had instead of being driven by
    the last estimate's frozen errors (measured: a 0.95 s dropout took the leader 8.7 m away with
    them); on the ground: ``pwm_min`` (no blind take-off)."""
    if not last_z_m > BLIND_AIRBORNE_Z_M:
        return safe_pwm_for_stop(params)
    return (min(max(params.hover_pwm, params.pwm_min), params.pwm_max),) * 4


# --------------------------------------------------------------------------- helpers


def _finite(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


def _clamp4(v: Sequence[float], params: QuadrotorParams) -> Pwm4:
    lo, hi = params.pwm_min, params.pwm_max
    return (_clamp(v[0], lo, hi), _clamp(v[1], lo, hi), _clamp(v[2], lo, hi), _clamp(v[3], lo, hi))


def mix(params: QuadrotorParams, uz_n: float, uphi_nm: float, utheta_nm: float, upsi: float) -> Pwm4:
    """Invert Eq. 3: thrusts (F1, F2, F3, F4) [N] giving (Uz, Uφ, Uθ, Uψ) exactly.

    F1 + F2 = (Uz + Uψ/K_yaw)/2, F3 + F4 = (Uz − Uψ/K_yaw)/2, F1 − F2 = Uθ/L, F3 − F4 = Uφ/L.
    (:func:`ground_station.control.uav_kernel.mix`, the mixer the inner loop's kernel compiles.)
    """
    return uav_kernel.mix(params.k_yaw_nm, params.arm_m, uz_n, uphi_nm, utheta_nm, upsi)


def generalised_forces(params: QuadrotorParams, f: Sequence[float]) -> tuple[float, float, float, float]:
    """Eq. 3: (Uz [N], Uφ [N·m], Uθ [N·m], Uψ) of the thrusts ``f`` = (F1..F4) [N]."""
    return (
        f[0] + f[1] + f[2] + f[3],
        params.arm_m * (f[2] - f[3]),
        params.arm_m * (f[0] - f[1]),
        params.k_yaw_nm * (f[0] + f[1] - f[2] - f[3]),
    )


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
    gravity = dsg.params.gravity_mps2
    lim = dsg.gains.max_tilt_rad
    kp, kv = dsg.lqr_k
    pos, vel = est.pos_m, est.vel_mps
    ref_pos, ref_vel, ref_acc = ref.pos_m, ref.vel_mps, ref.acc_mps2
    ax = ref_acc[0] - kp * (pos[0] - ref_pos[0]) - kv * (vel[0] - ref_vel[0])
    ay = ref_acc[1] - kp * (pos[1] - ref_pos[1]) - kv * (vel[1] - ref_vel[1])
    if not (math.isfinite(ax) and math.isfinite(ay)):
        ax = ay = 0.0
    a_max = gravity * math.tan(lim)
    norm = math.hypot(ax, ay)
    if norm > a_max:
        ax, ay = ax * a_max / norm, ay * a_max / norm
    fz = max(gravity + _finite(ref_acc[2], 0.0), 0.5 * gravity)
    psi = _finite(est.euler_rad[2], 0.0)
    c, s = math.cos(psi), math.sin(psi)
    pitch = math.atan((c * ax + s * ay) / fz)
    roll = math.atan((s * ax - c * ay) * math.cos(pitch) / fz)
    return UavControllerState(
        _clamp(_finite(roll, 0.0), -lim, lim),
        _clamp(_finite(pitch, 0.0), -lim, lim),
        (ax, ay),
        state.motor_model,
        state.z_integral_ms,
        state.pwm,
        state.u_cmd,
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
    The arithmetic is the compiled :func:`ground_station.control.uav_kernel.inner`.
    """
    phi, theta, psi = est.euler_rad
    dphi, dtheta, dpsi = est.euler_rate_radps
    vm0, vm1, vm2, vm3 = state.motor_model
    roll_des, pitch_des = state.roll_des_rad, state.pitch_des_rad
    pwm, model, integ, u_cmd = uav_kernel.inner(
        dsg.inner_constants,
        dsg.inner_dt_s if dt_s is None else dt_s,
        roll_des,
        pitch_des,
        vm0,
        vm1,
        vm2,
        vm3,
        state.z_integral_ms,
        phi,
        theta,
        psi,
        dphi,
        dtheta,
        dpsi,
        est.pos_m[2],
        est.vel_mps[2],
        ref.pos_m[2],
        ref.vel_mps[2],
        ref.acc_mps2[2],
        ref.yaw_rad,
        ref.yaw_rate_radps,
    )
    return pwm, UavControllerState(roll_des, pitch_des, state.acc_des_mps2, model, integ, pwm, u_cmd)
