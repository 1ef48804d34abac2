"""The Crazyflie firmware's controllers, in simulation: cascaded PID, Mellinger, Brescianini.

Written from the structure and default gains of bitcraze/crazyflie-firmware (read at
commit 2a18fc2, August 2026): ``src/utils/src/pid.c``, ``controller_pid.c``,
``position_controller_pid.c``, ``attitude_pid_controller.c``, ``controller_mellinger.c``,
``controller_brescianini.c``, ``power_distribution_quadrotor.c`` and the gains of
``platform_defaults_cf2.h``. Our own code, not a translation; what differs is said below.

Units
-----
The firmware commands each motor with a PWM value in counts, 0..65535. Here a count is
``1/65535`` of the model's normalized motor command: ``u_i = counts_i / 65535`` and motor
``i`` makes the thrust ``k_t u_i`` (:data:`tinympc.models.crazyflie.THRUST_COEFFICIENT`,
0.147 N at 65535 counts, 2.245e-6 N per count). The controllers' gains are the firmware's,
in its units (counts per degree, per rad, ...). The firmware's constants that encode the
real vehicle's thrust per count and weight are replaced by the model's, so that every
controller starts from the same hover thrust:

- PID: ``thrustBase`` 36000 counts -> the model's hover command, 0.450 * 65535 = 29491;
  ``thrustMin`` 20000 -> scaled by the same ratio, 16384;
- Mellinger: ``mass`` 0.029 kg (``CF_MASS``) -> the model's 0.027 kg; ``massThrust``
  132000 counts per newton -> ``65535 / (4 k_t)`` = 111340 counts per newton.

Frames: the firmware's "legacy" pitch (positive = nose up, gyro y negated) and its
propeller spin directions are undone here: roll, pitch and yaw are the right-handed body
rotations and torques of :mod:`tinympc.models.crazyflie` (x forward, y left, z up), and the
mixing (:func:`power_distribution`) is written for the model's motor layout. The firmware's
pairs of sign flips cancel, so the closed loops are the firmware's.

Rates: the PID's attitude and rate loops run at 500 Hz, its position and velocity loops at
100 Hz (every fifth call; both run on the first call, as at the firmware's tick 0);
Mellinger runs at 500 Hz; Brescianini's outer loop at 100 Hz, its rate loop at every call
(1 kHz in the firmware). Call the controllers at 500 Hz (``dt = 0.002``).

On the bare model (motors that follow their command instantly, an unfiltered gyro) the
rate loops' derivative term (kd 2.5) limit-cycles at the 250 Hz Nyquist rate: one count
of roll command changes the roll rate by 1.0e-3 deg/s in one 2 ms step, so the discrete D
term's loop gain is 2.5 / 0.002 * 1.0e-3 = 1.27 > 1. On the drone the motors' lag (and the
80 Hz gyro filter) damps it; any first-order motor lag of 10 ms or more does here
(tests/test_baselines.py), and the harder plant has one.

Not modelled: the firmware's D-term low-pass filters (on in the position loops, where
``kd = 0``, and off in the attitude loops: they change nothing here), the integer rounding
of the mixed commands, battery compensation.
"""

import numpy as np

from ..models import crazyflie as cf

#: Full scale of a motor command (counts).
PWM_MAX = 65535
#: int16 saturation of the attitude controllers' outputs.
INT16_MAX = 32767
#: pid.c's default integration limit.
DEFAULT_INTEGRATION_LIMIT = 5000.0


def counts_per_newton(params=None):
    """Counts of collective command per newton of total thrust: ``65535 / (4 k_t)``."""
    p = cf.DEFAULT_PARAMETERS if params is None else params
    return PWM_MAX / (4.0 * p.thrust_coefficient)


def hover_counts(params=None):
    """The model's hover command in counts (29491 for the defaults)."""
    return float(cf.hover_input(params)[0] * PWM_MAX)


# ------------------------------------------------------------------ mixing
def mix(thrust, roll, pitch, yaw):
    """The firmware's legacy mixing (power_distribution_quadrotor.c), uncapped, in counts.

    ``thrust`` is the collective command, ``roll``, ``pitch``, ``yaw`` the torque commands
    about body x, y, z (counts); half of roll and pitch goes to each motor:
    ``m1 = T - r/2 - p/2 + y``, ``m2 = T - r/2 + p/2 - y``, ``m3 = T + r/2 + p/2 + y``,
    ``m4 = T + r/2 - p/2 - y`` for the model's M1 front right .. M4 front left. Then
    ``mixer() @ (m / 65535)`` is the wrench ``[k_t (4 T), a k_t 2 r, a k_t 2 p, 4 k_m y] / 65535``.
    """
    r, p = roll / 2.0, pitch / 2.0
    return np.array([thrust - r - p + yaw, thrust - r + p - yaw,
                     thrust + r + p + yaw, thrust + r - p - yaw], dtype=float)


def cap(motors, idle=0.0):
    """The firmware's clipping (powerDistributionCap): if the highest motor exceeds 65535,
    every motor is lowered by the excess; then every motor is raised to at least ``idle``.

    Returns the capped counts (4,). The attitude is kept at the price of thrust at the top;
    at the bottom the motors are simply clipped.
    """
    m = np.asarray(motors, dtype=float)
    reduction = max(0.0, float(np.max(m)) - PWM_MAX)
    return np.maximum(m - reduction, idle)


def power_distribution(thrust, roll, pitch, yaw):
    """Mixed, then capped: ``(uncapped, capped)`` normalized motor commands (counts / 65535)."""
    raw = mix(thrust, roll, pitch, yaw)
    return raw / PWM_MAX, cap(raw) / PWM_MAX


# -------------------------------------------------------------------- PID
class PID:
    """pid.c: P on the error, D on the measurement (no kick), clamped integral, clamped
    output (a limit of 0 means none), optional feedforward of the desired value.

    The previous measurement starts at the first measurement (the firmware resets its
    PIDs with the current state when a controller takes over).
    """

    def __init__(self, kp, ki, kd, dt, i_limit=DEFAULT_INTEGRATION_LIMIT, output_limit=0.0,
                 kff=0.0, angle=False):
        self.kp, self.ki, self.kd, self.kff = kp, ki, kd, kff
        self.dt, self.i_limit, self.output_limit, self.angle = dt, i_limit, output_limit, angle
        self.integ = 0.0
        self.prev = None

    def _wrap(self, value):
        if self.angle:
            if value > 180.0:
                return value - 360.0
            if value < -180.0:
                return value + 360.0
        return value

    def update(self, desired, measured):
        error = self._wrap(desired - measured)
        prev = measured if self.prev is None else self.prev
        deriv = self._wrap(-(measured - prev)) / self.dt
        self.integ += error * self.dt
        if self.i_limit:
            self.integ = float(np.clip(self.integ, -self.i_limit, self.i_limit))
        out = self.kp * error + self.kd * deriv + self.ki * self.integ + self.kff * desired
        if self.output_limit:
            out = float(np.clip(out, -self.output_limit, self.output_limit))
        self.prev = measured
        return out


def euler_degrees(q):
    """Roll, pitch, yaw (deg, ZYX) of the unit quaternion ``q = [w, x, y, z]``."""
    w, x, y, z = q / np.linalg.norm(q)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees([roll, pitch, yaw])


class Setpoint:
    """Position, velocity, acceleration (world, each (3,)) and yaw (deg) of one instant."""

    def __init__(self, position, velocity=(0.0, 0.0, 0.0), acceleration=(0.0, 0.0, 0.0),
                 yaw=0.0):
        self.position = np.asarray(position, dtype=float)
        self.velocity = np.asarray(velocity, dtype=float)
        self.acceleration = np.asarray(acceleration, dtype=float)
        self.yaw = float(yaw)


class CascadedPID:
    """The firmware's default controller (controller_pid.c) with its CF2 default gains.

    100 Hz: position PIDs (x, y in the yaw frame; kp 2, z: kp 2, ki 0.5; outputs limited
    to 1.1 m/s) give velocity setpoints, velocity PIDs (kp 25, ki 1; z: kp 25, ki 15) give
    roll and pitch setpoints (limited to 20 deg) and the collective thrust
    ``1000 * out_vz + thrustBase`` (at least ``thrustMin``, at most 65535).
    500 Hz: attitude PIDs (roll, pitch: kp 6, ki 3; yaw: kp 6, ki 1, kd 0.35; deg -> deg/s)
    and rate PIDs (roll, pitch: kp 250, ki 500, kd 2.5; yaw: kp 120, ki 16.7; deg/s ->
    counts, saturated to int16) give the torque commands; :func:`power_distribution` mixes
    and caps them. The position loop has no velocity or acceleration feedforward (as in
    the firmware with an absolute position setpoint).

    ``controller(estimate (13,), setpoint) -> (uncapped (4,), capped (4,))``, normalized.
    """

    name = "PID (firmware)"
    position_divider = 5            # 500 Hz / 100 Hz

    def __init__(self, dt=0.002, params=None):
        dt_pos = dt * self.position_divider
        self.dt = dt
        self.thrust_base = hover_counts(params)
        self.thrust_min = 20000.0 * self.thrust_base / 36000.0
        self.pos = [PID(2.0, 0.0, 0.0, dt_pos, output_limit=1.1) for _ in range(2)]
        self.pos.append(PID(2.0, 0.5, 0.0, dt_pos, output_limit=1.1))
        self.vel = [PID(25.0, 1.0, 0.0, dt_pos, output_limit=22.0) for _ in range(2)]
        self.vel.append(PID(25.0, 15.0, 0.0, dt_pos, output_limit=PWM_MAX / 2 / 1000.0))
        self.att = [PID(6.0, 3.0, 0.0, dt, i_limit=20.0), PID(6.0, 3.0, 0.0, dt, i_limit=20.0),
                    PID(6.0, 1.0, 0.35, dt, i_limit=360.0, angle=True)]
        self.rate = [PID(250.0, 500.0, 2.5, dt, i_limit=33.3),
                     PID(250.0, 500.0, 2.5, dt, i_limit=33.3),
                     PID(120.0, 16.7, 0.0, dt, i_limit=166.7)]
        self.tick = 0
        self.attitude_desired = np.zeros(3)     # roll, pitch, yaw (deg)
        self.thrust = 0.0

    def _position(self, est, sp, yaw_deg):
        c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
        to_body = np.array([[c, s], [-s, c]])
        p_sp, p = to_body @ sp.position[:2], to_body @ est[0:2]
        v_sp = [self.pos[0].update(p_sp[0], p[0]), self.pos[1].update(p_sp[1], p[1]),
                self.pos[2].update(sp.position[2], est[2])]
        v = to_body @ est[7:9]
        # forward velocity error -> nose down (positive pitch about body y);
        # leftward velocity error -> left side down (negative roll about body x)
        pitch = np.clip(self.vel[0].update(v_sp[0], v[0]), -20.0, 20.0)
        roll = np.clip(-self.vel[1].update(v_sp[1], v[1]), -20.0, 20.0)
        thrust = self.vel[2].update(v_sp[2], est[9]) * 1000.0 + self.thrust_base
        self.thrust = float(np.clip(max(thrust, self.thrust_min), 0.0, PWM_MAX))
        self.attitude_desired[0:2] = roll, pitch

    def __call__(self, est, sp):
        euler = euler_degrees(est[3:7])
        self.attitude_desired[2] = sp.yaw
        if self.tick % self.position_divider == 0:
            self._position(est, sp, euler[2])
        self.tick += 1
        rates_desired = [pid.update(d, m) for pid, d, m in
                         zip(self.att, self.attitude_desired, euler)]
        gyro = np.degrees(est[10:13])
        torque = [float(np.clip(pid.update(d, m), -INT16_MAX, INT16_MAX)) for pid, d, m in
                  zip(self.rate, rates_desired, gyro)]
        return power_distribution(self.thrust, *torque)


def _vee(M):
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


class Mellinger:
    """The firmware's Mellinger controller (controller_mellinger.c), default gains, 500 Hz.

    Desired force ``F = m (a_ref + g e_z) + kp e_p + kd e_v + ki int e_p`` (xy: 0.4, 0.2,
    0.05, integral range 2; z: 1.25, 0.4, 0.05, range 0.4), collective thrust
    ``massThrust F . z_body`` (counts), desired attitude ``z_d = F / |F|`` with the yaw of
    the setpoint; moment ``M = -kR e_R + kw e_w + ki_m int(-e_R) + kd_omega d(e_w)/dt``
    with ``e_R = vee(R_d' R - R' R_d)`` (the firmware's, without the 1/2),
    ``e_w = w_ref - w`` (``w_ref = 0``); kR 70000 / 60000 (xy / z), kw 20000 / 12000,
    ki_m 0 / 500 (range 1 / 1500), kd_omega 200 (roll and pitch), each moment clamped to
    +-32000 counts. A collective thrust <= 0 zeroes the command and resets the integrals
    (as the firmware does).

    ``controller(estimate (13,), setpoint) -> (uncapped (4,), capped (4,))``, normalized.
    """

    name = "Mellinger (firmware)"

    def __init__(self, dt=0.002, params=None):
        p = cf.DEFAULT_PARAMETERS if params is None else params
        self.dt, self.mass, self.gravity = dt, p.mass, p.gravity
        self.mass_thrust = counts_per_newton(params)
        self.kp = np.array([0.4, 0.4, 1.25])
        self.kd = np.array([0.2, 0.2, 0.4])
        self.ki = np.array([0.05, 0.05, 0.05])
        self.i_range = np.array([2.0, 2.0, 0.4])
        self.kR = np.array([70000.0, 70000.0, 60000.0])
        self.kw = np.array([20000.0, 20000.0, 12000.0])
        self.ki_m = np.array([0.0, 0.0, 500.0])
        self.i_range_m = np.array([1.0, 1.0, 1500.0])
        self.kd_omega = np.array([200.0, 200.0, 0.0])
        self.reset()
        self.prev_w = None

    def reset(self):
        self.i_pos = np.zeros(3)
        self.i_att = np.zeros(3)

    def __call__(self, est, sp):
        dt = self.dt
        e_p = sp.position - est[0:3]
        e_v = sp.velocity - est[7:10]
        self.i_pos = np.clip(self.i_pos + e_p * dt, -self.i_range, self.i_range)
        force = (self.mass * (sp.acceleration + [0.0, 0.0, self.gravity])
                 + self.kp * e_p + self.kd * e_v + self.ki * self.i_pos)
        R = cf.quat_to_rotation(est[3:7] / np.linalg.norm(est[3:7]))
        thrust = self.mass_thrust * float(force @ R[:, 2])
        z_d = force / np.linalg.norm(force)
        yaw = np.radians(sp.yaw)
        y_d = np.cross(z_d, [np.cos(yaw), np.sin(yaw), 0.0])
        y_d /= np.linalg.norm(y_d)
        R_d = np.column_stack([np.cross(y_d, z_d), y_d, z_d])
        e_R = _vee(R_d.T @ R - R.T @ R_d)
        w = est[10:13]
        e_w = -w
        prev = w if self.prev_w is None else self.prev_w
        d_e_w = -(w - prev) / dt
        self.prev_w = w.copy()
        self.i_att = np.clip(self.i_att - e_R * dt, -self.i_range_m, self.i_range_m)
        M = -self.kR * e_R + self.kw * e_w + self.ki_m * self.i_att + self.kd_omega * d_e_w
        if thrust <= 0:
            self.reset()
            return power_distribution(thrust, 0.0, 0.0, 0.0)
        M = np.clip(M, -32000.0, 32000.0)
        return power_distribution(thrust, *M)


# -------------------------------------------------------------- Brescianini
def power_distribution_force_torque(thrust, torque, params=None):
    """The firmware's force-torque mixing (powerDistributionForceTorque), then its cap.

    ``thrust`` (N, collective) and ``torque`` (3,) (N m, body axes) give per-motor forces
    ``T/4 -+ tau_x / (4 a) -+ tau_y / (4 a) +- tau_z / (4 k_m / k_t)`` (``a = L / sqrt(2)``;
    the signs of the model's motor layout, as in :func:`mix`); a force of ``k_t`` (the
    firmware's ``THRUST_MAX``, here the model's full-command thrust) is 65535 counts. The
    firmware clips negative forces to 0 before converting; the cap follows.
    Returns ``(uncapped, capped)`` normalized commands.
    """
    p = cf.DEFAULT_PARAMETERS if params is None else params
    arm = p.arm_length / np.sqrt(2.0)
    t, r = 0.25 * thrust, 0.25 * torque[0] / arm
    q, y = 0.25 * torque[1] / arm, 0.25 * torque[2] / p.torque_to_thrust
    forces = np.array([t - r - q + y, t - r + q - y, t + r + q + y, t + r - q - y])
    raw = forces / p.thrust_coefficient
    return raw, cap(np.maximum(raw, 0.0) * PWM_MAX) / PWM_MAX


class Brescianini:
    """The firmware's Brescianini controller (controller_brescianini.c), default parameters.

    100 Hz: desired acceleration ``(p_err / tau^2 + 2 zeta v_err / tau + a_ref)`` (tau 0.3 s,
    zeta 0.85; z adds g; each axis within +-18 m/s^2), collective ``a_z / R_22`` in
    [1, 18] m/s^2 (above 18 the firmware's thrust reduction with fairness 0.25), the full
    attitude error to the desired thrust direction and yaw (mixing factor 1: the reduced
    attitude error is not used), body-rate commands ``2 / 0.25 s * q_err.xyz`` with the
    firmware's rotation heuristic (keep turning at the maximum rate, 30 / 10 rad/s, when
    already turning the other way faster than 12 / 5 rad/s) and the rates scaled into
    their limits. Every call (the firmware: 1 kHz; here the loop rate, 500 Hz): torques
    ``J (w_cmd - w) / tau_rate`` (15 ms roll/pitch, 7.5 ms yaw) with the firmware's
    inertia, thrust ``mass * collective``, then :func:`power_distribution_force_torque`.
    The firmware's ``CF_MASS`` (0.029 kg) and ``THRUST_MAX`` are the model's.

    ``controller(estimate (13,), setpoint) -> (uncapped (4,), capped (4,))``, normalized.
    """

    name = "Brescianini (firmware)"
    position_divider = 5            # 500 Hz / 100 Hz
    inertia = 1e-6 * np.array([[16.6, 0.83, 0.72], [0.83, 16.6, 1.8], [0.72, 1.8, 29.3]])

    def __init__(self, dt=0.002, params=None):
        self.params = cf.DEFAULT_PARAMETERS if params is None else params
        self.tau, self.zeta = np.array([0.3, 0.3, 0.3]), np.array([0.85, 0.85, 0.85])
        self.tau_rp, self.tau_rate = 0.25, np.array([0.015, 0.015, 0.0075])
        self.coll_min, self.coll_max, self.fairness = 1.0, 18.0, 0.25
        self.omega_max = np.array([30.0, 30.0, 10.0])
        self.heuristic = np.array([12.0, 12.0, 5.0])
        self.tick = 0
        self.omega_cmd = np.zeros(3)
        self.collective = 0.0

    def _reduce(self, acc):
        """The firmware's thrust reduction when the collective would exceed its maximum."""
        g, f = self.params.gravity, self.fairness
        x, y, z = acc[0], acc[1], acc[2] - g
        a = x * x + y * y + (z * f) ** 2
        b = 2 * z * f * ((1 - f) * z + g)
        c = max(0.0, self.coll_max ** 2 - ((1 - f) * z + g) ** 2)
        r = 0.0 if abs(a) < 1e-6 else float(np.clip((-b + np.sqrt(b * b + 4 * a * c)) / (2 * a),
                                                    0.0, 1.0))
        return np.array([r * x, r * y, (r * f + (1 - f)) * z + g])

    def _outer(self, est, sp, q):
        g = self.params.gravity
        acc = (sp.position - est[0:3]) / self.tau ** 2 + 2 * self.zeta / self.tau * (
            sp.velocity - est[7:10]) + sp.acceleration
        acc[2] += g
        acc = np.clip(acc, -self.coll_max, self.coll_max)
        R22 = cf.quat_to_rotation(q)[2, 2]
        if abs(acc[2] / R22) > self.coll_max:
            acc = self._reduce(acc)
        self.collective = float(np.clip(acc[2] / R22, self.coll_min, self.coll_max))
        z_des = acc / np.linalg.norm(acc)
        alpha = float(np.arccos(np.clip(z_des[2], -1.0, 1.0)))
        if alpha > np.radians(1.0 / 60.0):
            axis = np.cross([0.0, 0.0, 1.0], z_des)
            axis /= np.linalg.norm(axis)
        else:
            axis = np.array([1.0, 1.0, 0.0])
        q_tilt = np.concatenate([[np.cos(alpha / 2)], np.sin(alpha / 2) * axis])
        yaw = np.radians(sp.yaw)
        q_des = cf.quat_multiply(q_tilt, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
        err = cf.quat_multiply(q * [1.0, -1.0, -1.0, -1.0], q_des)
        if err[0] < 0:
            err = -err
        err /= np.linalg.norm(err)
        omega = est[10:13]
        cmd = 2.0 / self.tau_rp * err[1:]
        flip = (cmd * omega < 0) & (np.abs(omega) > self.heuristic)
        cmd[flip] = self.omega_max[flip] * np.sign(omega[flip])
        self.omega_cmd = cmd / max(1.0, float(np.max(np.abs(cmd) / self.omega_max)))

    def __call__(self, est, sp):
        q = est[3:7] / np.linalg.norm(est[3:7])
        if self.tick % self.position_divider == 0:
            self._outer(est, sp, q)
        self.tick += 1
        torque = self.inertia @ ((self.omega_cmd - est[10:13]) / self.tau_rate)
        return power_distribution_force_torque(self.collective * self.params.mass, torque,
                                               self.params)
