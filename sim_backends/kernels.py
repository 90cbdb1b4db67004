"""Compiled physics of the small-team simulator paths (numba), one call per backend and step stretch.

:func:`quad_integrate` is the quadrotor's per-vehicle integration (closed-form motor lag and attitude,
RK4 on the translation, ground contact: :class:`sim_backends.quadrotor.QuadrotorBackend`), and
:func:`unicycle_arcs` the ground robots' exact arcs (:class:`sim_backends.unicycle.UnicycleBackend`).
Each is the plain-float arithmetic of the backend's scalar path, written once, operation for
operation (numba keeps IEEE double semantics without ``fastmath``: no reassociation, no fused
multiply-add, the same libm ``sin``/``cos``, Python's float ``%``), so a run gives the same bits as the
interpreted loop did; a call costs ≈ 1 µs instead of ≈ 10 µs a vehicle and step in the interpreter.
The numpy paths of the backends (large teams) are separate and agree to rounding (tests).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FloatArray = np.ndarray

QUAD_CONSTANTS = (
    "h",
    "half",
    "d_half",
    "d_full",
    "i2_half",
    "i2_full",
    "ia_half",
    "ia_full",
    "i1_full",
    "hm_i1",
    "c_v",
    "c_p",
    "g_dv",
    "g_dp",
)
"""The order of the step constants in :func:`quad_integrate`'s ``c`` (fields of ``_ScalarStepConstants``)."""


@njit(cache=True)
def quad_integrate(  # pragma: no cover - compiled
    x: FloatArray,
    u: FloatArray,
    ke: FloatArray,
    n_steps: int,
    c: FloatArray,
    torque: FloatArray,
    inv_mass: float,
    g: float,
) -> None:
    """Advance every quadrotor row of ``x`` (n, 16) ``n_steps`` steps of ``c[0]`` seconds, in place.

    ``u`` (n, 4) is the held PWM, ``ke`` (n, ≥ 4) the thrust gain K·e_i of each motor [N per PWM
    unit], ``c`` the step constants in :data:`QUAD_CONSTANTS` order, ``torque`` = (L/Jxx, L/Jyy,
    K_yaw/Jzz), ``inv_mass`` 1/M [1/kg], ``g`` gravity [m/s²]. State row: position, velocity, Euler
    angles, body rates, motor levels (see ``QuadrotorBackend.state``).
    """
    h, half, d_h, d_f = c[0], c[1], c[2], c[3]
    i2_h, i2_f, ia_h, ia_f, i1_f, hm_i1 = c[4], c[5], c[6], c[7], c[8], c[9]
    c_v, c_p, g_dv, g_dp = c[10], c[11], c[12], c[13]
    kphi, kth, kpsi = torque[0], torque[1], torque[2]
    for i in range(x.shape[0]):
        px, py, pz, vx, vy, vz = x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5]
        ph, th, ps, wp, wt, wy = x[i, 6], x[i, 7], x[i, 8], x[i, 9], x[i, 10], x[i, 11]
        m1, m2, m3, m4 = x[i, 12], x[i, 13], x[i, 14], x[i, 15]
        k1, k2, k3, k4 = ke[i, 0], ke[i, 1], ke[i, 2], ke[i, 3]
        u1, u2, u3, u4 = u[i, 0], u[i, 1], u[i, 2], u[i, 3]
        # The u-parts are constant while the PWM is held.
        b1, b2, b3, b4 = k1 * u1, k2 * u2, k3 * u3, k4 * u4
        aup, aut, auy = kphi * (b3 - b4), kth * (b1 - b2), kpsi * (b1 + b2 - b3 - b4)
        uph_h, uth_h, ups_h = aup * ia_h, aut * ia_h, auy * ia_h
        uph_f, uth_f, ups_f = aup * ia_f, aut * ia_f, auy * ia_f
        uwp, uwt, uwy = aup * hm_i1, aut * hm_i1, auy * hm_i1
        sb = (b1 + b2 + b3 + b4) * inv_mass
        uz_u_h, uz_u_f = sb * (1.0 - d_h), sb * (1.0 - d_f)
        mu1, mu2, mu3, mu4 = u1 * (1.0 - d_f), u2 * (1.0 - d_f), u3 * (1.0 - d_f), u4 * (1.0 - d_f)
        # thrust direction R e3 at the start of the first step; afterwards that of the previous
        # step's end (the same angles), unless ground contact changed them
        sph, cph, sth, cth = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
        sps, cps = math.sin(ps), math.cos(ps)
        dx, dy, dz = sps * sph + cps * sth * cph, sps * sth * cph - cps * sph, cth * cph
        for _ in range(n_steps):
            a1, a2, a3, a4 = k1 * m1, k2 * m2, k3 * m3, k4 * m4
            sa = (a1 + a2 + a3 + a4) * inv_mass
            avp, avt, avy = kphi * (a3 - a4), kth * (a1 - a2), kpsi * (a1 + a2 - a3 - a4)
            # accelerations (without gravity) at τ = 0, h/2, h: direction × Uz/M
            ax0, ay0, az0 = dx * sa, dy * sa, dz * sa
            ph1 = ph + wp * half + avp * i2_h + uph_h
            th1 = th + wt * half + avt * i2_h + uth_h
            ps1 = ps + wy * half + avy * i2_h + ups_h
            sph, cph, sth, cth = math.sin(ph1), math.cos(ph1), math.sin(th1), math.cos(th1)
            sps, cps = math.sin(ps1), math.cos(ps1)
            uz1 = sa * d_h + uz_u_h
            ax1 = (sps * sph + cps * sth * cph) * uz1
            ay1 = (sps * sth * cph - cps * sph) * uz1
            az1 = cth * cph * uz1
            ph2 = ph + wp * h + avp * i2_f + uph_f
            th2 = th + wt * h + avt * i2_f + uth_f
            ps2 = ps + wy * h + avy * i2_f + ups_f
            sph, cph, sth, cth = math.sin(ph2), math.cos(ph2), math.sin(th2), math.cos(th2)
            sps, cps = math.sin(ps2), math.cos(ps2)
            dx, dy, dz = sps * sph + cps * sth * cph, sps * sth * cph - cps * sph, cth * cph
            uz2 = sa * d_f + uz_u_f
            ax2, ay2, thrust_z = dx * uz2, dy * uz2, dz * uz2
            # RK4 on ṗ = v, v̇ = a(τ): Δv = h/6 (a0 + 4 a½ + a1), Δp = h v0 + h²/6 (a0 + 2 a½)
            px0, py0, pz0, ps0 = px, py, pz, ps
            px += h * vx + c_p * (ax0 + 2.0 * ax1)
            py += h * vy + c_p * (ay0 + 2.0 * ay1)
            pz += h * vz + (c_p * (az0 + 2.0 * az1) - g_dp)
            vx += c_v * (ax0 + 4.0 * ax1 + ax2)
            vy += c_v * (ay0 + 4.0 * ay1 + ay2)
            vz += c_v * (az0 + 4.0 * az1 + thrust_z) - g_dv
            ph, th, ps = ph2, th2, ps2
            wp += avp * i1_f + uwp
            wt += avt * i1_f + uwt
            wy += avy * i1_f + uwy
            m1, m2, m3, m4 = m1 * d_f + mu1, m2 * d_f + mu2, m3 * d_f + mu3, m4 * d_f + mu4
            if pz <= 0.0:  # ground contact (see QuadrotorBackend._ground_contact)
                pz = 0.0
                if vz < 0.0:
                    vz = 0.0
                if thrust_z <= g:  # cannot lift off: rest, level, still
                    if pz0 <= 0.0:
                        px, py, ps = px0, py0, ps0
                    vx = vy = vz = ph = th = wp = wt = wy = 0.0
                    dx, dy, dz = 0.0, 0.0, 1.0  # level: R e3 = e3 whatever the yaw
        x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5] = px, py, pz, vx, vy, vz
        x[i, 6], x[i, 7], x[i, 8], x[i, 9], x[i, 10], x[i, 11] = ph, th, ps, wp, wt, wy
        x[i, 12], x[i, 13], x[i, 14], x[i, 15] = m1, m2, m3, m4


@njit(cache=True)
def unicycle_arcs(  # pragma: no cover - compiled
    pose: FloatArray,
    cmd: FloatArray,
    gamma: FloatArray,
    geom: FloatArray,
    span_s: float,
    v_out: FloatArray,
    om_out: FloatArray,
) -> None:
    """Exact arcs of ``span_s`` [s] of every robot of ``pose`` (n, 3: x, y, heading), in place.

    ``cmd`` (n, 2) wheel commands (right, left) [rad/s], ``gamma`` (n, 2) loss of effectiveness,
    ``geom`` (n, 2) = (r/2, r/(2h)) per robot; the forward speed [m/s] and turn rate [rad/s] go to
    ``v_out`` and ``om_out``.
    """
    two_pi = 2.0 * math.pi
    for i in range(pose.shape[0]):
        wr = (1.0 - gamma[i, 0]) * cmd[i, 0]
        wl = (1.0 - gamma[i, 1]) * cmd[i, 1]
        v = geom[i, 0] * (wr + wl)
        om = geom[i, 1] * (wr - wl)
        half = 0.5 * om * span_s
        chord = v * span_s * (math.sin(half) / half if half != 0.0 else 1.0)
        phi = pose[i, 2]
        mid = phi + half
        pose[i, 0] += chord * math.cos(mid)
        pose[i, 1] += chord * math.sin(mid)
        pose[i, 2] = (phi + om * span_s + math.pi) % two_pi - math.pi
        v_out[i] = v
        om_out[i] = om


@njit(cache=True)
def mocap_sample(  # pragma: no cover - compiled
    quad_state: FloatArray,
    uav_rows: np.ndarray,
    ground_pose: FloatArray,
    ugv_rows: np.ndarray,
    noise_pos: FloatArray,
    pos_sigma: float,
    noise_rot: FloatArray,
    rot_sigma: float,
    out: FloatArray,
) -> None:
    """Every vehicle's pose as the simulated mocap sees it: true pose plus noise, into ``out`` (n, 7):
    position [m] in columns 0–2, quaternion (x, y, z, w) in 3–6, rows in spec order.

    ``quad_state`` (n_uav, 16) and ``ground_pose`` (n_ugv, 3: x, y, heading) are the backends' states,
    ``uav_rows``/``ugv_rows`` the spec row of each backend row. ``noise_pos`` (n, 3) are standard normal
    draws: ``pos_sigma`` [m] times each is added to the positions; ``noise_rot`` (n, 3) likewise, times
    ``rot_sigma`` [rad], turns each orientation by that rotation vector (right-multiplied, renormalised);
    a zero-row array skips either. (σ·z is the number ``Generator.normal(0, σ)`` returns for the same
    standard normal z: numpy computes 0 + σ·z.)
    """
    for k in range(uav_rows.shape[0]):
        r = uav_rows[k]
        out[r, 0], out[r, 1], out[r, 2] = quad_state[k, 0], quad_state[k, 1], quad_state[k, 2]
        hr, hp, hy = 0.5 * quad_state[k, 6], 0.5 * quad_state[k, 7], 0.5 * quad_state[k, 8]
        cr, cp, cy = math.cos(hr), math.cos(hp), math.cos(hy)
        sr, sp, sy = math.sin(hr), math.sin(hp), math.sin(hy)
        out[r, 3] = sr * cp * cy - cr * sp * sy
        out[r, 4] = cr * sp * cy + sr * cp * sy
        out[r, 5] = cr * cp * sy - sr * sp * cy
        out[r, 6] = cr * cp * cy + sr * sp * sy
    for k in range(ugv_rows.shape[0]):
        r = ugv_rows[k]
        out[r, 0], out[r, 1], out[r, 2] = ground_pose[k, 0], ground_pose[k, 1], 0.0
        out[r, 3], out[r, 4] = 0.0, 0.0
        out[r, 5], out[r, 6] = math.sin(0.5 * ground_pose[k, 2]), math.cos(0.5 * ground_pose[k, 2])
    if noise_pos.shape[0]:
        for r in range(out.shape[0]):
            out[r, 0] += pos_sigma * noise_pos[r, 0]
            out[r, 1] += pos_sigma * noise_pos[r, 1]
            out[r, 2] += pos_sigma * noise_pos[r, 2]
    if noise_rot.shape[0]:
        for r in range(out.shape[0]):
            rx, ry, rz = rot_sigma * noise_rot[r, 0], rot_sigma * noise_rot[r, 1], rot_sigma * noise_rot[r, 2]
            ang = math.sqrt(rx * rx + ry * ry + rz * rz)
            half = 0.5 * ang
            s = math.sin(half) / ang if ang > 1e-12 else 0.5
            x2, y2, z2, w2 = rx * s, ry * s, rz * s, math.cos(half)
            x1, y1, z1, w1 = out[r, 3], out[r, 4], out[r, 5], out[r, 6]
            x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
            y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
            z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
            w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
            norm = math.sqrt(x * x + y * y + z * z + w * w)
            out[r, 3], out[r, 4], out[r, 5], out[r, 6] = x / norm, y / norm, z / norm, w / norm


def warm_up() -> None:
    """Call every simulator kernel once with the argument types the backends pass (numba compiles them,
    or loads them from its cache, before a run's loop: a real-time fleet must not compile in its loop)."""
    quad_integrate(np.zeros((1, 16)), np.zeros((1, 4)), np.zeros((1, 8)), 1, np.zeros(len(QUAD_CONSTANTS)),
                   np.zeros(3), 1.0, 9.81)  # fmt: skip
    unicycle_arcs(np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), 0.005,
                  np.zeros(1), np.zeros(1))  # fmt: skip
    rows = np.zeros(1, dtype=np.intp)
    mocap_sample(np.zeros((1, 16)), rows, np.zeros((1, 3)), rows, np.zeros((1, 3)), 1.0, np.zeros((0, 3)), 1.0,
                 np.zeros((1, 7)))  # fmt: skip
