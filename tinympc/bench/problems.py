"""Benchmark problems: the random LTI sweeps of the TinyMPC paper and a quadrotor hover.

The TinyMPC paper (Nguyen et al., ICRA 2024, Fig. 3) compares TinyMPC with OSQP on
random linear systems in three sweeps: the state dimension ``n`` (m = 4, N = 10), the
input dimension ``m`` (n = 10, N = 10) and the horizon ``N`` (n = 10, m = 4). Here each
sweep point is a :class:`BenchProblem`: an :class:`~tinympc.MPCProblem` with an input
box, plus a closed-loop scenario (initial state, disturbance sequence) drawn from a
seeded RNG, so every run of the benchmark sees the same problems.

Random systems (:func:`random_system`): ``A`` is a random orthogonal matrix, so every
mode lies on the unit circle (marginally stable: the plant neither decays on its own nor
blows up), ``B`` has i.i.d. normal entries scaled by ``1/sqrt(n)``; pairs that are not
numerically controllable are redrawn. Cost ``Q = I``, ``R = 0.1 I``, ``Qf`` the LQR
cost-to-go (``Qf=None``), input box ``|u_i| <= 1``.

Disturbances (:func:`scenario`): every ``kick_every`` steps a kick ``d`` is added to the
state, scaled so that the unconstrained LQR input ``-K d`` is ``kick_saturation`` times
the input bound (default 3x): the box is then active for several steps after each kick.
``kick_every`` is calibrated per problem so that the box is active in roughly 40% of the
steps. Every step also adds Gaussian noise (1% of the kick size). The benchmark reports
the share of steps whose reference solution has an active input bound.

The quadrotor (:func:`quadrotor_problem`) is a Crazyflie-like 12-state hover model
(position, small-angle attitude, velocity, body rates; four motor thrusts as inputs,
50 Hz), n = 12, m = 4, N = 20, from :mod:`tinympc.models.crazyflie`.

"""

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..problem import MPCProblem

#: The paper's three sweeps (Fig. 3): swept parameter -> values, with the fixed dimensions.
SWEEPS = {
    "n": dict(values=(4, 8, 12, 16, 20, 24, 28, 32), m=4, N=10),
    "m": dict(values=(4, 8, 12, 16, 20, 24, 28, 32), n=10, N=10),
    "N": dict(values=(4, 6, 8, 10, 15, 20, 30, 40, 50), n=10, m=4),
}
#: A small subset for ``--quick``.
QUICK_SWEEPS = {
    "n": dict(values=(4, 12), m=4, N=10),
    "m": dict(values=(8,), n=10, N=10),
    "N": dict(values=(6,), n=10, m=4),
}


@dataclass
class BenchProblem:
    """One benchmark problem: MPC data plus a closed-loop scenario.

    Attributes
    ----------
    name : str
        Short label, e.g. ``"n=12"`` or ``"quadrotor"``.
    family : str
        ``"n"``, ``"m"``, ``"N"`` (the sweep it belongs to) or ``"quadrotor"``.
    sweep_value : int or None
        Value of the swept parameter.
    data : dict
        Keyword arguments of :class:`~tinympc.MPCProblem` (``A, B, Q, R, N, u_min, u_max``...).
    x_init : (n,) ndarray
        State at the first step of the closed loop.
    disturbances : (steps, n) ndarray
        Additive disturbance of each step: ``x_{t+1} = A x_t + B u_t + disturbances[t]``.
    seed : int
        Seed the problem was drawn with.
    """

    name: str
    family: str
    sweep_value: object
    data: dict
    x_init: np.ndarray
    disturbances: np.ndarray
    seed: int
    info: dict = field(default_factory=dict)

    @property
    def n(self):
        return self.data["A"].shape[0]

    @property
    def m(self):
        return self.data["B"].shape[1]

    @property
    def N(self):
        return self.data["N"]

    @property
    def steps(self):
        return len(self.disturbances)

    def make_problem(self):
        """A fresh :class:`~tinympc.MPCProblem` (each solver gets its own copy)."""
        return MPCProblem(**{k: (v.copy() if isinstance(v, np.ndarray) else v)
                             for k, v in self.data.items()})


def _controllability_margin(A, B):
    """Smallest singular value of the controllability matrix [B, AB, ..., A^{n-1}B], scaled."""
    n = A.shape[0]
    blocks, M = [], B
    for _ in range(n):
        blocks.append(M)
        M = A @ M
    s = np.linalg.svd(np.hstack(blocks), compute_uv=False)
    return s[-1] / s[0]


def random_system(n, m, rng):
    """A random marginally stable, controllable pair ``(A, B)``.

    ``A`` is orthogonal (QR of a Gaussian matrix, signs fixed so it is Haar-distributed):
    all eigenvalues on the unit circle. ``B`` is Gaussian with entries of variance ``1/n``.
    Pairs with a controllability margin below 1e-6 are redrawn.
    """
    for _ in range(100):
        Qm, Rm = np.linalg.qr(rng.standard_normal((n, n)))
        A = Qm * np.sign(np.diag(Rm))
        B = rng.standard_normal((n, m)) / np.sqrt(n)
        if _controllability_margin(A, B) > 1e-6:
            return A, B
    raise RuntimeError(f"could not draw a controllable pair with n={n}, m={m}")


def lqr_gain(A, B, Q, R):
    """Infinite-horizon discrete LQR gain ``K`` (u = -K x)."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def _saturated_steps(A, B, K, u_bound, d, horizon=200):
    """Steps of the clipped LQR loop ``u = clip(-K x)`` from ``x = d`` with a saturated input."""
    x, count = d.copy(), 0
    for _ in range(horizon):
        u = -K @ x
        if np.any(np.abs(u) > u_bound):
            count += 1
        x = A @ x + B @ np.clip(u, -u_bound, u_bound)
    return count


def scenario(A, B, Q, R, u_bound, steps, rng, kick_every=None, kick_saturation=3.0,
             noise=0.01, kick_dims=None, target_active=0.4):
    """Initial state and disturbance sequence of a closed loop that saturates the inputs.

    Parameters
    ----------
    A, B, Q, R : ndarray
        Model and cost (used for the LQR gain that sizes the kicks).
    u_bound : (m,) ndarray
        Half-width of the input box.
    steps : int
        Closed-loop length.
    rng : numpy.random.Generator
        Source of randomness.
    kick_every : int, optional
        A kick at steps 0, kick_every, 2 kick_every, ... By default it is calibrated so
        that the input box is active in about ``target_active`` of the steps: a kick keeps
        the clipped LQR loop saturated for ``s`` steps on average (measured on trial kicks),
        and ``kick_every = s / target_active`` (clamped to 5..50).
    kick_saturation : float
        Each kick ``d`` is scaled so that ``max_i |(K d)_i| / u_bound_i`` equals this.
    noise : float
        Per-step Gaussian noise, as a fraction of the mean kick size.
    kick_dims : array_like of int, optional
        State components the kicks and the noise act on (default: all).
    target_active : float
        Share of steps with an active input bound that the calibration aims at.

    Returns
    -------
    x_init : (n,) ndarray
        Zero (the first kick is in ``disturbances[0]`` and is applied before step 0).
    disturbances : (steps, n) ndarray
    """
    n = A.shape[0]
    K = lqr_gain(A, B, Q, R)
    dims = np.arange(n) if kick_dims is None else np.asarray(kick_dims)

    def kick():
        d = np.zeros(n)
        d[dims] = rng.standard_normal(len(dims))
        return d * (kick_saturation / np.max(np.abs(K @ d) / u_bound))

    if kick_every is None:
        sat = np.mean([_saturated_steps(A, B, K, u_bound, kick()) for _ in range(8)])
        kick_every = int(np.clip(round(max(sat, 1.0) / target_active), 5, 50))
    dist = np.zeros((steps, n))
    sizes = []
    for t in range(0, steps, kick_every):
        dist[t] = kick()
        sizes.append(np.linalg.norm(dist[t]))
    scale = noise * float(np.mean(sizes)) / np.sqrt(len(dims))
    dist[:, dims] += scale * rng.standard_normal((steps, len(dims)))
    return np.zeros(n), dist, kick_every


def random_problem(n, m, N, steps, seed, family=None, sweep_value=None):
    """A random sweep problem (see the module docstring)."""
    rng = np.random.default_rng(seed)
    A, B = random_system(n, m, rng)
    Q, R = np.eye(n), 0.1 * np.eye(m)
    u_bound = np.ones(m)
    x_init, dist, kick_every = scenario(A, B, Q, R, u_bound, steps, rng)
    data = dict(A=A, B=B, Q=Q, R=R, N=N, u_min=-u_bound, u_max=u_bound)
    name = f"{family}={sweep_value}" if family else f"n={n},m={m},N={N}"
    return BenchProblem(name=name, family=family or "random", sweep_value=sweep_value,
                        data=data, x_init=x_init, disturbances=dist, seed=seed,
                        info=dict(kick_every=kick_every))


# ---------------------------------------------------------------- quadrotor
#: Control period of the benchmark's quadrotor (50 Hz).
QUADROTOR_DT = 0.02


def quadrotor_model(dt=None):
    """The Crazyflie hover model: dict with ``A, B, Q, R, u_min, u_max, source``.

    From :mod:`tinympc.models.crazyflie` (``hover_linearization(dt)``, ``hover_cost()``,
    ``delta_input_limits()``): inputs are deviations from hover, bounded by the motors'
    range. ``dt`` defaults to :data:`QUADROTOR_DT`.
    """
    from ..models import crazyflie

    dt = QUADROTOR_DT if dt is None else dt
    A, B = crazyflie.hover_linearization(dt)
    Q, R = crazyflie.hover_cost()
    u_min, u_max = crazyflie.delta_input_limits()
    return dict(A=np.asarray(A, float), B=np.asarray(B, float), Q=np.asarray(Q, float),
                R=np.asarray(R, float), u_min=np.asarray(u_min, float),
                u_max=np.asarray(u_max, float),
                source=f"{crazyflie.__name__} (dt = {dt:g} s)")


def quadrotor_problem(steps, seed=12, N=20, dt=None):
    """The quadrotor hover problem: n = 12, m = 4, N = 20, motor-range input box.

    Model and cost from :func:`quadrotor_model` (control period ``dt``, default
    :data:`QUADROTOR_DT`; the MCU benchmark uses the Crazyflie's 500 Hz and N = 15). Kicks
    (bumps) and noise act on the body rates, kicks sized so the LQR input is 3x beyond the
    box; the attitude stays small (within about 0.2 rad on the fallback model), where the
    hover linearization holds.
    """
    rng = np.random.default_rng(seed)
    model = quadrotor_model(dt)
    A, B, Q, R = model["A"], model["B"], model["Q"], model["R"]
    u_min, u_max = model["u_min"], model["u_max"]
    bound = np.minimum(-u_min, u_max)
    x_init, dist, kick_every = scenario(A, B, Q, R, bound, steps, rng,
                                        kick_dims=np.arange(9, 12))
    data = dict(A=A, B=B, Q=Q, R=R, N=N, u_min=u_min, u_max=u_max)
    return BenchProblem(name="quadrotor", family="quadrotor", sweep_value=None, data=data,
                        x_init=x_init, disturbances=dist, seed=seed,
                        info=dict(model=model["source"], kick_every=kick_every))


def benchmark_problems(quick=False, steps=None, seed=0, families=("n", "m", "N", "quadrotor")):
    """The benchmark's problems, in a fixed order.

    Parameters
    ----------
    quick : bool
        A few small problems and short closed loops (for tests and a first look).
    steps : int, optional
        Closed-loop length (default 300, 40 with ``quick``).
    seed : int
        Base seed; problem ``i`` of a sweep uses ``seed + 1000 * sweep + value``.
    families : iterable of str
        Which of ``"n"``, ``"m"``, ``"N"``, ``"quadrotor"`` to include.
    """
    steps = steps if steps is not None else (40 if quick else 300)
    sweeps = QUICK_SWEEPS if quick else SWEEPS
    out = []
    for j, (family, spec) in enumerate(sweeps.items()):
        if family not in families:
            continue
        for value in spec["values"]:
            dims = {k: spec[k] for k in ("n", "m", "N") if k in spec}
            dims[family] = value
            out.append(random_problem(dims["n"], dims["m"], dims["N"], steps,
                                      seed + 1000 * (j + 1) + value, family, value))
    if "quadrotor" in families:
        out.append(quadrotor_problem(steps, seed=seed + 12))
    return out
