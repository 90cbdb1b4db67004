"""Simulated Qball-X4 quadrotors (paper Eqs. 2–4), vectorised over ``n`` vehicles.

Model (world frame: x forward/east, y left, z up; Euler angles ZYX: roll φ, pitch θ, yaw ψ)::

    ẍ = (sinψ sinφ + cosψ sinθ cosφ) Uz / M        φ̈ = Uφ / Jxx
    ÿ = (sinψ sinθ cosφ − cosψ sinφ) Uz / M        θ̈ = Uθ / Jyy
    z̈ = −g + cosθ cosφ Uz / M                      ψ̈ = Uψ / Jzz

    Uz = F1 + F2 + F3 + F4,   Uφ = L (F3 − F4),   Uθ = L (F1 − F2),   Uψ = K_yaw (F1 + F2 − F3 − F4)

    F_i = K · e_i · v_i,      v̇_i = ω_m (u_i − v_i)                     (Eq. 4 as a state-space lag)

``u_i`` is the commanded PWM (saturated to ``[pwm_min, pwm_max]``), ``v_i`` the lagged motor level and
``e_i`` ∈ [0, 1] an optional per-motor effectiveness (1 = healthy; a hook for fault injection).

The state of all vehicles is one packed ``(n, 16)`` array advanced at a fixed step with the PWM held
constant over the step: the linear motor-lag and attitude sub-systems in closed form, the translation
with the classical fourth-order Runge–Kutta stages (see :meth:`QuadrotorBackend.step`). The attributes
``pos_m``, ``vel_mps``, ``euler_rad``, ``euler_rate_radps`` and ``motor_level`` are *views* into it, so
writing ``sim.pos_m[0] = ...`` changes the simulation (assigning a whole array copies into it).

Ground contact: z never goes below 0. A vehicle touching the ground whose net vertical force
(``Uz cosθ cosφ − M g``) is ≤ 0 rests: z = 0, zero velocity, level (φ = θ = 0) with zero body rates,
its horizontal position and yaw held, so that it neither slides nor tips over on the ground.

Two code paths compute the same step (they agree to floating-point rounding, ≈ 1e-15 relative):
plain float arithmetic per vehicle, compiled (:func:`sim_backends.kernels.quad_integrate`, one call for
the team; every team up to :attr:`QuadrotorBackend.scalar_max_n`, i.e. in practice all), and the matrix
form below, vectorised over vehicles with numpy (the reference the tests compare against; a numpy call
costs ≈ 1 µs whatever its size, which the compiled loop avoids). :meth:`QuadrotorBackend.step_n`
integrates several steps with the PWM held, reading and writing the packed state only once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from ground_station.params import QuadrotorParams

from .kernels import QUAD_CONSTANTS, quad_integrate

FloatArray = NDArray[np.float64]

_NX = 16
_POS = slice(0, 3)
_VEL = slice(3, 6)
_EUL = slice(6, 9)
_RATE = slice(9, 12)
_MOT = slice(12, 16)


@dataclass(frozen=True, slots=True)
class QuadrotorSnapshot:
    """The state of one simulated quadrotor at one instant (SI units, world frame)."""

    t_s: float
    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    """(roll φ, pitch θ, yaw ψ); yaw is not wrapped."""
    euler_rate_radps: tuple[float, float, float]
    motor_level: tuple[float, float, float, float]
    """Lagged PWM ``v_i`` of each motor (thrust F_i = K·v_i)."""
    pwm_cmd: tuple[float, float, float, float]
    """Last saturated PWM command ``u_i``."""
    on_ground: bool


# The thrust direction R e3 = (sψ sφ + cψ sθ cφ, sψ sθ cφ − cψ sφ, cθ cφ) written, by product-to-sum
# identities, as a linear combination of the sines of 16 phases: the sines and (by a π/2 offset) the
# cosines of 8 linear combinations of (φ, θ, ψ). One np.sin and one matrix product then give it.
_COMBOS = np.array(
    [
        [1.0, 0.0, 1.0],  # 0: ψ + φ
        [-1.0, 0.0, 1.0],  # 1: ψ − φ
        [1.0, 1.0, 0.0],  # 2: θ + φ
        [-1.0, 1.0, 0.0],  # 3: θ − φ
        [1.0, 1.0, 1.0],  # 4: θ + φ + ψ
        [1.0, 1.0, -1.0],  # 5: θ + φ − ψ
        [-1.0, 1.0, 1.0],  # 6: θ − φ + ψ
        [-1.0, 1.0, -1.0],  # 7: θ − φ − ψ
    ]
)
_PHASES = np.vstack((_COMBOS, _COMBOS))  # sin(combo), then sin(combo + π/2) = cos(combo)
_PHASE_OFFSETS = np.concatenate((np.zeros(8), np.full(8, 0.5 * np.pi)))
_DIRECTION = np.zeros((16, 3))
# x: sψ sφ = ½[cos(ψ−φ) − cos(ψ+φ)];  cψ sθ cφ = ¼[sin4 + sin5 + sin6 + sin7]
_DIRECTION[8 + 1, 0], _DIRECTION[8 + 0, 0] = 0.5, -0.5
_DIRECTION[4:8, 0] = 0.25
# y: sψ sθ cφ = ¼[cos5 − cos4 + cos7 − cos6];  −cψ sφ = −½[sin(ψ+φ) − sin(ψ−φ)]
_DIRECTION[[8 + 5, 8 + 7], 1] = 0.25
_DIRECTION[[8 + 4, 8 + 6], 1] = -0.25
_DIRECTION[0, 1], _DIRECTION[1, 1] = -0.5, 0.5
# z: cθ cφ = ½[cos(θ−φ) + cos(θ+φ)]
_DIRECTION[8 + 3, 2], _DIRECTION[8 + 2, 2] = 0.5, 0.5


@dataclass(frozen=True, slots=True)
class _ScalarStepConstants:
    """Constants of one step of length ``h`` [s] for the scalar path (see :meth:`QuadrotorBackend._step_matrix`).

    With the motor level v(τ) = u + (v0 − u) e^{−ω τ}, a quantity driven by v integrates to a v0-part
    and a u-part with the weights below (τ = h/2 and τ = h are the RK4 stages).
    """

    h: float
    """Step [s]."""
    half: float
    """h/2 [s]."""
    d_half: float
    """e^{−ω h/2}."""
    d_full: float
    """e^{−ω h}."""
    i2_half: float
    """∫0^{h/2} ∫0^s e^{−ω r} dr ds [s²]: weight of the v0-part of an angular acceleration in an angle."""
    i2_full: float
    """The same at τ = h [s²]."""
    ia_half: float
    """(h/2)²/2 − i2_half [s²]: weight of the u-part in an angle at h/2."""
    ia_full: float
    """h²/2 − i2_full [s²]."""
    i1_full: float
    """∫0^h e^{−ω s} ds [s]: weight of the v0-part in a rate."""
    hm_i1: float
    """h − i1_full [s]: weight of the u-part in a rate."""
    c_v: float
    """h/6 [s]: RK4 (Simpson) weight of the end stages in Δv."""
    c_p: float
    """h²/6 [s²]: weight of the first stage in Δp (twice that for the middle stage)."""
    g_dv: float
    """g·h [m/s]: gravity's Δv."""
    g_dp: float
    """g·h²/2 [m]: gravity's Δp."""

    @classmethod
    def of(cls, h: float, motor_bw_radps: float, gravity_mps2: float) -> _ScalarStepConstants:
        """The constants of a step of ``h`` [s] for motor bandwidth ω [rad/s] and gravity g [m/s²]."""
        w = motor_bw_radps
        half = 0.5 * h
        d_half = math.exp(-w * half)
        d_full = math.exp(-w * h)
        i1_half = (1.0 - d_half) / w
        i1_full = (1.0 - d_full) / w
        i2_half = (half - i1_half) / w
        i2_full = (h - i1_full) / w
        return cls(
            h=h,
            half=half,
            d_half=d_half,
            d_full=d_full,
            i2_half=i2_half,
            i2_full=i2_full,
            ia_half=0.5 * half * half - i2_half,
            ia_full=0.5 * h * h - i2_full,
            i1_full=i1_full,
            hm_i1=h - i1_full,
            c_v=h / 6.0,
            c_p=h * h / 6.0,
            g_dv=gravity_mps2 * h,
            g_dp=0.5 * gravity_mps2 * h * h,
        )


def euler_to_quat_xyzw(euler_rad: FloatArray) -> FloatArray:
    """Quaternions (body → world, scalar last) of ZYX Euler angles ``(..., 3)`` = (roll, pitch, yaw) [rad].

    ``R = Rz(ψ) Ry(θ) Rx(φ)``, i.e. ``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``. Returns shape ``(..., 4)``.
    """
    h = 0.5 * np.asarray(euler_rad, dtype=np.float64)
    c = np.cos(h)
    s = np.sin(h)
    cr, cp, cy = c[..., 0], c[..., 1], c[..., 2]
    sr, sp, sy = s[..., 0], s[..., 1], s[..., 2]
    return np.stack(
        (
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ),
        axis=-1,
    )


class QuadrotorBackend:
    """``n`` Qball-X4 quadrotors integrated together (paper Eqs. 2–4, RK4, ground contact).

    :param params: physical parameters (the simulator's truth), shared by all ``n`` vehicles.
    :param pos0_m: initial positions, shape ``(n, 3)`` [m].
    :param yaw0_rad: initial yaw angles, shape ``(n,)`` [rad].
    :param motor_level0: optional initial motor level (lagged PWM) for every motor, scalar or ``(n, 4)``;
        default ``pwm_min`` (motors idle). Also used as the initial PWM command.

    Teams of at most :attr:`scalar_max_n` vehicles are integrated with plain floats, larger ones with
    the vectorised matrix form (the results agree to rounding).
    """

    scalar_max_n: ClassVar[int] = 1_000_000
    """Largest team integrated per vehicle by the compiled kernel: in practice every team, since it beats
    the vectorised path at every size measured (5 steps of 20 / 50 / 100 / 200 vehicles: 9.6 / 21 / 40 /
    79 µs against 416 / 616 / 925 / 1528 µs; 2026-12-15). The vectorised path is the reference the tests
    and the benchmarks' naive mode compare against. Read at construction; 0 forces the vectorised path."""

    def __init__(
        self,
        params: QuadrotorParams,
        pos0_m: FloatArray | Sequence[Sequence[float]],
        yaw0_rad: FloatArray | Sequence[float],
        *,
        motor_level0: float | FloatArray | None = None,
    ) -> None:
        pos0 = np.array(pos0_m, dtype=np.float64).reshape(-1, 3)
        yaw0 = np.array(yaw0_rad, dtype=np.float64).reshape(-1)
        if yaw0.shape[0] != pos0.shape[0]:
            raise ValueError(f"pos0_m has {pos0.shape[0]} rows but yaw0_rad has {yaw0.shape[0]} entries")
        if not (params.pwm_max > params.pwm_min):
            raise ValueError("QuadrotorParams: pwm_max must exceed pwm_min")
        self.params = params
        self.n = int(pos0.shape[0])
        self.t_s = 0.0
        self._x: FloatArray = np.zeros((self.n, _NX), dtype=np.float64)
        self._x[:, _POS] = pos0
        self._x[:, 8] = yaw0
        level0 = params.pwm_min if motor_level0 is None else motor_level0
        self._x[:, _MOT] = np.clip(
            np.broadcast_to(np.asarray(level0, dtype=np.float64), (self.n, 4)), params.pwm_min, params.pwm_max
        )
        self._u: FloatArray = self._x[:, _MOT].copy()
        # _u's buffer, flat (row i at 4 i): a command is written through it, ≈ 3× cheaper than a numpy row
        self._u_flat = cast("memoryview[float]", self._u.reshape(-1).data)

        p = params
        k = p.k_thrust_n
        # Generalised forces [Uz, Uφ, Uθ, Uψ] = F @ mix, with F = K e v (one row per vehicle).
        self._mix: FloatArray = np.array(
            [
                [1.0, 0.0, p.arm_m, p.k_yaw_nm],
                [1.0, 0.0, -p.arm_m, p.k_yaw_nm],
                [1.0, p.arm_m, 0.0, -p.k_yaw_nm],
                [1.0, -p.arm_m, 0.0, -p.k_yaw_nm],
            ],
            dtype=np.float64,
        )
        self._k_thrust = k
        self._inv_mass = 1.0 / p.mass_kg
        self._inv_j: FloatArray = np.array([1.0 / p.jxx_kgm2, 1.0 / p.jyy_kgm2, 1.0 / p.jzz_kgm2])
        self._g = p.gravity_mps2
        self._wm = p.motor_bw_radps
        self._eff8: FloatArray = np.full((self.n, 8), k)
        self._ones: FloatArray = np.ones((self.n, 1))
        self._mat_h = -1.0
        self._mat: FloatArray = np.zeros((15, 57))
        self._rk4: FloatArray = np.zeros((2, 3))
        self._grav: FloatArray = np.zeros((2, 3))
        self._mot: FloatArray = np.zeros((8, 4))
        self._torque = np.array([p.arm_m / p.jxx_kgm2, p.arm_m / p.jyy_kgm2, p.k_yaw_nm / p.jzz_kgm2])
        self._use_scalar = self.n <= self.scalar_max_n  # the code path, chosen once
        self._step_c: tuple[float, FloatArray] | None = None  # (h, its constants in QUAD_CONSTANTS order)

    # ------------------------------------------------------------------ state views

    @property
    def state(self) -> FloatArray:
        """The packed ``(n, 16)`` state [pos(3), vel(3), euler(3), euler rate(3), motor level(4)] (a view)."""
        return self._x

    @property
    def pos_m(self) -> FloatArray:
        """Positions ``(n, 3)`` [m] (view)."""
        return self._x[:, _POS]

    @pos_m.setter
    def pos_m(self, value: FloatArray) -> None:
        self._x[:, _POS] = value

    @property
    def vel_mps(self) -> FloatArray:
        """Velocities ``(n, 3)`` [m/s] (view)."""
        return self._x[:, _VEL]

    @vel_mps.setter
    def vel_mps(self, value: FloatArray) -> None:
        self._x[:, _VEL] = value

    @property
    def euler_rad(self) -> FloatArray:
        """Euler angles ``(n, 3)`` (roll φ, pitch θ, yaw ψ) [rad] (view)."""
        return self._x[:, _EUL]

    @euler_rad.setter
    def euler_rad(self, value: FloatArray) -> None:
        self._x[:, _EUL] = value

    @property
    def euler_rate_radps(self) -> FloatArray:
        """Euler-angle rates ``(n, 3)`` [rad/s] (view)."""
        return self._x[:, _RATE]

    @euler_rate_radps.setter
    def euler_rate_radps(self, value: FloatArray) -> None:
        self._x[:, _RATE] = value

    @property
    def motor_level(self) -> FloatArray:
        """Lagged motor levels ``v_i``, ``(n, 4)`` [PWM units] (view)."""
        return self._x[:, _MOT]

    @motor_level.setter
    def motor_level(self, value: FloatArray) -> None:
        self._x[:, _MOT] = value

    @property
    def pwm_cmd(self) -> FloatArray:
        """Saturated PWM commands ``u_i``, ``(n, 4)`` (view; prefer :meth:`set_pwm`, which saturates)."""
        return self._u

    @property
    def motor_effectiveness(self) -> FloatArray:
        """Per-motor effectiveness ``e_i`` ∈ [0, 1], ``(n, 4)`` (1 healthy; F_i = K·e_i·v_i); a copy."""
        return self._eff8[:, 0:4] / self._k_thrust

    def set_motor_effectiveness(self, i: int, eff: Sequence[float] | FloatArray) -> None:
        """Set the effectiveness of the four motors of vehicle ``i`` (each clipped to [0, 1]; NaN → 1)."""
        e = np.asarray(eff, dtype=np.float64).reshape(4)
        e = np.clip(np.where(np.isnan(e), 1.0, e), 0.0, 1.0)
        self._eff8[i, 0:4] = e * self._k_thrust
        self._eff8[i, 4:8] = e * self._k_thrust

    # ------------------------------------------------------------------ inputs

    def set_pwm(self, i: int, pwm: Sequence[float] | FloatArray) -> None:
        """Command the four motors of vehicle ``i`` [PWM units], held (zero-order hold) until the next call.

        Each value is saturated to ``[pwm_min, pwm_max]``; NaN becomes ``pwm_min``.
        """
        if isinstance(pwm, np.ndarray):
            pwm = pwm.reshape(4).tolist()
        if len(pwm) != 4:
            raise ValueError(f"set_pwm needs 4 values, got {len(pwm)}")
        p = self.params
        lo, hi = p.pwm_min, p.pwm_max
        out = []
        for value in pwm:
            v = float(value)
            out.append(lo if v != v or v < lo else hi if v > hi else v)  # v != v: NaN
        u, k = self._u_flat, 4 * i  # i < 0 counts from the end, as in self._u[i]
        u[k], u[k + 1], u[k + 2], u[k + 3] = out

    # ------------------------------------------------------------------ dynamics

    def _step_matrix(self, h: float) -> FloatArray:
        """The ``(15, 57)`` linear map of one step of length ``h`` [s], cached per ``h``.

        Acts on the row ``[euler0 (3), rate0 (3), K e·v0 (4), K e·u (4), 1]`` of a vehicle and gives
        ``[trig phases at τ = 0, h/2, h (3 × 16), euler at h (3), rate at h (3), Uz/M at τ = 0, h/2, h (3)]``.
        With v(τ) = u + (v0 − u) e^{−ω τ} every generalised force is u-part·(1 − e^{−ωτ}) + v0-part·e^{−ωτ},
        so the angles (double integrals of the torques) are exact in closed form; the phases are the
        linear combinations of the angles whose sines give the thrust direction (see ``_PHASES``).
        """
        if h == self._mat_h:
            return self._mat
        w = self._wm
        taus = np.array([0.0, 0.5 * h, h])
        decay = np.exp(-w * taus)
        i1 = (1.0 - decay) / w  # ∫0^τ e^{−ω s} ds
        i2 = (taus - i1) / w  # ∫0^τ ∫0^s e^{−ω r} dr ds
        ang_of_force = self._mix[:, 1:4] * self._inv_j  # (4 motors, 3 axes): angular acc per newton
        b = np.zeros((15, 57))
        for j in range(3):
            a_j = np.zeros((15, 3))  # euler angles at τ_j as a linear map of the input row
            a_j[0:3] = np.eye(3)
            a_j[3:6] = np.eye(3) * taus[j]
            a_j[6:10] = ang_of_force * i2[j]
            a_j[10:14] = ang_of_force * (0.5 * taus[j] ** 2 - i2[j])
            b[:, 16 * j : 16 * j + 16] = a_j @ _PHASES.T
            b[14, 16 * j : 16 * j + 16] = _PHASE_OFFSETS
            b[6:10, 54 + j] = self._mix[:, 0] * self._inv_mass * decay[j]
            b[10:14, 54 + j] = self._mix[:, 0] * self._inv_mass * (1.0 - decay[j])
            if j == 2:
                b[:, 48:51] = a_j
        b[3:6, 51:54] = np.eye(3)
        b[6:10, 51:54] = ang_of_force * i1[2]
        b[10:14, 51:54] = ang_of_force * (h - i1[2])
        self._mat_h = h
        self._mat = b
        # motor levels at h, from the unscaled [v0, u]
        self._mot = np.vstack((np.eye(4) * decay[2], np.eye(4) * (1.0 - decay[2])))
        # RK4 on ṗ = v, v̇ = a(t): Δv = h/6 (a0 + 4 a½ + a1), Δp − h v0 = h²/6 (a0 + 2 a½); rows [Δv, Δp].
        self._rk4 = np.array([[h / 6.0, 4.0 * h / 6.0, h / 6.0], [h * h / 6.0, 2.0 * h * h / 6.0, 0.0]])
        self._grav = np.array([[0.0, 0.0, self._g * h], [0.0, 0.0, 0.5 * self._g * h * h]])
        return b

    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds (one fixed step, PWM held; use ``dt_s`` ≤ 2 ms).

        See :meth:`_step_vectorised` for the method; small teams take the scalar path (same arithmetic).
        """
        self.step_n(dt_s, 1)

    def step_n(self, dt_s: float, n_steps: int) -> None:
        """Advance every vehicle by ``n_steps`` fixed steps of ``dt_s`` seconds, the PWM held throughout.

        Identical (to rounding) to calling :meth:`step` ``n_steps`` times; cheaper, because the packed
        state is read and written once and the step constants are computed once.
        """
        if not dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        if n_steps < 0:
            raise ValueError("n_steps must be >= 0")
        if n_steps == 0:
            return
        if self._use_scalar:
            if self._step_c is None or self._step_c[0] != dt_s:
                p = self.params
                c = _ScalarStepConstants.of(dt_s, p.motor_bw_radps, p.gravity_mps2)
                self._step_c = (dt_s, np.array([getattr(c, f) for f in QUAD_CONSTANTS]))
            consts = self._step_c[1]
            quad_integrate(self._x, self._u, self._eff8, n_steps, consts, self._torque, self._inv_mass, self._g)
            for _ in range(n_steps):
                self.t_s += dt_s
        else:
            for _ in range(n_steps):
                self._step_vectorised(dt_s)

    def _step_vectorised(self, dt_s: float) -> None:
        """One step of ``dt_s`` [s] for all vehicles at once, as numpy array arithmetic.

        The motor lag and the attitude dynamics are linear with an input known over the step
        (v(τ) = u + (v0 − u) e^{−ω_m τ}), so they are integrated in closed form (one matrix product for
        all vehicles); the translational dynamics then see an acceleration that depends only on time
        (attitude and thrust) and are advanced with the classical RK4 stages at τ = 0, h/2, h (which
        here reduce to Simpson's rule). This equals a full-state RK4 step up to O(h⁵) at a fraction
        of its cost (there is no drag or other state feedback in Eq. 2).
        """
        b = self._step_matrix(dt_s)
        x = self._x
        n = self.n
        z = np.concatenate((x[:, 6:16], self._u, self._ones), axis=1)
        mot = z[:, 6:14] @ self._mot
        z[:, 6:14] *= self._eff8
        y = z @ b  # (n, 57)
        direction = np.sin(y[:, 0:48]).reshape(n, 3, 16) @ _DIRECTION  # (vehicle, stage, axis) R e3
        uzm = y[:, 54:57]  # (vehicle, stage) Uz / M
        dvp = self._rk4 @ (direction * uzm[:, :, None]) - self._grav  # (vehicle, [Δv, Δp − h v0], axis)
        down_before = x[:, 2].min() <= 0.0
        x_old = x.copy() if down_before else x
        x[:, _POS] += dt_s * x[:, _VEL] + dvp[:, 1]
        x[:, _VEL] += dvp[:, 0]
        x[:, 6:12] = y[:, 48:54]
        x[:, _MOT] = mot
        if down_before or x[:, 2].min() <= 0.0:
            self._ground_contact(x_old, x, direction[:, 2, 2] * uzm[:, 2])
        self.t_s += dt_s

    def _ground_contact(self, x0: FloatArray, x1: FloatArray, thrust_z_per_m: FloatArray) -> None:
        """Enforce z ≥ 0 on the new state ``x1`` (in place); rest the vehicles that cannot lift off.

        ``x0`` is the state at the start of the step, ``thrust_z_per_m`` the vertical thrust per unit
        mass ``Uz cosθ cosφ / M`` [m/s²] at its end. A resting vehicle keeps the horizontal position and
        yaw it had at the start of the step if it was already down (so it cannot creep), is levelled
        and has zero velocity and body rates; its motor levels evolve as usual.
        """
        below = x1[:, 2] <= 0.0
        x1[:, 2] = np.maximum(x1[:, 2], 0.0)
        x1[:, 5] = np.where(below, np.maximum(x1[:, 5], 0.0), x1[:, 5])
        rest = below & (thrust_z_per_m <= self._g)
        if rest.any():
            held = np.where((x0[:, 2] <= 0.0)[:, None], x0[:, 0:12], x1[:, 0:12])
            held[:, 2:8] = 0.0
            held[:, 9:12] = 0.0
            x1[:, 0:12] = np.where(rest[:, None], held, x1[:, 0:12])

    # ------------------------------------------------------------------ outputs

    def on_ground(self) -> NDArray[np.bool_]:
        """``(n,)`` True where a vehicle touches the ground (z ≤ 0)."""
        return self._x[:, 2] <= 0.0

    def poses(self) -> tuple[FloatArray, FloatArray]:
        """Positions ``(n, 3)`` [m] and attitudes ``(n, 4)`` as unit quaternions (x, y, z, w), copies."""
        return self._x[:, _POS].copy(), euler_to_quat_xyzw(self._x[:, _EUL])

    def state_of(self, i: int) -> QuadrotorSnapshot:
        """A frozen snapshot of vehicle ``i``."""
        x = self._x[i]
        px, py, pz = (float(v) for v in x[_POS])
        vx, vy, vz = (float(v) for v in x[_VEL])
        er, ep, ey = (float(v) for v in x[_EUL])
        wr, wp, wy = (float(v) for v in x[_RATE])
        m1, m2, m3, m4 = (float(v) for v in x[_MOT])
        u1, u2, u3, u4 = (float(v) for v in self._u[i])
        return QuadrotorSnapshot(
            t_s=self.t_s,
            pos_m=(px, py, pz),
            vel_mps=(vx, vy, vz),
            euler_rad=(er, ep, ey),
            euler_rate_radps=(wr, wp, wy),
            motor_level=(m1, m2, m3, m4),
            pwm_cmd=(u1, u2, u3, u4),
            on_ground=pz <= 0.0,
        )
