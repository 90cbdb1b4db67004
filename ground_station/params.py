"""Physical parameters of the vehicle types, shared by the config, the simulators and the controllers.

Defaults are the paper's Qball-X4 (Table 1) and a QGV-like differential-drive robot. A controller's
model of the plant and the simulator's truth are separate instances of these classes, so that a run
can give the controller a wrong model on purpose.
"""

from __future__ import annotations

from dataclasses import dataclass

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True, slots=True)
class QuadrotorParams:
    """Qball-X4 (paper Eqs. 2–4, Table 1). ``k_thrust_n`` is thrust per PWM unit (F = K·v)."""

    mass_kg: float = 1.4
    jxx_kgm2: float = 0.03
    jyy_kgm2: float = 0.03
    jzz_kgm2: float = 0.04
    arm_m: float = 0.2
    k_thrust_n: float = 120.0
    k_yaw_nm: float = 4.0
    motor_bw_radps: float = 15.0
    pwm_min: float = 0.0
    pwm_max: float = 0.05
    gravity_mps2: float = GRAVITY_MPS2

    @property
    def hover_pwm(self) -> float:
        """PWM per motor that balances gravity: M g / (4 K)."""
        return self.mass_kg * self.gravity_mps2 / (4.0 * self.k_thrust_n)


@dataclass(frozen=True, slots=True)
class UnicycleParams:
    """Differential-drive robot (paper Eqs. 5–7): v_R,L = v ± h ω, ω_R,L = v_R,L / r."""

    wheel_radius_m: float = 0.05
    half_track_m: float = 0.12
    wheel_speed_max_radps: float = 12.0
    safety_radius_m: float = 0.2

    @property
    def v_max_mps(self) -> float:
        return self.wheel_speed_max_radps * self.wheel_radius_m
