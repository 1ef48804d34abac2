"""Crazyflie 2.1 quadrotor: parameters, nonlinear dynamics, hover linearization.

The TinyMPC paper (Nguyen et al., ICRA 2024, Sec. V) flies a Crazyflie 2.1. This
module gives a simulation model of it and the linear MPC model the controller uses.

Frames and state
----------------
World frame: z up, gravity ``-g e_z``. Body frame: x forward, y left, z up (along
the thrust). The full (13-dimensional) state is

    x = [p (3), q (4), v (3), w (3)]

with the position ``p`` and velocity ``v`` in the world frame, the unit quaternion
``q = [q_w, q_x, q_y, q_z]`` (body to world) and the body angular velocity ``w``.

The linear MPC model has 12 states, the attitude written with three
Rodrigues (Gibbs) parameters ``phi = q_v / q_w`` (``|phi| = tan(theta / 2)``):

    x = [p (3), phi (3), v (3), w (3)]

as in the TinyMPC Crazyflie controller and in Jackson, Tracy, Manchester,
"Planning with Attitude", IEEE RA-L 2021 (quaternion differential calculus with
a three-parameter error). The inputs are the four normalized motor commands
``u_i in [0, 1]`` (fraction of full PWM); the linear model uses the deviation
``du = u - u_hover``.

Motors (X configuration, numbering of the Crazyflie): M1 front right, M2 back
right, M3 back left, M4 front left, at ``(+-a, +-a, 0)`` with ``a = L / sqrt(2)``.
Thrust of motor i is ``k_t u_i`` along body z, its drag reaction torque is
``+- k_m u_i`` about body z; we take M1 and M3 to spin clockwise seen from above
(reaction torque ``+k_m u``), M2 and M4 counter-clockwise. (The opposite spin
convention only flips the sign of the yaw row of :func:`mixer`.)

Parameters (:class:`CrazyflieParameters`)
-----------------------------------------
- mass 0.027 kg: Bitcraze, Crazyflie 2.1 datasheet ("weight: 27 g").
- arm length L = 0.046 m (motor axis to centre; 92 mm motor-to-motor diagonal):
  Bitcraze datasheet and J. Foerster, "System Identification of the Crazyflie 2.0
  Nano Quadrocopter", BSc thesis, ETH Zurich, 2015.
- inertia J (kg m^2), identified by Foerster (2015):
  ``[[16.571710, 0.830806, 0.718277], [0.830806, 16.655602, 1.800197],
  [0.718277, 1.800197, 29.261652]] * 1e-6``.
- thrust coefficient k_t = 2.245365e-6 N per PWM count * 65535 counts = 0.14715 N per
  motor at full command: the linear thrust map of the TinyMPC authors' Crazyflie
  model (thrust-to-weight ratio 2.2 at 27 g).
- torque coefficient k_m = 0.005964552 m * k_t: Foerster's (2015) identified
  ratio of rotor drag torque to thrust.
"""

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

GRAVITY = 9.81

#: Crazyflie 2.1 mass in kg (Bitcraze datasheet).
MASS = 0.027
#: Motor axis to centre of mass in m (Bitcraze datasheet; Foerster 2015).
ARM_LENGTH = 0.046
#: Inertia in kg m^2, identified by Foerster (2015).
INERTIA = 1e-6 * np.array([[16.571710, 0.830806, 0.718277],
                           [0.830806, 16.655602, 1.800197],
                           [0.718277, 1.800197, 29.261652]])
#: Thrust per motor at full normalized command, in N (TinyMPC's Crazyflie model).
THRUST_COEFFICIENT = 2.245365e-6 * 65535
#: Drag torque per unit thrust, in m (Foerster 2015).
TORQUE_TO_THRUST = 0.005964552

#: State dimension of the linear (hover) model and input dimension.
NX, NU = 12, 4


@dataclass(frozen=True)
class CrazyflieParameters:
    """Physical parameters of the Crazyflie 2.1 (defaults: the published values above).

    Attributes
    ----------
    mass : float
        kg.
    arm_length : float
        Distance from the centre to a motor axis, m.
    inertia : (3, 3) ndarray
        Body inertia, kg m^2.
    thrust_coefficient : float
        ``k_t``: thrust of one motor at full normalized command, N.
    torque_to_thrust : float
        ``k_m / k_t``: rotor drag torque per unit thrust, m.
    gravity : float
        m/s^2.
    """

    mass: float = MASS
    arm_length: float = ARM_LENGTH
    inertia: np.ndarray = field(default_factory=lambda: INERTIA.copy())
    thrust_coefficient: float = THRUST_COEFFICIENT
    torque_to_thrust: float = TORQUE_TO_THRUST
    gravity: float = GRAVITY

    @property
    def torque_coefficient(self):
        """``k_m``: drag torque of one motor at full command, N m."""
        return self.torque_to_thrust * self.thrust_coefficient


DEFAULT_PARAMETERS = CrazyflieParameters()


def _params(params):
    return DEFAULT_PARAMETERS if params is None else params


# --------------------------------------------------------------- quaternions
def hat(w):
    """Skew-symmetric matrix with ``hat(w) @ v == cross(w, v)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def quat_multiply(q1, q2):
    """Hamilton product ``q1 * q2`` of quaternions ``[w, x, y, z]``."""
    w1, v1 = q1[0], q1[1:]
    w2, v2 = q2[0], q2[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def quat_to_rotation(q):
    """Rotation matrix (body to world) of the unit quaternion ``q = [w, x, y, z]``."""
    w, v = q[0], q[1:]
    V = hat(v)
    return np.eye(3) + 2.0 * w * V + 2.0 * V @ V


def rodrigues_to_quat(phi):
    """Unit quaternion of the Rodrigues parameters ``phi`` (``q = [1, phi] / sqrt(1 + |phi|^2)``)."""
    phi = np.asarray(phi, dtype=float)
    return np.concatenate([[1.0], phi]) / np.sqrt(1.0 + phi @ phi)


def quat_to_rodrigues(q):
    """Rodrigues parameters ``q_v / q_w`` of a unit quaternion (sign chosen so ``q_w > 0``)."""
    q = np.asarray(q, dtype=float)
    if q[0] == 0.0:
        raise ValueError("q: a 180 degree rotation has no Rodrigues parameters")
    return q[1:] / q[0]


def axis_angle_to_quat(axis, angle):
    """Unit quaternion of a rotation by ``angle`` (rad) about ``axis``."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def attitude_angle(q):
    """Rotation angle of ``q`` away from level-and-forward (rad, in [0, pi])."""
    return 2.0 * np.arccos(min(1.0, abs(float(q[0])) / np.linalg.norm(q)))


def tilt_angle(q):
    """Angle between the body z axis (thrust) and the world z axis (rad)."""
    R = quat_to_rotation(np.asarray(q) / np.linalg.norm(q))
    return float(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))


# ----------------------------------------------------------------- dynamics
def mixer(params=None):
    """Matrix ``M`` (4, 4) with ``[thrust, tau_x, tau_y, tau_z] = M @ u`` (N, N m).

    Motors M1..M4 as in the module docstring: positions ``(a, -a)``, ``(-a, -a)``,
    ``(-a, a)``, ``(a, a)`` with ``a = arm_length / sqrt(2)``.
    """
    p = _params(params)
    kt, km = p.thrust_coefficient, p.torque_coefficient
    a = p.arm_length / np.sqrt(2.0)
    return np.array([[kt, kt, kt, kt],
                     [-a * kt, -a * kt, a * kt, a * kt],
                     [-a * kt, a * kt, a * kt, -a * kt],
                     [km, -km, km, -km]])


def hover_input(params=None):
    """Motor commands (4,) that hold hover: ``m g / (4 k_t)`` each (0.450 for the defaults)."""
    p = _params(params)
    return np.full(4, p.mass * p.gravity / (4.0 * p.thrust_coefficient))


def input_limits():
    """Limits of the normalized motor commands: ``(u_min, u_max) = (0, 1)`` per motor."""
    return np.zeros(4), np.ones(4)


def delta_input_limits(params=None):
    """Limits of the linear model's input ``du = u - u_hover``: ``(-u_hover, 1 - u_hover)``."""
    uh = hover_input(params)
    lo, hi = input_limits()
    return lo - uh, hi - uh


def hover_state(position=(0.0, 0.0, 0.0)):
    """Full 13-state at rest, level, at ``position``."""
    return np.concatenate([position, [1.0, 0.0, 0.0, 0.0], np.zeros(6)])


def dynamics(x, u, params=None):
    """Continuous-time rigid-body dynamics ``dx/dt`` of the full 13-state.

    ``dp = v``, ``dq = 1/2 q * [0, w]``, ``dv = -g e_z + R(q) e_z T / m``,
    ``J dw = tau - w x J w``, with ``[T, tau] = mixer @ u``. Commands are
    used as given (clip them to [0, 1] before if they model the motors).
    """
    p = _params(params)
    q = x[3:7] / np.linalg.norm(x[3:7])
    v, w = x[7:10], x[10:13]
    wrench = mixer(p) @ u
    R = quat_to_rotation(q)
    dq = 0.5 * quat_multiply(q, np.concatenate([[0.0], w]))
    dv = R[:, 2] * (wrench[0] / p.mass)
    dv[2] -= p.gravity
    J = p.inertia
    dw = np.linalg.solve(J, wrench[1:] - np.cross(w, J @ w))
    return np.concatenate([v, dq, dv, dw])


def rk4_step(x, u, dt, params=None, substeps=1):
    """One step of length ``dt`` with ``substeps`` classical RK4 steps, input held constant.

    The quaternion is renormalized after every substep.
    """
    h = dt / substeps
    x = np.array(x, dtype=float)
    for _ in range(substeps):
        k1 = dynamics(x, u, params)
        k2 = dynamics(x + 0.5 * h * k1, u, params)
        k3 = dynamics(x + 0.5 * h * k2, u, params)
        k4 = dynamics(x + h * k3, u, params)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        x[3:7] /= np.linalg.norm(x[3:7])
    return x


def to_error_state(x):
    """12-state ``[p, phi, v, w]`` of the 13-state ``x`` (Rodrigues parameters of q)."""
    q = x[3:7] / np.linalg.norm(x[3:7])
    if q[0] < 0:
        q = -q
    return np.concatenate([x[0:3], quat_to_rodrigues(q), x[7:10], x[10:13]])


def from_error_state(e):
    """13-state of a 12-state ``[p, phi, v, w]``."""
    return np.concatenate([e[0:3], rodrigues_to_quat(e[3:6]), e[6:9], e[9:12]])


# ---------------------------------------------------------- linearization
def hover_linearization_continuous(params=None):
    """Continuous-time Jacobians ``(Ac, Bc)`` of the 12-state model at hover (input ``du``).

    At hover ``phi = 0``, ``w = 0``, ``T = m g``: ``dp = v``, ``dphi = w / 2``,
    ``dv = 2 g hat(phi) e_z + e_z k_t sum(du) / m``, ``dw = J^{-1} tau(du)``.
    """
    p = _params(params)
    Ac = np.zeros((NX, NX))
    Ac[0:3, 6:9] = np.eye(3)
    Ac[3:6, 9:12] = 0.5 * np.eye(3)
    # 2 g hat(phi) e_z = 2 g (phi_y, -phi_x, 0)
    Ac[6, 4] = 2.0 * p.gravity
    Ac[7, 3] = -2.0 * p.gravity
    M = mixer(p)
    Bc = np.zeros((NX, NU))
    Bc[8, :] = M[0] / p.mass
    Bc[9:12, :] = np.linalg.solve(p.inertia, M[1:])
    return Ac, Bc


def hover_linearization(dt, params=None):
    """Discrete hover model ``(A, B)``: ``x_{k+1} = A x_k + B du_k`` at the control period ``dt``.

    The continuous linearization (:func:`hover_linearization_continuous`) is
    discretized exactly with the input held over each period (zero-order hold,
    the input the simulator applies); it agrees with the Jacobian of the RK4 step
    of :func:`rk4_step` to O(dt^5).

    Parameters
    ----------
    dt : float
        Control period in s (0.002 for 500 Hz).
    params : CrazyflieParameters, optional

    Returns
    -------
    A : (12, 12) ndarray
    B : (12, 4) ndarray
        Input matrix for ``du = u - hover_input()``.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
    Ac, Bc = hover_linearization_continuous(params)
    M = np.zeros((NX + NU, NX + NU))
    M[:NX, :NX] = Ac * dt
    M[:NX, NX:] = Bc * dt
    E = scipy.linalg.expm(M)
    return E[:NX, :NX].copy(), E[:NX, NX:].copy()


def hover_cost(position=0.05, attitude=0.1, velocity=0.5, angular_velocity=2.0, yaw=0.2,
               du=0.2):
    """Bryson's-rule weights ``(Q, R)`` for hover and tracking.

    Each state weight is ``1 / max_deviation^2`` with the given deviations:
    position (m), roll/pitch Rodrigues parameter (``phi ~ theta / 2``), yaw
    Rodrigues parameter, velocity (m/s), angular velocity (rad/s); each motor
    input weight is ``1 / du^2`` (normalized command).
    """
    dev = np.array([position] * 3 + [attitude, attitude, yaw] + [velocity] * 3
                   + [angular_velocity] * 3, dtype=float)
    Q = np.diag(1.0 / dev**2)
    R = np.eye(NU) / du**2
    return Q, R


def hover_problem(dt=0.002, N=15, Q=None, R=None, params=None, **constraints):
    """The hover MPC problem (n=12, m=4) with the motor limits as input bounds.

    Inputs are ``du = u - hover_input()`` bounded by :func:`delta_input_limits`;
    ``Qf=None`` (the LQR cost-to-go). Extra keyword arguments (``x_min``,
    ``x_halfspaces``, ``x_ref``, ...) go to :class:`~tinympc.MPCProblem`.
    """
    from ..problem import MPCProblem

    A, B = hover_linearization(dt, params)
    Qd, Rd = hover_cost()
    Q = Qd if Q is None else Q
    R = Rd if R is None else R
    lo, hi = delta_input_limits(params)
    return MPCProblem(A, B, Q, R, N=N, u_min=lo, u_max=hi, **constraints)


# ------------------------------------------------------- with motor dynamics
def motor_linearization(dt, time_constant, params=None):
    """Discrete hover model with first-order motors: 16 states ``[x (12), f - u_hover (4)]``.

    The motors' thrust fractions ``f`` follow the commands with
    ``df/dt = (u - f) / time_constant`` and the rigid body sees ``f``:
    ``d[x, f]/dt = [[Ac, Bc], [0, -I / tc]] [x, f] + [0; I / tc] du``, discretized exactly
    with the command held over each period (zero-order hold). The input is still
    ``du = u - hover_input()``.
    """
    if not (np.isfinite(time_constant) and time_constant > 0):
        raise ValueError(f"time_constant: must be a positive number of seconds, got "
                         f"{time_constant!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
    Ac, Bc = hover_linearization_continuous(params)
    n = NX + NU
    M = np.zeros((n + NU, n + NU))
    M[:NX, :NX] = Ac
    M[:NX, NX:n] = Bc
    M[NX:n, NX:n] = -np.eye(NU) / time_constant
    M[NX:n, n:] = np.eye(NU) / time_constant
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n].copy(), E[:n, n:].copy()


def motor_hover_problem(dt=0.01, N=20, time_constant=0.03, Q=None, R=None, params=None,
                        **constraints):
    """:func:`hover_problem` on :func:`motor_linearization` (n = 16, m = 4).

    ``Q`` (12, 12) weighs the rigid-body states as in :func:`hover_problem`; the motor
    states get no weight of their own (the inputs' ``R`` already prices the commands).
    """
    from ..problem import MPCProblem

    A, B = motor_linearization(dt, time_constant, params)
    Qd, Rd = hover_cost()
    Q12 = Qd if Q is None else np.asarray(Q, dtype=float)
    Qm = np.zeros((NX + NU, NX + NU))
    Qm[:NX, :NX] = Q12
    lo, hi = delta_input_limits(params)
    return MPCProblem(A, B, Qm, Rd if R is None else R, N=N, u_min=lo, u_max=hi, **constraints)
