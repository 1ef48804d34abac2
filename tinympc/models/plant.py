"""A harder Crazyflie plant: motor lag, command delay, model mismatch, noisy 100 Hz estimates.

:func:`tinympc.models.crazyflie.rk4_step` alone is an easy plant for a controller whose
model is its exact linearization. :class:`Plant` adds what the flights of the TinyMPC
paper had and the bare model has not (all set by :class:`PlantConditions`, all noise drawn
from one ``numpy.random.Generator`` seeded by ``seed``):

- **model mismatch**: the plant's mass and inertia are those of the controller's model
  (:data:`tinympc.models.crazyflie.DEFAULT_PARAMETERS`) times ``1 + mass_error`` and
  ``1 + inertia_error``;
- **command delay**: a motor command issued at time ``t`` reaches the motors at
  ``t + delay`` (the command in force before it stays until then);
- **first-order motor dynamics**: each motor's thrust fraction ``f`` follows its (clipped,
  delayed) command ``u`` with ``df/dt = (u - f) / motor_time_constant``, integrated
  exactly over each internal step; the rigid body (RK4) sees the step's mean of ``f``;
- **state estimates at the motion-capture rate**: every ``1 / mocap_rate`` s the estimate
  of position, velocity and attitude is reset to the true one plus Gaussian noise (std
  ``position_noise`` m, ``velocity_noise`` m/s, ``attitude_noise`` rad about a random axis);
  in between, the position is predicted with the estimated velocity and the attitude is
  integrated with the gyro. The gyro (body rates plus noise of std ``gyro_noise`` rad/s)
  is read at every estimate, i.e. at the control rate, as on the drone's IMU.

The values of :data:`HARDER` are assumptions, not identified on a drone: a 30 ms motor
time constant, 4 ms of delay, +3 % mass and +5 % inertia, 1 mm / 2 cm/s / 0.5 deg /
0.01 rad/s noise. ``PlantConditions()`` with no arguments is the nominal plant (no lag, no
delay, no mismatch, exact estimates every step), the one the other experiments fly.
"""

from dataclasses import dataclass, replace

import numpy as np

from . import crazyflie as cf


@dataclass(frozen=True)
class PlantConditions:
    """What makes the plant harder than the model (defaults: nothing; see :data:`HARDER`).

    Attributes
    ----------
    motor_time_constant : float
        s; 0 = motors follow their command instantly.
    delay : float
        s from a command to the motors.
    mocap_rate : float or None
        Hz of the position/velocity/attitude updates of the estimate; None = the true
        state at every estimate (no estimation).
    position_noise, velocity_noise, attitude_noise, gyro_noise : float
        Standard deviations (m, m/s, rad, rad/s).
    mass_error, inertia_error : float
        Relative errors of the plant's mass and inertia against the controller's model.
    max_step : float
        s; the longest internal integration step (RK4 with the motor state held).
    """

    motor_time_constant: float = 0.0
    delay: float = 0.0
    mocap_rate: float = None
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    attitude_noise: float = 0.0
    gyro_noise: float = 0.0
    mass_error: float = 0.0
    inertia_error: float = 0.0
    max_step: float = 0.001

    def parameters(self, nominal=None):
        """The plant's :class:`~tinympc.models.crazyflie.CrazyflieParameters`."""
        p = cf.DEFAULT_PARAMETERS if nominal is None else nominal
        return replace(p, mass=p.mass * (1.0 + self.mass_error),
                       inertia=p.inertia * (1.0 + self.inertia_error))

    def __post_init__(self):
        for name in ("motor_time_constant", "delay", "position_noise", "velocity_noise",
                     "attitude_noise", "gyro_noise"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a number >= 0, got {value!r}")
        if self.mocap_rate is not None and not (np.isfinite(self.mocap_rate)
                                                and self.mocap_rate > 0):
            raise ValueError(f"mocap_rate: must be a positive rate in Hz or None, got "
                             f"{self.mocap_rate!r}")
        if not (np.isfinite(self.max_step) and self.max_step > 0):
            raise ValueError(f"max_step: must be a positive number of seconds, got "
                             f"{self.max_step!r}")


#: The harder plant of the baseline experiments (docs/experiments.md, section 4).
HARDER = PlantConditions(motor_time_constant=0.03, delay=0.004, mocap_rate=100.0,
                         position_noise=1e-3, velocity_noise=0.02,
                         attitude_noise=np.radians(0.5), gyro_noise=0.01,
                         mass_error=0.03, inertia_error=0.05)
#: The nominal plant: the model itself, exact state.
NOMINAL = PlantConditions()


def _rotate(q, rotation_vector):
    """``q * exp(rotation_vector / 2)`` (body-frame rotation by the vector's angle)."""
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-12:
        return q
    dq = cf.axis_angle_to_quat(rotation_vector / angle, angle)
    out = cf.quat_multiply(q, dq)
    return out / np.linalg.norm(out)


class Plant:
    """The Crazyflie under :class:`PlantConditions`, stepped by the flight loop.

    Parameters
    ----------
    x0 : (13,) initial true state ``[p, q, v, w]``.
    conditions : PlantConditions (default :data:`NOMINAL`).
    seed : int or None
        Seed of the ``numpy.random.Generator`` of all the noise.
    motors0 : (4,) initial motor thrust fractions (default: the *model's* hover command,
        i.e. the drone was hovering with the controller's model before ``t = 0``).

    Attributes
    ----------
    x : (13,) the true state; ``motors`` (4,) the thrust fractions; ``t`` the time.
    """

    def __init__(self, x0, conditions=NOMINAL, seed=0, motors0=None):
        self.conditions = conditions
        self.params = conditions.parameters()
        self.rng = np.random.default_rng(seed)
        self.x = np.array(x0, dtype=float)
        self.t = 0.0
        self.motors = (cf.hover_input() if motors0 is None
                       else np.asarray(motors0, dtype=float)).copy()
        self._commands = [(-np.inf, self.motors.copy())]     # (time issued, command)
        self._estimate = None
        self._estimate_t = None
        self._next_mocap = 0.0

    # ---------------------------------------------------------------- actuation
    def _command_at(self, t):
        """The command in force at the motors at time ``t`` (issued at or before t - delay)."""
        due = t - self.conditions.delay + 1e-12
        current = self._commands[0][1]
        for issued, u in self._commands:
            if issued <= due:
                current = u
            else:
                break
        return current

    def step(self, command, dt):
        """Issue the motor command (4,) at the current time (clipped to [0, 1]) and advance
        ``dt`` s."""
        u = np.clip(np.asarray(command, dtype=float), 0.0, 1.0)
        self._commands.append((self.t, u))
        c = self.conditions
        n = max(1, int(np.ceil(dt / c.max_step - 1e-9)))
        h = dt / n
        for i in range(n):
            target = self._command_at(self.t + i * h)
            if c.motor_time_constant > 0:
                # exact over the step; the rigid body sees the step's mean thrust
                decay = np.exp(-h / c.motor_time_constant)
                gap = self.motors - target
                mean = target + gap * (1.0 - decay) * c.motor_time_constant / h
                self.motors = target + gap * decay
            else:
                mean = self.motors = target.copy()
            self.x = cf.rk4_step(self.x, mean, h, self.params)
        self.t += dt
        # drop the commands that can no longer be in force
        while len(self._commands) > 1 and self._commands[1][0] <= self.t - c.delay - dt:
            self._commands.pop(0)
        return self.x

    # ---------------------------------------------------------------- estimation
    def _sample(self):
        """The true state with the motion-capture noise (p, v, q; w is the gyro's)."""
        c, x = self.conditions, self.x
        est = x.copy()
        est[0:3] += c.position_noise * self.rng.standard_normal(3)
        est[7:10] += c.velocity_noise * self.rng.standard_normal(3)
        if c.attitude_noise > 0:
            axis = self.rng.standard_normal(3)
            angle = c.attitude_noise * self.rng.standard_normal()
            est[3:7] = _rotate(x[3:7] / np.linalg.norm(x[3:7]),
                               angle * axis / np.linalg.norm(axis))
        return est

    def estimate(self):
        """The state estimate (13,) at the current time (see the module docstring)."""
        c = self.conditions
        if c.mocap_rate is None:
            return self.x.copy()
        gyro = self.x[10:13] + c.gyro_noise * self.rng.standard_normal(3)
        if self._estimate is None or self.t >= self._next_mocap - 1e-12:
            est = self._sample()
            self._next_mocap = self.t + 1.0 / c.mocap_rate
        else:
            est = self._estimate.copy()
            h = self.t - self._estimate_t
            est[0:3] += h * est[7:10]
            est[3:7] = _rotate(est[3:7], h * self._estimate[10:13])
        est[10:13] = gyro
        self._estimate, self._estimate_t = est, self.t
        return est.copy()
